"""The experts' controller c() pipeline (docs/spec.md §5): train -> calibrate -> report.

The test experts (blocker + collider) fly by a learned go-to-goal controller c(). This package
holds what makes and judges one:

* :mod:`darl.controller.train`: SAC on the go-to-goal task (``darl train controller``); the
  run keeps its best actor as its controller and candidate actors in ``candidates/step<N>/``
  (:func:`~darl.controller.train.candidate_dirs`).
* :mod:`darl.controller.calibrate`: the docs/spec.md §5 calibration of one controller or of
  every candidate of a run against the reference's rates of the rule evaders
  (``darl controller calibrate``).
* :mod:`darl.controller.report`: the report section: c()'s response to held commands beside
  the reference's, its closed-loop goal rates and provenance (``darl controller``; the
  reproduction report includes it).

What the pipeline trains and measures stays in the layers below, because the world and the
experts need it without any of this: the task env :mod:`darl.world.controller` (the go-to-goal
task and its closed loop, in ``world``), the policy :mod:`darl.agents.controller` (loading a
controller, the shipped ones, the response table) and the LQR tracker
:mod:`darl.agents.control` (in ``agents``, which the experts and the rule evaders use). This
package sits above ``train`` and ``evaluate`` (it runs the single-agent trainer and the
evaluation engine), so nothing in those layers imports it.

The package imports nothing itself: ``import darl.controller.report`` does not load the
trainer.
"""
