#!/usr/bin/env bash
# The kept score's snapshots for seeds whose training ran on another machine (docs/notebook.md,
# "The test read stops: the records lack the kept score's snapshots"): trains the seeds'
# training jobs again into a side root (with its own records folder) with the records' frozen
# code, checks that every final actor is bit for bit the recorded one (the sha256 in the two
# record.json files), and only then copies the
# runs' snapshots into the Table 1 root. Stops at the first actor that differs.
#
#   nohup setsid bash scripts/table1_snapshots.sh 0 1 2 > runs/t1/snap_a.log 2>&1 &
#   nohup setsid bash scripts/table1_snapshots.sh 3 9 > runs/t1/snap_b.log 2>&1 &
set -uo pipefail
cd "$(dirname "$0")/.."
CODE=${CODE:-e98efe4}
ROOT=${ROOT:-runs/t1/root}
SIDE=${SIDE:-runs/t1/snap}
WT=${WT:-/work/t1}
REC=src/darl/data/records/quick
[ -d "$WT/src/darl" ] || git worktree add "$WT" "$CODE" || exit 1
export PYTHONPATH=$WT/src
for s in "$@"; do
  ids="--job stage1/seed$s"
  for m in sa ma darl nsa; do ids="$ids --job stage2/$m/seed$s"; done
  echo "seed $s: training again $(date -u)"
  # shellcheck disable=SC2086
  .venv/bin/darl reproduce --preset quick --seeds 10 --out "$SIDE" --records "$SIDE.records" \
    $ids || exit 1
  for job in stage1 stage2_sa stage2_ma stage2_darl stage2_nsa; do
    .venv/bin/python - "$REC/seed$s/$job/record.json" "$SIDE.records/seed$s/$job/record.json" <<'PY' || exit 1
import json, sys
from pathlib import Path

want, got = (json.loads(Path(p).read_text())["files"] for p in sys.argv[1:3])
for name in (n for n in want if n.endswith(".msgpack")):
    if got[name]["sha256"] != want[name]["sha256"]:
        sys.exit(f"{sys.argv[2]}: {name} is not the recorded one ({got[name]['sha256'][:12]})")
print(f"{sys.argv[2]}: every actor is the recorded one")
PY
    rm -rf "$ROOT/seed$s/$job/snapshots"
    cp -r "$SIDE/seed$s/$job/snapshots" "$ROOT/seed$s/$job/snapshots"
  done
  echo "seed $s: snapshots in place $(date -u)"
done
