#!/usr/bin/env bash
# Sets everything up (with the [warp] and [docs] extras), then: lint and format check, the API site
# built in strict mode, and the test suite (the MuJoCo Warp tests on Warp's CPU device included).
set -euo pipefail
cd "$(dirname "$0")/.."
start=$SECONDS
PBRL_EXTRAS="${PBRL_EXTRAS:-test,warp,docs}" bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
bash scripts/docs.sh
# Warp's compiled kernels (a few minutes to build cold) kept where the next run on this machine finds them
export WARP_CACHE_PATH="${WARP_CACHE_PATH:-$HOME/.cache/pbrl/warp}"
# two workers, one per core (each test process uses one torch thread); --dist loadscope keeps a file
# (or a test class) on one worker so its module-scoped runs are trained once. PBRL_TEST_WORKERS=0: one process.
.venv/bin/python -m pytest tests -n "${PBRL_TEST_WORKERS:-2}" --dist loadscope "$@"
echo "scripts/test.sh: $(( (SECONDS - start) / 60 )) min $(( (SECONDS - start) % 60 )) s"
