"""Every user command on every kind of env: the matrix that keeps a command from working on the
batched-engine tasks only (as `export --member best` and `pbrl evaluate` once did on gymnasium).

A cell is (env kind, algorithm). Each cell trains one tiny run (shared by its commands); each
command then runs on it and must exit 0 with its documented output. A new env kind, algorithm or
command is one line in ENV_KINDS, ALGORITHMS or COMMANDS.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pbrl_torchrl.cli import main
from pbrl_torchrl.logging import read_member_scalars

ROOT = Path(__file__).resolve().parents[1]

# env kind -> (recipe to start from, {algorithm}: the algorithm's own; overrides that make it tiny)
ENV_KINDS = {
    "gym": ("configs/{algorithm}/pendulum.yaml", ["env.kwargs={max_episode_steps: 20}"]),  # gymnasium.make's own option
    "dmc": ("configs/{algorithm}/dmc_cheetah_run.yaml", ["env.kwargs={time_limit: 0.2}"]),  # 20-step episodes
    "engine": (
        "configs/{algorithm}/pendulum.yaml",
        ["env.name=halfcheetah", "env.kwargs={max_episode_steps: 20, nthread: 1}"],
    ),
    "plugin": (
        "examples/extensions/point_mass.yaml",
        ["env.kwargs={max_episode_steps: 20}"],
    ),  # its plugin sits beside it
}
# algorithm -> overrides that make its update tiny; every kind above supports every algorithm here
ALGORITHMS = {
    "ppo": ["ppo.horizon=20", "ppo.minibatch_size=20", "ppo.epochs=1", "ppo.hidden=[16]"],
    "sac": ["sac.hidden=[16]", "sac.batch_size=16", "sac.buffer_size=512", "sac.epochs=1", "sac.warmup_steps=4"],
    "ddpg": ["ddpg.hidden=[16]", "ddpg.batch_size=16", "ddpg.buffer_size=512", "ddpg.epochs=1", "ddpg.warmup_steps=4"],
}
STEPS = 160  # per member: 4 PPO iterations of 2 envs x 20 steps, 80 off-policy ones; 3 evolutions
COMMON = [
    "population.size=2",
    "env.envs_per_member=2",
    f"train.total_env_steps={STEPS}",
    "population.n_start=40",
    "population.n_evo=40",
    "population.fitness.episodes=1",
    "train.progress=false",
    "train.log_flush_every=1",
    "train.checkpoint_every=0",
]
CELLS = [(kind, algorithm) for kind in ENV_KINDS for algorithm in ALGORITHMS]


class Cell:
    """One trained run of a cell and how to make more of its kind."""

    def __init__(self, kind: str, algorithm: str, root: Path) -> None:
        recipe, kind_overrides = ENV_KINDS[kind]
        self.kind, self.algorithm, self.root = kind, algorithm, root
        self.recipe = str(ROOT / recipe.format(algorithm=algorithm))
        self.overrides = [f"algorithm={algorithm}", *COMMON, *kind_overrides, *ALGORITHMS[algorithm]]
        self.run = root / "runs" / "cell"

    def train(self, name: str = "cell", extra: list[str] = ()) -> Path:
        assert (
            main(["train", self.recipe, *self.overrides, f"train.run_dir={self.root / 'runs'}", f"name={name}", *extra])
            == 0
        )
        return self.root / "runs" / name


@pytest.fixture(scope="module")
def cell(request, tmp_path_factory) -> Cell:
    """The cell's trained run (parametrized indirectly by each env kind's class below)."""
    kind, algorithm = request.param
    made = Cell(kind, algorithm, tmp_path_factory.mktemp(f"{kind}-{algorithm}"))
    made.train()
    summary = json.loads((made.run / "summary.json").read_text())
    assert summary["env_steps_per_member"] == STEPS and summary["evolutions"] >= 1, summary
    return made


def _last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def resume(cell: Cell, tmp: Path, capsys) -> None:
    run = tmp / "resumed"
    shutil.copytree(cell.run, run)
    capsys.readouterr()
    assert main(["train", "--resume", str(run), f"train.total_env_steps={2 * STEPS}"]) == 0
    assert f"{2 * STEPS} env steps per member" in capsys.readouterr().out
    assert json.loads((run / "summary.json").read_text())["env_steps_per_member"] == 2 * STEPS
    assert (run / "run.1.rrd").is_file()  # the resumed segment


def plot(cell: Cell, tmp: Path, capsys) -> None:
    assert main(["plot", str(cell.run), "--out", str(tmp / "plots")]) == 0
    assert (tmp / "plots" / "episode_return.png").stat().st_size > 1000


def export_best(cell: Cell, tmp: Path, capsys) -> None:
    capsys.readouterr()
    assert main(["export", str(cell.run), "--member", "best", "--episodes", "1", "--out", str(tmp / "best.pt2")]) == 0
    info = _last_json(capsys.readouterr().out)
    returns = info["sim_mean_returns"]
    assert info["agent"] == "best" and len(returns) == 2 and info["member"] == max(range(2), key=returns.__getitem__)
    assert info["sim_success_rates"] is None  # none of these tasks declares a success key


def export_member(cell: Cell, tmp: Path, capsys) -> None:
    capsys.readouterr()
    assert main(["export", str(cell.run), "--member", "1", "--out", str(tmp / "m1.pt2")]) == 0
    assert _last_json(capsys.readouterr().out)["member"] == 1


def _evaluate_fresh(policy: Path, plugin: Path, tmp: Path) -> str:
    """``pbrl evaluate`` in a new process, where no plugin is registered yet: refused with a hint
    naming the run's plugin, then evaluated with ``--plugin``. Returns the second call's stdout."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "XDG_STATE_HOME": str(tmp / "state")}
    command = [sys.executable, "-m", "pbrl_torchrl.cli", "evaluate", str(policy), "--trials", "2"]
    refused = subprocess.run(command, capture_output=True, text=True, env=env, cwd=tmp, timeout=300)
    assert refused.returncode == 2 and "--plugin FILE" in refused.stderr and str(plugin) in refused.stderr, (
        refused.stderr
    )
    done = subprocess.run(
        [*command, "--plugin", str(plugin)], capture_output=True, text=True, env=env, cwd=tmp, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert f"pbrl: importing plugin {plugin}" in done.stderr  # announced, as every import of a plugin is
    return done.stdout


def evaluate(cell: Cell, tmp: Path, capsys) -> None:
    policy = tmp / "m0.pt2"
    assert main(["export", str(cell.run), "--member", "0", "--out", str(policy)]) == 0
    capsys.readouterr()
    if cell.kind == "plugin":  # this process registered the task while training; a user's fresh one has not
        out = _evaluate_fresh(policy, (ROOT / "examples/extensions/point_mass.py").resolve(), tmp)
    else:
        assert main(["evaluate", str(policy), "--trials", "2"]) == 0
        out = capsys.readouterr().out
    assert "mean episode return (the task has no success key)" in out
    assert "| Algorithm" in out and "Mean return +- std" in out and "Success rate" not in out
    row = [
        line for line in out.splitlines() if line.startswith("|") and "member 0" in line
    ]  # the table row, not the lineage
    assert len(row) == 1 and row[0].split("|")[3].strip() == "2", out


def config(cell: Cell, tmp: Path, capsys) -> None:
    capsys.readouterr()
    assert main(["config", cell.recipe, *cell.overrides]) == 0
    out = capsys.readouterr().out
    assert f"'{cell.algorithm}'" in out and "population.fitness.source" in out


def readback(cell: Cell, tmp: Path, capsys) -> None:
    members = read_member_scalars(cell.run)
    assert set(members.member.unique()) == {0, 1}
    assert {"episode_return", "fitness"} <= set(members.metric)


def campaign_and_report(cell: Cell, tmp: Path, capsys) -> None:
    import yaml

    protocol = tmp / "protocol.yaml"
    protocol.write_text(
        yaml.safe_dump(
            {
                "base": cell.recipe,
                "overrides": cell.overrides,
                "variants": [{"name": "pbrl", "runs": 1, "overrides": []}],
            }
        )
    )
    out = tmp / "campaign"
    assert main(["campaign", str(protocol), "--out", str(out), "--episodes", "1"]) == 0
    assert main(["report", str(out), "--reps", "50"]) == 0
    assert (out / "report.md").is_file() and "pbrl" in (out / "report.md").read_text()


def replay(cell: Cell, tmp: Path, capsys) -> None:
    from pbrl_torchrl.recipes.config import load_config
    from pbrl_torchrl.recipes.replay import member_schedule

    source = tmp / "source"
    shutil.copytree(cell.run, source)  # the replay goes beside its source: not into the cell's shared folder
    capsys.readouterr()
    assert main(["replay", str(source), "--member", "best", "--seeds", "2", "train.total_env_steps=40"]) == 0
    index, history = member_schedule(source, "best")
    (replayed,) = tmp.glob(f"*_replay_m{index}")
    saved = load_config(replayed / "config.yaml")
    assert saved.replay.schedule == history["schedule"] and not saved.population.evolve
    assert json.loads((replayed / "summary.json").read_text())["evolutions"] == 0


COMMANDS = {
    "train --resume": resume,
    "plot": plot,
    "export --member best": export_best,
    "export --member K": export_member,
    "evaluate": evaluate,
    "config": config,
    "read_member_scalars": readback,
    "campaign + report": campaign_and_report,
    "replay --member best": replay,
}


def _env_kind_tests(kind: str) -> type:
    """One test class per env kind: its cells are a unit the parallel test runner
    (pytest-xdist's ``--dist loadscope``) keeps on one worker, so each cell trains once."""
    cells = [(kind, algorithm) for algorithm in ALGORITHMS]

    @pytest.mark.parametrize("command", COMMANDS)
    @pytest.mark.parametrize("cell", cells, ids=[f"{k}-{a}" for k, a in cells], indirect=True)
    class EnvKindCommands:
        def test_command(self, cell: Cell, command: str, tmp_path: Path, capsys) -> None:
            COMMANDS[command](cell, tmp_path, capsys)

    EnvKindCommands.__name__ = EnvKindCommands.__qualname__ = f"TestOn{kind.title()}"
    return EnvKindCommands


for _kind in ENV_KINDS:
    globals()[f"TestOn{_kind.title()}"] = _env_kind_tests(_kind)
