#!/usr/bin/env bash
# Sets everything up, then trains the default recipe (PBRL-PPO, 4 members, Pendulum-v1; ~1-2 min on 2 cores).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/pbrl train configs/ppo/pendulum.yaml "$@"
