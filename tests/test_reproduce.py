"""``darl reproduce`` end to end at smoke size (1 seed, tiny episode counts).

The module runs ONE full reproduction, in three passes over the same root:

1. with the NSA Stage II trainer made to fail: every other job finishes, NSA's dependents are
   skipped, the failure is reported (message + traceback file) and the exit status is 1;
2. again without the fault: only the failed job and its dependents run (Stage I and the other
   Stage II runs are not retrained), exit status 0, every report file;
3. again: nothing runs.

The tests of that reproduction (the ``passes`` fixture) and the killed-and-resumed Stage I job
are whole runs: they run in the ``slow`` CI step (docs/test-suite.md); the rest of the module
(planning, options, errors, the CLI) in the default suite.

Cost: dominated by XLA compilation (the smoke runs themselves take < 1 s each): about 40 s for
Stage I and 60-75 s per Stage II method on the shared 2-core CPU, ~6 min for the module.
"""

import dataclasses
import json
import re
import time

import pytest

from darl.reproduce import jobs as rj
from darl.reproduce import onejob
from darl.reproduce import runner as rp
from darl.train.logger import read_jsonl

EPISODES = dict(
    episodes=4, evade_episodes=2, crossplay_episodes=2, batch=4, expert_trackers=(1000.0,)
)


def _sizes():
    """The module's evaluation sizes (``EPISODES``) as the one ``EvalSizes`` of ``reproduce``."""
    return rj.eval_sizes("smoke", **EPISODES)


REPORT_FILES = (
    "report.md",
    "results.json",
    "table1.md",
    "fig4_training.png",
    "fig5_test_success.png",
    "outcomes.png",
    "stage2_learning.png",
    "crossplay.png",
    "trajectories/DARL/episode.png",
    "trajectories/DARL/episode.html",
    "trajectories/BE/episode.png",
)


class Calls:
    def __init__(self):
        self.stage1, self.stage2 = [], []


@pytest.fixture(scope="module")
def passes(tmp_path_factory):
    root = tmp_path_factory.mktemp("repro")
    mp = pytest.MonkeyPatch()
    real1, real2 = onejob.train_stage1, onejob.train_stage2
    calls = Calls()

    def s1(config, out, resume=False):
        calls.stage1.append(str(out))
        return real1(config, out, resume=resume)

    def s2_failing(config, out, evader_dir=None, resume=False):
        calls.stage2.append(config.stage2.method)
        if config.stage2.method == "nsa":
            raise RuntimeError("injected NSA failure")
        return real2(config, out, evader_dir=evader_dir, resume=resume)

    def s2(config, out, evader_dir=None, resume=False):
        calls.stage2.append(config.stage2.method)
        return real2(config, out, evader_dir=evader_dir, resume=resume)

    out = {"root": root, "calls": []}
    logs = []
    try:
        mp.setattr(onejob, "train_stage1", s1)
        mp.setattr(onejob, "train_stage2", s2_failing)
        t = time.perf_counter()
        out["first"] = rp.reproduce(root, "smoke", 1, log=logs.append, sizes=_sizes())
        out["first_s"] = time.perf_counter() - t
        out["first_md"] = (out["first"].report_dir / "report.md").read_text()
        out["first_status"] = json.loads((root / "status.json").read_text())
        out["calls"].append(calls)
        calls = Calls()
        mp.setattr(onejob, "train_stage2", s2)
        t = time.perf_counter()
        out["second"] = rp.reproduce(root, "smoke", 1, log=logs.append, sizes=_sizes())
        out["second_s"] = time.perf_counter() - t
        out["calls"].append(calls)
        calls = Calls()
        t = time.perf_counter()
        out["third"] = rp.reproduce(root, "smoke", 1, log=logs.append, sizes=_sizes())
        out["third_s"] = time.perf_counter() - t
        out["calls"].append(calls)
    finally:
        mp.undo()
    out["logs"] = logs
    return out


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_failure_keeps_other_results_and_is_reported(passes):
    first = passes["first"]
    st = first.status
    assert first.exit_code == 1
    assert st["stage2/nsa/seed0"]["state"] == "failed"
    assert "injected NSA failure" in st["stage2/nsa/seed0"]["error"]
    tb = passes["root"] / st["stage2/nsa/seed0"]["traceback"]
    assert "injected NSA failure" in tb.read_text() and "Traceback" in tb.read_text()
    dependents = (
        {
            "eval/NSA/seed0",
            "sensitivity/NSA-vs-zero/seed0",
            "sensitivity/NSA-vs-lqr-experts@0.5/seed0",
            "sensitivity/NSA-vs-lqr-experts,R=1000/seed0",
        }
        | {f"crossplay/{e}-vs-NSA/seed0" for e in rj.TRAINED_EVADERS}
        | {f"crossplay/NSA-vs-{a}/seed0" for a in rj.STAGE2_METHODS}
    )
    for j in dependents:
        assert st[j]["state"] == "skipped", j
        assert "stage2/nsa/seed0" in st[j]["reason"]
    others = set(st) - dependents - {"stage2/nsa/seed0"}
    assert others and all(st[j]["state"] == "ran" for j in others)
    text = rp.summary_text(st)
    assert "FAILED  stage2/nsa/seed0: RuntimeError: injected NSA failure" in text
    assert "logs/stage2__nsa__seed0.traceback.txt" in text
    # the report exists anyway and names the failure
    md = passes["first_md"]
    assert "stage2/nsa/seed0" in md and "injected NSA failure" in md
    saved = passes["first_status"]  # status.json as the first pass left it
    assert saved["stage2/nsa/seed0"]["state"] == "failed"
    assert saved["eval/NSA/seed0"]["state"] == "skipped"


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_rerun_runs_only_the_failed_job_and_dependents(passes):
    second = passes["second"]
    assert second.exit_code == 0, rp.summary_text(second.status)
    calls = passes["calls"][1]
    assert calls.stage1 == [] and calls.stage2 == ["nsa"]
    ran = {k for k, v in second.status.items() if v["state"] == "ran"}
    skipped_before = {k for k, v in passes["first"].status.items() if v["state"] != "ran"}
    assert ran == skipped_before
    assert all(v["state"] in ("done", "ran") for v in second.status.values())


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_log_counts_the_jobs_to_run(passes):
    """``[run ] ID (k of N to run)``: N = the jobs not yet done when the pass starts."""
    import re

    pairs = [
        tuple(int(x) for x in re.search(r"\((\d+) of (\d+) to run\)$", line).groups())
        for line in passes["logs"]
        if line.startswith("[run ]")
    ]
    passes_ = []
    for k, n in pairs:
        if k == 1:
            passes_.append([])
        passes_[-1].append((k, n))
    assert len(passes_) == 2  # the third pass runs nothing
    n_jobs = len(json.loads((passes["root"] / "plan.json").read_text())["jobs"])
    first, second = passes_
    assert [k for k, _ in first] == list(range(1, len(first) + 1))
    assert {n for _, n in first} == {n_jobs} and len(first) < n_jobs  # NSA's dependents skipped
    assert [k for k, _ in second] == list(range(1, len(second) + 1))
    assert {n for _, n in second} == {len(second)}  # every job left ran


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_third_run_is_fast_and_runs_nothing(passes):
    third = passes["third"]
    assert third.exit_code == 0
    assert passes["calls"][2].stage1 == [] and passes["calls"][2].stage2 == []
    assert {v["state"] for v in third.status.values()} == {"done"}
    assert passes["third_s"] < passes["first_s"] / 2


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_every_report_file(passes):
    rep = passes["second"].report_dir
    for f in REPORT_FILES:
        assert (rep / f).is_file() and (rep / f).stat().st_size > 0, f
    md = (rep / "report.md").read_text()
    assert "## The experts' controller c()" in md and "| 0.5 |" in md  # the docs/spec.md §5 table
    assert "with **sample** actions" in md
    for link in re.findall(r"\]\(([^)]+)\)", md):
        assert (rep / link).is_file(), link
    res = json.loads((rep / "results.json").read_text())
    assert list(res["methods"]) == list(rj.METHODS)
    for m, e in res["methods"].items():
        assert e["available"], m
        n = EPISODES["evade_episodes"] if m == "EVADE" else EPISODES["episodes"]
        assert e["episodes"] == n
        assert sum(e[o]["count"] for o in ("failure", "partial", "success")) == n
        assert sum(e["causes"].values()) == n and e["causes"]["goal"] == e["success"]["count"]
        assert 0.0 <= e["success"]["ci95"][0] <= e["success"]["rate"] <= e["success"]["ci95"][1]
        assert "paper" in e
    cp = res["crossplay"]
    assert cp["rows"] == list(rj.TRAINED_EVADERS)
    assert cp["columns"] == [
        "experts",
        "SA/0",
        "MA/0",
        "MA/1",
        "DARL/0",
        "DARL/1",
        "NSA/0",
        "NSA/1",
    ]
    assert all(v is not None for row in cp["success_rate"] for v in row)
    table = (rep / "table1.md").read_text()
    assert "Learned evaders act with **sample** actions" in table
    for m in rj.METHODS:
        assert f"| {m} |" in table
    assert "48.5" in table  # the paper's DARL success
    sens = res["sensitivity"]
    assert list(sens) == ["zero", "lqr-experts@0.5", "lqr-experts,R=1000"]
    for spec in sens:
        assert set(sens[spec]) == set(rj.METHODS)
        for m, e in sens[spec].items():
            n = EPISODES["evade_episodes"] if m == "EVADE" else EPISODES["episodes"]
            assert e["episodes"] == n
        r = json.loads((passes["root"] / f"seed0/sensitivity/{spec}/BE/result.json").read_text())
        assert r["adversaries"] == spec and r["name"] == f"BE vs {spec}"
    sens_md = (rep / "sensitivity.md").read_text()
    assert (
        "| DARL |" in sens_md
        and "lqr-experts,R=1000 success %" in sens_md
        and "zero success %" in sens_md
    )
    assert "Sensitivity to the experts' strength" in md


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_job_outputs_and_stage2_curves(passes):
    root = passes["root"]
    rows = read_jsonl(root / "seed0/stage2_darl/metrics.jsonl")
    assert any("eval/success_rate" in r for r in rows)
    steps = [r["step"] for r in rows]
    assert steps == sorted(set(steps))
    plan = json.loads((root / "plan.json").read_text())
    assert {j["kind"] for j in plan["jobs"]} == set(rj.KINDS)
    for j in plan["jobs"]:
        assert (root / j["out"] / "done.json").is_file()
        assert json.loads((root / j["out"] / "job.json").read_text())["id"] == j["id"]


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_other_inputs_in_same_root_are_refused(passes):
    """Refused before anything is written: the root keeps its plan and status."""
    files = {f: (passes["root"] / f).read_text() for f in ("plan.json", "status.json")}
    with pytest.raises(ValueError, match="made from other inputs"):
        rp.reproduce(
            passes["root"], "smoke", 1, sizes=rj.eval_sizes("smoke", 5), log=lambda s: None
        )
    assert {f: (passes["root"] / f).read_text() for f in files} == files


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_single_job_mode(passes):
    """``only`` (``darl reproduce --job ID``) runs just that job; status.json is left alone."""
    root = passes["root"]
    (root / "seed0/eval/BE/done.json").unlink()
    before = (root / "status.json").read_text()
    r = rp.reproduce(
        root, "smoke", 1, only=["eval/BE/seed0"], report=False, log=lambda s: None, sizes=_sizes()
    )
    assert r.exit_code == 0 and r.report_dir is None
    assert r.status["eval/BE/seed0"]["state"] == "ran"
    assert {v["state"] for k, v in r.status.items() if k != "eval/BE/seed0"} == {"done"}
    assert (root / "seed0/eval/BE/done.json").is_file()
    assert (root / "status.json").read_text() == before
    with pytest.raises(ValueError, match="unknown job id"):
        rp.reproduce(root, "smoke", 1, only=["eval/XX/seed0"], sizes=_sizes())


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_killed_training_job_resumes(tmp_path):
    """A Stage I job killed after 2 of 8 chunks resumes from its checkpoint."""
    from darl.runfmt.config import load_config
    from darl.train.stage1 import train_stage1

    jobs = rj.plan_jobs("smoke", 1, methods="BE", sizes=rj.eval_sizes("smoke", 4, batch=4))
    s1 = next(j for j in jobs if j.kind == "stage1")
    cfg = load_config(s1.inputs["preset"], s1.inputs["overrides"])
    train_stage1(cfg, tmp_path / s1.out, stop_after_chunks=2)
    status = rp.run_jobs(jobs, tmp_path, log=lambda s: None)
    assert {v["state"] for v in status.values()} == {"ran"}
    done = json.loads((tmp_path / s1.out / "done.json").read_text())
    assert done["summary"]["resumed"] is True
    assert done["summary"]["env_steps"] == cfg.stage1.total_steps
    steps = [r["step"] for r in read_jsonl(tmp_path / s1.out / "metrics.jsonl")]
    assert steps == sorted(set(steps))


def test_unknown_method_and_preset_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown method 'XYZ'.*EVADE, BE, SA, MA, DARL, NSA"):
        rp.reproduce(tmp_path, "smoke", methods="DARL,XYZ")
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        rp.reproduce(tmp_path, "huge")
    with pytest.raises(ValueError, match="seeds must be"):
        rj.plan_jobs("smoke", 0)
    assert not (tmp_path / "status.json").exists()


def test_cli(tmp_path, capsys):
    import argparse

    from darl import cli
    from darl.cli import reproduce as cli_reproduce

    parser = argparse.ArgumentParser(prog="darl")
    cli_reproduce.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        ["reproduce", "--preset", "smoke", "--seeds", "2", "--out", str(tmp_path), "--list"]
    )
    assert args.func(args) == 0
    jobs = json.loads(capsys.readouterr().out)
    # smoke: zero and one slower LQR-expert variant
    assert len(jobs) == 2 * (1 + 4 + 6 + 5 * 4 + 6 + 6)
    assert {j["inputs"]["seed"] for j in jobs} == {0, 1}
    by_id = {j["id"]: j for j in jobs}
    assert by_id["eval/DARL/seed1"]["deps"] == ["stage2/darl/seed1"]
    assert by_id["stage2/ma/seed0"]["deps"] == ["stage1/seed0"]
    assert by_id["eval/EVADE/seed0"]["deps"] == []
    rc = cli.main(["reproduce", "--preset", "smoke", "--out", str(tmp_path), "--methods", "FOO"])
    assert rc == 2
    assert "unknown method 'FOO'" in capsys.readouterr().err
    rc = cli.main(["reproduce", "--preset", "nope", "--out", str(tmp_path)])
    assert rc == 2
    assert "unknown preset" in capsys.readouterr().err


def test_editing_a_preset_file_makes_only_affected_jobs_stale(tmp_path):
    """``config_sha`` + ``upstream``: a Stage II edit leaves Stage I (and its BE/EVADE
    evaluations) valid; a Stage I edit changes every job that depends on it."""
    from darl.runfmt.config import preset_path

    src = preset_path("smoke").read_text()
    preset = tmp_path / "mine.toml"
    preset.write_text(src)

    def plan():
        sizes = rj.eval_sizes("smoke")  # fixed sizes: only the config edits below matter
        return {j.id: j.inputs_sha for j in rj.plan_jobs(str(preset), 1, sizes=sizes)}

    base = plan()
    assert plan() == base  # deterministic
    preset.write_text(src.replace("[stage2]", "[stage2]\nkl_alpha = 50.0", 1))
    edited = plan()
    same = {k for k in base if base[k] == edited[k]}
    assert same == {
        "stage1/seed0",
        "eval/EVADE/seed0",
        "eval/BE/seed0",
        "sensitivity/EVADE-vs-zero/seed0",
        "sensitivity/BE-vs-zero/seed0",
        "sensitivity/EVADE-vs-lqr-experts@0.5/seed0",
        "sensitivity/BE-vs-lqr-experts@0.5/seed0",
    }
    preset.write_text(src.replace("o_max = 2", "o_max = 3", 1))
    edited = plan()
    assert {k for k in base if base[k] == edited[k]} == {
        "eval/EVADE/seed0",
        "sensitivity/EVADE-vs-zero/seed0",
        "sensitivity/EVADE-vs-lqr-experts@0.5/seed0",
    }


def test_fields_at_hash_neutral_defaults_leave_config_sha_unchanged():
    """``sac.matmul_dtype`` was added after reproductions were run: at "float32" (the older
    code's computation) it is not hashed, so finished jobs stay valid; bfloat16 is a change."""
    import hashlib
    import json

    from darl.runfmt.config import load_config

    base = load_config("smoke")
    d = base.to_dict()
    d.pop("preset")
    for section in ("sac", "adversary_sac"):
        assert d[section].pop("matmul_dtype") == "float32"
    for (section, key), neutral in rj.HASH_NEUTRAL_DEFAULTS.items():
        if (section, key) in rj.CHANGED_DEFAULTS:  # hashed at its default: stale on purpose
            assert d[section][key] != neutral, (section, key)
        elif key != "matmul_dtype":  # every other neutral field: the preset's default, unhashed
            assert d[section].pop(key) == neutral, (section, key)
    for section in ("controller", "controller_sac", "eval"):  # added later; not read by Stage II
        d.pop(section)
    older = hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()
    assert rj.config_sha(base, "stage2") == older
    assert rj.config_sha(load_config("smoke", ['sac.matmul_dtype="float32"']), "stage2") == older
    b16 = load_config("smoke", ['sac.matmul_dtype="bfloat16"'])
    assert rj.config_sha(b16, "stage1") != rj.config_sha(base, "stage1")
    b16 = load_config("smoke", ['adversary_sac.matmul_dtype="bfloat16"'])
    assert rj.config_sha(b16, "stage2") != older
    assert rj.config_sha(b16, "stage1") == rj.config_sha(base, "stage1")


def test_expert_speeds_option(capsys):
    from darl import cli

    assert rj.eval_sizes("quick").expert_speeds == (0.6, 0.3)
    assert rj.eval_sizes("quick", expert_speeds=()).expert_speeds == ()
    assert rj.eval_sizes("smoke", expert_speeds=[0.25, 0.25, 1]).expert_speeds == (0.25, 1.0)
    for bad in (0.0, 1.5, "x", True):
        with pytest.raises(ValueError, match=r"expert_speeds must be numbers in \(0, 1\]"):
            rj.eval_sizes("smoke", expert_speeds=[bad])
    jobs = rj.plan_jobs("smoke", 1, methods="BE", sizes=rj.eval_sizes("smoke", expert_speeds=()))
    assert {j.kind for j in jobs} == {"stage1", "eval", "sensitivity"}  # zero only
    assert [j.inputs["adversaries"] for j in jobs if j.kind == "sensitivity"] == ["zero"]
    rc = cli.main(
        [
            "reproduce",
            "--preset",
            "smoke",
            "--out",
            "x",
            "--list",
            "--expert-speeds",
            "0.7,0.2",
            "--methods",
            "EVADE",
        ]
    )
    assert rc == 0
    ids = [j["id"] for j in json.loads(capsys.readouterr().out)]
    assert ids == [
        "eval/EVADE/seed0",
        "sensitivity/EVADE-vs-zero/seed0",
        "sensitivity/EVADE-vs-lqr-experts@0.7/seed0",
        "sensitivity/EVADE-vs-lqr-experts@0.2/seed0",
    ]
    with pytest.raises(SystemExit):
        cli.main(["reproduce", "--preset", "smoke", "--out", "x", "--expert-speeds", "0.5,2"])
    assert "--expert-speeds takes cruise fractions in (0, 1]" in capsys.readouterr().err


def test_expert_controllers_option():
    """``[eval] expert_controllers``: sensitivity jobs against the experts driven by another
    shipped controller (``experts,c=strong``), named in the job inputs and its result."""
    assert rj.eval_sizes("quick").expert_controllers == ("strong",)
    assert rj.eval_sizes("paper").expert_controllers == ("strong",)
    assert rj.eval_sizes("smoke").expert_controllers == ()
    for bad in ('["calibrated"]', '["weak"]', '"strong"'):
        with pytest.raises(ValueError, match=r"eval\.expert_controllers must be a list"):
            rj.eval_sizes("smoke", overrides=[f"eval.expert_controllers={bad}"])
    sizes = rj.eval_sizes("smoke", overrides=['eval.expert_controllers=["strong"]'])
    jobs = rj.plan_jobs("smoke", 1, methods="BE", sizes=sizes)
    (job,) = [j for j in jobs if j.id == "sensitivity/BE-vs-experts,c=strong/seed0"]
    assert job.inputs["adversaries"] == "experts,c=strong"
    assert job.out == "seed0/sensitivity/experts,c=strong/BE"
    # a named controller stays a name (not a path) in the evaluation sizes
    assert rj.eval_sizes("smoke", controller="strong").controller == "strong"


def test_expert_trackers_option(capsys):
    """``expert_trackers`` / ``--expert-trackers``: sensitivity jobs against ``lqr-experts,R=W``."""
    from darl import cli

    assert rj.eval_sizes("quick").expert_trackers == (1000.0,)
    assert rj.eval_sizes("paper").expert_trackers == (1000.0,)
    assert rj.eval_sizes("smoke").expert_trackers == ()
    assert rj.eval_sizes("smoke", expert_trackers=[10, 10, 3e3]).expert_trackers == (10.0, 3e3)
    for bad in (0.0, -1.0, float("inf"), "x", True):
        with pytest.raises(ValueError, match=r"expert_trackers must be numbers finite and > 0"):
            rj.eval_sizes("smoke", expert_trackers=[bad])
    sizes = rj.eval_sizes("smoke", expert_speeds=(), expert_trackers=(1000.0,))
    jobs = rj.plan_jobs("smoke", 1, methods="BE", sizes=sizes)
    sens = [j for j in jobs if j.kind == "sensitivity"]
    assert [j.id for j in sens] == [
        "sensitivity/BE-vs-zero/seed0",
        "sensitivity/BE-vs-lqr-experts,R=1000/seed0",
    ]
    assert sens[1].to_dict()["inputs"]["adversaries"] == "lqr-experts,R=1000"
    argv = ["reproduce", "--preset", "quick", "--out", "x", "--list", "--methods", "EVADE"]
    assert cli.main(argv + ["--expert-speeds", "none", "--expert-trackers", "300,3000"]) == 0
    ids = [j["id"] for j in json.loads(capsys.readouterr().out)]
    assert ids == [
        "eval/EVADE/seed0",
        "sensitivity/EVADE-vs-zero/seed0",
        "sensitivity/EVADE-vs-lqr-experts,R=300/seed0",
        "sensitivity/EVADE-vs-lqr-experts,R=3000/seed0",
        "sensitivity/EVADE-vs-experts,c=strong/seed0",
    ]
    assert cli.main(argv + ["--expert-trackers", "none"]) == 0
    ids = [j["id"] for j in json.loads(capsys.readouterr().out)]
    assert ids == [
        "eval/EVADE/seed0",
        "sensitivity/EVADE-vs-zero/seed0",
        "sensitivity/EVADE-vs-lqr-experts@0.6/seed0",
        "sensitivity/EVADE-vs-lqr-experts@0.3/seed0",
        "sensitivity/EVADE-vs-experts,c=strong/seed0",
    ]
    with pytest.raises(SystemExit):
        cli.main(["reproduce", "--preset", "smoke", "--out", "x", "--expert-trackers", "10,0"])
    assert "--expert-trackers takes LQR thrust weights > 0" in capsys.readouterr().err


def test_job_states_read_the_done_markers(tmp_path):
    """``job_states``: a job with a matching ``done.json`` is done (``ran`` kept), one whose
    marker holds other inputs or that has none is "not run" unless the status says it failed,
    whatever a stale ``status.json`` claims; so ``darl report`` counts jobs finished by
    ``darl reproduce --job ID`` (which writes no status)."""
    from darl.reproduce.jobdirs import job_states, write_done

    a, b, c, d = (rj.Job(f"eval/{k}", "evaluate", f"x/{k}", (), {"k": k}) for k in "abcd")
    for job in (a, b):
        (tmp_path / job.out).mkdir(parents=True)
        write_done(job, tmp_path / job.out, 1.0, {})
    stale = rj.Job(c.id, c.kind, c.out, (), {"k": "other"})
    (tmp_path / c.out).mkdir(parents=True)
    write_done(stale, tmp_path / c.out, 1.0, {})
    plan = {"jobs": [j.to_dict() for j in (a, b, c, d)]}
    status = {b.id: {"state": "ran"}, c.id: {"state": "done"}, d.id: {"state": "failed"}}
    states = job_states(tmp_path, plan, status)
    assert states == {
        a.id: {"state": "done"},
        b.id: {"state": "ran"},
        c.id: {"state": "not run"},
        d.id: {"state": "failed"},
    }
    assert job_states(tmp_path, plan)[d.id] == {"state": "not run"}


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_report_command_rewrites_the_report(passes, tmp_path, capsys):
    """``darl report ROOT --out DIR`` writes the same report from the finished jobs, running
    nothing; a root without a plan is a usage error."""
    from darl import cli

    out = tmp_path / "rep"
    assert cli.main(["report", str(passes["root"]), "--out", str(out)]) == 0
    msg = capsys.readouterr().out
    n = len(json.loads((passes["root"] / "plan.json").read_text())["jobs"])
    assert f"({n} of {n} jobs done)" in msg
    for f in REPORT_FILES + ("seeds.md",):
        assert (out / f).is_file(), f
    ours = json.loads((out / "results.json").read_text())
    theirs = json.loads((passes["second"].report_dir / "results.json").read_text())
    assert ours["methods"] == theirs["methods"] and ours["crossplay"] == theirs["crossplay"]
    assert cli.main(["report", str(tmp_path / "nothing")]) == 2
    assert "plan.json not found" in capsys.readouterr().err


def test_evader_actions_and_controller_are_job_inputs(capsys, tmp_path):
    """``--evader-actions`` (default sample, the paper's test) and ``--controller`` reach every
    evaluation job's inputs, with the controller's sha256; a bad value fails before planning."""
    import shutil

    from darl import cli
    from darl.agents.controller import shipped_controller, shipped_controller_dir

    argv = ["reproduce", "--preset", "smoke", "--out", "x", "--list", "--methods", "BE"]
    assert cli.main(argv) == 0
    evals = [j for j in json.loads(capsys.readouterr().out) if j["kind"] != "stage1"]
    assert {j["inputs"]["evader_actions"] for j in evals} == {"sample"}
    assert {j["inputs"]["controller"] for j in evals} == {None}
    assert {j["inputs"]["controller_sha256"] for j in evals} == {shipped_controller().sha256}
    d = tmp_path / "ctl"
    shutil.copytree(shipped_controller_dir(), d)
    assert cli.main(argv + ["--evader-actions", "mean", "--controller", str(d)]) == 0
    evals = [j for j in json.loads(capsys.readouterr().out) if j["kind"] != "stage1"]
    assert {j["inputs"]["evader_actions"] for j in evals} == {"mean"}
    assert {j["inputs"]["controller"] for j in evals} == {str(d.resolve())}
    with pytest.raises(SystemExit):
        cli.main(argv + ["--evader-actions", "greedy"])
    assert "invalid choice: 'greedy'" in capsys.readouterr().err
    assert cli.main(argv + ["--controller", str(tmp_path / "none")]) == 2
    assert f"--controller {tmp_path / 'none'}: no such directory" in capsys.readouterr().err


def test_preset_file_gets_its_own_eval_sizes(tmp_path):
    """A preset given as a TOML path gets the sizes of its own ``[eval]`` section; one
    without the section gets the defaults (the quick sizes, as before the section existed)."""
    from darl.runfmt.config import preset_path

    src = preset_path("smoke").read_text()
    mine = tmp_path / "mine.toml"
    mine.write_text(src.replace("episodes = 8 ", "episodes = 6 ", 1))
    sizes = rj.eval_sizes(mine)
    assert (sizes.episodes, sizes.evade_episodes, sizes.crossplay_episodes) == (6, 4, 4)
    assert (sizes.batch, sizes.expert_speeds, sizes.expert_trackers) == (8, (0.5,), ())
    assert rj.eval_sizes(mine, 3).evade_episodes == 3  # --episodes alone caps the others
    assert rj.eval_sizes(mine, batch=2).episodes == 6
    evals = [j for j in rj.plan_jobs(str(mine), 1, methods="BE") if j.kind != "stage1"]
    assert {j.inputs["episodes"] for j in evals} == {6}
    bare = tmp_path / "bare.toml"
    bare.write_text(src[: src.index("[eval]")])
    quick = rj.eval_sizes("quick")  # but for the kept score, which needs the run's snapshots
    assert rj.eval_sizes(bare) == dataclasses.replace(quick, steady_window=0)
    assert rj.eval_sizes("smoke", overrides=["eval.episodes=5"]).episodes == 5
    with pytest.raises(ValueError, match=r"eval\.batch must be an integer in \[1, inf\]"):
        rj.eval_sizes(bare, overrides=["eval.batch=0"])
    with pytest.raises(ValueError, match=r"eval\.episodes must be an integer in \[1, inf\]"):
        rj.eval_sizes("smoke", episodes=0)


def test_eval_section_leaves_training_jobs_done(tmp_path):
    """``[eval]`` is never part of ``config_sha``: editing the section (in the file or with
    ``--set eval.*``) changes the evaluation jobs' episode counts, not the training jobs."""
    from darl.runfmt.config import load_config, preset_path

    base = load_config("smoke")
    other = load_config("smoke", ["eval.episodes=3", "eval.expert_speeds=[]"])
    assert other.eval != base.eval
    for kind in rj.KINDS:
        assert rj.config_sha(other, kind) == rj.config_sha(base, kind), kind
    src = preset_path("smoke").read_text()
    mine = tmp_path / "mine.toml"
    mine.write_text(src)
    before = {j.id: j.inputs_sha for j in rj.plan_jobs(str(mine), 1)}
    mine.write_text(src.replace("episodes = 8 ", "episodes = 6 ", 1))
    after = {j.id: j.inputs_sha for j in rj.plan_jobs(str(mine), 1)}
    same = {k for k in before if before[k] == after.get(k)}
    assert {k for k in before if k.startswith("stage")} <= same
    assert "eval/DARL/seed0" not in same and "eval/EVADE/seed0" in same  # EVADE: 4 episodes
    # --set eval.* sizes the evaluations but is no job input (training jobs stay done)
    plain = {j.id: j for j in rj.plan_jobs("smoke", 1)}
    setted = {j.id: j for j in rj.plan_jobs("smoke", 1, ["eval.episodes=6"])}
    for k in ("stage1/seed0", "stage2/darl/seed0"):
        assert setted[k].inputs_sha == plain[k].inputs_sha
    assert setted["eval/DARL/seed0"].inputs["episodes"] == 6
    assert all("eval." not in o for j in setted.values() for o in j.inputs["overrides"])


def test_sizes_are_built_once(tmp_path):
    """``reproduce`` takes the evaluation sizes as one ``EvalSizes`` (``sizes=``, built by
    ``eval_sizes``), never as loose counts; a loose count is refused before anything is
    written."""
    import inspect

    params = inspect.signature(rp.reproduce).parameters
    assert "sizes" in params
    loose = {"episodes", "evade_episodes", "crossplay_episodes", "batch", "expert_speeds"}
    loose |= {"expert_trackers", "evader_actions", "controller"}
    assert not loose & set(params)
    with pytest.raises(TypeError, match="episodes"):
        rp.reproduce(tmp_path, "smoke", sizes=rj.eval_sizes("smoke", 4), episodes=4)
    assert not any(tmp_path.iterdir())


def test_cli_help_quotes_the_presets_eval_sections(capsys):
    """The defaults in ``darl reproduce --help`` are read from the presets' ``[eval]``."""
    from darl import cli
    from darl.cli import reproduce as cli_reproduce
    from darl.runfmt.sections import preset_eval

    smoke, quick, paper = (preset_eval(p) for p in ("smoke", "quick", "paper"))
    assert preset_eval("paper-nstep") == paper  # the variant keeps its base's [eval]
    assert cli_reproduce.preset_defaults("episodes") == (
        f"smoke {smoke.episodes}, quick/paper/paper-nstep {quick.episodes}"
    )
    assert cli_reproduce.preset_defaults("crossplay_episodes") == (
        f"smoke {smoke.crossplay_episodes}, quick {quick.crossplay_episodes}, "
        f"paper/paper-nstep {paper.crossplay_episodes}"
    )
    assert cli_reproduce.preset_defaults("expert_trackers") == (
        "smoke none, quick/paper/paper-nstep 1000"
    )
    with pytest.raises(SystemExit):
        cli.main(["reproduce", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for key in cli_reproduce.SIZE_OPTIONS[:-1]:
        assert f"[eval] {key}: {cli_reproduce.preset_defaults(key)}" in text, key
    assert "smoke 8, quick/paper/paper-nstep 1000" in text


def test_stage2_options_added_later_are_hash_neutral():
    """Every Stage II field added after the first reproductions is listed in
    HASH_NEUTRAL_DEFAULTS (at the value that runs the older code); otherwise adding it would
    turn every finished root's Stage II jobs stale."""
    import dataclasses

    from darl.runfmt.config import Stage2Config

    first = {"method", "n_policies", "total_steps", "t_update", "kl_alpha", "kl_c"}
    first |= {"kl_t_start", "kl_t_stop"}
    names = {f.name for f in dataclasses.fields(Stage2Config)}
    neutral = {key for section, key in rj.HASH_NEUTRAL_DEFAULTS if section == "stage2"}
    assert names - first == neutral
    for key in neutral:
        value = rj.HASH_NEUTRAL_DEFAULTS[("stage2", key)]
        if ("stage2", key) in rj.CHANGED_DEFAULTS:  # a changed default: stale on purpose
            assert getattr(Stage2Config(), key) != value, key
        else:
            assert getattr(Stage2Config(), key) == value, key
