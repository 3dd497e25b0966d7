#!/usr/bin/env bash
# Every figure and table of docs/results/<env>.md, made by redq-cli's own commands from the
# committed records.
#   bash study/make-study.sh lunar|bipedal [--save SWEEP_DIR] [--media] [--results DIR]
# --save SWEEP_DIR first records the sweep's finished runs (with their final policy) and carries its
#   unfinished ones into <env>/runs/ (`redq records save`, capped by carry-ledger.json).
# Without --save nothing is read but the committed records, and the figures and tables are made from
# the finished ones only: a clone remakes them byte for byte (paths are relative, the options are
# fixed here).
# --media re-renders Figure 5 (lunar) / 6 (bipedal) and the grid video from the records' published
#   policies.
# --results DIR makes the pages of a copy of docs/results (the tests' remakes)
#   [default: docs/results].
# Writes docs/results/<env>/: ls.json (every finished record), curves.png (Figure 3: the report's
# configurations), curves-hours.png, curves-time.png (Figure 4), curves-own*.png (the project's
# own), summary.md + summary.json (the summary table by training return, then each run's measured
# hours beside its predicted ones), curves-eval.png + summary-eval.md/json (the same by evaluation),
# chapters.md (which chapter is done, on which CPUs, and the core-hours left on the rate clock:
# chapters.py), verdicts.md + verdicts.json (the three-way verdicts, verdicts.py, from the records
# and final-evals.json), and with --media figure-strip.png, grid-video.mp4 and media.txt (the
# command that makes each, as run from the repository root, and its episodes' returns); then the
# tables into <env>.md (page_tables.py). Every hour in the figures and tables is on the clock of the
# committed rate file <env>/rates-amd-epyc.json (study/rates.py: seconds per step measured side by
# side on one machine); the hours each run measured stay beside them in the tables.
set -euo pipefail
STUDY=$(cd "$(dirname "$0")" && pwd)
ENV=${1:?usage: make-study.sh lunar|bipedal [--save SWEEP_DIR] [--media] [--results DIR]}
shift
case "$ENV" in
  lunar) THRESHOLDS=(--threshold 200 --threshold 100) ;;
  bipedal) THRESHOLDS=(--threshold 300 --threshold 100) ;;
  *) echo "error: the study's envs are lunar and bipedal, not '$ENV'" >&2; exit 2 ;;
esac
SAVE="" MEDIA=no HERE=$(cd "$STUDY/../docs/results" && pwd)
while [[ $# -gt 0 ]]; do
  case "$1" in
    --save) SAVE=${2:?--save needs a sweep folder}; shift ;;
    --media) MEDIA=yes ;;
    --results) HERE=$(cd "${2:?--results needs a folder}" && pwd); shift ;;
    *) echo "error: unknown argument $1" >&2; exit 2 ;;
  esac
  shift
done
OUT=$HERE/$ENV
mkdir -p "$OUT/runs"
if [[ -n "$SAVE" ]]; then
  redq records save "$SAVE" --to "$OUT/runs" --ledger "$HERE/carry-ledger.json"
fi
# Made, then published: every output is written into a stage folder beside the committed ones, and
# only when every command has succeeded are they renamed over the committed files (the page, with
# its tables put in place, renamed last). A failure (set -e) leaves every committed file as it was.
# The stage sees the records and the rate file by links of the same names, so every path the outputs
# hold (runs/<name>, curves.png) is the one a run in docs/results/<env>/ writes.
STAGE=$(mktemp -d "$OUT/.make-study-XXXXXX")
trap 'rm -rf "$STAGE"' EXIT
ln -s ../runs "$STAGE/runs"
[[ -f "$OUT/rates-amd-epyc.json" ]] && ln -s ../rates-amd-epyc.json "$STAGE/rates-amd-epyc.json"
[[ -f "$OUT/final-evals.json" ]] && ln -s ../final-evals.json "$STAGE/final-evals.json"
publish() {  # the staged outputs over the committed ones, then the page (renames only)
  local made
  for made in "$STAGE"/*; do
    [[ -L "$made" ]] && continue  # the links to the records and the rate file
    mv -f "$made" "$OUT/$(basename "$made")"
  done
  mv -f "$STAGE/.page.md" "$HERE/$ENV.md"
}
cd "$STAGE"
RATES=()
[[ -f rates-amd-epyc.json ]] && RATES=(--rates rates-amd-epyc.json)
# The chapters (`redq records progress` of the study's plan) refuse a linked records folder: they
# read the committed one, into the stage.
(cd "$OUT" && python3 "$STUDY/chapters.py" "$ENV" --records runs "${RATES[@]}") > chapters.md
# The finished records, by name (a carried run is not finished and is left out of every figure).
# Every record is judged as `redq records restore` judges it (sweep/record_folder.py): an incomplete
# or unreadable one is named and stops the script (exit 1) before any page is made from the others.
FINISHED_LIST=$(python3 - <<'PY'
import json, pathlib, sys
from redq_cli.sweep.record_folder import record_problem
refused = 0
for run in sorted(p for p in pathlib.Path("runs").iterdir() if not p.name.startswith(".")):
    problem = record_problem(run)
    if problem:
        print(f"error: refused {run}: {problem}", file=sys.stderr)
        refused += 1
    elif json.loads((run / "status.json").read_text()).get("state") == "finished":
        print(run)
sys.exit(1 if refused else 0)
PY
)
FINISHED=()
[[ -n "$FINISHED_LIST" ]] && mapfile -t FINISHED <<< "$FINISHED_LIST"
if [[ ${#FINISHED[@]} -eq 0 ]]; then
  python3 "$STUDY/page_tables.py" "$ENV" --results "$HERE" --from "$STAGE" --to "$STAGE/.page.md"
  publish
  echo "no finished record in $OUT/runs yet: wrote chapters.md only" >&2
  exit 0
fi
python3 - "${FINISHED[@]}" > ls.json <<'PY'
import json, subprocess, sys
rows = []
for run in sys.argv[1:]:
    ls = subprocess.run(["redq", "ls", run, "--json"], check=True, capture_output=True, text=True)
    rows += json.loads(ls.stdout)
print(json.dumps(rows, indent=2))
PY
# The media (Figure 5 / 6 and the grid video) are chosen from the records: when a new record changes
# the choice, the committed media.txt no longer names it, and the script stops until they are remade
# (--media).
# The strip (Figure 5 / 6): the REDQ N5 G5 record at a fixed alpha (the report's) with a published
# policy and the highest final return.
best=$(python3 - <<'PY'
import json, pathlib
rows = [r for r in json.load(open("ls.json")) if r["experiment_id"].startswith("REDQ_")
        and "_N5_G5_" in r["experiment_id"]
        and "_alphaauto" not in r["experiment_id"]  # the report's: fixed alpha
        and (pathlib.Path("runs") / r["name"] / "policy.json").is_file()]
print(max(rows, key=lambda r: r["last100"])["name"] if rows else "")
PY
)
if [[ -z "$best" ]]; then
  echo "error: no finished REDQ N5 G5 record keeps a policy to render" >&2
  exit 1
fi
# media.txt keeps each render's command, then what it printed (every episode's return and length):
# a remake matches it to 0.1. The command is written as a reader runs it from the repository root:
# the same options and seed, the records by their path from there (this script runs it in
# docs/results/<env>/), and --out a new file in the folder it runs in (the record is only read).
from_root() {
  local arg line="$"
  for arg in "$@"; do [[ "$arg" == runs/* ]] && arg="docs/results/$ENV/$arg"; line+=" $arg"; done
  echo "$line"
}
strip=(redq render "runs/$best" --frames --strip-frames 8 --strip-cols 4 --seed 0
       --out figure-strip.png)
# The grid video: each of the report's configurations (SAC, REDQ at a fixed alpha) by its best
# record with a policy, at most four.
mapfile -t GRID < <(python3 - <<'PY'
import json, pathlib
best = {}
for r in json.load(open("ls.json")):
    report_config = (r["experiment_id"].startswith(("SAC_", "REDQ_"))
                     and "_alphaauto" not in r["experiment_id"])
    if report_config and (pathlib.Path("runs") / r["name"] / "policy.json").is_file():
        if r["experiment_id"] not in best or r["last100"] > best[r["experiment_id"]]["last100"]:
            best[r["experiment_id"]] = r
for r in sorted(best.values(), key=lambda r: r["experiment_id"])[:4]:
    print("runs/" + r["name"])
PY
)
grid=(redq render --grid "${GRID[@]}" --seed 0 --out grid-video.mp4)
if [[ "$MEDIA" == no && -f "$OUT/media.txt" ]] \
   && [[ "$(from_root "${strip[@]}"; from_root "${grid[@]}")" \
         != "$(grep '^\$ ' "$OUT/media.txt")" ]]; then
  echo "error: the records the media show have changed (a new best record): remake them with" \
       "bash study/make-study.sh $ENV --media" >&2
  exit 1
fi
# Figure 3 (and its hours and Figure 4) draw the report's configurations (SAC, REDQ at a fixed
# alpha); the project's own (CrossQ, DroQ, learned alpha) go in curves-own*.png. The summary tables
# hold all.
REPORT=() OWN=()
for run in "${FINISHED[@]}"; do
  case "$(basename "$run")" in
    SAC_alpha[0-9]*|REDQ_alpha[0-9]*) REPORT+=("$run") ;;
    *) OWN+=("$run") ;;
  esac
done
if [[ ${#REPORT[@]} -gt 0 ]]; then
  redq plot "${REPORT[@]}" --out curves.png "${THRESHOLDS[@]}" "${RATES[@]}" >/dev/null
fi
if [[ ${#OWN[@]} -gt 0 ]]; then
  redq plot "${OWN[@]}" --out curves-own.png "${THRESHOLDS[@]}" "${RATES[@]}" >/dev/null
fi
mkdir .all  # the summary's own figures, of every record, are not published
plot=(redq plot "${FINISHED[@]}" --out .all/curves.png "${THRESHOLDS[@]}" "${RATES[@]}")
"${plot[@]}" --markdown > summary.md
"${plot[@]}" --json > summary.json
rm -r .all
plot_eval=(redq plot "${FINISHED[@]}" --out curves-eval.png --metric eval "${THRESHOLDS[@]}"
           "${RATES[@]}")
"${plot_eval[@]}" --markdown > summary-eval.md
"${plot_eval[@]}" --json > summary-eval.json
rm -f curves-eval-time.png  # the same training-time figure as curves-time.png
# The three-way verdicts on the report's claims, from the records and the committed final
# evaluations
python3 "$STUDY/verdicts.py" "$ENV" --from "$STAGE" --json verdicts.json --markdown verdicts.md
# the tables above, into (a staged copy of) docs/results/<env>.md between its markers
python3 "$STUDY/page_tables.py" "$ENV" --results "$HERE" --from "$STAGE" --to "$STAGE/.page.md"
if [[ "$MEDIA" == yes ]]; then
  # this script's own outputs: render never overwrites a file
  rm -f figure-strip.png grid-video.mp4 media.txt
  from_root "${strip[@]}" | tee media.txt
  "${strip[@]}" | tee -a media.txt
  from_root "${grid[@]}" | tee -a media.txt
  "${grid[@]}" | tee -a media.txt
fi
publish
