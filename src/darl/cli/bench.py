"""``darl bench``: the env, learner and train benchmarks (JSON on stdout, optionally a file)."""

from __future__ import annotations

import argparse
from pathlib import Path

from darl.cli.args import PRESETS, STAGE2_METHODS, command, positive_int, stage2_method

# kept in sync with darl.agents.networks, darl.bench.learner and darl.bench.train (tested); not
# imported here so that building the ``darl`` parser stays cheap (no jax import)
MATMUL_DTYPES = ("float32", "bfloat16")
TORCH_DEVICES = ("auto", "cpu", "cuda")
DEFAULT_CAPACITY = 200_000


def _envs(args):
    from darl.bench.envs import bench_envs

    try:
        sizes = [int(s) for s in args.batch_sizes.split(",")]
    except ValueError:
        raise ValueError(
            f"--batch-sizes must be comma-separated integers, got {args.batch_sizes!r}"
        ) from None
    envs = args.adapter_envs.split(",")
    bench_envs(
        sizes, args.steps, args.repeats, args.adapter_steps, args.out, args.vector_sizes, envs
    )


def _add_envs(bsub) -> None:
    be = command(
        bsub,
        "envs",
        help="vectorised env and adapter steps/s",
        description="Time the jit-compiled vectorised environments at several batch sizes, "
        "and the Gymnasium / PettingZoo adapters and vector envs; print the JSON.",
        examples="  darl bench envs\n"
        "  darl bench envs --batch-sizes 1,64,1024 --repeats 1 --out runs/bench_envs.json",
    )
    be.add_argument(
        "--batch-sizes",
        type=str,
        default="1,4,16,64,256,1024,4096",
        metavar="N,N,...",
        help="comma-separated batch sizes of the vectorised env rows",
    )
    be.add_argument(
        "--steps",
        type=positive_int("--steps"),
        default=64,
        help="env steps per timed call and batch element",
    )
    be.add_argument(
        "--repeats", type=positive_int("--repeats"), default=3, help="timed calls (best of)"
    )
    be.add_argument(
        "--adapter-steps",
        type=positive_int("--adapter-steps"),
        default=2000,
        help="steps timed per adapter row",
    )
    be.add_argument(
        "--vector-sizes",
        type=_ints("--vector-sizes"),
        default=(16, 256),
        metavar="N,N,...",
        help="N of the native vector env and SB3 VecEnv rows (the target is checked at 256)",
    )
    be.add_argument(
        "--adapter-envs",
        default="ObstacleAvoidance,CatMouseVsExperts",
        help="comma-separated envs of the adapter rows (ObstacleAvoidance, CatMouseVsExperts)",
    )
    be.add_argument(
        "--out", type=Path, default=None, metavar="FILE", help="also write the JSON here"
    )
    be.set_defaults(func=_envs)


def register(sub) -> None:
    """Add ``darl bench`` and its targets to the top-level sub-parsers."""
    b = command(
        sub,
        "bench",
        help="benchmarks: env steps/s, SAC updates/s, end-to-end training (JSON on stdout)",
        description="Measure speed, not learning: the vectorised envs and adapters (envs), "
        "the SAC learner against the matmul peak and a PyTorch reference (learner), and "
        "end-to-end Stage II training (train), EVADE's cost per episode (evade). Each prints JSON; docs/benchmarks.md has "
        "measured numbers.",
        examples="  darl bench envs --out runs/bench_envs.json\n"
        "  darl bench learner --no-torch\n"
        "  darl bench train --preset smoke --method SA --num-envs 4 --iterations 8",
    )
    bsub = b.add_subparsers(dest="target", required=True, metavar="TARGET")
    _add_envs(bsub)
    _add_learner(bsub)
    _add_train(bsub)
    _add_evade(bsub)


def _evade(args) -> None:
    from darl.bench.evade import bench_evade

    bench_evade(args.episodes, args.repeats, args.seed, args.out)


def _add_evade(bsub) -> None:
    be = command(
        bsub,
        "evade",
        help="EVADE's cost per episode: when-due planning vs a plan every step (JSON)",
        description="Play test-protocol episodes against the experts with EVADE (plans only "
        "when due), the plain EVADE program (a full plan every step) and a rule evader, time "
        "them, and check that both EVADE programs end every episode alike; print the JSON.",
        examples="  darl bench evade\n  darl bench evade --episodes 256 --out runs/evade.json",
    )
    be.add_argument(
        "--episodes", type=positive_int("--episodes"), default=64, help="episodes per call"
    )
    be.add_argument(
        "--repeats", type=positive_int("--repeats"), default=2, help="timed calls (best of)"
    )
    be.add_argument("--seed", type=int, default=3, help="evaluation seed of the first call")
    be.add_argument(
        "--out", type=Path, default=None, metavar="FILE", help="also write the JSON here"
    )
    be.set_defaults(func=_evade)


def _ints(name: str):
    """argparse type: comma-separated integers >= 1, errors naming the option ``name``."""

    def parse(text: str) -> tuple[int, ...]:
        try:
            v = tuple(int(s) for s in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name} must be comma-separated integers, got {text!r}"
            ) from None
        if not v or min(v) < 1:
            raise argparse.ArgumentTypeError(f"{name} entries must be >= 1, got {text!r}")
        return v

    return parse


_int_list = _ints("--hidden")


def _learner(args: argparse.Namespace) -> int:
    from darl.bench.learner import bench_learner

    bench_learner(
        hidden=args.hidden,
        obs_dim=args.obs_dim,
        act_dim=args.act_dim,
        batch=args.batch,
        updates_per_call=args.updates_per_call,
        repeats=args.repeats,
        peak_size=args.peak_size,
        torch=not args.no_torch,
        torch_threads=args.torch_threads,
        torch_device=args.torch_device,
        out=args.out,
        seed=args.seed,
        gap_s=args.gap_s,
        matmul_dtype=args.matmul_dtype,
    )
    return 0


def _add_learner(subparsers) -> argparse.ArgumentParser:
    """``darl bench learner``."""

    p = command(
        subparsers,
        "learner",
        help="SAC updates/s, FLOP/s vs matmul peak, PyTorch reference, replay bytes (JSON)",
        description="Time jit-compiled SAC updates at the given sizes, compare their FLOP/s "
        "with the measured matmul peak of this machine and with the same updates in "
        "PyTorch, and report the replay buffer's bytes per transition; print the JSON.",
        examples="  darl bench learner\n"
        "  darl bench learner --hidden 256,256 --no-torch --repeats 3\n"
        "  darl bench learner --matmul-dtype bfloat16 --out runs/bench_learner_bf16.json",
    )
    p.add_argument(
        "--hidden",
        type=_int_list,
        default=(512, 512),
        metavar="W,W,...",
        help="hidden layer widths of actor and critics",
    )
    p.add_argument(
        "--obs-dim",
        type=positive_int("--obs-dim"),
        default=906,
        help="observation size (906: the paper's evader, 6 + 30 x 30)",
    )
    p.add_argument("--act-dim", type=positive_int("--act-dim"), default=3, help="action size")
    p.add_argument("--batch", type=positive_int("--batch"), default=256, help="SAC minibatch size")
    p.add_argument(
        "--updates-per-call",
        type=positive_int("--updates-per-call"),
        default=10,
        help="SAC updates per timed call (lax.scan)",
    )
    p.add_argument(
        "--repeats", type=positive_int("--repeats"), default=7, help="timed calls (best of)"
    )
    p.add_argument(
        "--peak-size",
        type=positive_int("--peak-size"),
        default=2048,
        help="square matmul size of the peak measurement",
    )
    p.add_argument("--no-torch", action="store_true", help="skip the PyTorch reference")
    p.add_argument(
        "--torch-threads",
        type=positive_int("--torch-threads"),
        default=None,
        help="torch.set_num_threads (default: the cores available)",
    )
    p.add_argument(
        "--torch-device",
        choices=TORCH_DEVICES,
        default="auto",
        help="device of the PyTorch reference (default auto: cuda when JAX runs on a GPU and "
        "torch sees CUDA, else cpu)",
    )
    p.add_argument(
        "--gap-s",
        type=float,
        default=0.2,
        help="pause between timed sections, so thread pools go idle (seconds)",
    )
    p.add_argument(
        "--matmul-dtype",
        choices=MATMUL_DTYPES,
        default="float32",
        help="precision of the hidden layers' products (sac.matmul_dtype); bfloat16 also "
        "measures the bfloat16 peak and runs PyTorch under autocast",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument(
        "--out", type=Path, default=None, metavar="FILE", help="also write the JSON here"
    )
    p.set_defaults(func=_learner)
    return p


def _train(args) -> int:
    from darl.bench.train import bench_train

    kw = dict(
        preset=args.preset,
        num_envs=args.num_envs,
        iterations=args.iterations,
        repeats=args.repeats,
        capacity=args.capacity,
        update_every=args.update_every,
        method=None if args.method is None else args.method.lower(),
        seed=args.seed,
        out=args.out,
        matmul_dtype=args.matmul_dtype,
    )
    if args.seeds is not None:
        from darl.bench.train import bench_train_seeds

        bench_train_seeds(args.seeds, **kw)
    else:
        bench_train(**kw)
    return 0


def _add_train(subparsers) -> argparse.ArgumentParser:
    """``darl bench train``."""

    p = command(
        subparsers,
        "train",
        help="end-to-end Stage II training env steps/s and updates/s, both phases (JSON)",
        description="Time end-to-end Stage II training chunks (env steps and SAC updates "
        "together) in three phases: no updates, the adversary phase and the evader phase; "
        "print env steps/s and updates/s as JSON. With --seeds, time several seeds trained "
        "together in one program instead.",
        examples="  darl bench train                                   # paper sizes\n"
        "  darl bench train --preset smoke --method SA --num-envs 4 --iterations 8\n"
        "  darl bench train --preset quick --seeds 1,2,4 --out runs/bench_seeds.json",
    )
    p.add_argument(
        "--preset",
        choices=PRESETS,
        default="paper",
        help="the config whose sizes are timed",
    )
    p.add_argument(
        "--num-envs",
        type=positive_int("--num-envs"),
        default=16,
        help="parallel environments (run.num_envs)",
    )
    p.add_argument(
        "--iterations",
        type=positive_int("--iterations"),
        default=200,
        help="iterations per timed chunk (each steps every env once)",
    )
    p.add_argument("--repeats", type=positive_int("--repeats"), default=3, help="best of")
    p.add_argument(
        "--capacity",
        type=positive_int("--capacity"),
        default=None,
        help=f"replay capacity of every buffer (default: min({DEFAULT_CAPACITY}, preset's))",
    )
    p.add_argument(
        "--update-every",
        type=positive_int("--update-every"),
        default=None,
        help="run.update_every (default: the preset's)",
    )
    p.add_argument(
        "--method",
        type=stage2_method("--method"),
        default=None,
        metavar="{" + ",".join(STAGE2_METHODS) + "}",
        help="Stage II method, any case (default: the preset's, DARL)",
    )
    p.add_argument(
        "--matmul-dtype",
        choices=MATMUL_DTYPES,
        default=None,
        help="sac.matmul_dtype and adversary_sac.matmul_dtype (default: the preset's, float32)",
    )
    p.add_argument(
        "--seeds",
        type=_ints("--seeds"),
        default=None,
        metavar="K,K,...",
        help="numbers of seeds to time, e.g. 1,2,3,4: for each K, K seeds trained together in "
        "one program (env steps/s summed over seeds, wall time vs one seed) instead of the "
        "phase bench",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument(
        "--out", type=Path, default=None, metavar="FILE", help="also write the JSON here"
    )
    p.set_defaults(func=_train)
    return p
