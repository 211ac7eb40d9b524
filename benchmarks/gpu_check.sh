#!/usr/bin/env bash
# One prepared GPU check of the MuJoCo Warp backend (budget: under 5 minutes on one GPU).
#   1. the Warp oracle and mechanics tests (tests/envs/test_warp_backend.py) on device cuda;
#   2. physics-only env steps/s of the Warp backend for Humanoid at B = 1024, 4096, 16384;
# then one table. Needs: the project installed with the [warp] extra, a CUDA torch build.
#   bash benchmarks/gpu_check.sh            # PYTHON=.venv/bin/python bash benchmarks/gpu_check.sh
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python}
export OMP_NUM_THREADS=1
OUT=${OUT:-/tmp}
echo "== GPU"; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || echo "no nvidia-smi"
"$PY" -c "import torch, warp, mujoco_warp; print('torch', torch.__version__, 'cuda', torch.version.cuda, torch.cuda.is_available(), '| warp', warp.__version__, '| mujoco_warp', mujoco_warp.__version__)" || exit 1

echo "== oracle tests on cuda (first run compiles the kernels with NVRTC: about a minute)"
t0=$(date +%s)
PBRL_WARP_DEVICE=cuda timeout 170 "$PY" -m pytest tests/envs/test_warp_backend.py -q -x -p no:randomly 2>&1 | tail -15
tests_rc=${PIPESTATUS[0]}
t1=$(date +%s)

echo "== Humanoid physics-only throughput (warp, cuda)"
timeout 110 "$PY" benchmarks/bench_warp_cpu.py --device cuda --backends warp --num-envs 1024 4096 16384 \
  --steps 50 --warmup 5 | tee "$OUT/gpu_check_bench.txt"
bench_rc=${PIPESTATUS[0]}

echo
echo "================ gpu_check summary ================"
printf "%-34s %s\n" "oracle tests (cuda)" "$([ "$tests_rc" = 0 ] && echo passed || echo "FAILED rc=$tests_rc") in $((t1 - t0)) s"
printf "%-34s %s\n" "benchmark" "$([ "$bench_rc" = 0 ] && echo ok || echo "FAILED rc=$bench_rc")"
sed -n '1,10p' "$OUT/gpu_check_bench.txt" 2>/dev/null
echo "target (issue 12): >= 100k Humanoid env steps/s at B >= 4096 on one H100-class GPU"
[ "$tests_rc" = 0 ] && [ "$bench_rc" = 0 ]
