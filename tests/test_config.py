"""Bad input: clear errors naming the field and the allowed range; non-finite actions."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from darl import cli
from darl.world import stage1, stage2
from darl.world.common import WorldParams


@pytest.mark.parametrize(
    "field,value,pattern",
    [
        ("mass", 0.0, r"mass must be a finite number in \(0, inf\)"),
        ("mass", -5.0, r"mass must be .*got -5.0"),
        ("histogram_bins", 0, r"histogram_bins must be an integer in \[1, 1024\]"),
        ("max_thrust", math.inf, r"max_thrust must be a finite number"),
        ("max_thrust", math.nan, r"max_thrust"),
        ("max_speed", -0.01, r"max_speed must be .* or None"),
        ("substeps", 2.5, r"substeps must be an integer"),
        ("sensor_range", "10", r"sensor_range"),
        ("points_per_body", True, r"points_per_body"),
    ],
)
def test_invalid_values_name_the_field(field, value, pattern):
    with pytest.raises(ValueError, match=pattern):
        WorldParams().replace(**{field: value})
    with pytest.raises(ValueError, match=field):
        stage2.CatMouseParams(**{field: value})


def test_unknown_override_name():
    with pytest.raises(ValueError, match=r"unknown .*\['not_a_field'\].*allowed"):
        stage1.ObstacleAvoidanceParams().replace(not_a_field=1)


def test_stage_specific_ranges():
    with pytest.raises(ValueError, match=r"num_obstacles must be an integer in \[0, 5\]"):
        stage1.ObstacleAvoidanceParams(num_obstacles=6)
    with pytest.raises(ValueError, match="num_adversaries"):
        stage2.CatMouseParams(num_adversaries=-1)
    with pytest.raises(ValueError, match="adversary_distance_max"):
        stage2.CatMouseParams(adversary_distance_min=20.0, adversary_distance_max=10.0)
    assert stage1.ObstacleAvoidanceParams(max_speed=None).max_speed is None


def test_wrong_action_shape_stage1():
    s, _ = stage1.reset(jax.random.key(0), stage1.ObstacleAvoidanceParams())
    with pytest.raises(ValueError, match=r"action must have shape \(3,\)"):
        stage1.step(jax.random.key(0), s, jnp.zeros(4), stage1.ObstacleAvoidanceParams())


def test_non_finite_actions_never_give_nan_state():
    p = stage1.ObstacleAvoidanceParams(max_speed=None)  # even without the governor
    s, _ = stage1.reset(jax.random.key(0), p)
    for a in ([np.nan] * 3, [np.inf, -np.inf, np.nan], [1e38, -1e38, 0.0]):
        s, obs, r, *_ = stage1.step(jax.random.key(0), s, jnp.asarray(a, jnp.float32), p)
        assert np.all(np.isfinite(np.asarray(s.pos))) and np.all(np.isfinite(np.asarray(obs)))
        assert np.isfinite(float(r))
    # documented rule: NaN → 0 thrust, so a NaN action equals a zero action
    s0, _ = stage1.reset(jax.random.key(1), p)
    a = stage1.step(None, s0, jnp.full(3, jnp.nan), p)[0].pos
    b = stage1.step(None, s0, jnp.zeros(3), p)[0].pos
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_demo_command_writes_png_and_json(tmp_path, capsys):
    assert cli.main(["demo", "--episodes", "4", "--seed", "1", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "demo.json").read_text())
    assert data["episodes"] == 4
    assert sum(v["count"] for v in data["rates"].values()) == 4
    png = (tmp_path / "trajectory.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert "failure" in capsys.readouterr().out


def test_cli_bad_arguments_exit_2(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["demo", "--episodes", "0"])
    assert e.value.code == 2
    assert "--episodes must be an integer >= 1" in capsys.readouterr().err
