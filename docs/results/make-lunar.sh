#!/usr/bin/env bash
# Every figure and number of docs/results/lunar.md, made by redq-cli's own commands from the study's sweep folder.
#   bash docs/results/make-lunar.sh [SWEEP_DIR]      (default: /work/study/runs/study-LunarLander)
# Writes docs/results/lunar/: curves.png (Figure 3), curves-hours.png, curves-time.png (Figure 4),
# summary.json + summary.md (the summary table), ls.json (every run), and with --media the frame strip
# (Figure 5) and the grid video.
set -euo pipefail
SWEEP=${1:-/work/study/runs/study-LunarLander}
OUT=$(cd "$(dirname "$0")" && pwd)/lunar
mkdir -p "$OUT"
redq ls "$SWEEP" --json > "$OUT/ls.json"
redq plot "$SWEEP" --out "$OUT/curves.png" --threshold 200 --threshold 100 --markdown > "$OUT/summary.md"
redq plot "$SWEEP" --out "$OUT/curves.png" --threshold 200 --threshold 100 --json > "$OUT/summary.json"
if [[ "${2:-}" == "--media" ]]; then
  # Figure 5: the REDQ_alpha0.05_N5_G5_M2 run with the highest final (last-100) return, final checkpoint.
  best=$(python - "$OUT/ls.json" <<'PY'
import json, sys
rows = [r for r in json.load(open(sys.argv[1])) if r["experiment_id"] == "REDQ_alpha0.05_N5_G5_M2"]
print(max(rows, key=lambda r: r["last100"] if r["last100"] is not None else float("-inf"))["path"])
PY
)
  redq render "$best" --frames --strip-frames 8 --strip-cols 4 --out "$OUT/figure5-strip.png"
  # The grid video: SAC (alpha 0.2, else 0.05), that REDQ run and CrossQ, each where its folder has checkpoints
  # (a run restored from records by lunar-records.sh has none).
  grid=()
  for run in "$SWEEP/SAC_alpha0.2-LunarLander-s0" "$SWEEP/SAC_alpha0.05-LunarLander-s0" "$best" \
             "$SWEEP/CROSSQ_alphaauto-LunarLander-s0"; do
    [[ -e "$run/checkpoints/latest" ]] || continue
    [[ "$run" == *SAC_alpha0.05* && " ${grid[*]} " == *SAC_alpha0.2* ]] && continue
    grid+=("$run")
  done
  echo "grid video of: ${grid[*]##*/}"
  redq render --grid "${grid[@]}" --seed 0 --out "$OUT/grid-video.mp4"
fi
