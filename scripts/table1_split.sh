#!/usr/bin/env bash
# One seed of the ten-seed Table 1's validation pass split over two streams, for the last seed
# when the other seeds are done (so that both cores work on it):
#
#   nohup setsid bash scripts/table1_split.sh 6 a > runs/t1/split_a.log 2>&1 &
#   nohup setsid bash scripts/table1_split.sh 6 b > runs/t1/split_b.log 2>&1 &
#
# Half a runs the seed's Stage I, then Stage II SA and MA; half b waits for that Stage I and
# runs Stage II DARL and NSA. Then each half waits for all four Stage II runs and runs every
# other one of the seed's remaining validation jobs (evaluations, cross-play). Each job runs
# in one half only, as `darl reproduce --job ID` with the records' frozen code, like
# scripts/table1_stream.sh (which must not be running on the same seed: nothing locks a job).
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
ids() {  # the seed's validation job ids of one group: train-a, train-b, rest-a or rest-b
  .venv/bin/python - "$S" "$1" <<'PY'
import sys

from darl.reproduce.jobs import eval_sizes, plan_jobs, validation_ids

s, group = sys.argv[1], sys.argv[2]
jobs = plan_jobs("quick", 10, (), None, eval_sizes("quick"), False)
ok = set(validation_ids(jobs))
mine = [j.id for j in jobs if j.id in ok and j.out.startswith(f"seed{s}/")]
train = {"train-a": [f"stage1/seed{s}", f"stage2/sa/seed{s}", f"stage2/ma/seed{s}"],
         "train-b": [f"stage2/darl/seed{s}", f"stage2/nsa/seed{s}"]}
if group in train:
    out = train[group]
else:
    rest = [j for j in mine if j not in train["train-a"] + train["train-b"]]
    out = rest[0::2] if group == "rest-a" else rest[1::2]
print(" ".join(f"--job {j}" for j in out))
PY
}
wait_for() { for d in "$@"; do until [ -e "$ROOT/seed$S/$d/done.json" ]; do sleep 20; done; done; }
attempt() {
  for i in 1 2 3; do
    # shellcheck disable=SC2086
    run $1 >> "$LOG/split_$HALF.jobs.log" 2>&1 && return 0
    echo "attempt $i failed $(date -u)"
  done
  return 1
}
echo "seed $S half $HALF: $(date -u)"
if [ "$HALF" = a ]; then
  attempt "$(ids train-a)" || exit 1
else
  wait_for stage1
  attempt "$(ids train-b)" || exit 1
fi
wait_for stage2_sa stage2_ma stage2_darl stage2_nsa
attempt "$(ids "rest-$HALF")" || exit 1
echo "seed $S half $HALF done: $(date -u)"
touch "$LOG/done.split$S$HALF"
