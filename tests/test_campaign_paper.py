"""The paper's 12 cells (configs/protocols/paper/): each protocol's `pbrl campaign --dry-run`
checks every run's config, prints its resources and memory estimate and creates nothing."""

import re

from pbrl_torchrl.cli import main
from pbrl_torchrl.recipes.catalog import recipe_names

TASKS = ("humanoid", "quadruped_terrain", "shadow_hand", "franka_nut_pick")
ALGORITHMS = ("ppo", "sac", "ddpg")


def test_every_cell_of_the_paper_table_has_a_protocol():
    names = set(recipe_names("protocols"))
    assert {f"protocols/paper/{a}_{t}" for a in ALGORITHMS for t in TASKS} <= names
    assert {
        "sac/quadruped_terrain",
        "ddpg/quadruped_terrain",
        "sac/quadruped_terrain_cpu",
        "ddpg/quadruped_terrain_cpu",
    } <= set(recipe_names())


def test_dry_run_of_every_paper_protocol_checks_plans_and_creates_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default --out (campaigns/<name>) would be made here
    for algo in ALGORITHMS:
        for task in TASKS:
            name = f"protocols/paper/{algo}_{task}"
            assert main(["campaign", name, "--launcher", "slurm", "--dry-run"]) == 0, name
            text = capsys.readouterr().out
            sizes = [4, 8, 16] if algo == "ppo" else [4, 8]
            runs = re.findall(r"^  (\S+): ", text, flags=re.M)
            # |P| = 1 x 8 (baseline), random search x 1, then S = (2, 1, 1) for |P| = 4, 8, 16
            assert runs == [
                f"{algo}_baseline-s0",
                f"{algo}_random_p8-s0",
                "pbrl_p4-s0",
                "pbrl_p4-s1000",
                "pbrl_p8-s0",
                *(["pbrl_p16-s0"] if 16 in sizes else []),
            ], (name, text)
            assert f"{algo} on {task} (warp, cuda)" in text
            assert text.count("memory about") == len(runs) and "1 GPU(s) per rank" in text
            assert "no measured throughput" in text  # no GPU figure in docs/benchmarks.md: said, not invented
    assert list(tmp_path.iterdir()) == []


def test_dry_run_gpu_hours_come_from_the_given_throughput(tmp_path, capsys):
    assert (
        main(
            [
                "campaign",
                "protocols/paper/ppo_franka_nut_pick",
                "--launcher",
                "slurm",
                "--dry-run",
                "--out",
                str(tmp_path / "c"),
                "--gpus-per-rank",
                "1",
            ]
        )
        == 0
    )
    capsys.readouterr()
    import yaml

    from pbrl_torchrl.recipes.catalog import recipe_path

    data = yaml.safe_load(recipe_path("protocols/paper/ppo_franka_nut_pick").read_text())
    data["base"] = str(recipe_path("ppo/franka_nut_pick"))
    data["launcher"]["env_steps_per_s"] = 100000.0
    (tmp_path / "p.yaml").write_text(yaml.safe_dump(data))
    assert (
        main(["campaign", str(tmp_path / "p.yaml"), "--launcher", "slurm", "--dry-run", "--out", str(tmp_path / "c")])
        == 0
    )
    text = capsys.readouterr().out
    # pbrl_p8: 8 members x 5e7 env steps at 1e5 env steps/s on 1 GPU = 1.11 GPU-hours
    assert re.search(r"pbrl_p8-s0: .*estimate 1\.1 GPU-hours", text), text
    assert not (tmp_path / "c").exists()
