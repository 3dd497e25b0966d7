#!/usr/bin/env bash
# Every figure and number of docs/results/lunar.md, made by redq-cli's own commands.
#   bash docs/results/make-lunar.sh [SWEEP_DIR] [--media] [--baseline EXPERIMENT_ID]
# SWEEP_DIR (default /work/study/runs/study-LunarLander) is the live sweep folder. Its finished runs are first
# saved as records into lunar/runs/ (lunar-records.sh), and the figures and tables are made from those records:
# the finished runs of every machine the study has run on, so a reader can rerun this from a clone without
# SWEEP_DIR. Writes docs/results/lunar/: curves.png (Figure 3), curves-hours.png, curves-time.png (Figure 4),
# summary.json + summary.md (the summary table), ls.json (every finished run); with --media, from SWEEP_DIR's
# checkpoints, the frame strip (Figure 5) and the grid video.
set -euo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
SWEEP=/work/study/runs/study-LunarLander
if [[ $# -gt 0 && "$1" != --* ]]; then SWEEP=$1; shift; fi
MEDIA=no BASELINE=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --media) MEDIA=yes ;;
    --baseline) BASELINE=(--baseline "$2"); shift ;;
    *) echo "error: unknown argument $1" >&2; exit 2 ;;
  esac
  shift
done
OUT=$HERE/lunar
RECORDS=$OUT/runs
mkdir -p "$OUT"
if [[ -d "$SWEEP" ]]; then bash "$HERE/lunar-records.sh" save "$SWEEP" "$RECORDS"; fi
redq ls "$RECORDS" --json > "$OUT/ls.json"
plot=(redq plot "$RECORDS" --out "$OUT/curves.png" --threshold 200 --threshold 100 "${BASELINE[@]}")
"${plot[@]}" --markdown > "$OUT/summary.md"
"${plot[@]}" --json > "$OUT/summary.json"
if [[ "$MEDIA" == yes ]]; then
  # Figure 5: the REDQ_alpha0.05_N5_G5_M2 run with the highest final (last-100) return, final checkpoint.
  best=$(python3 - "$OUT/ls.json" <<'PY'
import json, sys
rows = [r for r in json.load(open(sys.argv[1])) if r["experiment_id"] == "REDQ_alpha0.05_N5_G5_M2"]
print(max(rows, key=lambda r: r["last100"] if r["last100"] is not None else float("-inf"))["name"])
PY
)
  [[ -e "$SWEEP/$best/checkpoints/latest" ]] || { echo "error: $SWEEP/$best has no checkpoints to render" >&2; exit 1; }
  redq render "$SWEEP/$best" --frames --strip-frames 8 --strip-cols 4 --out "$OUT/figure5-strip.png"
  # The grid video: SAC (alpha 0.2, else 0.05), that REDQ run and CrossQ, each where SWEEP_DIR has its checkpoints.
  grid=()
  for name in SAC_alpha0.2-LunarLander-s0 SAC_alpha0.05-LunarLander-s0 "$best" CROSSQ_alphaauto-LunarLander-s0; do
    [[ -e "$SWEEP/$name/checkpoints/latest" ]] || continue
    [[ "$name" == SAC_alpha0.05* && " ${grid[*]} " == *SAC_alpha0.2* ]] && continue
    grid+=("$SWEEP/$name")
  done
  echo "grid video of: ${grid[*]##*/}"
  redq render --grid "${grid[@]}" --seed 0 --out "$OUT/grid-video.mp4"
fi
