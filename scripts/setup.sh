#!/usr/bin/env bash
# Creates .venv (if missing) and installs pbrl_torchrl with its test extras (PBRL_EXTRAS, default
# "test"; scripts/test.sh asks for "test,warp,docs": the Warp backend's tests and the API site).
# torch is installed first, pinned to the CPU build: a bare `torch` requirement with no torch
# present would pull a multi-GB CUDA build. Set PBRL_TORCH_SPEC to choose another build.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
VPY=.venv/bin/python
"$VPY" -m pip install -q --upgrade pip >/dev/null
if ! "$VPY" -c "import torch" 2>/dev/null; then
  "$VPY" -m pip install -q "${PBRL_TORCH_SPEC:-torch==2.13.0}"
fi
"$VPY" -m pip install -q -e ".[${PBRL_EXTRAS:-test}]"
"$VPY" -c "import pbrl_torchrl, torchrl, mujoco, rerun; print('pbrl_torchrl', pbrl_torchrl.__version__, '| torchrl', torchrl.__version__, '| mujoco', mujoco.__version__, '| rerun', rerun.__version__)"
