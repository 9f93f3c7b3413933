"""Trained policies as portable ONNX models (``darl export``; needs the ``[export]`` extra).

* :mod:`darl.export.policy`: :func:`~darl.export.policy.export_policy` reads a finished
  training run through :mod:`darl.evaluate.loaders` (the final evader of a Stage I or II run,
  or learned adversary policy k of a Stage II run), writes ``FILE.onnx`` and checks it in
  onnxruntime against the JAX actor;
* :mod:`darl.export.graph`: the actor MLP as an ONNX graph (onnx's helper API);
* :mod:`darl.export.metadata`: the observation layout, action meaning and provenance stored
  in the model's ``metadata_props``.

The model reader used by ``darl evaluate --evader FILE.onnx`` lives below this package, in
:mod:`darl.evaluate.onnx_policy`.
"""
