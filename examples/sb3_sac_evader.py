"""An evader trained elsewhere: Stable-Baselines3 SAC, exported to ONNX, scored by darl.

The pipeline, not skill: a few thousand steps of SB3's SAC on darl's Gymnasium env
``darl/ObstacleAvoidance-v0`` (Stage I: the evader among static obstacles) in the world of
darl's ``quick`` preset (a 16 × 16 proximity histogram: 6 + 16² = 262 observation values),
then the plain SB3 actor written by ``torch.onnx.export`` (no darl metadata), then::

    darl evaluate --evader FILE.onnx --preset quick

darl reads a model without its own metadata as a generic evader: the histogram size is
inferred from the input width (262 = 6 + 16²), the action from the first output (3 values);
the output of ``actor(obs, deterministic=True)`` is SB3's tanh-squashed action, already in
[-1, 1], darl's default (``"squash": "none"``). This script also writes the layout sidecar
``FILE.onnx.json`` stating that, which is optional here (see ``darl.evaluate.onnx_policy``).

Needs darl's ``[clients]`` extra (torch, stable-baselines3) and ``[export]`` extra (onnx,
onnxruntime)::

    pip install torch==2.13.0 && pip install -e '.[clients,export]'
    python examples/sb3_sac_evader.py                  # ~1.5 min on a 2-core CPU
    python examples/sb3_sac_evader.py --steps 20000    # longer training
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import gymnasium
import numpy as np

import darl  # noqa: F401  (registers the darl/... Gymnasium ids)

#: The ``quick`` preset's [env] section: the world the evader trains in and is scored in.
#: Only ``histogram_bins`` changes the observation; ``collision_radius`` is its training value.
QUICK_ENV = {"histogram_bins": 16, "collision_radius": 1.0}


def train(steps: int, seed: int):
    """SB3 SAC on ``darl/ObstacleAvoidance-v0`` in the quick world, ``steps`` env steps."""
    import torch
    from stable_baselines3 import SAC

    torch.set_num_threads(1)  # small networks: one thread is faster on a shared CPU
    env = gymnasium.make("darl/ObstacleAvoidance-v0", **QUICK_ENV)
    model = SAC(
        "MlpPolicy",
        env,
        learning_starts=min(1000, steps // 2),
        batch_size=128,
        buffer_size=max(steps, 1000),
        policy_kwargs={"net_arch": [128, 128]},
        seed=seed,
        device="cpu",
        verbose=0,
    )
    model.learn(total_timesteps=steps)
    return model, env


def export(model, path: Path) -> None:
    """Write the SB3 actor's deterministic action as an ONNX model (input ``obs``, output
    ``action``, a dynamic batch axis), and the optional layout sidecar next to it."""
    import torch

    class Actor(torch.nn.Module):
        def __init__(self, actor):
            super().__init__()
            self.actor = actor

        def forward(self, obs):
            return self.actor(obs, deterministic=True)  # tanh-squashed, in [-1, 1]

    actor = Actor(model.actor).eval()
    dummy = torch.zeros(1, *model.observation_space.shape)
    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():  # the TorchScript exporter: no onnxscript needed
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            actor,
            (dummy,),
            str(path),
            dynamo=False,
            input_names=["obs"],
            output_names=["action"],
            dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}},
        )
    sidecar = path.with_name(path.name + ".json")
    sidecar.write_text(
        json.dumps({"histogram_bins": QUICK_ENV["histogram_bins"], "squash": "none"})
    )


def check(model, env, path: Path) -> float:
    """The largest difference between onnxruntime's and SB3's deterministic actions on a few
    observations of the env."""
    import onnxruntime

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    obs = [env.reset(seed=s)[0] for s in range(8)]
    batch = np.stack(obs).astype(np.float32)
    got = session.run(None, {"obs": batch})[0]
    want, _ = model.predict(batch, deterministic=True)
    return float(np.max(np.abs(got - want)))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="train SB3 SAC briefly, export it, darl evaluate it")
    p.add_argument("--steps", type=int, default=3000, help="SAC env steps (default 3000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episodes", type=int, default=50, help="darl evaluate episodes")
    p.add_argument(
        "--adversaries", action="append", help="darl adversary specs (default: zero, experts)"
    )
    p.add_argument("--out", type=Path, default=Path("runs/examples/sb3_sac"))
    args = p.parse_args(argv)

    print(f"training SB3 SAC for {args.steps} steps on darl/ObstacleAvoidance-v0 {QUICK_ENV}")
    model, env = train(args.steps, args.seed)
    path = args.out / "sac_evader.onnx"
    export(model, path)
    print(f"wrote {path} (and {path.name}.json); onnxruntime vs SB3: {check(model, env, path):.1e}")
    env.close()

    from darl.cli import main as darl_cli

    cmd = ["evaluate", "--evader", str(path), "--preset", "quick"]
    for spec in args.adversaries or ["zero", "experts"]:
        cmd += ["--adversaries", spec]
    cmd += ["--episodes", str(args.episodes), "--out", str(args.out / "evaluate")]
    print("darl " + " ".join(cmd), flush=True)
    return darl_cli(cmd)


if __name__ == "__main__":
    raise SystemExit(main())
