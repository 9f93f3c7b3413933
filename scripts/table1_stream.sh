#!/usr/bin/env bash
# The validation pass of the ten-seed Table 1 (docs/notebook.md, "Table 1 over ten seeds"), as
# a resumable background stream with the frozen code of the records:
#
#   nohup setsid bash scripts/table1_stream.sh > runs/t1/stream.log 2>&1 &        # every seed
#   nohup setsid bash scripts/table1_stream.sh 9 8 > runs/t1/stream2.log 2>&1 &    # seeds 9, 8
#
# Without seeds it runs the whole validation pass (`darl reproduce --validation-only`, seed by
# seed from the lowest one not done), up to three attempts. With seeds it runs just their
# validation jobs (`--job ID` each), one seed after the other, so that a second stream can work
# down from the top while the first works up; it never starts a seed whose Stage I another
# stream has begun. Jobs restored from or written to the records folder count as done. Commit
# finished records with `git add src/darl/data/records/quick && git commit` (whole records only:
# a job's folder is complete when it holds record.json). Then scripts/finish_table1.sh.
set -uo pipefail
cd "$(dirname "$0")/.."
CODE=${CODE:-e98efe4}
ROOT=${ROOT:-runs/t1/root}
WT=${WT:-/work/t1}
REC=$PWD/src/darl/data/records/quick
LOG=${LOG:-runs/t1}
mkdir -p "$LOG"
[ -d "$WT/src/darl" ] || git worktree add "$WT" "$CODE" || exit 1
export PYTHONPATH=$WT/src
run() { .venv/bin/darl reproduce --preset quick --seeds 10 --out "$ROOT" --records "$REC" "$@"; }

if [ $# -eq 0 ]; then
  for i in 1 2 3; do
    run --validation-only --no-report >> "$LOG/val.log" 2>&1 && { touch "$LOG/done.val"; exit 0; }
    echo "attempt $i failed $(date -u)" >> "$LOG/val.log"
  done
  exit 1
fi
for s in "$@"; do
  if [ -e "$ROOT/seed$s/stage1/job.json" ] && [ ! -e "$LOG/stream2.seed$s" ]; then
    echo "seed $s begun by another stream: stop"; exit 0
  fi
  touch "$LOG/stream2.seed$s"
  ids=$(.venv/bin/python - "$s" <<'PY'
import sys

from darl.reproduce.jobs import eval_sizes, plan_jobs, validation_ids

s = sys.argv[1]
jobs = plan_jobs("quick", 10, (), None, eval_sizes("quick"), False)
ok = set(validation_ids(jobs))
print(" ".join(f"--job {j.id}" for j in jobs if j.id in ok and j.out.startswith(f"seed{s}/")))
PY
)
  echo "seed $s: $(($(echo "$ids" | wc -w) / 2)) validation jobs, $(date -u)"
  for i in 1 2 3; do
    # shellcheck disable=SC2086
    run $ids >> "$LOG/val2.log" 2>&1 && { touch "$LOG/done2.seed$s"; break; }
    echo "attempt $i failed $(date -u)" >> "$LOG/val2.log"
  done
done
