"""The critic's view of a pass: what a trained evader's Q says about the rule's actions.

    python scripts/critic_view.py --run runs/h3/darl/seed1 --adversaries 'runs/h3/darl/seed1#0' \\
        --episodes 200 --seed 7

Plays the ``--player`` (default the ``sensed-reactive`` rule; any ``darl evaluate`` evader
spec) against ``--adversaries`` in the preset's TRAINING world, records every step it
takes, and reads the run's final evader critic (twin soft Q, ``Q_k(s, a)``) and actor on
those states. Per group of states (``near``: a body within the 10 m sensor, some histogram
bin occupied; ``far``: none), all of them and split by episodes that ended in success and in
failure (the split conditions on the outcome, so ``G`` is biased there by construction; the
``all`` rows are the calibration), it prints:

* ``G``: the player's discounted return-to-go under the training reward (Monte Carlo,
  ``gamma`` = the run's; time-outs at step 1024 cut the tail, so states in the last 300
  steps of a time-out are left out);
* ``Qmin(a)``: the critic's value of the action the player took (min over the twins, as SAC
  uses it), and its error ``Qmin(a) - G`` (soft Q also counts future entropy bonuses,
  ``-alpha log pi`` per step; the entropy target fixes their size);
* ``adv = Qmin(a) - Qmin(mu)``: whether the critic prefers the player's action to the
  actor's mean action on the same state (> 0: the critic knows the better move and the actor
  does not take it; <= 0: the critic itself does not see it);
* ``|Q1 - Q2|`` at the player's action and at the actor's: the twins' disagreement, the
  pessimism that ``min`` applies.

Also the same for the run's own evader (``--player`` = the run, actions sampled) as a
calibration reference: ``--self`` adds it.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from darl.evaluate.loaders import load_evader_learner
from darl.evaluate.players import resolve_adversaries, resolve_evader, world_params
from darl.world import stage2
from darl.world.common import CAUSE_NAMES


def _record(key, params, evader, adversary, episodes: int):
    """(obs [E,T,D], action [E,T,3], reward [E,T], alive [E,T], result [E], cause [E]).

    Its own episode loop: :func:`darl.world.rollout.rollout_catmouse` records positions and
    histograms, not the evader's observations, actions and rewards step by step."""

    def one(k):
        k_reset, k_ev, k_adv, k_run = jax.random.split(k, 4)
        state, obs = stage2.reset(k_reset, params)
        init = (
            state,
            obs,
            evader.init(k_ev, state),
            adversary.init(k_adv, state),
            jnp.zeros((), bool),
            jnp.zeros((), jnp.int32),
            jnp.zeros((), jnp.int32),
        )

        def body(c, k_t):
            st0, ob0, ce, ca, done, res, cause = c
            k1, k2 = jax.random.split(k_t)
            a_e, ce2 = evader.act(k1, ob0["evader"], st0, ce)
            a_a, ca2 = adversary.act(k2, ob0["adversary"], st0, ca)
            st, ob, rew, term, trunc, info = stage2.step(
                k_t, st0, {"evader": a_e, "adversary": a_a}, params
            )
            alive = ~done
            keep = lambda a, b: jax.tree.map(lambda x, y: jnp.where(alive, x, y), a, b)  # noqa: E731
            ended = term["evader"] | trunc
            new = (
                keep(st, st0),
                keep(ob, ob0),
                keep(ce2, ce),
                keep(ca2, ca),
                done | ended,
                jnp.where(alive, info["result"], res),
                jnp.where(alive & ended, info["cause"], cause),
            )
            return new, (ob0["evader"], a_e, rew["evader"], alive)

        final, (o, a, r, al) = jax.lax.scan(body, init, jax.random.split(k_run, params.max_steps))
        return o, a, r, al, final[5], final[6]

    f = jax.jit(jax.vmap(one))
    return [np.asarray(x) for x in f(jax.random.split(key, episodes))]


def _returns_to_go(r: np.ndarray, alive: np.ndarray, gamma: float) -> np.ndarray:
    g = np.zeros_like(r)
    acc = np.zeros(r.shape[0])
    for t in range(r.shape[1] - 1, -1, -1):
        acc = np.where(alive[:, t], r[:, t] + gamma * acc, 0.0)
        g[:, t] = acc
    return g


def _stat(x: np.ndarray) -> str:
    if len(x) < 2:
        return "      n/a       "
    half = 1.96 * x.std(ddof=1) / math.sqrt(len(x))
    return f"{x.mean():+7.1f} ±{half:5.1f}"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="training run whose evader critic is read")
    p.add_argument("--adversaries", required=True, help="adversary spec (e.g. RUN#0)")
    p.add_argument("--player", action="append", default=None, help="evader spec that plays")
    p.add_argument("--self", dest="self_", action="store_true", help="also the run's evader")
    p.add_argument("--preset", default="quick", help="config whose training world is played")
    p.add_argument("--set", action="append", default=[], help="config override (SECTION.KEY=V)")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=7)
    a = p.parse_args(argv)
    run = Path(a.run)
    params = world_params(protocol="train", preset=a.preset, overrides=a.set)
    config, sac, learner = load_evader_learner(run, params)
    gamma = config.sac.gamma
    adv = resolve_adversaries(a.adversaries, params)
    players = list(a.player or ["sensed-reactive"]) + ([str(run)] if a.self_ else [])
    alpha = float(jnp.exp(learner.log_alpha))
    print(
        f"critic of {run} (gamma {gamma}, alpha {alpha:.3f}); adversaries {a.adversaries}; "
        f"{a.episodes} episodes, training world"
    )
    q_fn = jax.jit(lambda o, act: sac.critic.apply(learner.critic_params, o, act))
    mu_fn = jax.jit(lambda o: jnp.tanh(sac.actor.apply(learner.actor_params, o)[0]))
    h0, h1 = 6, 6 + params.histogram_size
    for spec in players:
        ev = resolve_evader(spec, params)
        obs, act, rew, alive, res, cause = _record(
            jax.random.key(a.seed), params, ev, adv, a.episodes
        )
        g = _returns_to_go(rew, alive, gamma)
        t = np.arange(alive.shape[1])[None, :]
        timeout = cause == CAUSE_NAMES.index("timeout")
        use = alive & ~(timeout[:, None] & (t >= params.max_steps - 300))
        o, ac, gg = obs[use], act[use], g[use]
        ep = np.broadcast_to(np.arange(len(res))[:, None], alive.shape)[use]
        ok = (res == stage2.SUCCESS)[ep]
        near = o[:, h0:h1].max(1) > 0
        q_a = np.concatenate(
            [np.asarray(q_fn(o[i : i + 8192], ac[i : i + 8192])) for i in range(0, len(o), 8192)]
        )
        mu = np.concatenate([np.asarray(mu_fn(o[i : i + 8192])) for i in range(0, len(o), 8192)])
        q_mu = np.concatenate(
            [np.asarray(q_fn(o[i : i + 8192], mu[i : i + 8192])) for i in range(0, len(o), 8192)]
        )
        qmin_a, qmin_mu = q_a.min(1), q_mu.min(1)
        print(
            f"\nplayer {spec}: success {100 * np.mean(res == stage2.SUCCESS):.1f}% of "
            f"{len(res)} episodes, {len(o)} states"
        )
        print(
            f"{'states':22s} {'n':>7s} {'G':>14s} {'Qmin(a)':>14s} {'Qmin(a)-G':>14s} "
            f"{'adv a vs mu':>14s} {'|Q1-Q2|(a)':>14s} {'|Q1-Q2|(mu)':>14s} {'adv>0 %':>8s}"
        )
        for name, m in (
            ("near, all", near),
            ("near, success ep.", near & ok),
            ("near, failed ep.", near & ~ok),
            ("far, all", ~near),
            ("far, success ep.", ~near & ok),
            ("far, failed ep.", ~near & ~ok),
        ):
            if m.sum() == 0:
                continue
            adv_ = qmin_a[m] - qmin_mu[m]
            print(
                f"{name:22s} {m.sum():7d} {_stat(gg[m])} {_stat(qmin_a[m])} "
                f"{_stat(qmin_a[m] - gg[m])} {_stat(adv_)} "
                f"{_stat(np.abs(q_a[m, 0] - q_a[m, 1]))} {_stat(np.abs(q_mu[m, 0] - q_mu[m, 1]))}"
                f" {100 * np.mean(adv_ > 0):8.1f}"
            )


if __name__ == "__main__":
    main()
