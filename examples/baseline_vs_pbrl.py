"""The paper's comparison in miniature: n independent PPO seeds (evolution off) vs a PBRL-PPO
population of the same size on the same budget, then one learning-curve plot from both .rrd files.

    python examples/baseline_vs_pbrl.py --steps 60000 --out runs/compare
"""

import argparse
from pathlib import Path

from pbrl_torchrl.plotting import plot_runs
from pbrl_torchrl.recipes.config import load_config
from pbrl_torchrl.recipes.train import train

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=100_000, help="env steps per member")
parser.add_argument("--out", default="runs/compare")
args = parser.parse_args()

common = [f"train.total_env_steps={args.steps}", f"train.run_dir={args.out}", "train.progress=false"]
baseline = train(load_config("configs/ppo/pendulum.yaml", common + ["name=baseline", "population.evolve=false"]))
pbrl = train(load_config("configs/ppo/pendulum.yaml", common + ["name=pbrl"]))
png = plot_runs(
    {"PPO baseline (4 seeds)": [baseline.run_dir / "run.rrd"], "PBRL-PPO |P|=4": [pbrl.run_dir / "run.rrd"]},
    metric="episode_return",
    out=Path(args.out) / "episode_return.png",
)
print(f"baseline best {max(baseline.fitness):.1f}, PBRL best {max(pbrl.fitness):.1f}; plot: {png}")
