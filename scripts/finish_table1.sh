#!/usr/bin/env bash
# Table 1 over training seeds 0-9 at `quick` (pre-registered in docs/notebook.md, "Table 1 over
# ten seeds"): the steps after every validation job is in. Run from the checkout's root, once:
#
#   bash scripts/finish_table1.sh            # ROOT=runs/t1/root CODE=e98efe4 by default
#
# 1. the validation pass again with the frozen code of the records (it must find nothing left
#    to run; it stops here if a job is missing), and every run's kept-score snapshots there
#    (a seed trained on another machine: scripts/table1_snapshots.sh first);
# 2. the second pass: the test (the calibrated experts and experts,c=strong), its 120 jobs in
#    two streams at once, then the whole pass, which writes the report: read once;
# 3. the sensed-reactive rule on seed 0's test episodes in the same world, into results.json
#    rule_evaders["12 s world"] (its Table 1 row);
# 4. the 15 s world's Table 1 kept under table1_15s_world, table1_paper_learner marked as that
#    world's (the pages show it beside a table of its world only), then `darl report ROOT
#    --pages`: results.json table1 and
#    the README's and results page's generated blocks, with the jobs' code and machine for the
#    results page's Setup (MACHINE overrides the default words);
# 5. the zoo: evaders replaying their seed-0 cells (tests/test_zoo_cells.py).
# The pages' hand-written lines (the README's results box, results.md's box) are
# left to edit by hand; the script says so at the end.
set -euo pipefail
cd "$(dirname "$0")/.."
CODE=${CODE:-e98efe4}
ROOT=${ROOT:-runs/t1/root}
WT=${WT:-/work/t1}
REC=src/darl/data/records/quick
PY=.venv/bin/python
[ -d "$WT/src/darl" ] || git worktree add "$WT" "$CODE"
[ "$(git -C "$WT" rev-parse --short=7 HEAD)" = "${CODE:0:7}" ] || { echo "$WT is not at $CODE"; exit 1; }
old() { PYTHONPATH="$WT/src" .venv/bin/darl "$@"; }

echo "== 1. validation pass (nothing may be left to run) =="
old reproduce --preset quick --seeds 10 --out "$ROOT" --records "$REC" --validation-only --no-report \
  | tee "$ROOT/finish_validation.log"
if grep -q "^\[run " "$ROOT/finish_validation.log"; then
  echo "validation jobs were still missing and have run now: rerun this script"; exit 1
fi

# the kept score plays each run's last 5 snapshots, which no record holds: a seed trained on
# another machine needs them again first (scripts/table1_snapshots.sh)
declare -A RUN=([BE]=stage1 [SA]=stage2_sa [MA]=stage2_ma [DARL]=stage2_darl [NSA]=stage2_nsa)
missing=$(for d in "$ROOT"/seed*; do s=${d##*/}; for m in BE SA MA DARL NSA; do
  [ -e "$REC/$s/eval/$m/record.json" ] && continue  # its test is recorded
  [ "$(ls "$d/${RUN[$m]}/snapshots" 2>/dev/null | wc -l)" -ge 5 ] || echo "$s/${RUN[$m]}"
done; done)
if [ -n "$missing" ]; then
  echo "no snapshots for the kept score in:" $missing
  echo "run scripts/table1_snapshots.sh for those seeds first"; exit 1
fi

echo "== 2. the test, read once =="
# the test jobs in two streams at once (every other one each; both cores), then the whole pass,
# which finds them done and writes the report: the test's numbers are first read there
test_ids() {
  PYTHONPATH="$WT/src" $PY - "$1" <<'PY'
import sys

from darl.reproduce.jobs import eval_sizes, plan_jobs, validation_ids

jobs = plan_jobs("quick", 10, (), None, eval_sizes("quick"), False)
ok = set(validation_ids(jobs))
test = [j.id for j in jobs if j.id not in ok]
print(" ".join(f"--job {j}" for j in test[int(sys.argv[1])::2]))
PY
}
# shellcheck disable=SC2046
old reproduce --preset quick --seeds 10 --out "$ROOT" --records "$REC" $(test_ids 0) \
  > "$ROOT/finish_test_a.log" 2>&1 &
# shellcheck disable=SC2046
old reproduce --preset quick --seeds 10 --out "$ROOT" --records "$REC" $(test_ids 1) \
  > "$ROOT/finish_test_b.log" 2>&1 &
wait
old reproduce --preset quick --seeds 10 --out "$ROOT" --records "$REC" | tee "$ROOT/finish_test.log"

echo "== 3. the sensed-reactive rule in the same world =="
.venv/bin/darl evaluate --preset quick --evader sensed-reactive --adversaries experts \
  --adversaries zero --adversaries "lqr-experts,R=1000" --adversaries "experts,c=strong" \
  --episodes 1000 --seed 10000 --out "$ROOT/../rule"
$PY - "$ROOT/../rule/evaluation.json" <<'PY'
import json, sys
rows = json.load(open(sys.argv[1]))
rate = {r["adversaries"]: round(100 * r["success"]["rate"], 1) for r in rows}
p = "docs/data/results.json"
d = json.load(open(p))
d.setdefault("rule_evaders", {})["12 s world"] = {
    "source": "scripts/finish_table1.sh: darl evaluate --preset quick --evader sensed-reactive "
    "(1000 episodes, episode seed 10000: training seed 0's test starts)",
    "sensed-reactive": {
        "experts": rate["experts"],
        "zero": rate["zero"],
        "lqr_experts_R1000": rate["lqr-experts,R=1000"],
        "experts_strong": rate["experts,c=strong"],
    },
}
if d.get("table1", {}).get("world", "15 s world") == "15 s world":
    d["table1_15s_world"] = d.pop("table1")
    rec = d["setup"]["recorded_at_commits"]
    rec["table1_15s_world"] = rec.pop("table1")
d.get("table1_paper_learner", {}).setdefault("world", "15 s world")  # shown beside its own
open(p, "w").write(json.dumps(d, indent=1, ensure_ascii=False) + "\n")
print(rate)
PY

echo "== 4. the pages =="
.venv/bin/darl report "$ROOT" --pages \
  --command "darl reproduce --preset quick --seeds 10 --out OUT --records $REC"

# the code and machine of the jobs (a root holds neither; the records hold the commit)
MACHINE=${MACHINE:-2-core AMD EPYC CPUs without GPU, 23 GB (machines of one kind; see the notebook for which seed ran where)}
$PY - "$CODE" "$MACHINE" <<'PY'
import json, sys
p = "docs/data/results.json"
d = json.load(open(p))
d["table1"]["code"] = f"`{sys.argv[1]}` (the commit in every job's record.json)"
d["table1"]["machine"] = sys.argv[2]
open(p, "w").write(json.dumps(d, indent=1, ensure_ascii=False) + "\n")
PY
$PY -m darl.reproduce.pages

echo "== 5. the zoo's seed-0 cells =="
$PY -m pytest -q -n 2 -m slow tests/test_zoo_cells.py

echo "done. By hand: the README's results box and the explanation under its Table 1,"
echo "docs/results.md's box and the Table 1 command; then the default suite."
