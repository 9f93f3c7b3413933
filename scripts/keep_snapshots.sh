#!/usr/bin/env bash
# Keeps in git the last 5 actor snapshots (the kept score's, `eval.steady_window`) of the Table 1
# training runs whose learned test evaluation has no record yet, so that the test can be read on
# another machine without training them again (docs/notebook.md, "The test read stops").
#   bash scripts/keep_snapshots.sh            # into snapshots/quick/seedS/JOB/snapshots/STEP
# Back into a root: cp -r snapshots/quick/seedS/JOB/snapshots runs/t1/root/seedS/JOB/
set -uo pipefail
cd "$(dirname "$0")/.."
ROOT=${ROOT:-runs/t1/root}
REC=src/darl/data/records/quick
OUT=snapshots/quick
declare -A JOB=([BE]=stage1 [SA]=stage2_sa [MA]=stage2_ma [DARL]=stage2_darl [NSA]=stage2_nsa)
for d in "$ROOT"/seed*; do
  s=${d##*/}
  for m in BE SA MA DARL NSA; do
    [ -e "$REC/$s/eval/$m/record.json" ] && continue
    src=$ROOT/$s/${JOB[$m]}/snapshots
    [ -d "$src" ] || continue
    dst=$OUT/$s/${JOB[$m]}/snapshots
    mkdir -p "$dst"
    for step in $(ls "$src" | sort | tail -n 5); do
      rm -rf "${dst:?}/$step"; cp -r "$src/$step" "$dst/$step"
    done
    echo "$s $m: $(ls "$dst" | tr '\n' ' ')"
  done
done
