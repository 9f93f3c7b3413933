"""Run configuration: presets, overrides, validation messages, methods (docs/spec.md §7-§10)."""

import dataclasses

import pytest

from darl.runfmt.config import (
    METHODS,
    PRESETS,
    config_from_json,
    load_config,
    method_spec,
    parse_override,
)


@pytest.mark.parametrize("name", PRESETS)
def test_presets_load_and_roundtrip(name):
    cfg = load_config(name)
    assert cfg.preset == name
    assert config_from_json(cfg.to_json()) == cfg
    # both environments build, with matching evader observation sizes across stages
    assert cfg.stage1_env().evader_obs_dim == cfg.stage2_env().evader_obs_dim


def test_paper_preset_is_the_spec():
    cfg = load_config("paper")
    assert cfg.stage1.total_steps == 30_000_000
    assert cfg.stage2.total_steps == 30_000_000
    assert cfg.stage2.kl_t_stop == 10_000_000 and cfg.stage2.kl_t_start == 0
    assert cfg.stage2.t_update == 12_000_000
    assert cfg.stage2.kl_alpha == 100.0 and cfg.stage2.kl_c == 1.0
    for sac in (cfg.sac, cfg.adversary_sac):
        assert sac.hidden == (512, 512)
        assert sac.batch_size == 256
        # the reference's RLlib native rate, not the paper table's 3 (docs/spec.md §7, §12)
        assert sac.training_intensity == 0.64
        assert sac.critic_loss == "huber"
        assert sac.buffer_capacity == 10_000_000
        assert sac.target_entropy == 0.3
        assert sac.gamma == 0.99 and sac.grad_clip == 10.0
    assert cfg.stage1.o_max == 5
    assert cfg.stage1_env().histogram_bins == 30
    test = cfg.stage2_test_env()
    assert test.collision_radius == 1.0 and test.out_of_bounds is None


def test_the_leash_end_flag_does_not_split_test_worlds():
    """Without a leash, how a leash would end the episode means nothing: runs that differ
    only in env2.leash_ends_episode play in one test world (darl evaluate mixes them)."""
    a = load_config("quick").stage2_test_env()
    b = load_config("quick", ["env2.leash_ends_episode=false"])
    assert b.stage2_env().leash_ends_episode is False
    assert b.stage2_test_env() == a and a.leash_distance is None


def test_overrides_are_toml_literals():
    cfg = load_config(
        "smoke",
        [
            "sac.batch_size=512",
            "sac.hidden=[64, 64]",
            "stage2.method=NSA",
            "run.seed=7",
            "stage2.kl_alpha=5",  # int accepted for a float field
            "stage1.total_steps=3e4",  # integral float accepted for an int field
            "env.histogram_bins=4",
            'env2.leash_distance="none"',
        ],
    )
    assert cfg.sac.batch_size == 512
    assert cfg.sac.hidden == (64, 64)
    assert cfg.stage2.method == "nsa"
    assert cfg.run.seed == 7
    assert cfg.stage2.kl_alpha == 5.0 and isinstance(cfg.stage2.kl_alpha, float)
    assert cfg.stage1.total_steps == 30_000
    assert cfg.stage1_env().histogram_bins == 4 and cfg.stage2_env().histogram_bins == 4
    assert cfg.stage2_env().leash_distance is None
    assert parse_override("stage2.method=darl") == ("stage2", "method", "darl")


@pytest.mark.parametrize(
    "override, fragment",
    [
        ("sac.batchsize=3", "sac.batchsize"),
        ("nosuch.key=3", "nosuch"),
        ("sac.batch_size=0", "sac.batch_size"),
        ("sac.batch_size=2.5", "sac.batch_size"),
        ('sac.gamma="x"', "sac.gamma"),
        ("sac.gamma=1.5", "sac.gamma"),
        ("adversary_sac.tau=0", "adversary_sac.tau"),
        ("run.num_envs=0", "run.num_envs"),
        ("run.checkpoint_buffers=1", "run.checkpoint_buffers"),
        ("stage2.t_update=99999999999", "stage2.t_update"),
        ("stage1.o_min=9", "stage1.o_min"),
        ("env.histogram_bins=0", "histogram_bins"),
        ("env.nosuch=1", "env.nosuch"),
        ("env1.num_adversaries=1", "env1.num_adversaries"),
        ("sac.batch_size", "section.key=value"),
        ("batch_size=3", "section.key"),
        ("stage2.evader_n_step=65", "stage2.evader_n_step"),
        ("stage2.evader_n_step=-1", "stage2.evader_n_step"),
    ],
)
def test_validation_names_the_key(override, fragment):
    with pytest.raises(ValueError, match=fragment.replace(".", r"\.")):
        load_config("smoke", [override])


def test_stage2_evader_n_step_sets_stage2_alone():
    """``stage2.evader_n_step`` changes the evader's Stage II learner only; 0 keeps sac's."""
    base = load_config("smoke", ["sac.n_step=3"])
    assert base.evader_sac_stage2() == base.sac  # 0: inherits sac.n_step
    cfg = load_config("smoke", ["sac.n_step=3", "stage2.evader_n_step=10"])
    assert cfg.sac.n_step == 3  # Stage I's learner
    e2 = cfg.evader_sac_stage2()
    assert e2 == dataclasses.replace(cfg.sac, n_step=10)  # nothing else changes


def test_quick_preset_learner_settings():
    """The quick preset's evader: target entropy -3 in both stages, 10-step targets and a
    quarter of unopposed episodes in Stage II alone (its comment gives the measurements); the
    adversaries keep 0.3 and 1-step."""
    cfg = load_config("quick")
    assert cfg.sac.target_entropy == -3.0 and cfg.sac.n_step == 1
    assert cfg.evader_sac_stage2().n_step == 10
    assert cfg.stage2.unopposed_fraction == 0.25
    assert cfg.adversary_sac.target_entropy == 0.3 and cfg.adversary_sac.n_step == 1


def test_unknown_method_lists_allowed():
    with pytest.raises(ValueError) as e:
        load_config("smoke", ["stage2.method=foo"])
    for m in ("SA", "MA", "DARL", "NSA"):
        assert m in str(e.value)


def test_unknown_preset_and_missing_file(tmp_path):
    with pytest.raises(ValueError, match="unknown preset"):
        load_config("nosuch")
    with pytest.raises(FileNotFoundError):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[sac\n")
    with pytest.raises(ValueError, match="invalid TOML"):
        load_config(bad)


def test_methods_spec9():
    assert (METHODS["sa"].n_policies, METHODS["sa"].divergent, METHODS["sa"].output) == (
        1,
        False,
        "linear",
    )
    assert (METHODS["ma"].n_policies, METHODS["ma"].divergent) == (2, False)
    assert (METHODS["darl"].n_policies, METHODS["darl"].divergent, METHODS["darl"].output) == (
        2,
        True,
        "sine",
    )
    assert (METHODS["nsa"].divergent, METHODS["nsa"].output) == (True, "linear")
    assert method_spec("DARL").name == "darl"
    cfg = load_config("smoke", ["stage2.method=darl"])
    assert cfg.adversary_sac_resolved().output == "sine"
    assert cfg.stage2.num_policies == 2
    assert load_config("smoke", ["stage2.method=sa"]).stage2.num_policies == 1
    with pytest.raises(ValueError, match="n_policies"):
        load_config("smoke", ["stage2.method=darl", "stage2.n_policies=1"])


def test_eval_section_of_the_presets_and_of_a_file(tmp_path):
    """``[eval]``: the evaluation sizes of ``darl reproduce``, read from the preset file."""
    from darl.runfmt.config import EvalConfig
    from darl.runfmt.sections import preset_eval

    smoke = load_config("smoke").eval
    assert (smoke.episodes, smoke.evade_episodes, smoke.crossplay_episodes, smoke.batch) == (
        8,
        4,
        4,
        8,
    )
    assert smoke.expert_speeds == (0.5,) and smoke.expert_trackers == ()
    assert load_config("paper").eval.crossplay_episodes == 1000
    quick = load_config("quick")  # the defaults are quick's sizes; its kept score is its own
    assert quick.eval == EvalConfig(steady_window=5) and EvalConfig().steady_window == 0
    assert quick.run.snapshot_interval > 0  # the kept score's snapshots
    with pytest.raises(ValueError, match=r"eval\.steady_window must be an integer in \[0, 4\]"):
        EvalConfig(episodes=4, steady_window=5)
    for name in PRESETS:
        assert preset_eval(name) == load_config(name).eval  # the JAX-free reader agrees
    mine = tmp_path / "mine.toml"
    mine.write_text(
        "[eval]\nepisodes = 30\nbatch = 10\nexpert_speeds = [0.4, 0.4, 1]\n"
        'expert_trackers = [300]\nevader_actions = "mean"\n'
    )
    cfg = load_config(mine)
    assert (cfg.eval.episodes, cfg.eval.batch, cfg.eval.evader_actions) == (30, 10, "mean")
    assert cfg.eval.expert_speeds == (0.4, 1.0) and cfg.eval.expert_trackers == (300.0,)
    assert cfg.eval.crossplay_episodes == EvalConfig().crossplay_episodes  # not given
    assert preset_eval(mine) == cfg.eval
    assert config_from_json(cfg.to_json()) == cfg
    assert load_config("smoke", ["eval.episodes=3"]).eval.episodes == 3


@pytest.mark.parametrize(
    "override, pattern",
    [
        ("eval.episodes=0", r"eval\.episodes must be an integer in \[1, inf\], got 0"),
        ("eval.evade_episodes=-2", r"eval\.evade_episodes must be an integer in \[1, inf\]"),
        ("eval.crossplay_episodes=2.5", r"eval\.crossplay_episodes must be an integer"),
        ("eval.batch=true", r"eval\.batch must be an integer"),
        ("eval.expert_speeds=[1.5]", r"eval\.expert_speeds must be numbers in \(0, 1\], got 1.5"),
        ("eval.expert_speeds=0.5", r"eval\.expert_speeds must be a list"),
        ('eval.expert_speeds=["x"]', r"eval\.expert_speeds must be numbers in \(0, 1\]"),
        ("eval.expert_trackers=[0]", r"eval\.expert_trackers must be numbers finite and > 0"),
        ("eval.evader_actions=greedy", r"eval\.evader_actions must be one of \['sample', 'mean'\]"),
        ("eval.nosuch=1", r"unknown key\(s\) \['eval\.nosuch'\]; allowed in \[eval\]"),
    ],
)
def test_bad_eval_values_name_the_field(override, pattern):
    with pytest.raises(ValueError, match=pattern):
        load_config("smoke", [override])


def test_bad_eval_section_in_a_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[eval]\nbatch = 0\n")
    with pytest.raises(ValueError, match=r"eval\.batch must be an integer in \[1, inf\], got 0"):
        load_config(bad)
    bad.write_text("eval = 3\n")
    with pytest.raises(ValueError, match=r"\[eval\] must be a table"):
        load_config(bad)


def test_a_preset_file_can_vary_a_base_preset(tmp_path):
    """``base = NAME|FILE``: the file's keys replace the base's one by one, the rest is the
    base's; chains resolve relative to the file; bad bases and cycles are errors."""
    from darl.runfmt.sections import preset_eval

    paper, variant = load_config("paper"), load_config("paper-nstep")
    assert variant.sac.target_entropy == -3.0 and variant.stage2.evader_n_step == 10
    assert variant.stage2.unopposed_fraction == 0.25
    assert variant.adversary_sac == paper.adversary_sac and variant.eval == paper.eval
    same = dataclasses.replace(
        variant,
        preset="paper",
        sac=dataclasses.replace(variant.sac, target_entropy=paper.sac.target_entropy),
        stage2=dataclasses.replace(variant.stage2, evader_n_step=0, unopposed_fraction=0.0),
    )
    assert same == paper  # nothing else differs
    (tmp_path / "a.toml").write_text('base = "smoke"\n[sac]\nbatch_size = 64\n')
    (tmp_path / "b.toml").write_text('base = "a.toml"\n[sac]\nhidden = [8, 8]\n[eval]\nbatch = 3\n')
    b, smoke = load_config(tmp_path / "b.toml"), load_config("smoke")
    assert (b.sac.batch_size, b.sac.hidden, b.eval.batch) == (64, (8, 8), 3)
    assert b.sac.actor_lr == smoke.sac.actor_lr and b.stage1 == smoke.stage1
    assert preset_eval(tmp_path / "b.toml") == b.eval
    assert load_config(tmp_path / "b.toml", ["sac.batch_size=32"]).sac.batch_size == 32
    (tmp_path / "c.toml").write_text('base = "d.toml"\n')
    (tmp_path / "d.toml").write_text('base = "c.toml"\n')
    with pytest.raises(ValueError, match="cycle"):
        load_config(tmp_path / "c.toml")
    (tmp_path / "e.toml").write_text("base = 3\n")
    with pytest.raises(ValueError, match="base in .*e.toml must be a preset name"):
        load_config(tmp_path / "e.toml")
    (tmp_path / "f.toml").write_text('base = "nosuch"\n')
    with pytest.raises(ValueError, match="must be one of"):
        load_config(tmp_path / "f.toml")
    (tmp_path / "g.toml").write_text('base = "missing.toml"\n')
    with pytest.raises(FileNotFoundError, match="missing.toml"):
        load_config(tmp_path / "g.toml")
