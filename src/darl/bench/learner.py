r"""``darl bench learner``: SAC learner throughput (JSON), not a timed test.

Measured in one run, at the paper widths by default (actor and twin critic 512 x 512, observation
906 = 6 floats + 900-bin histogram, action 3, batch 256):

1. **JAX updates/s** of :meth:`darl.agents.sac.SAC.update`: ``updates_per_call`` updates per
   compiled call (``lax.scan`` over that many distinct synthetic batches, learner state donated),
   best of ``repeats`` timed calls after a compiling warm-up call.
2. **Achieved FLOP/s**: the analytic FLOP count of one update (:func:`sac_update_flops`) divided
   by the best time per update, cross-checked with XLA's ``cost_analysis()`` of the compiled
   single update, and compared with this machine's dense-matmul rate measured in the same
   run in the update's matrix-product precision (``--matmul-dtype``: float32, or bfloat16
   operands accumulated in float32): square ``peak_size`` matmul and the layer shapes
   ``B x obs x h0`` and ``B x h0 x h1``; ``FLOP = 2 m n k``; the best shape's best repeat is
   the "peak".
3. **PyTorch reference**: the same SAC update written in PyTorch (section at the end of this
   module, torch imported lazily; ``pip install darl[bench]``), timed the same way with
   ``torch.set_num_threads(cores)`` (the threads XLA uses) and, on a multi-core machine, also
   with 1 thread (eager PyTorch's per-op threading overheads can make it faster on a busy
   machine); the speed ratio is given for both and the target is checked against the faster.
   Skipped, with the reason, when torch cannot be imported. On a GPU (JAX's default backend)
   the reference runs on CUDA too (``--torch-device``, default ``auto``), synchronised before
   each timer stops; PyTorch's float32 products there are true float32 (its default
   ``allow_tf32=False``), like ours (:data:`darl.agents.networks.F32_PRECISION`).
4. **Replay memory**: :func:`darl.agents.replay.bytes_per_transition` for the evader layout and
   the implied size of a 10^7-transition buffer.

Noise: the JAX, PyTorch and matmul timings are interleaved round by round (one call of each per
round, ``gap_s`` apart so that the previous runtime's worker threads have stopped spinning), so
that load from other processes affects all of them alike; the JSON gives, for each, the best
(headline), median and worst time and the load average before and after.

FLOP counting rule: :mod:`darl.bench.flops` (dense-layer products only; XLA's own count,
reported alongside, is about 1 % more).
"""

from __future__ import annotations

import json
import math
import os
import statistics
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from darl.agents.networks import F32_PRECISION
from darl.bench.flops import sac_update_flops
from darl.bench.torch_sac import TorchSAC
from darl.files import atomic_write_text

#: Evader observation layout (docs/spec.md §3): 6 float features + 900-bin point-cloud histogram.
EVADER_N_FLOAT = 6
EVADER_N_HIST = 900
EVADER_ACT_DIM = 3
REPLAY_CAPACITY = 10_000_000

#: Timed calls of each peak matmul per round (the best counts).
MATMUL_CALLS_PER_ROUND = 3

#: ``--torch-device`` values (see :func:`bench_learner`).
TORCH_DEVICES = ("auto", "cpu", "cuda")

TARGET_UTILISATION = 0.6
TARGET_SPEEDUP_VS_TORCH = 1.3


# --------------------------------------------------------------------------------------
# Timing helpers
# --------------------------------------------------------------------------------------


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _stats(times: list[float], per: int) -> dict[str, Any]:
    """Per-item seconds from per-call timings: best (headline), median, worst, spread."""
    t = sorted(x / per for x in times)
    return {
        "best_s": t[0],
        "median_s": statistics.median(t),
        "worst_s": t[-1],
        "median_over_best": statistics.median(t) / t[0],
        "repeats": len(t),
    }


def _synthetic_batches(key, n: int, batch: int, obs_dim: int, act_dim: int) -> dict:
    k = jax.random.split(key, 5)
    return {
        "obs": jax.random.normal(k[0], (n, batch, obs_dim), jnp.float32),
        "action": jax.random.uniform(k[1], (n, batch, act_dim), jnp.float32, -1.0, 1.0),
        "reward": jax.random.normal(k[2], (n, batch), jnp.float32),
        "next_obs": jax.random.normal(k[3], (n, batch, obs_dim), jnp.float32),
        "terminal": (jax.random.uniform(k[4], (n, batch)) < 0.01).astype(jnp.float32),
    }


def _xla_flops(compiled) -> float | None:
    try:
        ca = compiled.cost_analysis()
    except Exception:  # noqa: BLE001 - backend without cost analysis
        return None
    if isinstance(ca, list | tuple):
        ca = ca[0] if ca else None
    if not ca or "flops" not in ca:
        return None
    return float(ca["flops"])


class _JaxLearner:
    """``n`` SAC updates per compiled call over ``n`` stacked batches, state donated."""

    def __init__(self, sac, batches: dict, n: int, seed: int = 0):
        self.n = n
        self.batches = batches

        def many(state, batches, key):
            def body(s, x):
                b, k = x
                s, m = sac.update(s, b, k)
                return s, m["critic_loss"]

            return jax.lax.scan(body, state, (batches, jax.random.split(key, n)))

        self.state = jax.jit(sac.init)(jax.random.key(seed))
        one = jax.tree_util.tree_map(lambda x: x[0], batches)
        self.xla_flops_per_update = _xla_flops(
            jax.jit(sac.update).lower(self.state, one, jax.random.key(0)).compile()
        )
        t = time.perf_counter()
        self.fn = jax.jit(many, donate_argnums=0).lower(self.state, batches, jax.random.key(0))
        self.fn = self.fn.compile()
        self.compile_s = time.perf_counter() - t
        self.calls = 0
        self.last_loss = float("nan")

    def __call__(self) -> float:
        self.calls += 1
        t = time.perf_counter()
        self.state, losses = self.fn(self.state, self.batches, jax.random.key(self.calls))
        jax.block_until_ready((self.state, losses))
        dt = time.perf_counter() - t
        self.last_loss = float(losses[-1])
        return dt


class _Matmul:
    """``reps`` products ``[m, k] @ [k, n]`` per call (distinct left operands), operands of
    ``dtype`` (float32 or bfloat16), accumulated in float32."""

    def __init__(self, m: int, k: int, n: int, reps: int, dtype: str = "float32"):
        self.flops = 2 * m * n * k * reps
        kx, kw = jax.random.split(jax.random.key(7))
        self.x = jax.random.normal(kx, (reps, m, k), jnp.float32).astype(dtype)
        self.w = (jax.random.normal(kw, (k, n), jnp.float32) / math.sqrt(k)).astype(dtype)

        # float32: the networks' precision (true float32, no TF32 on GPUs)
        precision = F32_PRECISION if jnp.dtype(dtype) == jnp.float32 else None

        def run(x, w):
            def body(acc, xi):
                y = jnp.matmul(xi, w, preferred_element_type=jnp.float32, precision=precision)
                return acc + y, None

            return jax.lax.scan(body, jnp.zeros((m, n), jnp.float32), x)[0]

        self.fn = jax.jit(run)
        jax.block_until_ready(self.fn(self.x, self.w))

    def __call__(self) -> float:
        t = time.perf_counter()
        jax.block_until_ready(self.fn(self.x, self.w))
        return time.perf_counter() - t


# --------------------------------------------------------------------------------------
# Benchmark
# --------------------------------------------------------------------------------------


def _replay_section() -> dict[str, Any]:
    from darl.agents import replay

    buf = replay.init_buffer(8, 1, EVADER_N_FLOAT, EVADER_N_HIST, EVADER_ACT_DIM)
    nbytes = replay.bytes_per_transition(buf)
    return {
        "layout": {
            "n_float": EVADER_N_FLOAT,
            "n_hist": EVADER_N_HIST,
            "act_dim": EVADER_ACT_DIM,
        },
        "bytes_per_transition": nbytes,
        "capacity": REPLAY_CAPACITY,
        "gb": nbytes * REPLAY_CAPACITY / 1e9,
        "gib": nbytes * REPLAY_CAPACITY / 2**30,
    }


def bench_learner(
    hidden: tuple[int, ...] = (512, 512),
    obs_dim: int = EVADER_N_FLOAT + EVADER_N_HIST,
    act_dim: int = EVADER_ACT_DIM,
    batch: int = 256,
    updates_per_call: int = 10,
    repeats: int = 7,
    peak_size: int = 2048,
    torch: bool = True,
    torch_threads: int | None = None,
    torch_device: str = "auto",
    out: Path | None = None,
    seed: int = 0,
    gap_s: float = 0.2,
    matmul_dtype: str = "float32",
) -> dict[str, Any]:
    """Run the learner benchmark, print its JSON on stdout, optionally write it to ``out``.

    ``matmul_dtype="bfloat16"`` benchmarks the mixed-precision learner
    (:attr:`darl.agents.sac.SACConfig.matmul_dtype`); the peak is then the bfloat16 matmul
    rate (float32 accumulation) and the PyTorch reference runs under ``torch.autocast`` with
    bfloat16.

    ``torch_device``: ``"cpu"``, ``"cuda"`` or ``"auto"`` (the default: ``"cuda"`` when JAX
    runs on a GPU and torch sees CUDA, else ``"cpu"``), so that on a GPU machine both
    frameworks run on the GPU."""
    from darl.agents import sac as S
    from darl.bench.envs import machine_info

    for name, v in (
        ("obs_dim", obs_dim),
        ("act_dim", act_dim),
        ("batch", batch),
        ("updates_per_call", updates_per_call),
        ("repeats", repeats),
        ("peak_size", peak_size),
    ):
        if not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    if torch_device not in TORCH_DEVICES:
        raise ValueError(f"torch_device must be one of {TORCH_DEVICES}, got {torch_device!r}")
    if not (isinstance(gap_s, int | float) and math.isfinite(gap_s) and gap_s >= 0):
        raise ValueError(f"gap_s must be a finite number >= 0, got {gap_s!r}")
    hidden = tuple(hidden)
    cfg = S.SACConfig(hidden=hidden, batch_size=batch, matmul_dtype=matmul_dtype)
    sac = S.make_sac(cfg, obs_dim, act_dim)
    cores = _cores()
    load_before = os.getloadavg()

    batches = _synthetic_batches(
        jax.random.key(seed + 1), updates_per_call, batch, obs_dim, act_dim
    )
    learner = _JaxLearner(sac, batches, updates_per_call, seed)
    learner()  # warm-up (first execution)

    shapes = {
        f"{peak_size}x{peak_size}x{peak_size}": (peak_size, peak_size, peak_size, 1),
        f"{batch}x{obs_dim}x{hidden[0]}": (batch, obs_dim, hidden[0], 8),
        f"{batch}x{hidden[0]}x{hidden[-1]}": (batch, hidden[0], hidden[-1], 8),
    }
    matmuls = {name: _Matmul(*s, dtype=matmul_dtype) for name, s in shapes.items()}
    for mmf in matmuls.values():
        mmf()

    torch_ref = None
    torch_info: dict[str, Any] = {"status": "skipped"}
    torch_threads = torch_threads or cores
    if not torch:
        torch_info["reason"] = "disabled with --no-torch"
    else:
        try:
            device = _resolve_torch_device(torch_device)
            torch_ref = TorchSAC(
                cfg, obs_dim, act_dim, threads=torch_threads, seed=seed, device=device
            )
        except ImportError as e:
            torch_info["reason"] = f"torch not importable: {e}"
    # torch thread settings: the requested one (default: the cores, as XLA uses) and, on the
    # CPU, 1 thread, whose eager overheads can be lower on a busy machine; the faster one is
    # the reference
    on_cpu = torch_ref is None or torch_ref.device == "cpu"
    torch_settings = [torch_threads] + ([1] if torch_threads > 1 and on_cpu else [])
    if torch_ref is not None:
        torch_batches = {k: np.array(v, dtype=np.float32) for k, v in batches.items()}
        for n_threads in torch_settings:
            torch_ref.set_threads(n_threads)
            torch_ref.run(torch_batches, 1)  # warm-up

    def pause() -> None:
        # let the other runtime's worker threads stop spinning (XLA's pool, OpenMP) first
        if gap_s > 0:
            time.sleep(gap_s)

    times: dict[str, list[float]] = {"jax": [], **{n: [] for n in matmuls}}
    times.update({f"torch_{n}": [] for n in torch_settings})
    for _ in range(repeats):  # interleaved rounds
        times["jax"].append(learner())
        pause()
        if torch_ref is not None:
            for n_threads in torch_settings:
                torch_ref.set_threads(n_threads)
                times[f"torch_{n_threads}"].append(torch_ref.run(torch_batches, updates_per_call))
                pause()
        for name, mmf in matmuls.items():  # cheap: several calls a round, keep the best
            times[name].append(min(mmf() for _ in range(MATMUL_CALLS_PER_ROUND)))
        pause()
    load_after = os.getloadavg()

    flops = sac_update_flops(obs_dim, act_dim, hidden, batch)
    jax_t = _stats(times["jax"], updates_per_call)
    peak_rates = {name: matmuls[name].flops / min(times[name]) for name in matmuls}
    peak = max(peak_rates.values())
    achieved = flops["executed"] / jax_t["best_s"]
    util = achieved / peak
    result: dict[str, Any] = {
        "machine": {
            **machine_info(),
            "cores": cores,
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "loadavg_before": list(load_before),
            "loadavg_after": list(load_after),
        },
        "config": {
            "hidden": list(hidden),
            "obs_dim": obs_dim,
            "act_dim": act_dim,
            "batch": batch,
            "updates_per_call": updates_per_call,
            "repeats": repeats,
            "gap_s": gap_s,
            "dtype": "float32",
            "matmul_dtype": matmul_dtype,
            "twin_q": True,
            "actor_output": cfg.output,
        },
        "jax": {
            "updates_per_s": 1.0 / jax_t["best_s"],
            "seconds_per_update": jax_t,
            "compile_s": learner.compile_s,
            "final_critic_loss": learner.last_loss,
        },
        "flops": {
            "rule": (
                "dense-layer products only: 2*B*in*out per layer forward, the same for its "
                "weight gradient when its parameters are differentiated and for its input "
                "gradient when something upstream is differentiated (never the observations; "
                "of the critic's first layer in the actor loss only the action columns); "
                "biases, activations, losses, sampling, clipping, Adam, Polyak not counted"
            ),
            "per_update_model": flops["model"],
            "per_update_executed": flops["executed"],
            "per_update_xla_cost_analysis": learner.xla_flops_per_update,
            "xla_over_executed": (
                learner.xla_flops_per_update / flops["executed"]
                if learner.xla_flops_per_update
                else None
            ),
            "parts": flops["parts"],
            "bfloat16_note": (
                "with matmul_dtype=bfloat16 the hidden layers' forward products run on twice "
                "the rows (inputs split into two bfloat16 halves, darl.agents.networks); the "
                "counts above follow the float32 rule and do not include those extra rows"
            )
            if matmul_dtype == "bfloat16"
            else None,
            "achieved_flop_per_s": achieved,
            "achieved_model_flop_per_s": flops["model"] / jax_t["best_s"],
        },
        "matmul_peak": {
            "flop_per_s": peak,
            "best_shape": max(peak_rates, key=peak_rates.get),
            "by_shape_flop_per_s": peak_rates,
            "by_shape_median_over_best": {
                n: statistics.median(times[n]) / min(times[n]) for n in matmuls
            },
            "rule": (
                f"m x k x n {matmul_dtype} jnp matmul accumulated in float32, FLOP = 2 m n k, "
                "best of all timed calls"
            ),
        },
        "utilisation": {
            "achieved_over_peak": util,
            "model_flops_over_peak": flops["model"] / jax_t["best_s"] / peak,
            "target": TARGET_UTILISATION,
            "met": util >= TARGET_UTILISATION,
        },
        "replay": _replay_section(),
    }
    if torch_ref is not None:
        by_threads = {}
        for n_threads in torch_settings:
            tt = _stats(times[f"torch_{n_threads}"], updates_per_call)
            by_threads[str(n_threads)] = {
                "updates_per_s": 1.0 / tt["best_s"],
                "seconds_per_update": tt,
                "model_flop_per_s": flops["model"] / tt["best_s"],
                "ours_over_torch_speed": tt["best_s"] / jax_t["best_s"],
            }
        same = by_threads[str(torch_threads)]
        fastest = max(by_threads, key=lambda k: by_threads[k]["updates_per_s"])
        ratio = by_threads[fastest]["ours_over_torch_speed"]
        torch_info = {
            "status": "ok",
            "version": torch_ref.version,
            "device": torch_ref.device,
            "threads": torch_threads,
            "updates_per_s": same["updates_per_s"],
            "seconds_per_update": same["seconds_per_update"],
            "ours_over_torch_speed": same["ours_over_torch_speed"],
            "by_threads": by_threads,
            "fastest_threads": int(fastest),
            "ours_over_fastest_torch_speed": ratio,
            "final_critic_loss": torch_ref.last_critic_loss,
            "target": TARGET_SPEEDUP_VS_TORCH,
            "met": ratio >= TARGET_SPEEDUP_VS_TORCH,
        }
    result["torch"] = torch_info
    text = json.dumps(result, indent=2)
    print(text)
    if out is not None:
        atomic_write_text(out, text)
    return result


def _resolve_torch_device(torch_device: str) -> str:
    """``"auto"`` -> ``"cuda"`` when JAX's default backend is a GPU and torch sees CUDA, else
    ``"cpu"``; ``"cpu"`` / ``"cuda"`` unchanged (``ImportError`` without torch)."""
    import torch

    if torch_device != "auto":
        return torch_device
    return "cuda" if jax.default_backend() == "gpu" and torch.cuda.is_available() else "cpu"
