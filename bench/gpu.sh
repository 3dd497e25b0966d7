#!/usr/bin/env bash
# Prepared CUDA benchmark of the REDQ update: `redq bench` on one GPU, ours vs the plain
# reference side by side, then bench/peers.py's comparison (SAC, DroQ, CrossQ, REDQ N5 G5) with the
# compiled whole update replayed as CUDA graphs. Designed to finish in under 10 minutes (each step
# has its own timeout and the script skips what no longer fits in its 560 s budget).
#
#   bash bench/gpu.sh [OUT_DIR]          # OUT_DIR default: $OUT or runs/bench-gpu
#   PYTHON=/path/to/python bash bench/gpu.sh
#
# Needs a Python with a CUDA build of torch plus gymnasium[box2d], typer and rich; it runs the
# working tree in place (PYTHONPATH), no install and no network. Prints one line per setting
# and writes every JSON result under OUT_DIR. Not yet run by this project (no GPU was lent).
# GPU_SH_PEERS=1 adds SB3 and SBX to the peers comparison: that needs bench/.peers-venv made with CUDA
# builds of torch and jax on the GPU machine (the one bench/peers.py makes holds the CPU builds).
set -u
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${PYTHON:-python}"
OUT_DIR="${1:-${OUT:-$ROOT/runs/bench-gpu}}"  # runs/ is git-ignored
mkdir -p "$OUT_DIR"
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"
export PYTHONUNBUFFERED=1
START=$(date +%s)
BUDGET="${GPU_SH_BUDGET:-560}"
DEVICE="${GPU_SH_DEVICE:-cuda}"  # GPU_SH_DEVICE=cpu dry-runs the script's logic on a CPU machine

if [[ "$DEVICE" == cuda* ]] && ! "$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
  echo "gpu.sh: no CUDA device visible to $PY (torch $("$PY" -c 'import torch; print(torch.__version__)' 2>/dev/null))" >&2
  exit 3
fi
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null | tee "$OUT_DIR/gpu.txt"
"$PY" -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda)" | tee -a "$OUT_DIR/gpu.txt"

# one_bench NAME TIMEOUT_S [bench options...]
one_bench() {
  local name="$1" limit="$2"; shift 2
  local left=$(( BUDGET - ($(date +%s) - START) ))
  if (( left < 20 )); then echo "$name: skipped (time budget spent)"; return; fi
  (( limit > left )) && limit=$left
  if timeout "$limit" "$PY" -m redq_cli bench "$@" --device "$DEVICE" --no-rss-1m --json \
       > "$OUT_DIR/$name.json" 2> "$OUT_DIR/$name.err"; then
    "$PY" - "$OUT_DIR/$name.json" "$name" <<'EOF'
import json, sys
r = json.load(open(sys.argv[1]))
print(f"{sys.argv[2]:<28} {r['env_steps_per_s']:9.1f} env steps/s {r['ms_per_update']:8.3f} ms/update "
      f"{r['gflops_per_s']:8.0f} GFLOP/s  warm-up {r['warmup_s']:.0f} s")
EOF
  else
    echo "$name: failed or timed out (see $OUT_DIR/$name.err)"; tail -n 3 "$OUT_DIR/$name.err"
  fi
}

echo "setting                      result"
one_bench redq-fp32            40 bipedal --algo redq --steps 20
one_bench redq-bf16            40 bipedal --algo redq --steps 20 --precision bf16
one_bench sac-fp32             40 bipedal --algo sac --steps 300
one_bench redq-bf16-compile    90 bipedal --algo redq --steps 20 --precision bf16 --compile
REDQ_CUDA_GRAPHS=1 one_bench redq-bf16-compile-graphs 90 bipedal --algo redq --steps 20 --precision bf16 --compile
REDQ_CUDA_GRAPHS=1 one_bench sac-fp32-compile-graphs  90 bipedal --algo sac --steps 300 --compile
# the whole update as two compiled programs (--kernels compiled), plain and replayed as CUDA graphs
one_bench sac-fp32-kernels-compiled 90 bipedal --algo sac --steps 300 --kernels compiled
REDQ_CUDA_GRAPHS=1 one_bench sac-fp32-kernels-compiled-graphs 90 bipedal --algo sac --steps 300 --kernels compiled
one_bench droq-fp32-sparse-dropout 60 bipedal --algo droq --steps 10 --kernels sparse-dropout

left=$(( BUDGET - ($(date +%s) - START) ))
if (( left > 30 )); then
  echo "ours vs reference (same process, $DEVICE):"
  (( left > 120 )) && left=120
  timeout "$left" "$PY" "$ROOT/bench/compare.py" --device "$DEVICE" --variants fp32,bf16 --steps 5 --rounds 3 \
    2> "$OUT_DIR/compare.err" | tee "$OUT_DIR/compare.txt"
else
  echo "compare: skipped (time budget spent)"
fi
left=$(( BUDGET - ($(date +%s) - START) ))
if (( left > 60 )); then
  # redq-cli on each learner's fastest implementation (bench/peers.py's BEST: --kernels compiled, whose two
  # programs REDQ_CUDA_GRAPHS=1 replays as CUDA graphs, for SAC and REDQ) and on the default beside it.
  frameworks="redq-cli"
  [[ "${GPU_SH_PEERS:-0}" == 1 ]] && frameworks+=",sb3,sbx"
  echo "peers on $DEVICE ($frameworks; best implementation and auto; CUDA graphs for the compiled ones):"
  REDQ_CUDA_GRAPHS=1 timeout "$left" "$PY" "$ROOT/bench/peers.py" --device "$DEVICE" --frameworks "$frameworks" \
    --also-auto --rounds 3 --seconds 6 --out "$OUT_DIR/peers.json" 2> "$OUT_DIR/peers.err" | tee "$OUT_DIR/peers.txt"
  "$PY" -c "import json, sys; d = json.load(open(sys.argv[1])); [print(k, v) for k, v in d['env_steps_per_s'].items()]" \
    "$OUT_DIR/peers.json" 2>/dev/null || { echo "peers: failed or timed out"; tail -n 3 "$OUT_DIR/peers.err"; }
else
  echo "peers: skipped (time budget spent)"
fi
echo "total $(( $(date +%s) - START )) s; results in $OUT_DIR"
