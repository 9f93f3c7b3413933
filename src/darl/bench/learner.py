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
import numpy as np

from darl.bench.flops import sac_update_flops
from darl.bench.learner_timing import JaxLearner, Matmul, cores, per_item_stats, synthetic_batches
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

FLOP_RULE = (
    "dense-layer products only: 2*B*in*out per layer forward, the same for its "
    "weight gradient when its parameters are differentiated and for its input "
    "gradient when something upstream is differentiated (never the observations; "
    "of the critic's first layer in the actor loss only the action columns); "
    "biases, activations, losses, sampling, clipping, Adam, Polyak not counted"
)
"""The FLOP counting rule the JSON states (:mod:`darl.bench.flops`)."""


# --------------------------------------------------------------------------------------
# Benchmark
# --------------------------------------------------------------------------------------


def _replay_section() -> dict[str, Any]:
    """The replay-memory section: bytes per evader transition and a 10^7 buffer's size."""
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

    sizes = dict(obs_dim=obs_dim, act_dim=act_dim, batch=batch)
    calls = dict(updates_per_call=updates_per_call, repeats=repeats)
    _check_args({**sizes, **calls, "peak_size": peak_size}, torch_device, gap_s)
    hidden = tuple(hidden)
    cfg = S.SACConfig(hidden=hidden, batch_size=batch, matmul_dtype=matmul_dtype)
    sac = S.make_sac(cfg, obs_dim, act_dim)
    n_cores = cores()
    load_before = os.getloadavg()

    batches = synthetic_batches(jax.random.key(seed + 1), updates_per_call, batch, obs_dim, act_dim)
    learner = JaxLearner(sac, batches, updates_per_call, seed)
    learner()  # warm-up (first execution)
    matmuls = _peak_matmuls(peak_size, batch, obs_dim, hidden, matmul_dtype)

    torch_threads = torch_threads or n_cores
    torch_ref, torch_info = _torch_reference(
        torch, torch_device, cfg, obs_dim, act_dim, torch_threads, seed
    )
    # torch thread settings: the requested one (default: the cores, as XLA uses) and, on the
    # CPU, 1 thread, whose eager overheads can be lower on a busy machine; the faster one is
    # the reference
    on_cpu = torch_ref is None or torch_ref.device == "cpu"
    torch_settings = [torch_threads] + ([1] if torch_threads > 1 and on_cpu else [])
    torch_batches = _warm_torch(torch_ref, batches, torch_settings)
    torch_run = (torch_ref, torch_batches, torch_settings)
    times = _timed_rounds(learner, matmuls, torch_run, repeats, updates_per_call, gap_s)
    load_after = os.getloadavg()

    flops = sac_update_flops(obs_dim, act_dim, hidden, batch)
    jax_t = per_item_stats(times["jax"], updates_per_call)
    peak_rates = {name: matmuls[name].flops / min(times[name]) for name in matmuls}
    peak = max(peak_rates.values())
    achieved = flops["executed"] / jax_t["best_s"]
    result: dict[str, Any] = {
        "machine": _machine_section(machine_info(), n_cores, load_before, load_after),
        "config": {
            "hidden": list(hidden),
            **sizes,
            **calls,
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
        "flops": _flops_section(flops, learner.xla_flops_per_update, jax_t, achieved, matmul_dtype),
        "matmul_peak": _matmul_section(peak_rates, times, matmul_dtype),
        "utilisation": _utilisation_section(achieved, flops["model"] / jax_t["best_s"], peak),
        "replay": _replay_section(),
    }
    if torch_ref is not None:
        torch_info = _torch_section(
            torch_ref, times, torch_settings, torch_threads, updates_per_call, flops, jax_t
        )
    result["torch"] = torch_info
    text = json.dumps(result, indent=2)
    print(text)
    if out is not None:
        atomic_write_text(out, text)
    return result


def _check_args(sizes: dict[str, int], torch_device: str, gap_s: float) -> None:
    """``ValueError`` unless every size is an integer >= 1, the torch device known and the
    gap a finite number >= 0."""
    for name, v in sizes.items():
        if not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    if torch_device not in TORCH_DEVICES:
        raise ValueError(f"torch_device must be one of {TORCH_DEVICES}, got {torch_device!r}")
    if not (isinstance(gap_s, int | float) and math.isfinite(gap_s) and gap_s >= 0):
        raise ValueError(f"gap_s must be a finite number >= 0, got {gap_s!r}")


def _peak_matmuls(peak_size: int, batch: int, obs_dim: int, hidden: tuple, dtype: str) -> dict:
    """The peak-rate matmuls by shape name (square ``peak_size`` and the two layer shapes),
    each called once (warm)."""
    shapes = {
        f"{peak_size}x{peak_size}x{peak_size}": (peak_size, peak_size, peak_size, 1),
        f"{batch}x{obs_dim}x{hidden[0]}": (batch, obs_dim, hidden[0], 8),
        f"{batch}x{hidden[0]}x{hidden[-1]}": (batch, hidden[0], hidden[-1], 8),
    }
    matmuls = {name: Matmul(*s, dtype=dtype) for name, s in shapes.items()}
    for mmf in matmuls.values():
        mmf()
    return matmuls


def _torch_reference(torch: bool, torch_device: str, cfg, obs_dim, act_dim, threads, seed):
    """``(TorchSAC, {"status": "skipped"})``, or ``(None, skipped info with the reason)`` when
    torch is disabled or cannot be imported."""
    torch_info: dict[str, Any] = {"status": "skipped"}
    if not torch:
        torch_info["reason"] = "disabled with --no-torch"
        return None, torch_info
    try:
        device = _resolve_torch_device(torch_device)
        ref = TorchSAC(cfg, obs_dim, act_dim, threads=threads, seed=seed, device=device)
    except ImportError as e:
        torch_info["reason"] = f"torch not importable: {e}"
        return None, torch_info
    return ref, torch_info


def _warm_torch(torch_ref, batches: dict, torch_settings: list[int]) -> dict | None:
    """The batches as NumPy arrays for the PyTorch reference, after one warm-up update at
    each thread setting (``None`` without a reference)."""
    if torch_ref is None:
        return None
    torch_batches = {k: np.array(v, dtype=np.float32) for k, v in batches.items()}
    for n_threads in torch_settings:
        torch_ref.set_threads(n_threads)
        torch_ref.run(torch_batches, 1)  # warm-up
    return torch_batches


def _timed_rounds(learner, matmuls, torch_run, repeats, updates_per_call, gap_s):
    """Per-call seconds of the JAX learner, each torch thread setting and each matmul, timed
    in ``repeats`` interleaved rounds, ``gap_s`` apart."""
    torch_ref, torch_batches, torch_settings = torch_run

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
    return times


def _machine_section(machine: dict, n_cores: int, load_before, load_after) -> dict[str, Any]:
    """The machine section: ``machine_info()``, the cores, XLA_FLAGS and the load averages."""
    return {
        **machine,
        "cores": n_cores,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "loadavg_before": list(load_before),
        "loadavg_after": list(load_after),
    }


def _utilisation_section(achieved: float, achieved_model: float, peak: float) -> dict:
    """The utilisation section: achieved (and model) FLOP/s over the matmul peak, the target."""
    util = achieved / peak
    return {
        "achieved_over_peak": util,
        "model_flops_over_peak": achieved_model / peak,
        "target": TARGET_UTILISATION,
        "met": util >= TARGET_UTILISATION,
    }


def _flops_section(flops: dict, xla_flops: float | None, jax_t: dict, achieved, matmul_dtype):
    """The FLOP section: the analytic counts, XLA's count beside them, the achieved rates."""
    return {
        "rule": FLOP_RULE,
        "per_update_model": flops["model"],
        "per_update_executed": flops["executed"],
        "per_update_xla_cost_analysis": xla_flops,
        "xla_over_executed": (xla_flops / flops["executed"] if xla_flops else None),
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
    }


def _matmul_section(peak_rates: dict, times: dict, matmul_dtype: str) -> dict[str, Any]:
    """The matmul-peak section: the best rate, its shape and every shape's rate and spread."""
    return {
        "flop_per_s": max(peak_rates.values()),
        "best_shape": max(peak_rates, key=peak_rates.get),
        "by_shape_flop_per_s": peak_rates,
        "by_shape_median_over_best": {
            n: statistics.median(times[n]) / min(times[n]) for n in peak_rates
        },
        "rule": (
            f"m x k x n {matmul_dtype} jnp matmul accumulated in float32, FLOP = 2 m n k, "
            "best of all timed calls"
        ),
    }


def _torch_section(torch_ref, times, torch_settings, torch_threads, per, flops, jax_t):
    """The PyTorch section: per thread setting its rate and our speed over it; the target is
    checked against the fastest setting."""
    by_threads = {}
    for n_threads in torch_settings:
        tt = per_item_stats(times[f"torch_{n_threads}"], per)
        by_threads[str(n_threads)] = {
            "updates_per_s": 1.0 / tt["best_s"],
            "seconds_per_update": tt,
            "model_flop_per_s": flops["model"] / tt["best_s"],
            "ours_over_torch_speed": tt["best_s"] / jax_t["best_s"],
        }
    same = by_threads[str(torch_threads)]
    fastest = max(by_threads, key=lambda k: by_threads[k]["updates_per_s"])
    ratio = by_threads[fastest]["ours_over_torch_speed"]
    return {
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


def _resolve_torch_device(torch_device: str) -> str:
    """``"auto"`` -> ``"cuda"`` when JAX's default backend is a GPU and torch sees CUDA, else
    ``"cpu"``; ``"cpu"`` / ``"cuda"`` unchanged (``ImportError`` without torch)."""
    import torch

    if torch_device != "auto":
        return torch_device
    return "cuda" if jax.default_backend() == "gpu" and torch.cuda.is_available() else "cpu"
