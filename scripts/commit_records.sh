#!/usr/bin/env bash
# Commits the finished job records of the ten-seed Table 1 that are not yet in git: only whole
# records (a job's folder is whole when it holds record.json, which is written last), so that a
# job cut off mid-write is never committed. Run it while scripts/table1_stream.sh works, as
# often as you like; it does nothing when no new record is whole.
set -uo pipefail
cd "$(dirname "$0")/.."
REC=src/darl/data/records/${PRESET:-quick}
mapfile -t new < <(git ls-files --others --exclude-standard "$REC" | grep '/record.json$' | xargs -r -n1 dirname)
[ ${#new[@]} -eq 0 ] && { echo "no new whole record"; exit 0; }
git add -- "${new[@]}"
all=$(find "$REC" -name record.json | wc -l)
git commit -q -m "records: ${#new[@]} more finished job record(s) of the ${PRESET:-quick} Table 1 over seeds 0-9 (${MSG:-validation jobs}; $all in all)" -- "${new[@]}"
git log --oneline -1
