#!/usr/bin/env bash
# GPU checks on one CUDA device, about 10 minutes in all; every figure lands under $OUT (default gpu_check_out/).
#
#   1. the CUDA-only tests (DTCWT and autocast on the GPU) and the fast-path tests        (~1 min)
#   2. the throughput benchmark on CUDA: train / render rays/s per method, step ratio    (~1 min)
#   3. the plane-sampling backends on CUDA: the embedding_bag fallback against grid_sample (~20 s)
#      and the host-gather path (images in host memory) with and without the prefetching worker (~1 min)
#   4. a $BUDGET (default 2m) training of each method with its test PSNR: darenerf, darenerf-s and hexplane on the
#      bundled twister scene, tensorf on a generated 100x100 static scene (NeRF-synthetic layout)    (~8 min)
#
# Usage:  ./benchmarks/gpu_check.sh            (OUT=dir BUDGET=90s PY=python to change the defaults)
#         AUTOCAST=1 ./benchmarks/gpu_check.sh  also trains darenerf with --mixed-precision off for the same
#                                               budget (bf16 autocast against fp32 PSNR; +2 min)
# Each step runs under `timeout`; a failing step is reported and the others still run. The summary at the end
# (also $OUT/summary.txt) is what goes into BENCHMARKS.md, with the GPU's name from $OUT/nvidia-smi.txt.
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-gpu_check_out}
BUDGET=${BUDGET:-2m}
PY=${PY:-.venv/bin/python}
BIN=$(dirname "$PY")
mkdir -p "$OUT"
status=()

step() {  # step NAME SECONDS COMMAND...: run with a timeout, keep its log, remember how it ended
  local name=$1 limit=$2
  shift 2
  echo "== $name" | tee -a "$OUT/summary.txt"
  local t0=$SECONDS
  timeout "$limit" "$@" > "$OUT/$name.log" 2>&1
  local rc=$?
  tail -n 25 "$OUT/$name.log"
  status+=("$name: exit $rc in $((SECONDS - t0)) s")
}

(nvidia-smi || true) > "$OUT/nvidia-smi.txt" 2>&1
"$PY" -c "import torch, sys; ok = torch.cuda.is_available(); print(torch.__version__, torch.cuda.get_device_name(0) if ok else 'no CUDA device'); sys.exit(0 if ok else 1)" \
  | tee "$OUT/device.txt" || { echo "no CUDA device: nothing to check"; exit 1; }

step tests 150 "$PY" -m pytest -q -rs tests/wavelets/test_dtcwt_properties.py tests/numerics/test_autocast.py \
  tests/engine/test_fast_paths.py
step throughput 150 "$PY" benchmarks/bench_throughput.py --device cuda --sections throughput --repeats 5 \
  --warmup 2 --batch 4096 --json "$OUT/throughput.json"
step sampling 90 "$PY" benchmarks/bench_sampling.py --device cuda --repeats 7 --backends embedding_bag grid_sample \
  --json "$OUT/sampling.json"

# the host-gather path (images kept in host memory, as for a video too large for the GPU): 400 steps of darenerf
# with the next batch drawn on a worker thread and copied from pinned memory (prefetch auto), and without it
for pf in auto off; do
  step "host_gather_prefetch_$pf" 120 "$BIN/darenerf-train" darenerf --data scenes/twister --preset quick \
    --device cuda --max-steps 400 --log-every 50 --datamanager.images-on-device off --datamanager.prefetch "$pf" \
    --output-dir "$OUT/host_gather_$pf"
done
"$PY" - "$OUT" <<'EOF' | tee -a "$OUT/summary.txt"
import json, statistics, sys
from pathlib import Path
for pf in ("auto", "off"):
    f = Path(sys.argv[1]) / f"host_gather_{pf}" / "metrics.jsonl"
    rates = [json.loads(x).get("rays_per_sec") for x in f.read_text().splitlines()] if f.exists() else []
    rates = [r for r in rates[2:] if r]  # past the first logged steps (kernel warm-up)
    print(f"host gather, prefetch {pf}: median {statistics.median(rates):.0f} rays/s" if rates else
          f"host gather, prefetch {pf}: no measurement")
EOF

# the trainings: darenerf-report trains each method for the same wall-clock budget and evaluates test PSNR there
step train_dynamic 600 "$BIN/darenerf-report" --data scenes/twister --output "$OUT/report_twister" \
  --methods darenerf darenerf-s hexplane --budgets "$BUDGET"
"$PY" - "$OUT/static_scene" <<'EOF'
import importlib.util, sys
from pathlib import Path
spec = importlib.util.spec_from_file_location("conftest", "tests/conftest.py")
mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mod)
mod.write_blender_scene(Path(sys.argv[1]), n_train=40, n_test=8, size=100)
EOF
step train_static 300 "$BIN/darenerf-report" --data "$OUT/static_scene" --output "$OUT/report_static" \
  --methods tensorf --budgets "$BUDGET"
if [ "${AUTOCAST:-0}" = 1 ]; then
  step train_fp32 300 "$BIN/darenerf-report" --data scenes/twister --output "$OUT/report_twister_fp32" \
    --methods darenerf --budgets "$BUDGET" -- --mixed-precision off
fi

{
  echo "device: $(cat "$OUT/device.txt")"
  printf '%s\n' "${status[@]}"
  for r in "$OUT"/report_*/report.md; do [ -f "$r" ] && { echo "--- $r"; sed -n 1,40p "$r"; }; done
} | tee -a "$OUT/summary.txt"
