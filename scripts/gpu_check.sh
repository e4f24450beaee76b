#!/usr/bin/env bash
# The GPU path, checked where a machine has an NVIDIA GPU (docs/interface.md, "The GPU
# path"): the demo and bench/bench_serve.py on cuda_ad_mono, then the layers of a few poses
# rendered with cuda_ad_mono and with llvm_ad_mono and compared within their render noise
# (scripts/gpu_compare.py), with the timings of each. Under 5 minutes on one GPU.
#
#     scripts/gpu_check.sh [OUT]      (OUT: where the runs go; default a temporary folder)
#
# Without a GPU it says so and exits 0: nothing in avgsim needs one. It exits 1 if a check
# fails (the comparison, the demo, the benchmark), 2 on a bad argument.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
AVGSIM=${AVGSIM:-.venv/bin/avgsim}

if [ $# -gt 1 ]; then
    echo "gpu_check.sh: expected at most one argument, the output folder; got $#" >&2
    exit 2
fi
SMI=${NVIDIA_SMI:-nvidia-smi}  # tests point it elsewhere
if ! command -v "$SMI" > /dev/null 2>&1 || ! "$SMI" -L > /dev/null 2>&1 \
    || [ ! -e /dev/nvidia0 ]; then
    echo "gpu_check.sh: no CUDA device (nvidia-smi finds no GPU, or /dev/nvidia0 is absent):"
    echo "nothing to check here; avgsim renders on the CPU (llvm_ad_mono)."
    exit 0
fi
OUT=${1:-$(mktemp -d -t avgsim-gpu-XXXXXX)}
mkdir -p "$OUT" || { echo "gpu_check.sh: cannot make the folder $OUT" >&2; exit 2; }
"$SMI" -L
if ! AVGSIM_VARIANT=cuda_ad_mono "$PY" -c "from avgsim.render import use_variant; print('variant', use_variant())"; then
    echo "gpu_check.sh: a GPU is there but Mitsuba's cuda_ad_mono variant cannot be set (above)"
    exit 1
fi
status=0
step() {  # a named, timed step; its failure is counted, the others still run
    local name=$1; shift
    local t0
    t0=$(date +%s%N)
    echo "== $name"
    if "$@"; then result=ok; else result=FAILED; status=1; fi
    echo "== $name: $result in $(( ($(date +%s%N) - t0) / 1000000 )) ms"
}
export AVGSIM_VARIANT=cuda_ad_mono
step "demo (cold kernels)" "$AVGSIM" demo --out "$OUT/demo-cold" --overwrite
step "demo (warm kernels)" "$AVGSIM" demo --out "$OUT/demo-warm" --overwrite
step "bench_serve" "$PY" bench/bench_serve.py --cycles 30
step "render, cuda_ad_mono" "$PY" scripts/gpu_compare.py render "$OUT/cuda.npz"
AVGSIM_VARIANT=llvm_ad_mono step "render, llvm_ad_mono" "$PY" scripts/gpu_compare.py render "$OUT/llvm.npz"
step "compare" "$PY" scripts/gpu_compare.py compare "$OUT/llvm.npz" "$OUT/cuda.npz"
for run in demo-cold demo-warm; do
    [ -f "$OUT/$run/summary.md" ] && { echo "== $run:"; grep -E "Wall time|Per cycle" "$OUT/$run/summary.md"; }
done
echo "gpu_check.sh: $([ $status -eq 0 ] && echo 'every check passed' || echo 'a check FAILED'); runs in $OUT"
exit $status
