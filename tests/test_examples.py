"""Every script in examples/ runs end to end with a tiny budget."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = {
    "custom_loop.py": ["--steps", "3072"],
    "torchrl_trainer.py": ["--steps", "1024"],
    "baseline_vs_pbrl.py": ["--steps", "2048"],
    "distributed_loop.py": ["--steps", "3072"],
    "own_networks.py": ["--steps", "3072"],
    "cartpole.py": ["--steps", "2048"],
}


def test_every_example_is_covered():
    assert {p.name for p in (ROOT / "examples").glob("*.py")} == set(EXAMPLES)


@pytest.mark.parametrize("script", sorted(EXAMPLES))
def test_example_runs(script, tmp_path):
    args = list(EXAMPLES[script])
    if script == "baseline_vs_pbrl.py":
        args += ["--out", str(tmp_path / "compare")]
    result = subprocess.run(
        [sys.executable, str(ROOT / "examples" / script), *args], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr[-3000:]
    if script == "baseline_vs_pbrl.py":
        png = tmp_path / "compare" / "episode_return.png"
        assert png.stat().st_size > 1000
