"""Removed options (:data:`darl.runfmt.sections.RETIRED_KEYS`): options beyond the paper whose
studies measured no gain, a loss, or too little to keep, left the code; their records stay in
docs/notebook.md. A saved config that holds one at its
off value still loads; any other value is an error naming the option, the value and the last
commit that has it, and a run trained with one is not called corrupt."""

import json

import pytest

from darl.evaluate.loaders import read_run_config
from darl.runfmt.config import load_config
from darl.runfmt.sections import RETIRED_KEYS, RetiredOptionError
from darl.world import stage1, stage2
from darl.world.common import WorldParams

ON = {
    ("stage2", "evader_buffer_reset"): True,
    ("stage2", "teacher_fraction"): 0.25,
    ("stage2", "adversary_ramp_start"): 0.1,
    ("stage2", "adversary_ramp_steps"): 1000,
    ("env", "histogram_stack"): 2,
    ("env1", "obstacle_speed"): 0.01,
    ("env2", "evader_time_penalty"): 0.25,
    ("stage2", "scripted_fraction"): 0.5,
    ("stage2", "scripted_cruise"): 0.3,
    ("stage2", "evader_noise_correlation"): 0.95,
    ("stage2", "handover_win_rate"): 0.5,
    ("stage2", "anchor_kl"): 10.0,
    ("stage2", "anchor_kl_decay"): 512,
    ("stage2", "teacher_bc"): 50.0,
    ("stage2", "teacher_bc_decay"): 128,
}


def _literal(v) -> str:
    return json.dumps(v)  # TOML and JSON agree on these literals (true, 0.25, 2)


def test_every_retired_key_has_its_off_value_and_last_commit():
    assert set(RETIRED_KEYS) == set(ON)
    for off, commit in RETIRED_KEYS.values():
        assert len(commit) == 7 and int(commit, 16) >= 0
        assert off is not None


def test_off_values_load_and_leave_no_trace():
    cfg = load_config(
        "smoke", [f"{s}.{k}={_literal(off)}" for (s, k), (off, _) in RETIRED_KEYS.items()]
    )
    assert cfg == load_config("smoke")
    assert not hasattr(cfg.stage2, "teacher_fraction")
    for world in (cfg.stage1_env(), cfg.stage2_env(), WorldParams()):
        assert not hasattr(world, "histogram_stack")
        assert world.evader_obs_dim == 6 + world.histogram_bins**2  # the paper's observation
    assert not hasattr(cfg.stage1_env(), "obstacle_speed")
    assert not hasattr(cfg.stage2_env(), "evader_time_penalty")
    for cls, name in (
        (stage1.ObstacleAvoidanceParams, "obstacle_speed"),
        (stage2.CatMouseParams, "evader_time_penalty"),
        (WorldParams, "histogram_stack"),
    ):
        with pytest.raises(TypeError):
            cls(**{name: 0})


@pytest.mark.parametrize("section,key", sorted(ON))
def test_other_values_name_the_option_and_its_commit(section, key):
    value = ON[(section, key)]
    commit = RETIRED_KEYS[(section, key)][1]
    with pytest.raises(RetiredOptionError) as e:
        load_config("smoke", [f"{section}.{key}={_literal(value)}"])
    msg = str(e.value)
    for part in (f"{section}.{key}={value!r}", "has since been removed", "docs/notebook.md"):
        assert part in msg, (part, msg)
    assert f"git checkout {commit}" in msg
    assert (e.value.name, e.value.value, e.value.commit) == (f"{section}.{key}", value, commit)


def test_a_bool_is_not_a_numeric_off_value():
    with pytest.raises(RetiredOptionError, match="env1.obstacle_speed=False"):
        load_config("smoke", ["env1.obstacle_speed=false"])


def _saved_run(tmp_path, section, key, value):
    """A run directory whose config.json (as the trainers write it) holds ``section.key``."""
    data = load_config("smoke").to_dict()
    data.setdefault(section, {})[key] = value
    (tmp_path / "config.json").write_text(json.dumps(data, indent=2))
    return tmp_path


def test_saved_run_config_with_off_values_loads(tmp_path):
    data = load_config("smoke").to_dict()
    for (section, key), (off, _) in RETIRED_KEYS.items():
        data[section][key] = off
    (tmp_path / "config.json").write_text(json.dumps(data))
    assert read_run_config(tmp_path) == load_config("smoke")


def test_saved_run_config_with_a_removed_option_says_so(tmp_path):
    d = _saved_run(tmp_path, "env2", "evader_time_penalty", 0.25)
    with pytest.raises(ValueError) as e:
        read_run_config(d)
    msg = str(e.value)
    commit = RETIRED_KEYS[("env2", "evader_time_penalty")][1]
    for part in (
        str(d / "config.json"),
        "the run was trained with env2.evader_time_penalty=0.25",
        "has since been removed",
        f"the last commit that has it is {commit}",
    ):
        assert part.lower() in msg.lower(), (part, msg)
    assert "corrupt" not in msg
    # a genuinely broken config is still called corrupt
    (d / "config.json").write_text(json.dumps({"env": {"no_such_field": 1}}))
    with pytest.raises(ValueError, match="corrupt run config"):
        read_run_config(d)
