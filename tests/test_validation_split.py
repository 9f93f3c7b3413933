"""`darl reproduce --validation-only`: the plan splits into the test (evaluations against the
calibrated experts and their controller variants) and the validation suite (everything else),
and the validation jobs never depend on a test job, so they run without reading the test."""

from darl.cli import main
from darl.reproduce import jobs as rj


def test_the_plan_splits_into_validation_and_test():
    sizes = rj.eval_sizes("smoke", overrides=['eval.expert_controllers=["strong"]'])
    plan = rj.plan_jobs("smoke", 2, sizes=sizes)
    val = set(rj.validation_ids(plan))
    test = [j for j in plan if j.id not in val]
    assert {j.kind for j in test} == {"eval", "sensitivity"}
    assert all(j.kind == "eval" or j.inputs["adversaries"].startswith("experts,c=") for j in test)
    assert sum(j.kind == "eval" for j in test) == 2 * len(rj.METHODS)
    kinds = {j.kind for j in plan if j.id in val}
    assert kinds == {"stage1", "stage2", "crossplay", "sensitivity"}
    advs = {j.inputs["adversaries"] for j in plan if j.id in val and j.kind == "sensitivity"}
    assert "zero" in advs and all(a == "zero" or a.startswith("lqr-") for a in advs)
    by_id = {j.id: j for j in plan}
    for k in val:  # closed under dependencies
        assert all(d in val for d in by_id[k].deps), k


def test_validation_only_excludes_job(tmp_path, capsys):
    rc = main(
        [
            "reproduce",
            "--preset",
            "smoke",
            "--out",
            str(tmp_path),
            "--validation-only",
            "--job",
            "stage1/seed0",
        ]
    )
    assert rc == 2 and "exclude each other" in capsys.readouterr().err
