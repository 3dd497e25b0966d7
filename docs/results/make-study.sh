#!/usr/bin/env bash
# Every figure and table of docs/results/<env>.md, made by redq-cli's own commands from the committed records.
#   bash docs/results/make-study.sh lunar|bipedal [--save SWEEP_DIR] [--media]
# --save SWEEP_DIR first records the sweep's finished runs (with their final policy) and carries its unfinished
#   ones into <env>/runs/ (`redq records save`, capped by carry-ledger.json).
# Without --save nothing is read but the committed records, and the figures and tables are made from the
# finished ones only: a clone remakes them byte for byte (paths are relative, the options are fixed here).
# --media re-renders Figure 5 (lunar) / 6 (bipedal) and the grid video from the records' published policies.
# Writes docs/results/<env>/: ls.json (every finished record), curves.png (Figure 3), curves-hours.png,
# curves-time.png (Figure 4), summary.md + summary.json (the summary table), chapters.md (which chapter is
# done, on which CPUs), and with --media figure-strip.png and grid-video.mp4.
set -euo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
ENV=${1:?usage: make-study.sh lunar|bipedal [--save SWEEP_DIR] [--media]}
shift
case "$ENV" in
  lunar) STRIP_ID=REDQ_alpha0.05_N5_G5_M2; THRESHOLDS=(--threshold 200 --threshold 100) ;;
  bipedal) STRIP_ID=REDQ_alpha0.05_N5_G5_M2; THRESHOLDS=(--threshold 300 --threshold 100) ;;
  *) echo "error: the study's envs are lunar and bipedal, not '$ENV'" >&2; exit 2 ;;
esac
SAVE="" MEDIA=no
while [[ $# -gt 0 ]]; do
  case "$1" in
    --save) SAVE=${2:?--save needs a sweep folder}; shift ;;
    --media) MEDIA=yes ;;
    *) echo "error: unknown argument $1" >&2; exit 2 ;;
  esac
  shift
done
OUT=$HERE/$ENV
mkdir -p "$OUT/runs"
if [[ -n "$SAVE" ]]; then redq records save "$SAVE" --to "$OUT/runs" --ledger "$HERE/carry-ledger.json"; fi
cd "$OUT"
# The finished records, by name (a carried run is not finished and is left out of every figure).
mapfile -t FINISHED < <(python3 - <<'PY'
import json, pathlib
for run in sorted(pathlib.Path("runs").iterdir()):
    status = run / "status.json"
    if run.is_dir() and not run.is_symlink() and status.is_file() and not status.is_symlink():
        if json.loads(status.read_text()).get("state") == "finished":
            print(run)
PY
)
[[ ${#FINISHED[@]} -gt 0 ]] || { echo "error: no finished record in $OUT/runs" >&2; exit 1; }
python3 - "${FINISHED[@]}" > ls.json <<'PY'
import json, subprocess, sys
rows = []
for run in sys.argv[1:]:
    rows += json.loads(subprocess.run(["redq", "ls", run, "--json"], check=True, capture_output=True, text=True).stdout)
print(json.dumps(rows, indent=2))
PY
plot=(redq plot "${FINISHED[@]}" --out curves.png "${THRESHOLDS[@]}")
"${plot[@]}" --markdown > summary.md
"${plot[@]}" --json > summary.json
redq records chapters runs --env "$ENV" --markdown > chapters.md
if [[ "$MEDIA" == yes ]]; then
  # The strip: the STRIP_ID record with a published policy and the highest final (last-100) return.
  best=$(python3 - "$STRIP_ID" <<'PY'
import json, pathlib, sys
rows = [r for r in json.load(open("ls.json")) if r["experiment_id"] == sys.argv[1]
        and (pathlib.Path("runs") / r["name"] / "policy.json").is_file()]
print(max(rows, key=lambda r: r["last100"])["name"] if rows else "")
PY
)
  [[ -n "$best" ]] || { echo "error: no finished $STRIP_ID record keeps a policy to render" >&2; exit 1; }
  redq render "runs/$best" --frames --strip-frames 8 --strip-cols 4 --seed 0 --out figure-strip.png
  # The grid video: each configuration's best record with a policy, at most four.
  mapfile -t GRID < <(python3 - <<'PY'
import json, pathlib
best = {}
for r in json.load(open("ls.json")):
    if (pathlib.Path("runs") / r["name"] / "policy.json").is_file():
        if r["experiment_id"] not in best or r["last100"] > best[r["experiment_id"]]["last100"]:
            best[r["experiment_id"]] = r
for r in sorted(best.values(), key=lambda r: r["experiment_id"])[:4]:
    print("runs/" + r["name"])
PY
)
  redq render --grid "${GRID[@]}" --seed 0 --out grid-video.mp4
fi
