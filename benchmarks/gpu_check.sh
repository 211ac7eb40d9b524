#!/usr/bin/env bash
# One prepared GPU check of the MuJoCo Warp backend and the compiled update (budget: under 9 minutes on one GPU).
#   1. the Warp oracle and mechanics tests (tests/envs/test_warp_backend.py) on device cuda;
#   2. physics-only env steps/s of the Warp backend for Humanoid at B = 1024, 4096, 16384;
#   3. full PBRL-PPO iterations (n = 4) with the physics and the networks on the GPU, and their time split;
#   4. fused update steps/s, eager vs train.compile=update vs the same replayed as CUDA graphs, n = 8 and 32
#      (benchmarks/bench_compile_modes.py: PPO at the end-to-end shapes, SAC at the cpu preset's);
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
PBRL_WARP_DEVICE=cuda PBRL_WARP_FULL=1 timeout 170 "$PY" -m pytest tests/envs/test_warp_backend.py -q -x -p no:randomly 2>&1 | tail -15
tests_rc=${PIPESTATUS[0]}
t1=$(date +%s)

echo "== Humanoid physics-only throughput (warp, cuda)"
timeout 110 "$PY" benchmarks/bench_warp_cpu.py --device cuda --backends warp --num-envs 1024 4096 16384 \
  --steps 50 --warmup 5 | tee "$OUT/gpu_check_bench.txt"
bench_rc=${PIPESTATUS[0]}

echo "== full PBRL-PPO iterations, n = 4 x 1024 Humanoid envs, physics on the GPU (warp), networks there too"
run_root=$(mktemp -d)
timeout 80 "$PY" -m pbrl_torchrl.cli train ppo/humanoid env.name=humanoid env.physics=warp env.device=cuda \
  env.envs_per_member=1024 population.size=4 ppo.horizon=16 ppo.minibatch_size=8192 ppo.epochs=2 \
  population.n_start=0.3 population.n_evo=0.2 train.total_env_steps=163840 train.progress=false \
  train.rollout_view=false train.checkpoint_every=0 "train.run_dir=$run_root" name=gpu_ppo > "$OUT/gpu_check_ppo.txt" 2>&1
ppo_rc=$?
"$PY" - "$run_root/gpu_ppo/summary.json" <<'PYEOF' | tee -a "$OUT/gpu_check_ppo.txt" || true
import json, sys
s = json.load(open(sys.argv[1]))
split = ", ".join(f"{k} {100 * v:.0f}%" for k, v in s["time_split"].items())
print(f"PBRL-PPO n=4 x 1024 envs: {s['env_steps_per_s']:.0f} env steps/s, {s['iterations']} iterations ({split})")
PYEOF

echo "== fused update steps/s: eager vs compiled vs CUDA graphs, n = 8 and 32"
timeout 240 "$PY" benchmarks/bench_compile_modes.py --device cuda --members 8 32 --steps 50 | tee "$OUT/gpu_check_compile.txt"
compile_rc=${PIPESTATUS[0]}

echo
echo "================ gpu_check summary ================"
printf "%-34s %s\n" "oracle tests (cuda)" "$([ "$tests_rc" = 0 ] && echo passed || echo "FAILED rc=$tests_rc") in $((t1 - t0)) s"
printf "%-34s %s\n" "benchmark" "$([ "$bench_rc" = 0 ] && echo ok || echo "FAILED rc=$bench_rc")"
printf "%-34s %s\n" "PBRL-PPO on the GPU" "$([ "$ppo_rc" = 0 ] && tail -n 1 "$OUT/gpu_check_ppo.txt" || echo "FAILED rc=$ppo_rc (see $OUT/gpu_check_ppo.txt)")"
printf "%-34s %s\n" "compiled / graphed update" "$([ "$compile_rc" = 0 ] && echo ok || echo "FAILED rc=$compile_rc (see $OUT/gpu_check_compile.txt)")"
sed -n '1,10p' "$OUT/gpu_check_bench.txt" 2>/dev/null
sed -n '1,8p' "$OUT/gpu_check_compile.txt" 2>/dev/null
echo "target (issue 12): >= 100k Humanoid env steps/s at B >= 4096 on one H100-class GPU"
[ "$tests_rc" = 0 ] && [ "$bench_rc" = 0 ]
