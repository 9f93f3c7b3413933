"""Calibration of the experts' controller c() (docs/spec.md §5).

The test experts must have the paper's strength. docs/spec.md §5 states it as a table: darl's
own rule evaders ``scripted`` (blind go-to-goal) and ``reactive`` (speed limit, sidestep within
9 m) must get, against ``experts`` driven by c() (500 episodes, evaluation seed 11, the paper's
test world), the failure / partial / success rates they get against the reference's own
controller (:data:`SPEC_TARGETS`), within :data:`TOLERANCE_PP`; and c() must stay a go-to-goal
controller: in closed loop (fed goal - state every step) it brings at least :data:`GO_TO_GOAL_MIN` of the
controller task's 40 m goals to within :data:`GO_TO_GOAL_RADIUS_M` at the episode's end.

:func:`calibrate` measures one controller; :func:`calibrate_many` ranks several (a controller
run's ``candidates/``), sharing one compiled rollout per evader: the controller's parameters
are traced arguments (:class:`ExpertsWith`), so ten candidates cost ten batched plays, not ten
compiles. ``darl controller calibrate`` prints and writes the result.

Score of a controller: the largest ``|measured - target| / tolerance`` over the toleranced
figures (``<= 1``: every figure in its band); it passes when the score is ``<= 1`` and the
go-to-goal check holds for both mean and sampled actions. Ranking: passing first, then by
score. Selection by these rule evaders is the rule of docs/spec.md §5; no learned evader takes
part.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from darl.agents.controller import Controller, load_controller, response_table
from darl.agents.policy import expert_adversaries
from darl.evaluate.engine import FixedPolicy, Player, evaluate_players
from darl.world import controller as task
from darl.world import stage2
from darl.world.common import GOAL

#: docs/spec.md §5: rates (%) of darl's rule evaders against experts with the reference's
#: controller.
SPEC_TARGETS = {
    "scripted": {"failure": 62.4, "partial": 26.8, "success": 10.8},
    "reactive": {"failure": 10.8, "partial": 6.6, "success": 82.6},
}
#: docs/spec.md §5 tolerances (percentage points) of the figures that are toleranced.
TOLERANCE_PP = {
    ("scripted", "failure"): 8.0,
    ("scripted", "success"): 6.0,
    ("reactive", "failure"): 8.0,
    ("reactive", "success"): 8.0,
}
GO_TO_GOAL_RADIUS_M = 1.0
GO_TO_GOAL_MIN = 0.9
DEFAULT_EPISODES = 500
DEFAULT_SEED = 11


class ExpertsWith(NamedTuple):
    """The ``experts`` adversaries (blocker + collider, sampled c()) as a structure whose
    controller parameters are a traced argument: ``policy(params)`` (hashable)."""

    world: stage2.CatMouseParams
    hidden: tuple[int, ...]
    output: str
    activation: str
    position_scale: float
    velocity_scale: float

    def controller(self, params) -> Controller:
        return Controller(
            params, self.hidden, self.output, self.position_scale, self.velocity_scale,
            source="", sha256="", meta={}, activation=self.activation,
        )  # fmt: skip

    def policy(self, params):
        return expert_adversaries(self.world, None, self.controller(params))


def _structure(ctrl: Controller, world) -> ExpertsWith:
    return ExpertsWith(
        world, ctrl.hidden, ctrl.output, ctrl.activation, ctrl.position_scale, ctrl.velocity_scale
    )


@functools.partial(jax.jit, static_argnums=(0, 2, 3))
def _closed_loop(structure: ExpertsWith, params, episodes: int, deterministic: bool, key):
    ctrl = structure.controller(params)
    env = task.ControllerTaskParams()
    res = task.closed_loop(key, env, lambda k, obs: ctrl.action(obs, k, deterministic), episodes)
    reached = res["cause"] == GOAL
    near = reached | (res["final_distance"] < GO_TO_GOAL_RADIUS_M)
    return jnp.mean(reached), jnp.mean(near), jnp.mean(res["final_distance"])


def go_to_goal(ctrl: Controller, episodes: int = DEFAULT_EPISODES, seed: int = 0) -> dict:
    """Closed loop on the controller task (40 m goals), mean and sampled actions: the share
    within :data:`GO_TO_GOAL_RADIUS_M` at the episode's end (or at the 6-D tolerance), the
    share reaching the 6-D tolerance, the mean final distance (m), and ``ok``."""
    s = _structure(ctrl, stage2.TEST_PROTOCOL)
    out: dict[str, Any] = {}
    for name, det in (("mean", True), ("sampled", False)):
        reached, near, dist = _closed_loop(s, ctrl.params, episodes, det, jax.random.key(seed))
        out[name] = {
            "within_1m_rate": float(near),
            "goal_rate_6d": float(reached),
            "final_distance_m": float(dist),
        }
    out["ok"] = all(out[k]["within_1m_rate"] >= GO_TO_GOAL_MIN for k in ("mean", "sampled"))
    return out


def _rule_evaders(world):
    from darl.evaluate.players import resolve_evader

    return {name: FixedPolicy(resolve_evader(name, world)) for name in SPEC_TARGETS}


def _figures(ctrl: Controller, world, episodes: int, seed: int, batch: int) -> dict:
    adv = Player(_structure(ctrl, world), ctrl.params)
    rates = {}
    for name, ev in _rule_evaders(world).items():
        r = evaluate_players(Player(ev), adv, world, episodes, seed, batch)
        rates[name] = {
            k: {"pct": 100 * r[k]["rate"], "ci95_pct": [100 * x for x in r[k]["ci95"]]}
            for k in SPEC_TARGETS[name]
        }
    return rates


def judge(rates: dict) -> tuple[float, dict]:
    """The score (largest deviation / tolerance) and per-figure verdicts of measured rates."""
    checks = {}
    for (ev, fig), tol in TOLERANCE_PP.items():
        got, want = rates[ev][fig]["pct"], SPEC_TARGETS[ev][fig]
        checks[f"{ev}/{fig}"] = {
            "measured_pct": got,
            "target_pct": want,
            "tolerance_pp": tol,
            "pass": abs(got - want) <= tol,
        }
    score = max(
        abs(c["measured_pct"] - c["target_pct"]) / c["tolerance_pp"] for c in checks.values()
    )
    return score, checks


def calibrate(
    ctrl: Controller,
    episodes: int = DEFAULT_EPISODES,
    seed: int = DEFAULT_SEED,
    world: stage2.CatMouseParams = stage2.TEST_PROTOCOL,
    batch: int = 500,
    label: str | None = None,
) -> dict:
    """One controller's calibration record (JSON-ready; module docstring)."""
    rates = _figures(ctrl, world, episodes, seed, batch)
    score, checks = judge(rates)
    g2g = go_to_goal(ctrl)
    trained = ctrl.meta.get("trained", {})
    return {
        "controller": label or ctrl.source,
        "sha256": ctrl.sha256,
        "env_step": trained.get("candidate_at_env_step", trained.get("selected_at_env_step")),
        "activation": ctrl.activation,
        "episodes": episodes,
        "seed": seed,
        "rates": rates,
        "checks": checks,
        "score": score,
        "go_to_goal": g2g,
        "response": response_table(ctrl),
        "pass": bool(score <= 1.0 and g2g["ok"]),
    }


def controllers_of(path: str | Path | None) -> list[tuple[str, Controller]]:
    """``(label, controller)`` for a controller directory, or for every candidate (and the
    final controller) of a ``darl train controller`` run; ``None``: the shipped one; a name of
    :data:`~darl.agents.controller.NAMED_CONTROLLERS`: that shipped one."""
    from darl.agents.controller import NAMED_CONTROLLERS, shipped_controller
    from darl.controller.train import candidate_dirs

    if path is None:
        return [("shipped", shipped_controller())]
    if str(path) in NAMED_CONTROLLERS:
        return [(f"shipped {path}", shipped_controller(str(path)))]
    p = Path(path).expanduser()
    if not p.is_dir():
        raise FileNotFoundError(f"--controller: {p} is not a directory")
    found = [(str(c), load_controller(c)) for c in candidate_dirs(p)]
    if (p / "controller.json").is_file():
        found.append((str(p), load_controller(p)))
    if not found:
        raise FileNotFoundError(
            f"--controller: {p} holds neither controller.json nor candidates/step<N>/ (a "
            "controller directory or a `darl train controller` run)"
        )
    return found


def calibrate_many(controllers, **kw) -> list[dict]:
    """:func:`calibrate` of each ``(label, controller)``, ranked: passing first, by score."""
    rows = [calibrate(c, label=label, **kw) for label, c in controllers]
    return sorted(rows, key=lambda r: (not r["pass"], r["score"]))


def markdown(records: list[dict]) -> str:
    """The ranking (one row per controller) and the best one's figures beside the targets."""
    lines = [
        "| rank | controller | env step | scripted F / P / S % | reactive F / P / S % | "
        "within 1 m (mean / sampled) | score | pass |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i, r in enumerate(records, 1):

        def fps(ev, r=r):
            return " / ".join(f"{r['rates'][ev][k]['pct']:.1f}" for k in SPEC_TARGETS[ev])

        g = r["go_to_goal"]
        lines.append(
            f"| {i} | {r['controller']} | {r['env_step']} | {fps('scripted')} | {fps('reactive')} "
            f"| {g['mean']['within_1m_rate']:.0%} / {g['sampled']['within_1m_rate']:.0%} "
            f"| {r['score']:.2f} | {'yes' if r['pass'] else 'no'} |"
        )
    best = records[0]
    lines += [
        "",
        f"Best: {best['controller']} (sha256 {best['sha256'][:16]}…), {best['episodes']} "
        f"episodes, evaluation seed {best['seed']}:",
        "",
        "| evader | figure | measured % [95% CI] | target % (docs/spec.md §5) | tolerance pp "
        "| pass |",
        "|---|---|---|---|---|---|",
    ]
    for ev, figs in SPEC_TARGETS.items():
        for fig, want in figs.items():
            m = best["rates"][ev][fig]
            c = best["checks"].get(f"{ev}/{fig}")
            ci = f"[{m['ci95_pct'][0]:.1f}, {m['ci95_pct'][1]:.1f}]"
            tol = f"±{c['tolerance_pp']:g}" if c else "-"
            ok = ("yes" if c["pass"] else "no") if c else "-"
            lines.append(f"| {ev} | {fig} | {m['pct']:.1f} {ci} | {want:.1f} | {tol} | {ok} |")
    lines += [
        "",
        "Response to held commands g = (Δp, 0), mean action:",
        "",
        "| ‖Δp‖ (m) | ‖a‖ | ‖a‖ reference | cos(a, Δp) | cos reference |",
        "|---|---|---|---|---|",
    ]
    for row in best["response"]["rows"]:
        lines.append(
            f"| {row['distance_m']:g} | {row['norm_a']:.2f} | {row['reference_norm_a']:.2f} | "
            f"{row['cosine']:.2f} | {row['reference_cosine']:.2f} |"
        )
    return "\n".join(lines) + "\n"
