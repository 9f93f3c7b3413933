"""Where an evader's actions depart from the ``sensed-reactive`` rule's (a probe of
the cloned evaders): on the states the evader itself visits.

    python scripts/clone_gap.py runs/lever_bc50/seed0 --adversaries 'lqr-experts,R=1000' \\
        --adversaries experts [--episodes 200] [--seed 10000]
    python scripts/clone_gap.py sensed-reactive --preset quick --adversaries experts

Plays ``--episodes`` test-world episodes of the evader (its mean action; a named evader such
as ``sensed-reactive`` as it is) against each adversary set and, at every step it is still
playing, computes what the rule (time constant ``--tau`` steps) would do on the same
observation. Steps are split by whether the rule's push is on (a body within its 9 m radius
changes its action by more than 0.05 in norm: ``near``) or off (``free``: the rule only flies
to the goal). Per split: the share of
steps, the mean action norm of the evader and of the rule, the mean squared difference per
action dimension, the mean cosine between the two actions, the evader's mean speed (m/s) and
its mean velocity towards the goal (m/s); per set the success and time-out rates. Reads the
test protocol only as a probe: it chooses nothing.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from darl.agents import experts, policy
from darl.evaluate import players
from darl.world import stage2
from darl.world.common import TIMEOUT

KEYS = ("n_ev", "n_rule", "sq", "cos", "speed", "v_goal")  # averaged per split


def play(
    evader, adversary, params, n: int, seed: int, tau: float = 1.0
) -> tuple[dict, np.ndarray, np.ndarray]:
    """Per-step records ``[n, T]`` (and ``alive``), the episodes' results and end causes."""

    def one(key):
        k_reset, k_ev, k_adv, k_run = jax.random.split(key, 4)
        state, obs = stage2.reset(k_reset, params)
        init = (state, obs, evader.init(k_ev, state), adversary.init(k_adv, state))
        init = (*init, jnp.zeros((), bool), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))

        def body(c, k_t):
            state, obs, ce, ca, done, result, cause = c
            k1, k2 = jax.random.split(k_t)
            o = obs["evader"]
            a_e, ce2 = evader.act(k1, o, state, ce)
            a_a, ca2 = adversary.act(k2, obs["adversary"], state, ca)
            a_r = experts.sensed_reactive(o, params, tau=tau)
            a_g = experts.sensed_reactive(o, params, 1e-3, tau)  # no push: the goal alone
            st, obs2, _, term, trunc, info = stage2.step(
                k_t, state, {"evader": a_e, "adversary": a_a}, params
            )
            alive = ~done
            to_goal = state.goal - state.evader_pos
            unit = to_goal / jnp.maximum(jnp.linalg.norm(to_goal), 1e-6)
            n_e, n_r = jnp.linalg.norm(a_e), jnp.linalg.norm(a_r)
            rec = {
                "alive": alive,
                "near": jnp.linalg.norm(a_r - a_g) > 0.05,
                "n_ev": n_e,
                "n_rule": n_r,
                "sq": jnp.mean((a_e - a_r) ** 2),
                "cos": jnp.dot(a_e, a_r) / jnp.maximum(n_e * n_r, 1e-6),
                "speed": jnp.linalg.norm(state.evader_vel),
                "v_goal": jnp.dot(state.evader_vel, unit),
            }
            ended = term["evader"] | trunc

            def keep(a, b):
                return jax.tree.map(lambda x, y: jnp.where(alive, x, y), a, b)

            new = (
                keep(st, state),
                keep(obs2, obs),
                keep(ce2, ce),
                keep(ca2, ca),
                done | ended,
                jnp.where(alive, info["result"], result),
                jnp.where(alive & ended, info["cause"], cause),
            )
            return new, rec

        last, recs = jax.lax.scan(body, init, jax.random.split(k_run, params.max_steps))
        return recs, last[5], last[6]

    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    recs, result, cause = jax.jit(jax.vmap(one))(keys)
    return jax.tree.map(np.asarray, recs), np.asarray(result), np.asarray(cause)


def rows(recs: dict) -> dict[str, dict[str, float]]:
    alive = recs["alive"]
    out = {}
    for name, mask in (("near", alive & recs["near"]), ("free", alive & ~recs["near"])):
        n = max(int(mask.sum()), 1)
        out[name] = {"share": 100 * mask.sum() / max(int(alive.sum()), 1)}
        for k in KEYS:
            out[name][k] = float((recs[k] * mask).sum() / n)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("evader", help="a run directory (mean action) or a named evader")
    ap.add_argument("--adversaries", action="append", required=True)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=10000)
    ap.add_argument("--preset", help="the world of this preset (default: the run's own)")
    ap.add_argument(
        "--tau", type=float, default=1.0, help="the rule's time constant, steps (default 1)"
    )
    args = ap.parse_args()
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    params = players.world_params([args.evader], preset=args.preset)
    if args.evader == "sensed-reactive":
        evader = policy.sensed_reactive_evader(params, tau=args.tau)
    else:
        evader = players.resolve_evader(args.evader, params, "mean")
    print(f"evader {args.evader}, {args.episodes} episodes, seed {args.seed}, rule tau {args.tau}")
    print(
        "| adversaries | success % | time-out % | steps | share % | evader |a| | rule |a| | "
        "sq. diff | cos | speed m/s | v to goal m/s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for spec in args.adversaries:
        adv = players.resolve_adversaries(spec, params)
        recs, result, cause = play(evader, adv, params, args.episodes, args.seed, args.tau)
        succ = 100 * np.mean(result == stage2.SUCCESS)
        tout = 100 * np.mean((result != stage2.SUCCESS) & (cause == TIMEOUT))
        for split, r in rows(recs).items():
            print(
                f"| {spec} | {succ:.1f} | {tout:.1f} | {split} | {r['share']:.0f} | "
                f"{r['n_ev']:.2f} | {r['n_rule']:.2f} | {r['sq']:.3f} | {r['cos']:+.2f} | "
                f"{r['speed']:.3f} | {r['v_goal']:+.3f} |"
            )


if __name__ == "__main__":
    main()
