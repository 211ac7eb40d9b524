#!/usr/bin/env bash
# Sets everything up, then trains the default recipe (PBRL-PPO, 4 members, Pendulum-v1; about 3 min of
# training on a 2-core laptop CPU with another process busy on one core, after a first setup of about 3 min).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/pbrl train configs/ppo/pendulum.yaml "$@"
