"""Stage II trainer at smoke size: KL schedule, phase freezing, draws, routing, resume."""

import jax
import numpy as np
import pytest

from darl import cli
from darl.agents.sac import kl_schedule
from darl.runfmt import checkpoint as ckpt
from darl.runfmt.config import load_config
from darl.train.logger import read_jsonl
from darl.train.stage2 import make_stage2_trainer, train_stage2

#: One iteration per chunk (exact per-step checks), 64 envs and 3-step episodes (many
#: per-episode draws), smoke networks; shared by every test of this module.
OVERRIDES = [
    "stage2.method=darl",
    "run.num_envs=64",
    "run.chunk_iterations=1",
    "env.max_steps=3",
    "stage2.total_steps=4096",
    "stage2.t_update=2048",
    "stage2.kl_t_stop=1536",
    "run.eval_interval=1024",
    "run.checkpoint_interval=1024",
    "sac.buffer_capacity=4096",
    "adversary_sac.buffer_capacity=4096",
]


@pytest.fixture(scope="module")
def config():
    return load_config("smoke", OVERRIDES)


@pytest.fixture(scope="module")
def trainer(config):
    return make_stage2_trainer(config)


@pytest.fixture(scope="module")
def evader(trainer):
    return trainer.evader_sac.init(jax.random.PRNGKey(42))


def _same(a, b):
    return all(
        np.array_equal(np.asarray(x), np.asarray(y))
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


@pytest.fixture(scope="module")
def phases(trainer, evader, config):
    """Run the whole smoke Stage II chunk by chunk, keeping parameter snapshots."""
    state = trainer.init(jax.random.PRNGKey(0), evader)
    snaps, accs = [], []
    chunk_steps = config.run.num_envs * config.run.chunk_iterations
    for _ in range(config.stage2.total_steps // chunk_steps):
        state, acc = trainer.chunk(state)
        snaps.append(
            (
                int(state.iteration) * config.run.num_envs,
                jax.device_get(state.evader.actor_params),
                jax.device_get(state.evader.critic_params),
                jax.device_get(state.adversaries.actor_params),
                np.asarray(state.adversary_credit),
            )
        )
        accs.append(jax.device_get(acc))
    return snaps, accs


def test_kl_schedule_values(trainer, config):
    s2 = config.stage2
    assert float(trainer.kl_weight(0)) == pytest.approx(100.0)
    assert float(trainer.kl_weight(s2.kl_t_stop / 2)) == pytest.approx(50.0)
    assert float(trainer.kl_weight(s2.kl_t_stop)) == pytest.approx(0.0)
    assert float(trainer.kl_weight(10 * s2.kl_t_stop)) == 0.0
    for method in ("ma", "sa"):
        other = make_stage2_trainer(load_config("smoke", [f"stage2.method={method}"]))
        assert float(other.kl_weight(0)) == 0.0
    nsa = make_stage2_trainer(load_config("smoke", ["stage2.method=nsa"]))
    assert float(nsa.kl_weight(0)) == pytest.approx(100.0)
    assert nsa.adversary_sac.config.output == "linear"
    assert trainer.adversary_sac.config.output == "sine"


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_kl_weight_used_in_updates(phases, config):
    _, accs = phases
    n = config.run.num_envs
    it = config.run.chunk_iterations
    s2 = config.stage2
    assert it == 1
    seen = 0
    for c, acc in enumerate(accs):
        want = float(kl_schedule(c * n, s2.kl_alpha, s2.kl_t_start, s2.kl_t_stop))
        assert float(acc["kl_weight"]) == pytest.approx(want, abs=1e-4)
        upd = acc["adversary_updates"]
        for i in range(2):
            if upd[i]:
                seen += 1
                mean_w = acc["adversary_metric_sums"]["kl_weight"][i] / upd[i]
                assert mean_w == pytest.approx(want, abs=1e-3)
                assert np.isfinite(acc["adversary_metric_sums"]["kl_0"][i])
    assert seen > 20


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_phases_freeze_the_right_learner(phases, evader, config):
    snaps, accs = phases
    t_update = config.stage2.t_update
    before = [s for s in snaps if s[0] <= t_update]
    after = [s for s in snaps if s[0] > t_update]
    assert before and after
    for _, ev_actor, ev_critic, _, _ in before:
        assert _same(ev_actor, evader.actor_params)
        assert _same(ev_critic, evader.critic_params)
    assert not _same(before[-1][3], before[0][3])  # adversaries learned
    for _, _, _, adv, _ in after:
        assert _same(adv, before[-1][3])  # frozen from t_update
    assert not _same(after[-1][1], evader.actor_params)  # the evader learned
    adv_upd = sum(int(a["adversary_updates"].sum()) for a in accs)
    ev_upd = sum(int(a["evader_updates"]) for a in accs)
    assert adv_upd > 0 and ev_upd > 0
    # evader: exactly intensity / batch updates per inserted transition after t_update
    p, q = 3, 16
    assert ev_upd == (config.stage2.total_steps - t_update) * p // q
    # draws: one per finished episode, about uniform over the two policies
    draws = np.sum([a["draws"] for a in accs], axis=0)
    assert draws.sum() > 1000
    assert abs(draws[0] / draws.sum() - 0.5) < 0.05


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
@pytest.mark.parametrize("counting", ["inserts", "steps"])
def test_adversary_updates_exact_per_policy_and_flush_at_t_update(evader, counting):
    """At a low update rate (about 1.4 due updates per policy and group), every policy runs
    each of its due updates at the group end where it falls due: updates x q + credit = p x
    (transitions routed to its buffer while it learns; with ``update_counting="steps"``, the
    reference's, the environment steps while it learns, the same for every policy), with
    credit < q after every group end; the last adversary iteration runs every due update;
    none after t_update."""
    from darl.train.toolkit import update_ratio

    config = load_config(
        "smoke",
        [
            *OVERRIDES,
            "adversary_sac.training_intensity=0.2",
            f'stage2.update_counting="{counting}"',
        ],
    )
    tr = make_stage2_trainer(config)
    acfg = config.adversary_sac_resolved()
    p, q = update_ratio(acfg)
    n, every = config.run.num_envs, config.run.update_every
    assert every > 1
    t_update = config.stage2.t_update
    state = tr.init(jax.random.PRNGKey(1), evader)
    inserted = np.zeros(2, np.int64)
    total = np.zeros(2, np.int64)
    carried, updates = 0, []
    while int(state.iteration) * n <= t_update + 2 * n * every:
        t0 = int(state.iteration) * n
        draw, active = jax.device_get((state.draw, state.env_state.adv_active))
        if acfg.warmup_steps <= t0 < t_update:
            if counting == "inserts":
                inserted += [int(((draw[:, None] == k) & active).sum()) for k in range(2)]
            else:
                inserted += n
        state, acc = tr.chunk(state)
        t, credit = int(state.iteration) * n, np.asarray(state.adversary_credit)
        upd = np.asarray(acc["adversary_updates"])
        total += upd
        updates.append((t, upd))
        np.testing.assert_array_equal(total * q + credit, inserted * p)
        if t > t_update or (t // n) % every == 0:  # after the flush, or just after a group end
            assert credit.max() < q
        else:
            carried += int(credit.max() >= q)  # due updates wait for the group end
    assert carried > 0
    assert sum(int(u.sum()) for t, u in updates if t > t_update + n) == 0
    assert total.min() > 0


def test_routing(trainer, evader):
    tr = trainer
    state = tr.init(jax.random.PRNGKey(3), evader)
    n_envs, k = 64, tr.env_params.num_adversaries
    cols = np.arange(n_envs * k)
    for _ in range(40):
        draw, active, obs_a, ptr0, eptr0 = jax.device_get(
            (
                state.draw,
                state.env_state.adv_active,
                state.obs["adversary"],
                state.adversary_buffers.ptr,  # [n, N*K]
                state.evader_buffer.ptr,
            )
        )
        state, acc = tr.chunk(state)
        ptr1, stored, eptr1 = jax.device_get(
            (
                state.adversary_buffers.ptr,
                state.adversary_buffers.obs_float,
                state.evader_buffer.ptr,
            )
        )
        rows = stored.shape[1]
        for pol in range(2):
            wrote = (ptr1[pol] - ptr0[pol]) % rows == 1
            expect = ((draw[:, None] == pol) & active).reshape(-1)
            np.testing.assert_array_equal(wrote, expect)
            got = stored[pol, ptr0[pol], cols][expect]
            np.testing.assert_allclose(got, obs_a.reshape(n_envs * k, -1)[expect])
        assert np.all((eptr1 - eptr0) % state.evader_buffer.rows == 1)


def test_resume_and_method_mismatch(trainer, config, evader, tmp_path):
    full = tmp_path / "full"
    part = tmp_path / "part"
    r_full = train_stage2(config, full, evader_learner=evader, trainer=trainer)
    train_stage2(config, part, evader_learner=evader, trainer=trainer, stop_after_chunks=37)
    r_res = train_stage2(config, part, resume=True, trainer=trainer)
    assert r_res["env_steps"] == r_full["env_steps"]
    assert _same(r_res["final_state"], r_full["final_state"])
    rows = read_jsonl(full / "metrics.jsonl")
    assert any("adversary_0/kl_to_1" in r and "adversary_1/kl_to_0" in r for r in rows)
    assert rows[0]["step"] == 0 and "eval/success_rate" in rows[0]  # Stage I evader
    assert "eval/success_rate" in rows[-1] and "train/kl_weight" in rows[1]
    # every finished episode ends by the goal (success) or one of the end causes
    causes = ("collision", "out_of_bounds", "timeout")
    for prefix in ("train", "eval"):
        got = [r for r in rows if f"{prefix}/timeout_rate" in r]
        assert got, prefix
        for r in got:
            total = r[f"{prefix}/success_rate"] + sum(r[f"{prefix}/{c}_rate"] for c in causes)
            assert total == pytest.approx(1.0, abs=1e-6), (prefix, r["step"])
    assert ckpt.read_metadata(full)["method"] == "darl"
    with pytest.raises(ValueError, match="method 'darl'"):
        ckpt.load_checkpoint(full, r_full["final_state"], kind="stage2", method="nsa")


def test_stage2_from_stage1_dir_errors(tmp_path, capsys):
    rc = cli.main(
        ["train", "stage2", "--method", "darl", "--preset", "smoke", "--out", str(tmp_path / "o")]
    )
    assert rc == 2 and "--stage1" in capsys.readouterr().err
    rc = cli.main(
        [
            "train", "stage2", "--method", "foo", "--preset", "smoke",
            "--stage1", str(tmp_path), "--out", str(tmp_path / "o"),
        ]
    )  # fmt: skip
    assert rc == 2 and "DARL" in capsys.readouterr().err
    rc = cli.main(
        [
            "train", "stage2", "--method", "sa", "--preset", "smoke",
            "--stage1", str(tmp_path / "none"), "--out", str(tmp_path / "o2"),
        ]
    )  # fmt: skip
    assert rc == 2 and "Stage I" in capsys.readouterr().err


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_policy_updates_equal_masked_vmapped_rounds(trainer):
    """The per-policy updates (one state per policy, each updated only when due) equal the
    reference sequence of vmapped rounds of both policies, masked by ``u < n_eff``: the
    policies of a round update simultaneously (each sees the others' actors of the round's
    start), and a policy with no due update is unchanged bit for bit."""
    from darl.agents.sac import stack_others
    from darl.train.stage2.policies import policy_updates, restack, unstack

    sac = trainer.adversary_sac
    n, m, b, d = 2, 3, 8, sac.obs_dim
    learners = jax.vmap(sac.init)(jax.random.split(jax.random.PRNGKey(5), n))
    ks = jax.random.split(jax.random.PRNGKey(6), 3)
    batches = {
        "obs": jax.random.normal(ks[0], (n, m, b, d)),
        "action": jax.random.uniform(ks[1], (n, m, b, 3), minval=-1.0, maxval=1.0),
        "reward": jax.random.normal(ks[2], (n, m, b)),
        "next_obs": jax.random.normal(ks[0], (n, m, b, d)) * 0.5,
        "terminal": jax.numpy.zeros((n, m, b)),
    }
    key, w = jax.random.PRNGKey(7), 3.0
    zeros = {k: jax.numpy.zeros((n,)) for k in ("critic_loss", "kl_loss")}
    run = jax.jit(lambda ne: policy_updates(sac, unstack(learners, n), batches, key, ne, w, zeros))

    @jax.jit
    def both(st, u):
        batch = jax.tree.map(lambda x: x[:, u], batches)
        keys = jax.random.split(jax.random.fold_in(key, u), n)
        return jax.vmap(sac.update, in_axes=(0, 0, 0, None, 0))(
            st, batch, keys, w, stack_others(st.actor_params)
        )

    def reference(n_eff):
        """Every round a vmapped update of both policies, masked by ``u < n_eff``."""
        st, sums = learners, {k: np.zeros(n) for k in zeros}
        for u in range(max(n_eff)):
            new, met = both(st, u)
            due = np.array([u < e for e in n_eff])
            st = jax.tree.map(
                lambda a, c, due=due: np.where(due.reshape((n,) + (1,) * (a.ndim - 1)), a, c),
                new,
                st,
            )
            sums = {k: sums[k] + np.where(due, met[k], 0.0) for k in sums}
        return st, sums

    for n_eff in ([1, 0], [0, 2], [3, 1], [2, 2]):
        got, got_sums = run(np.array(n_eff, np.int32))
        assert isinstance(got, tuple) and len(got) == n
        got = restack(got)
        want, want_sums = reference(n_eff)
        for x, y in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=2e-4, atol=2e-5)
        for k in zeros:
            np.testing.assert_allclose(got_sums[k], want_sums[k], rtol=2e-4, atol=1e-5)
        for i, e in enumerate(n_eff):  # a policy with no due update is bit-for-bit unchanged
            if e == 0:
                pick = jax.tree.map(lambda x, i=i: np.asarray(x[i]), got)
                assert _same(pick, jax.tree.map(lambda x, i=i: np.asarray(x[i]), learners))


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_bfloat16_run_independent_of_chunking():
    """With ``matmul_dtype="bfloat16"`` acting uses kernels cast once per update round
    (:func:`darl.train.toolkit.refresh_acting`); 40 one-iteration chunks and 5
    eight-iteration chunks (both phases, evader and adversary updates) give the same state bit
    for bit, so the cast kernels are never stale (a cache that skipped refreshing fails this)."""
    base = [
        "stage2.method=darl",
        "run.num_envs=64",
        "env.max_steps=3",
        "stage2.total_steps=4096",
        "stage2.t_update=1536",
        "stage2.kl_t_stop=1024",
        "sac.buffer_capacity=4096",
        "adversary_sac.buffer_capacity=4096",
        "adversary_sac.warmup_steps=256",
        "sac.warmup_steps=256",
        'sac.matmul_dtype="bfloat16"',
        'adversary_sac.matmul_dtype="bfloat16"',
    ]

    def run(iterations, chunks):
        cfg = load_config("smoke", [*base, f"run.chunk_iterations={iterations}"])
        trainer = make_stage2_trainer(cfg)
        state = trainer.init(jax.random.PRNGKey(0), trainer.evader_sac.init(jax.random.PRNGKey(1)))
        for _ in range(chunks):
            state, _ = trainer.chunk(state)
        return jax.device_get(state)

    a, b = run(1, 40), run(8, 5)
    assert int(a.iteration) == 40 and int(a.evader_updates) > 0
    assert np.all(np.asarray(a.adversary_updates) > 0)
    assert _same(a, b)


def test_update_schedules_give_exact_counts():
    """The pure credit schedules of the trainer: over any run of iterations the updates
    run are floor(inserted * p / q) up to the last due point, the remainder carried."""
    from darl.train.stage2.phases import evader_schedule
    from darl.train.stage2.policies import adversary_schedule

    rng = np.random.default_rng(0)
    p, q, every = 3, 16, 4
    credit_a = np.zeros(2, np.int32)
    credit_e = np.int32(0)
    total_in, done_a, done_e, gained = np.zeros(2, int), np.zeros(2, int), 0, 0
    for it in range(64):
        inserted = rng.integers(0, 9, size=2).astype(np.int32)
        group_end = (it + 1) % every == 0
        n_a, credit_a = adversary_schedule(credit_a, inserted, p, q, True, group_end)
        n_e, credit_e = evader_schedule(credit_e, 8 * p, q, group_end)
        total_in += inserted
        done_a += np.asarray(n_a)
        done_e += int(n_e)
        gained += 8 * p
        if group_end:
            np.testing.assert_array_equal(done_a, (total_in * p) // q)
            assert done_e == gained // q
        else:
            assert int(n_e) == 0 and not np.asarray(n_a).any()
    # nothing accrues while a learner does not learn
    n_a, c = adversary_schedule(credit_a, np.array([5, 5], np.int32), p, q, False, True)
    np.testing.assert_array_equal(np.asarray(c), np.asarray(credit_a) - np.asarray(n_a) * q)
