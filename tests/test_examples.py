"""The scripts of ``examples/`` run as a user runs them (subprocesses from the repository root,
tiny sizes through their options), and the plugins they define behave as their docstrings say.

The plugins are checked in the default suite (in process, seconds); the scripts themselves
run as subprocesses, ~15 s each with JAX's start-up and compilation (smoke world, 2 episodes),
so they are marked ``slow`` (CI's slow step). The Stable-Baselines3 example needs torch and
stable-baselines3 (the ``[clients]`` extra) and onnxruntime (the ``[export]`` extra), so it is
marked ``export``: CI's export step runs after its clients step installed SB3, and the test
skips where either is missing.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from darl.evaluate.players import resolve_adversaries, resolve_evader
from darl.runfmt.config import load_config
from darl.world import stage2

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _run(script: str, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """``python examples/SCRIPT ARGS`` from the repository root; fails with its output."""
    proc = subprocess.run(
        [sys.executable, f"examples/{script}", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    assert proc.returncode == 0, f"{script} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


def _results(out: Path) -> list[dict]:
    return json.loads((out / "evaluation.json").read_text())


@pytest.fixture(scope="module")
def smoke():
    return load_config("smoke").stage2_test_env()


def test_examples_readme_names_every_script():
    readme = (EXAMPLES / "README.md").read_text()
    for script in sorted(EXAMPLES.glob("*.py")):
        assert f"examples/{script.name}" in readme, script.name


@pytest.mark.slow
def test_pursuit_adversaries_script(tmp_path):
    out = tmp_path / "eval"
    proc = _run("pursuit_adversaries.py", "--episodes", "2", "--preset", "smoke",
                "--evader", "scripted", "--out", str(out))  # fmt: skip
    assert "darl evaluate --adversaries examples/pursuit_adversaries.py:make" in proc.stdout
    (r,) = _results(out)
    assert r["adversaries"] == "examples/pursuit_adversaries.py:make" and r["episodes"] == 2


@pytest.mark.slow
def test_sidestep_evader_script(tmp_path):
    out = tmp_path / "eval"
    proc = _run("sidestep_evader.py", "--episodes", "2", "--preset", "smoke",
                "--adversaries", "zero", "--out", str(out))  # fmt: skip
    assert "examples/sidestep_evader.py:make" in proc.stdout
    assert [r["evader"] for r in _results(out)] == ["scripted", "examples/sidestep_evader.py:make"]


def test_plugin_specs_by_path_and_by_module(smoke, monkeypatch):
    """Both forms the README shows: the file path, and the module name on PYTHONPATH."""
    monkeypatch.chdir(ROOT)
    resolve_adversaries("examples/pursuit_adversaries.py:make", smoke)
    resolve_evader("examples/sidestep_evader.py:make", smoke)
    monkeypatch.syspath_prepend(str(EXAMPLES))
    resolve_adversaries("pursuit_adversaries:make", smoke)
    resolve_evader("sidestep_evader:make", smoke)


def test_pursuit_closes_in(smoke, monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))
    policy = resolve_adversaries("pursuit_adversaries:make", smoke)
    evader = resolve_evader("scripted", smoke)

    @jax.jit
    def play(key):
        state, obs = stage2.reset(key, smoke)
        d0 = jnp.linalg.norm(state.adv_pos - state.evader_pos, axis=-1)

        def one(c, _):
            state, obs, carry, ev_carry = c
            adv, carry = policy.act(key, obs["adversary"], state, carry)
            ev, ev_carry = evader.act(key, obs["evader"], state, ev_carry)
            state, obs, *_ = stage2.step(key, state, {"evader": ev, "adversary": adv}, smoke)
            return (state, obs, carry, ev_carry), adv

        c = (state, obs, policy.init(key, state), evader.init(key, state))
        (state, *_), adv = jax.lax.scan(one, c, None, length=20)
        return d0, jnp.linalg.norm(state.adv_pos - state.evader_pos, axis=-1), adv

    d0, d1, adv = play(jax.random.key(0))
    assert adv.shape == (20, 2, 3) and bool(jnp.all(jnp.abs(adv) <= 1))
    assert bool(jnp.all(d1 < d0 - 2.0)), (d0, d1)


def test_sidestep_turns_away_from_a_body_ahead(smoke, monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))
    import sidestep_evader

    act = sidestep_evader.make(smoke)
    m = smoke.histogram_bins
    obs = np.zeros(smoke.evader_obs_dim, np.float32)
    obs[0] = 1.0  # the goal 40 m along +x, at rest
    clear = np.asarray(act(None, jnp.asarray(obs), None))
    np.testing.assert_allclose(clear, [1.0, 0.0, 0.0], atol=1e-6)
    dirs = sidestep_evader.bin_directions(m)
    ahead = int(np.argmax(dirs @ np.array([1.0, 0.0, 0.0])))
    obs[6 + ahead] = 0.8  # a body 2 m ahead
    dodge = np.asarray(act(None, jnp.asarray(obs), None))
    assert np.abs(dodge[1:]).max() > 0.5, dodge  # it steps sideways
    assert dodge @ dirs[ahead] < clear @ dirs[ahead] - 0.5, dodge  # away from the body


@pytest.mark.export
def test_sb3_sac_script(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("onnxruntime")
    out = tmp_path / "sac"
    proc = _run("sb3_sac_evader.py", "--steps", "300", "--episodes", "2",
                "--adversaries", "zero", "--out", str(out))  # fmt: skip
    model = out / "sac_evader.onnx"
    assert model.is_file() and json.loads((model.parent / "sac_evader.onnx.json").read_text()) == {
        "histogram_bins": 16,
        "squash": "none",
    }
    assert f"darl evaluate --evader {model} --preset quick" in proc.stdout
    (r,) = _results(out / "evaluate")
    assert r["evader"] == str(model) and r["episodes"] == 2 and r["evader_actions"] == "mean"


def test_sb3_example_matches_the_quick_world():
    """The example's env settings are the quick preset's Stage I world (same observation)."""
    sys.path.insert(0, str(EXAMPLES))
    try:
        import sb3_sac_evader
    finally:
        sys.path.remove(str(EXAMPLES))
    quick = load_config("quick")
    world = quick.stage1_env()
    for key, value in sb3_sac_evader.QUICK_ENV.items():
        assert getattr(world, key) == value, key
    assert world.evader_obs_dim == quick.stage2_test_env().evader_obs_dim == 262
