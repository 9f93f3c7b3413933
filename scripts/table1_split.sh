#!/usr/bin/env bash
# One seed of the ten-seed Table 1's validation pass split over two streams, for the last seed
# when the other seeds are done (so that both cores work on it):
#
#   nohup setsid bash scripts/table1_split.sh 6 a > runs/t1/split_a.log 2>&1 &
#   nohup setsid bash scripts/table1_split.sh 6 b > runs/t1/split_b.log 2>&1 &
#
# The seed's training jobs (Stage I, then the four Stage II runs) go to whichever half is free:
# each half takes the next one not done whose Stage I is done, claiming it with an atomic
# `mkdir` under $LOG/claims.seedS (a job that another process left half way resumes from its
# checkpoint). Then each half waits for all four Stage II runs and runs every other one of the
# seed's remaining validation jobs (evaluations, cross-play). Each job runs in one half only,
# as `darl reproduce --job ID` with the records' frozen code, like scripts/table1_stream.sh
# (which must not be running on the same seed: nothing else locks a job).
set -uo pipefail
cd "$(dirname "$0")/.."
S=$1 HALF=$2
CODE=${CODE:-e98efe4}
ROOT=${ROOT:-runs/t1/root}
WT=${WT:-/work/t1}
REC=$PWD/src/darl/data/records/quick
LOG=${LOG:-runs/t1}
mkdir -p "$LOG"
[ -d "$WT/src/darl" ] || git worktree add "$WT" "$CODE" || exit 1
export PYTHONPATH=$WT/src
run() { .venv/bin/darl reproduce --preset quick --seeds 10 --out "$ROOT" --records "$REC" "$@"; }
ids() {  # the seed's validation evaluations (not its training), every other one from half's
  .venv/bin/python - "$S" "$1" <<'PY'
import sys

from darl.reproduce.jobs import eval_sizes, plan_jobs, validation_ids

s, half = sys.argv[1], sys.argv[2]
jobs = plan_jobs("quick", 10, (), None, eval_sizes("quick"), False)
ok = set(validation_ids(jobs))
rest = [j.id for j in jobs if j.id in ok and j.out.startswith(f"seed{s}/") and j.kind not in ("stage1", "stage2")]
print(" ".join(f"--job {j}" for j in (rest[0::2] if half == "a" else rest[1::2])))
PY
}
done_() { [ -e "$ROOT/seed$S/$1/done.json" ]; }
attempt() {
  for i in 1 2 3; do
    # shellcheck disable=SC2086
    run $1 >> "$LOG/split_$HALF.jobs.log" 2>&1 && return 0
    echo "attempt $i failed $(date -u)"
  done
  return 1
}
CLAIMS=$LOG/claims.seed$S
mkdir -p "$CLAIMS"
echo "seed $S half $HALF: $(date -u)"
for pair in stage1:stage1/seed$S stage2_sa:stage2/sa/seed$S stage2_ma:stage2/ma/seed$S \
  stage2_darl:stage2/darl/seed$S stage2_nsa:stage2/nsa/seed$S; do
  dir=${pair%%:*} id=${pair#*:}
  done_ "$dir" && continue
  if [ "$dir" != stage1 ]; then until done_ stage1; do sleep 15; done; fi
  mkdir "$CLAIMS/$dir" 2>/dev/null || continue  # the other half has it
  echo "$id $(date -u)"
  attempt "--job $id" || exit 1
done
for d in stage2_sa stage2_ma stage2_darl stage2_nsa; do until done_ "$d"; do sleep 15; done; done
attempt "$(ids "$HALF")" || exit 1
echo "seed $S half $HALF done: $(date -u)"
touch "$LOG/done.split$S$HALF"
