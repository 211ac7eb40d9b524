#!/usr/bin/env bash
# Issue 11 on a machine with >= 2 CUDA GPUs, in under 5 minutes: the nccl exploit test, then a
# 2-rank PBRL-PPO run on the GPUs (one per rank), and prints its throughput and collective time.
#   bash benchmarks/gpu_dist_check.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
export OMP_NUM_THREADS=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
"$PY" -c "import torch; assert torch.cuda.device_count() >= 2, f'needs 2 GPUs, found {torch.cuda.device_count()}'"
timeout 120 "$PY" -m pytest -q tests/population/test_distributed_population.py -k nccl
run_root=$(mktemp -d)
timeout 150 "$PY" -m torch.distributed.run --standalone --nproc-per-node 2 -m pbrl_torchrl.cli train \
    env.name=humanoid env.envs_per_member=256 env.device=cuda population.size=4 population.n_start=0.3 population.n_evo=0.2 \
    ppo.horizon=32 ppo.hidden=[256,128] ppo.minibatch_size=2048 train.total_env_steps=40960 train.progress=false \
    train.rollout_view=false "train.run_dir=$run_root" name=gpu2
"$PY" - "$run_root/gpu2/summary.json" <<'PYEOF'
import json, sys
s = json.load(open(sys.argv[1]))
print(f"2 GPUs, n=4 PBRL-PPO humanoid: {s['env_steps_per_s']:.0f} env steps/s, {s['evolutions']} evolutions, "
      f"rank 0 in collectives {s['collective_s']:.2f} s of {s['wall_time_s']:.1f} s")
PYEOF
