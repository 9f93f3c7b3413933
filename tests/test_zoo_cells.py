"""The shipped Table 1 evaders reproduce their cells: ``darl evaluate --evader
zoo:quick/METHOD/seed0`` on a cell's episodes (its job's adversary set, episode count, episode
seed and batch) ends every episode as the reproduction's own evaluation did, count for count
(darl.evaluate.zoo; the records in src/darl/data/records/quick/).

Seed 0 of every learned method, against the test experts where its record is shipped, and
against ``zero`` (a validation set) always. Slow (an evaluation of 1000 episodes each, about
half a minute on the 2-core CPU): the dedicated CI step."""

import json

import pytest

from darl import cli
from darl.evaluate import zoo

RECORDS = zoo.root() / "quick" / "seed0"
METHODS = ("BE", "SA", "MA", "DARL", "NSA")


def _cells():
    """(method, record directory) of every seed-0 evaluation record to replay."""
    out = []
    for m in METHODS:
        for d in (RECORDS / "eval" / m, RECORDS / "sensitivity" / "zero" / m):
            if (d / "record.json").is_file():
                out.append(pytest.param(m, d, id=f"{m}-{d.parent.name}"))
    return out


pytestmark = pytest.mark.slow  # a whole training or bench run's evaluations: the slow CI step


@pytest.mark.skipif(not RECORDS.is_dir(), reason="no quick seed-0 records shipped")
@pytest.mark.parametrize(("method", "record"), _cells())
def test_a_zoo_evader_reproduces_its_cell(method, record, tmp_path, capsys):
    job = json.loads((record / "job.json").read_text())["inputs"]
    want = json.loads((record / "result.json").read_text())
    argv = ["evaluate", "--evader", f"zoo:quick/{method}/seed0"]
    argv += ["--adversaries", job["adversaries"], "--episodes", str(job["episodes"])]
    argv += ["--seed", str(job["eval_seed"]), "--batch", str(job["batch"])]
    argv += ["--evader-actions", job["evader_actions"], "--out", str(tmp_path)]
    assert cli.main(argv) == 0
    capsys.readouterr()
    (got,) = json.loads((tmp_path / "evaluation.json").read_text())
    assert got["episodes"] == want["episodes"] and got["seed"] == want["seed"]
    assert got["causes"] == want["causes"]
    for k in ("success", "partial", "failure"):
        assert got[k]["count"] == want[k]["count"], k
    assert got["mean_length"] == pytest.approx(want["mean_length"], rel=1e-6)
