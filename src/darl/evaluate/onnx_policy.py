"""An ONNX evader played through onnxruntime: a model written by ``darl export``, or any
ONNX model of an evader trained elsewhere, given its observation layout.

``darl evaluate --evader FILE.onnx`` (and every other user of
:func:`darl.evaluate.players.resolve_evader`) resolves a spec ending in ``.onnx`` to
:func:`darl.evaluate.onnx_evader.load_onnx_evader`, which wraps the :class:`OnnxActor` of this
module: the model runs in onnxruntime, not JAX, so an evaluation checks the
file a user takes away, not the checkpoint it came from.

* **Mean actions only.** A darl model's first output is the mean action ``tanh(mu(s))``; an
  ONNX evader samples nothing, so it plays like a run directory with ``--evader-actions mean``
  (whatever ``--evader-actions`` says). A generic model plays its (deterministic) output.
* **Inside the compiled rollout.** The rollout calls its policies inside ``jit``, ``vmap``
  (over episodes) and ``lax.scan`` (over steps); the model is called through
  ``jax.pure_callback`` with ``vmap_method="expand_dims"``, so under ``vmap`` the callback
  receives the whole batch, (E, D) for E episodes, and onnxruntime runs once per step for all
  episodes (:attr:`OnnxActor.calls` / :attr:`OnnxActor.rows` count it), not once per episode.
  A generic model exported with a fixed batch of 1 is run once per episode instead.
* **Its world.** The model fixes the observation size (6 + m² values for an m × m histogram);
  ``params`` must imply the same size, else a ``ValueError`` names both and the fix (the
  ``--preset`` whose world fits, or retraining).

Generic models (trained elsewhere)
----------------------------------
A model without darl's metadata (no ``darl.format`` entry, e.g. a Stable-Baselines3 actor
written by ``torch.onnx.export``) is read as a *generic evader*:

* **Input**: one float tensor of shape ``(batch, D)``, the evader observation of
  docs/spec.md §3: ``(goal - position) / goal_distance`` (3), ``velocity / velocity_scale``
  (3) and the m × m proximity histogram (m², value at ``6 + a·m + e`` for azimuth bin a,
  elevation bin e), i.e. what ``gymnasium.make("darl/ObstacleAvoidance-v0")`` and
  ``darl/CatMouseVsExperts-v0`` return. The batch axis may be dynamic or fixed at 1.
* **Output**: the first output (or the one named), shape ``(batch, 3)``: normalised thrust per
  axis. By default it is taken as already in [-1, 1] (``"squash": "none"``: SB3's
  ``actor(obs, deterministic=True)`` already applies its tanh; values outside are clipped by
  the world); a model that outputs the pre-squash mean states ``"squash": "tanh"``.
* **What is inferred**: the histogram size m from the input width (D = 6 + m²: 262 → 16,
  906 → 30), the input when the model has only one, its first output, no squash.
* **What can be stated**, in a JSON *sidecar* next to the model, ``FILE.onnx.json`` (read only
  for a model without darl metadata; every key optional, unknown keys are an error)::

      {"histogram_bins": 16, "squash": "none", "input": "obs", "output": "action"}

  ``histogram_bins`` (m) is needed only when the width does not tell it (a dynamic width),
  ``obs_dim`` (D) may be given as a check; ``squash`` is ``"none"`` (default) or ``"tanh"``;
  ``input`` / ``output`` name the tensors of a model with several (``histogram_stack``, a
  removed option, is ignored at 1 and refused otherwise).

The layout is checked when the model is loaded (one probe run on a zero observation, so a
wrong output width fails at once) and against the evaluation's world: a mismatch names both
sizes and the fix, e.g. "expects 906 inputs = 6 + 30² (...), but the world of this evaluation
gives 262 = 6 + 16² (...); pass --preset paper (its world has one 30 × 30 histogram), or
retrain the model in a 16 × 16 world". A
generic model carries no world, so ``darl evaluate`` without ``--preset`` plays it in the
paper's test world; pass the ``--preset`` it was trained for.

This module needs onnxruntime only (the ``[export]`` extra; a missing one raises
:class:`MissingExtraError` naming it). The format (metadata keys, tensor names, the generic
layout and its sidecar, :func:`import_extra`) is :mod:`darl.evaluate.onnx_format`, which the
exporter (:mod:`darl.export`) imports too; its names are re-exported here.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from darl.evaluate.onnx_format import (  # noqa: F401  (re-exported: this module's old names)
    _DTYPES,
    ACT_DIM,
    FORMAT,
    INPUT,
    KEY_FORMAT,
    KEY_HISTOGRAM_BINS,
    KEY_HISTOGRAM_STACK,
    KEY_OBS_DIM,
    KEY_ROLE,
    OUTPUTS,
    PREFIX,
    ROLES,
    SIDECAR_KEYS,
    SIDECAR_SUFFIX,
    SQUASHES,
    GenericLayout,
    MissingExtraError,
    _no_stack,
    _square_root,
    import_extra,
    sidecar_path,
)


class OnnxActor:
    """An ONNX evader model in an onnxruntime session (one CPU thread): a darl policy model,
    or a generic one (module docstring).

    Attributes:
        path: the model file.
        metadata: its ``metadata_props`` (``darl.*`` keys for a darl model, strings).
        generic: True for a model without darl metadata, read through :attr:`layout`.
        layout: the :class:`GenericLayout` of a generic model (None for a darl model).
        obs_dim: observation size D the model takes.
        calls / rows: how many times :meth:`__call__` ran and how many observations it
            processed in all (a batched rollout of E episodes and T steps: T calls, E · T rows).
    """

    def __init__(self, path: str | os.PathLike):
        ort = import_extra("onnxruntime")
        self.path = Path(path).expanduser()
        if not self.path.is_file():
            if self.path.exists():
                raise ValueError(f"ONNX model {str(self.path)!r} is not a file")
            raise FileNotFoundError(f"ONNX model {str(self.path)!r} does not exist")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(
                str(self.path), opts, providers=["CPUExecutionProvider"]
            )
        except Exception as e:  # onnxruntime raises its own classes for bad files
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ValueError(f"{self.path} is not a readable ONNX model: {first}") from None
        self.metadata = dict(self.session.get_modelmeta().custom_metadata_map)
        self.generic = KEY_FORMAT not in self.metadata
        self.calls = 0
        self.rows = 0
        _no_stack(self.metadata.get(KEY_HISTOGRAM_STACK, "1"), f"{self.path} (metadata)")
        if self.generic:
            self.layout: GenericLayout | None = self._generic_layout()
            self.obs_dim = self.layout.obs_dim
            self.role = "evader"
            self._dtype = _DTYPES[self._input().type]
            self._probe()
        else:
            self.layout = None
            self._check()
            self.obs_dim = int(self.metadata[KEY_OBS_DIM])
            self.role = self.metadata[KEY_ROLE]

    # ------------------------------------------------------------------ darl models

    def _check(self) -> None:
        meta = self.metadata
        if meta.get(KEY_FORMAT) != FORMAT:
            found = sorted(k for k in meta if k.startswith(PREFIX))
            raise ValueError(
                f"{self.path} is not a darl policy model: its metadata {KEY_FORMAT!r} is "
                f"{meta.get(KEY_FORMAT)!r}, expected {FORMAT!r} (darl keys found: "
                f"{found or 'none'}); export one with `darl export RUN_DIR --out FILE.onnx`"
            )
        if meta.get(KEY_ROLE) not in ROLES:
            raise ValueError(
                f"{self.path}: metadata {KEY_ROLE!r} must be one of {ROLES}, got "
                f"{meta.get(KEY_ROLE)!r}"
            )
        try:
            dim = int(meta.get(KEY_OBS_DIM, ""))
        except ValueError:
            dim = 0
        inputs = self.session.get_inputs()
        outputs = [o.name for o in self.session.get_outputs()]
        shape = inputs[0].shape if len(inputs) == 1 else None
        if (
            dim < 1
            or len(inputs) != 1
            or inputs[0].name != INPUT
            or len(shape) != 2
            or shape[1] != dim
            or tuple(outputs[: len(OUTPUTS)]) != OUTPUTS
        ):
            raise ValueError(
                f"{self.path}: the graph does not match its darl metadata (expected one input "
                f"{INPUT!r} of shape (batch, {meta.get(KEY_OBS_DIM)}) and outputs {OUTPUTS}; "
                f"got inputs {[(i.name, i.shape) for i in inputs]}, outputs {outputs})"
            )

    # ------------------------------------------------------------------ generic models

    def _fail(self, problem: str, fix: str | None = None) -> ValueError:
        side = sidecar_path(self.path)
        fix = fix or (
            f"state the layout in {side.name} next to it (keys {list(SIDECAR_KEYS)}; see "
            "darl.evaluate.onnx_policy)"
        )
        return ValueError(
            f"{self.path} is not a darl policy model (no {KEY_FORMAT!r} metadata), so it is "
            f"read as a generic evader, but {problem}; {fix}"
        )

    def _read_sidecar(self) -> tuple[dict, Path | None]:
        side = sidecar_path(self.path)
        if not side.is_file():
            return {}, None
        try:
            data = json.loads(side.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ValueError(f"{side}: not a readable JSON layout sidecar ({e})") from None
        if not isinstance(data, dict):
            raise ValueError(
                f"{side}: a layout sidecar must be a JSON object (keys {list(SIDECAR_KEYS)}), "
                f"got {type(data).__name__}"
            )
        _no_stack(json.dumps(data.pop("histogram_stack", 1)), str(side))
        unknown = sorted(set(data) - set(SIDECAR_KEYS))
        if unknown:
            raise ValueError(
                f"{side}: unknown key(s) {unknown}; a layout sidecar may state {list(SIDECAR_KEYS)}"
            )
        for key in ("histogram_bins", "obs_dim"):
            v = data.get(key)
            if key in data and (not isinstance(v, int) or isinstance(v, bool) or v < 1):
                raise ValueError(f"{side}: {key!r} must be an integer >= 1, got {v!r}")
        if "squash" in data and data["squash"] not in SQUASHES:
            raise ValueError(
                f"{side}: 'squash' must be one of {list(SQUASHES)} ('none': the output is the "
                f"action in [-1, 1]; 'tanh': it is the pre-squash mean), got {data['squash']!r}"
            )
        for key in ("input", "output"):
            if key in data and not isinstance(data[key], str):
                raise ValueError(f"{side}: {key!r} must be a tensor name (a string)")
        return data, side

    def _input(self):
        return next(i for i in self.session.get_inputs() if i.name == self._input_name)

    def _generic_layout(self) -> GenericLayout:
        data, side = self._read_sidecar()
        where = side.name if side else sidecar_path(self.path).name
        inputs = self.session.get_inputs()
        outputs = self.session.get_outputs()
        names = [i.name for i in inputs]
        if "input" in data:
            if data["input"] not in names:
                raise self._fail(
                    f"{where} names input {data['input']!r} and the model's inputs are {names}",
                    f"name one of {names}",
                )
            self._input_name = data["input"]
        elif len(inputs) == 1:
            self._input_name = inputs[0].name
        else:
            raise self._fail(
                f"it has {len(inputs)} inputs {names} (an evader takes one, its observation)",
                f'name it in {where}: {{"input": "NAME"}}',
            )
        inp = self._input()
        if inp.type not in _DTYPES:
            raise self._fail(
                f"its input {inp.name!r} is a {inp.type}; an evader takes float observations",
                "export it with a float32 input",
            )
        shape = list(inp.shape)
        if len(shape) != 2:
            raise self._fail(
                f"its input {inp.name!r} has shape {tuple(shape)}; an evader model takes "
                "(batch, D) observations",
                "export it with a batch axis",
            )
        batch = shape[0] if isinstance(shape[0], int) and shape[0] > 0 else None
        width = shape[1] if isinstance(shape[1], int) and shape[1] > 0 else None
        bins = data.get("histogram_bins")
        dim = data.get("obs_dim")
        if width is not None and dim is not None and dim != width:
            raise self._fail(
                f"{where} states obs_dim={dim} and its input {inp.name!r} is {width} wide",
                f"correct {where}",
            )
        width = width or dim
        if bins is None:
            if width is None:
                raise self._fail(
                    f"its input {inp.name!r} has a dynamic width {shape[1]!r}, so the "
                    "histogram size cannot be inferred",
                    f'state it in {where}: {{"histogram_bins": M}} (the input is then 6 + M² wide)',
                )
            bins = _square_root(width - 6)
            if bins is None:
                raise self._fail(
                    f"its input width {width} is not 6 + m² for an integer m (the evader "
                    "observation: goal offset 3, velocity 3, the m × m proximity histogram)",
                    f"if it is an evader of another layout, state it in {where}: "
                    '{"histogram_bins": M}',
                )
        implied = 6 + bins * bins
        if width is not None and width != implied:
            raise self._fail(
                f"{where} states one {bins} × {bins} histogram ({implied} = 6 + {bins}² "
                f"inputs) and its input {inp.name!r} is {width} wide",
                f"correct {where}",
            )
        out_names = [o.name for o in outputs]
        output = data.get("output", out_names[0] if out_names else None)
        if output not in out_names:
            raise self._fail(
                f"{where} names output {output!r} and the model's outputs are {out_names}",
                f"name one of {out_names}",
            )
        out = next(o for o in outputs if o.name == output)
        last = out.shape[-1] if out.shape else None
        if isinstance(last, int) and last != ACT_DIM:
            raise self._fail(
                f"its output {output!r} has shape {tuple(out.shape)}; an evader outputs "
                f"(batch, {ACT_DIM}) actions (normalised thrust per axis)",
                f'name the action output in {where}: {{"output": "NAME"}}'
                if len(out_names) > 1
                else "export the actor's action output",
            )
        return GenericLayout(
            obs_dim=implied,
            histogram_bins=bins,
            squash=data.get("squash", "none"),
            input=inp.name,
            output=output,
            batch=batch,
            stated=tuple(sorted(data)),
            sidecar=side,
        )

    def _probe(self) -> None:
        try:
            out = self._run_generic(np.zeros((1, self.obs_dim), np.float32))
        except ValueError:
            raise
        except Exception as e:  # onnxruntime's own errors
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise self._fail(
                f"running it on one zero observation of shape (1, {self.obs_dim}) failed: {first}",
                "check the model's input shape",
            ) from None
        if not np.all(np.isfinite(out)):
            raise self._fail(
                "its action for a zero observation is not finite", "check the exported model"
            )

    def _run_generic(self, flat: np.ndarray) -> np.ndarray:
        lay = self.layout
        rows = flat.shape[0]
        x = flat.astype(self._dtype, copy=False)
        if lay.batch is None or lay.batch == rows:
            parts = [self.session.run([lay.output], {lay.input: x})[0]]
        elif lay.batch == 1:  # a model exported with a fixed batch of one: row by row
            parts = [
                self.session.run([lay.output], {lay.input: x[i : i + 1]})[0] for i in range(rows)
            ]
        else:
            raise self._fail(
                f"its input {lay.input!r} has a fixed batch of {lay.batch} and the rollout "
                f"passes {rows} observation(s) at once",
                "export it with a dynamic batch axis (or a batch of 1)",
            )
        out = np.concatenate([np.asarray(p, np.float32).reshape(-1) for p in parts])
        if out.size != rows * ACT_DIM:
            raise self._fail(
                f"its output {lay.output!r} has {out.size // max(rows, 1)} values per "
                f"observation; an evader outputs {ACT_DIM} (normalised thrust per axis)",
                "export the actor's action output (or name it in the sidecar)",
            )
        out = out.reshape(rows, ACT_DIM)
        return np.tanh(out) if lay.squash == "tanh" else out

    # ------------------------------------------------------------------ running

    def run(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """All outputs for float32 observations ``(..., D)``, each ``(..., 3)``: a darl model's
        :data:`OUTPUTS`, a generic model's ``"action"`` (its output, squashed as stated)."""
        x = np.asarray(obs, np.float32)
        if x.shape[-1:] != (self.obs_dim,):
            raise ValueError(
                f"{self.path} takes observations of shape (..., {self.obs_dim}), got {x.shape}"
            )
        flat = np.ascontiguousarray(x.reshape(-1, self.obs_dim))
        lead = x.shape[:-1]
        if self.generic:
            return {"action": self._run_generic(flat).reshape(*lead, ACT_DIM)}
        out = self.session.run(list(OUTPUTS), {INPUT: flat})
        return {
            n: np.asarray(v, np.float32).reshape(*lead, ACT_DIM)
            for n, v in zip(OUTPUTS, out, strict=True)
        }

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The action, float32 ``(..., 3)``, of ``(..., D)`` observations: a darl model's mean
        action ``tanh(mu(s))``, a generic model's output (squashed as its layout states)."""
        x = np.asarray(obs, np.float32)
        self.calls += 1
        self.rows += int(np.prod(x.shape[:-1], dtype=np.int64))
        return self.run(x)["action"]

    def jax_act(self, obs: jax.Array) -> jax.Array:
        """:meth:`__call__` as a JAX function usable inside ``jit`` / ``vmap`` / ``scan``
        (``jax.pure_callback``; a ``vmap`` hands the callback the whole batch)."""
        out = jax.ShapeDtypeStruct((*obs.shape[:-1], ACT_DIM), jnp.float32)
        return jax.pure_callback(self, out, obs.astype(jnp.float32), vmap_method="expand_dims")
