#!/usr/bin/env bash
# Keep the study's finished runs across machines: the records of a run (config, status, training and
# evaluation CSVs; no checkpoints, no replay buffer) are all that `redq plot` and `redq ls` read, and all
# that `redq sweep` needs to skip a finished run. Why: the study takes longer than one working session,
# and a session's machine does not outlive it (see lunar-log.md).
#   bash docs/results/lunar-records.sh save    [SWEEP_DIR] [RECORDS_DIR]   finished runs -> records
#   bash docs/results/lunar-records.sh restore [SWEEP_DIR] [RECORDS_DIR]   records -> a (new) sweep folder
# Defaults: SWEEP_DIR=/work/study/runs/study-LunarLander, RECORDS_DIR=docs/results/lunar/runs.
# Nothing is ever overwritten: a record that differs from the file already there stops the script.
set -euo pipefail
MODE=${1:?usage: lunar-records.sh save|restore [SWEEP_DIR] [RECORDS_DIR]}
SWEEP=${2:-/work/study/runs/study-LunarLander}
RECORDS=${3:-$(cd "$(dirname "$0")" && pwd)/lunar/runs}
FILES=(config.json status.json episodes.csv evals.csv)

finished() {  # is the run folder $1 finished, by its status.json?
  python3 - "$1/status.json" <<'PY'
import json, sys
try:
    sys.exit(0 if json.load(open(sys.argv[1])).get("state") == "finished" else 1)
except (OSError, ValueError):
    sys.exit(1)
PY
}

copy_run() {  # copy the records of run folder $1 into folder $2, refusing to replace a different file
  mkdir -p "$2"
  for f in "${FILES[@]}"; do
    if [[ -e "$2/$f" ]]; then
      cmp -s "$1/$f" "$2/$f" || { echo "error: $2/$f exists and differs from $1/$f; nothing overwritten" >&2; exit 1; }
    else
      cp "$1/$f" "$2/$f.tmp" && mv "$2/$f.tmp" "$2/$f"
    fi
  done
}

case "$MODE" in
  save)
    [[ -d "$SWEEP" ]] || { echo "error: no sweep folder $SWEEP" >&2; exit 2; }
    for run in "$SWEEP"/*/; do
      run=${run%/}
      [[ -e "$run/config.json" ]] || continue
      if finished "$run"; then copy_run "$run" "$RECORDS/$(basename "$run")"; echo "saved $(basename "$run")"; fi
    done ;;
  restore)
    [[ -d "$RECORDS" ]] || { echo "error: no records folder $RECORDS" >&2; exit 2; }
    mkdir -p "$SWEEP"
    for rec in "$RECORDS"/*/; do
      rec=${rec%/}
      target="$SWEEP/$(basename "$rec")"
      if [[ -e "$target" ]]; then echo "kept $target (already there)"; continue; fi
      copy_run "$rec" "$target"; echo "restored $(basename "$rec")"
    done ;;
  *) echo "error: mode must be save or restore, not '$MODE'" >&2; exit 2 ;;
esac
