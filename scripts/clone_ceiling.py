"""The cloning ceiling: how well the preset's evader actor, fitted offline by DAgger to the
``sensed-reactive`` rule, can imitate it (what the network and the observation can carry).

    python scripts/clone_ceiling.py --preset quick --iterations 4 --collect-episodes 200 \\
        --states 60000 --steps 3000 --episodes 500 --out runs/clone_ceiling/seed0.json

The actor is the preset's SAC evader actor (``sac.hidden``, ``sac.activation``, obs 6 + m²),
freshly initialised (``--seed``), in the preset's TEST world (docs/spec.md §5). DAgger:
iteration 0 plays the teacher (``--teacher``, an evader spec: ``sensed-reactive``) itself;
iteration i > 0 plays the fitted actor's mean action ``tanh(mu(obs))``, with the teacher's
carry run alongside on the same trajectory. Every visited observation is labelled with the
teacher's action (clipped to [-1, 1]). Per iteration, ``--collect-episodes`` episodes against
each ``--train-adversaries`` spec are played, ``--states`` of the visited (alive) states are
drawn uniformly from them all (the per-state distribution, specs pooled) and added to the
aggregate; a share ``--holdout`` (0.1) of the episodes, drawn, is held out. The actor is then fitted (warm start,
fresh optimiser) for ``--steps`` Adam steps (the preset's ``sac.grad_clip``) of batch
``--batch`` to the MSE of its squashed mean ``tanh(mu)`` against the label (per action
axis); the rule is nearly bang-bang, so the share of saturated label values (|a| >= 0.999) is
reported; the squashed MSE's gradient only vanishes where the mean is saturated on the right
side. Reported per iteration: the states, that share, the MSE of the actor before the fit on
the states it visited this iteration (``on-pol``; DAgger's on-policy error), the train and
held-out MSE after the fit, and the fitted actor's success / collision / time-out % (mean
actions; a ``darl.evaluate.loaders.LearnedActor`` Policy, as a trained evader is played)
against each ``--eval-adversaries`` spec on the episode starts of ``darl evaluate --seed
EVAL_SEED``; the teacher on the same starts is the reference row. Not a method: a probe.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from darl.agents.sac import make_optimizer, make_sac
from darl.evaluate.engine import FixedPolicy, Player, evaluate_players
from darl.evaluate.loaders import ACT_DIM, LearnedActor
from darl.evaluate.players import resolve_adversaries, resolve_evader, world_params
from darl.runfmt.config import load_config
from darl.world import stage2

TRAIN_ADV = ("zero", "lqr-experts@0.6")  # never the test experts or the held-out trackers
EVAL_ADV = ("experts", "lqr-experts,R=1000", "zero")
SAT = 0.999  # a label value at least this far out counts as saturated


def make_collect(params, teacher, adversary, actor: LearnedActor, n: int):
    """Compiled ``(key, actor_params, use_teacher) -> (obs [n, T, D], label [n, T, 3],
    alive [n, T])``: ``n`` episodes played by the teacher (``use_teacher``) or the actor's
    mean action, labelled by the teacher with its own carry along the played trajectory.
    The episode loop of :func:`darl.world.rollout.rollout_catmouse` does not serve here: it
    records neither the evader's observations nor a second policy's actions along the way."""

    def one(key, actor_params, use_teacher):
        fitted = actor.policy(actor_params)
        k_reset, k_t, k_f, k_a, k_run = jax.random.split(key, 5)
        state, obs = stage2.reset(k_reset, params)
        c0 = (state, obs, teacher.init(k_t, state), fitted.init(k_f, state))
        c0 = (*c0, adversary.init(k_a, state), jnp.zeros((), bool))

        def body(c, k):
            state, obs, ct, cf, ca, done = c
            k1, k2 = jax.random.split(k)
            o = obs["evader"]
            a_t, ct2 = teacher.act(k1, o, state, ct)
            a_f, cf2 = fitted.act(k1, o, state, cf)
            a_a, ca2 = adversary.act(k2, obs["adversary"], state, ca)
            acts = {"evader": jnp.where(use_teacher, a_t, a_f), "adversary": a_a}
            st, ob, _, term, trunc, _ = stage2.step(k, state, acts, params)
            alive = ~done
            keep = lambda a, b: jax.tree.map(lambda x, y: jnp.where(alive, x, y), a, b)
            new = (keep(st, state), keep(ob, obs), keep(ct2, ct), keep(cf2, cf), keep(ca2, ca))
            return (*new, done | term["evader"] | trunc), (o, jnp.clip(a_t, -1.0, 1.0), alive)

        return jax.lax.scan(body, c0, jax.random.split(k_run, params.max_steps))[1]

    return jax.jit(jax.vmap(one, in_axes=(0, None, None)))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="quick", help="config of the actor and the test world")
    p.add_argument("--set", action="append", default=[], help="config override (SECTION.KEY=V)")
    p.add_argument("--teacher", default="sensed-reactive", help="evader spec giving the labels")
    p.add_argument("--train-adversaries", action="append", help=f"repeatable; default {TRAIN_ADV}")
    p.add_argument("--eval-adversaries", action="append", help=f"repeatable; default {EVAL_ADV}")
    p.add_argument("--iterations", type=int, default=4, help="DAgger iterations (0: the rule)")
    p.add_argument("--collect-episodes", type=int, default=200, help="per spec per iteration")
    p.add_argument("--chunk", type=int, default=50, help="episodes per compiled collection call")
    p.add_argument("--states", type=int, default=60000, help="states drawn per iteration")
    p.add_argument("--holdout", type=float, default=0.1, help="share of episodes held out")
    p.add_argument("--steps", type=int, default=3000, help="Adam steps per iteration")
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--episodes", type=int, default=500, help="evaluation episodes per spec")
    p.add_argument("--eval-seed", type=int, default=0, help="seed of the evaluation starts")
    p.add_argument("--seed", type=int, default=0, help="init, collection and fitting seed")
    p.add_argument("--out", help="write the results as JSON to this file")
    a = p.parse_args(argv)
    for name in ("iterations", "collect_episodes", "chunk", "states", "steps", "batch", "episodes"):
        if getattr(a, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    train_specs = a.train_adversaries or list(TRAIN_ADV)
    eval_specs = a.eval_adversaries or list(EVAL_ADV)

    cfg = load_config(a.preset, a.set)
    params = world_params(protocol="test", preset=a.preset, overrides=a.set)
    dim = params.evader_obs_dim
    sac = make_sac(cfg.sac, dim, ACT_DIM)
    actor = LearnedActor(cfg.sac, dim, "evader", "clone", True)
    teacher = resolve_evader(a.teacher, params, "mean")
    k_init, k_collect, k_fit = jax.random.split(jax.random.key(a.seed), 3)
    actor_params = sac.init(k_init).actor_params
    rng = np.random.default_rng(a.seed)

    chunk = min(a.chunk, a.collect_episodes)
    collect = {
        s: make_collect(params, teacher, resolve_adversaries(s, params), actor, chunk)
        for s in train_specs
    }
    tx = make_optimizer(a.lr, cfg.sac.grad_clip)

    def sq_err(ap, obs, lab):  # per state, mean over action axes
        return jnp.mean((jnp.tanh(sac.actor.apply(ap, obs)[0]) - lab) ** 2, axis=-1)

    @jax.jit
    def fit(ap, obs, lab, idx, n, key):
        def step(c, k):
            ap, s = c
            i = idx[jax.random.randint(k, (a.batch,), 0, n)]
            loss, g = jax.value_and_grad(lambda q: jnp.mean(sq_err(q, obs[i], lab[i])))(ap)
            u, s = tx.update(g, s, ap)
            return (jax.tree.map(jnp.add, ap, u), s), loss

        (ap, _), losses = jax.lax.scan(step, (ap, tx.init(ap)), jax.random.split(key, a.steps))
        return ap, losses

    block_err = jax.jit(sq_err)

    def errors(ap, obs, lab, blk=8192):  # per state, in padded blocks (one compile)
        out = []
        for i in range(0, len(obs), blk):
            o, y = obs[i : i + blk], lab[i : i + blk]
            pad = blk - len(o)
            o = np.concatenate([o, np.zeros((pad, dim), np.float32)])
            y = np.concatenate([y, np.zeros((pad, ACT_DIM), np.float32)])
            out.append(np.asarray(block_err(ap, o, y))[: blk - pad])
        return np.concatenate(out)

    cap = a.iterations * a.states  # the aggregate's fixed size: fit compiles once
    obs_buf = np.zeros((cap, dim), np.float32)
    lab_buf = np.zeros((cap, ACT_DIM), np.float32)
    held_buf = np.zeros(cap, bool)
    size = 0

    def evaluate(structure, ap):
        out = {}
        for s in eval_specs:
            adv = Player(FixedPolicy(resolve_adversaries(s, params)))
            r = evaluate_players(Player(structure, ap), adv, params, a.episodes, a.eval_seed)
            n = r["episodes"]
            out[s] = {
                "success": 100 * r["success"]["rate"],
                "collision": 100 * r["causes"]["collision"] / n,
                "timeout": 100 * r["causes"]["timeout"] / n,
                "mean_length": r["mean_length"],
            }
        return out

    t0 = time.perf_counter()
    rows = []
    teacher_eval = evaluate(FixedPolicy(teacher), None)
    print(f"teacher evaluated: {time.perf_counter() - t0:.0f} s", flush=True)
    for it in range(a.iterations):
        t_it = time.perf_counter()
        obs_l, lab_l, ep_l = [], [], []
        for j, s in enumerate(train_specs):
            key = jax.random.fold_in(jax.random.fold_in(k_collect, it), j)
            for c in range(-(-a.collect_episodes // chunk)):
                o, y, alive = collect[s](
                    jax.random.split(jax.random.fold_in(key, c), chunk), actor_params, it == 0
                )
                alive = np.array(alive)
                alive[a.collect_episodes - c * chunk :] = False  # beyond the requested count
                ep = np.broadcast_to(np.arange(chunk)[:, None], alive.shape)[alive]
                obs_l.append(np.asarray(o)[alive])
                lab_l.append(np.asarray(y)[alive])
                ep_l.append(ep + (j * 10**6 + c * chunk))  # unique episode ids
        obs_i, lab_i, ep_i = (np.concatenate(x) for x in (obs_l, lab_l, ep_l))
        visited = len(obs_i)
        onpol = float(errors(actor_params, obs_i, lab_i).mean()) if it > 0 else None
        pick = np.sort(rng.choice(visited, min(a.states, visited), replace=False))
        ids = np.unique(ep_i)
        held_ids = ids[rng.random(len(ids)) < a.holdout]
        m = len(pick)
        obs_buf[size : size + m], lab_buf[size : size + m] = obs_i[pick], lab_i[pick]
        held_buf[size : size + m] = np.isin(ep_i[pick], held_ids)
        size += m
        del obs_i, lab_i, obs_l, lab_l
        t_fit = time.perf_counter()
        train = np.flatnonzero(~held_buf[:size])
        idx = np.zeros(cap, np.int32)
        idx[: len(train)] = train
        actor_params, losses = fit(
            actor_params, obs_buf, lab_buf, idx, len(train), jax.random.fold_in(k_fit, it)
        )
        err = errors(jax.block_until_ready(actor_params), obs_buf[:size], lab_buf[:size])
        t_eval = time.perf_counter()
        held = held_buf[:size]
        sat = np.abs(lab_buf[:size]) >= SAT
        row = {
            "iteration": it,
            "played_by": "teacher" if it == 0 else "actor",
            "visited_states": visited,
            "states": size,
            "train_states": int(len(train)),
            "held_states": int(held.sum()),
            "saturated_pct": 100 * float(sat.mean()),
            "any_axis_saturated_pct": 100 * float(sat.any(-1).mean()),
            "onpolicy_mse": onpol,
            "train_mse": float(err[~held].mean()),
            "held_mse": float(err[held].mean()) if held.any() else None,
            "fit_loss_first_last": [float(losses[0]), float(losses[-1])],
            "eval": evaluate(actor, actor_params),
            "seconds": {"collect": t_fit - t_it, "fit": t_eval - t_fit},
        }
        row["seconds"]["eval"] = time.perf_counter() - t_eval
        rows.append(row)
        sec = ", ".join(f"{k} {v:.0f} s" for k, v in row["seconds"].items())
        print(f"iteration {it}: {sec}; {time.perf_counter() - t0:.0f} s in all", flush=True)

    fmt = lambda x: "-" if x is None else f"{x:.4f}"
    ev_head = " | ".join(f"{s} succ/coll/t-o %" for s in eval_specs)
    print(
        f"\n{a.preset} test world, teacher {a.teacher}, train adversaries {train_specs}, "
        f"{a.episodes} eval episodes (seed {a.eval_seed}), fit seed {a.seed}\n"
        f"| iter | states (train/held) | sat % | on-pol MSE | train MSE | held MSE | {ev_head} |"
    )
    print("|---" * (6 + len(eval_specs)) + "|")
    cell = lambda e: " | ".join(
        f"{e[s]['success']:.1f} / {e[s]['collision']:.1f} / {e[s]['timeout']:.1f}"
        for s in eval_specs
    )
    for r in rows:
        print(
            f"| {r['iteration']} | {r['states']} ({r['train_states']}/{r['held_states']}) | "
            f"{r['saturated_pct']:.1f} | {fmt(r['onpolicy_mse'])} | {fmt(r['train_mse'])} | "
            f"{fmt(r['held_mse'])} | {cell(r['eval'])} |"
        )
    print(f"| teacher | | | | | | {cell(teacher_eval)} |")
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        result = {"args": vars(a), "train_adversaries": train_specs, "eval_adversaries": eval_specs}
        result.update(teacher=teacher_eval, iterations=rows)
        Path(a.out).write_text(json.dumps(result, indent=1))
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
