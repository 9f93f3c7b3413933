"""Controller trainer: SAC on the go-to-goal controller task (docs/spec.md §5 [decision]).

The experts' controller c() (:mod:`darl.agents.controller`) is this run's final actor. The
run uses the single-agent machinery of Stage I (one compiled chunk of
:mod:`darl.train.single`; the loop of :mod:`darl.train.driver`: progress bar, TensorBoard +
JSONL logs, atomic checkpoints, ``--resume``, NaN stop): sections ``[controller]`` (length,
envs) and ``[controller_sac]`` (the learner) of the preset, the rest of ``[run]`` (seed,
chunking, evaluation and checkpoint intervals) and the physics of ``[env]``.

The network sees :func:`darl.world.controller.controller_input` of the task's observation
(positions in m, velocities / v_max). Evaluation: ``controller.eval_episodes`` closed-loop
episodes on a fixed key, mean and sampled actions (``eval/`` and ``eval_stochastic/``).

SAC on this task is not monotone: a run can reach every goal and lose it again a few hundred
thousand steps later (``docs/notebook.md``, "The shipped controller"). So the run keeps the actor of its best evaluation
(the sum of the mean-action and sampled-action goal rates; ties go to the later one) in
``best.*`` and, **[decision]**, that actor is the run's controller. At the end the run writes
``controller.msgpack`` + ``controller.json``: the selected actor's parameters and a sidecar
with their shapes, sha256, the network settings and how it was trained (command, steps, wall
time, seed). That pair is what ``--controller DIR`` reads and
what ships in ``darl/data/controller/``.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from darl.agents.controller import controller_meta
from darl.agents.sac import make_sac
from darl.runfmt import checkpoint as ckpt
from darl.runfmt.config import TrainConfig
from darl.train.driver import FinalSave, drive
from darl.train.single import Trainer, jit_trainer, make_chunk, make_init
from darl.train.toolkit import (
    LOSS_KEYS,
    max_updates_per_iteration,
    metric_template,
    update_ratio,
)
from darl.world import controller as task
from darl.world.common import GOAL


def _scaled(env):
    """The task's reset / step / observe with the network's input scaling applied."""

    def inp(obs):
        return task.controller_input(obs, env.input_position_scale, env.velocity_scale)

    def reset(key, params, _arg=None):
        state, obs = task.reset(key, params)
        return state, inp(obs)

    def step(key, state, action, params):
        state, obs, *rest = task.step(key, state, action, params)
        return (state, inp(obs), *rest)

    def observe(state, params):
        return inp(task.observe(state, params))

    return reset, step, observe, inp


def run_config(config: TrainConfig):
    """``[run]`` with the controller's number of envs and evaluation interval."""
    c = config.controller
    return dataclasses.replace(config.run, num_envs=c.num_envs, eval_interval=c.eval_interval)


@functools.lru_cache(maxsize=4)
def make_controller_trainer(config: TrainConfig) -> Trainer:
    """The jitted ``init``, ``chunk`` (its argument is unused) and ``evaluate`` of a
    controller run (cached per config)."""
    env = config.controller_env()
    scfg = config.controller_sac
    run = run_config(config)
    sac = make_sac(scfg, task.OBS_DIM, 3)
    p, q = update_ratio(scfg)
    max_n = max_updates_per_iteration(run.num_envs * run.update_every, p, q)
    reset, step, observe, inp = _scaled(env)
    init = make_init(
        sac, run.num_envs, scfg.buffer_capacity, task.OBS_DIM, 0, lambda k: reset(k, env)
    )
    chunk = make_chunk(
        sac,
        env,
        run.num_envs,
        run.chunk_iterations,
        run.update_every,
        (p, q),
        max_n,
        metric_template(sac, task.OBS_DIM, 3),
        reset,
        step,
        observe,
    )

    def evaluate(actor_params, key):
        out = {}
        for prefix, det in (("", True), ("stochastic/", False)):
            res = task.closed_loop(
                key,
                env,
                lambda k, obs, det=det: sac.act(actor_params, inp(obs), k, det),
                config.controller.eval_episodes,
            )
            out[f"{prefix}success_rate"] = jnp.mean(res["cause"] == GOAL)
            out[f"{prefix}final_distance_mean"] = jnp.mean(res["final_distance"])
            out[f"{prefix}length_mean"] = jnp.mean(res["length"])
            out[f"{prefix}return_mean"] = jnp.mean(res["return"])
        return out

    return jit_trainer(config, env, sac, (p, q), max_n, init, chunk, evaluate, 0xC0DE)


#: Subdirectory of a controller run holding its candidate actors (``step<N>/``).
CANDIDATES = "candidates"


def candidate_dirs(run: str | Path) -> list[Path]:
    """The candidate controller directories of a controller run, by env step."""
    d = Path(run) / CANDIDATES
    if not d.is_dir():
        return []
    found = [
        p for p in d.iterdir() if p.name.startswith("step") and (p / "controller.json").is_file()
    ]
    return sorted(found, key=lambda p: int(p.name.removeprefix("step")))


def train_controller(
    config: TrainConfig,
    out: str | Path,
    resume: bool = False,
    stop_after_chunks: int | None = None,
    command: str | None = None,
) -> dict[str, Any]:
    """Run (or resume) controller training into ``out``; writes the run files of Stage I
    plus the final ``controller.*`` pair (module docstring). ``command`` is recorded in the
    sidecar (default: this process's command line). Raises ``TrainingDiverged`` on NaN/inf
    losses, ``ValueError`` / ``FileNotFoundError`` for run-directory problems."""
    if config.run.seeds is not None:
        raise ValueError(
            "run.seeds: the controller task trains one seed per run; unset run.seeds (--seeds)"
        )
    trainer = make_controller_trainer(config)
    env = trainer.env_params
    run = run_config(config)
    command = command if command is not None else " ".join(["darl", *sys.argv[1:]])
    out = Path(out)
    best = {"score": -1.0, "step": -1}
    if resume and ckpt.exists(out, "best"):
        best = ckpt.read_metadata(out, "best")["extra"]

    def score(ev: dict) -> float:
        return ev["eval/success_rate"] + ev["eval_stochastic/success_rate"]

    def on_eval(state, ev: dict, step: int) -> None:
        save_candidate(state, ev, step)
        if score(ev) >= best["score"]:
            best.update(score=score(ev), step=step)
            ckpt.save_checkpoint(
                out, state.learner.actor_params, kind="controller_best", step=step, name="best",
                extra=dict(best),
            )  # fmt: skip

    def meta(trained: dict) -> dict:
        """The sidecar ``extra`` of an actor of this run (network, input scaling, ``trained``)."""
        return controller_meta(
            hidden=config.controller_sac.hidden,
            output=config.controller_sac.output,
            activation=config.controller_sac.activation,
            position_scale=env.input_position_scale,
            velocity_scale=env.velocity_scale,
            trained=trained,
        )

    interval = config.controller.candidate_interval
    saved = (
        {int(p.name.removeprefix("step")) // interval for p in candidate_dirs(out)}
        if interval
        else set()
    )

    def save_candidate(state, ev: dict, step: int) -> None:
        """Candidate actor at the first evaluation of each ``candidate_interval`` bucket."""
        if not interval or step // interval in saved or step < interval:
            return
        saved.add(step // interval)
        rates = {
            k: float(ev[f"eval{p}/success_rate"])
            for k, p in (("mean", ""), ("sampled", "_stochastic"))
        }
        trained = {
            "command": command, "preset": config.preset, "seed": config.run.seed,
            "env_steps": step, "candidate_of": str(out), "candidate_at_env_step": step,
            "goal_rates": rates,
        }  # fmt: skip
        ckpt.save_checkpoint(
            out / CANDIDATES / f"step{step:09d}", state.learner.actor_params, kind="controller",
            step=step, name="controller", extra=meta(trained),
        )  # fmt: skip

    def selected(state):
        template = jax.tree.map(jnp.zeros_like, state.learner.actor_params)
        params, _ = ckpt.load_checkpoint(out, template, kind="controller_best", name="best")
        return params

    def extra(wall_s: float, steps: int) -> dict:
        return meta(
            {
                "command": command,
                "preset": config.preset,
                "env_steps": steps,
                "wall_s": round(wall_s, 1),
                "seed": config.run.seed,
                "selected_at_env_step": best["step"],
                "selected_goal_rates_sum": best["score"],
            }
        )

    return drive(
        trainer,
        run,
        config.to_json(),
        out,
        resume,
        kind="controller_run",
        total_steps=config.controller.total_steps,
        label="controller",
        chunk_arg=lambda frac: (0, {}, ""),
        final=FinalSave("controller", "controller", selected, extra),
        loss_tags=[f"train/{k}" for k in LOSS_KEYS],
        stop_after_chunks=stop_after_chunks,
        on_eval=on_eval,
    )
