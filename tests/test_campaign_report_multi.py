"""`pbrl report DIR DIR ...`: several campaign folders in one report, with the paper's table
(rows tasks, columns algorithms; PBRL against the baseline and against random search). The
campaign folders here are written by hand (index, configs, evaluations, summaries) so the
statistics can be checked against a direct computation; a campaign trained for real reaches its
report in tests/test_campaign.py and tests/test_slurm_cluster.py."""

import json
import re
from pathlib import Path

import numpy as np
import yaml

from pbrl_torchrl.cli import main


def _campaign(
    root: Path, name: str, task: str, algorithm: str, variants: dict[str, tuple[int, bool, str, list[float]]]
):
    """variants: name -> (population, evolve, init, per-agent scores of its one run)."""
    out = root / name
    runs = []
    for variant, (size, evolve, init, scores) in variants.items():
        run = f"{variant}-s0"
        folder = out / "runs" / run
        folder.mkdir(parents=True)
        (folder / "config.yaml").write_text(
            yaml.safe_dump(
                {
                    "algorithm": algorithm,
                    "env": {"name": task},
                    "population": {"size": size, "evolve": evolve, "init": init, "fitness": {"source": "training"}},
                }
            )
        )
        (folder / "evaluation.json").write_text(
            json.dumps({"episodes_per_member": 2, "seed": 1, "mean_return": scores, "success_rate": None})
        )
        # the run delivers its best member by fitness: here the best-scoring one (tests/test_run_level_statistics.py
        # has runs where the two differ)
        summary = {"env_steps_per_member": 1000, "wall_time_s": 1.0, "evolutions": 2 if evolve else 0}
        (folder / "summary.json").write_text(json.dumps({**summary, "best_member": int(np.argmax(scores))}))
        runs.append(
            {
                "name": run,
                "variant": variant,
                "task": task,
                "algorithm": algorithm,
                "population": size,
                "evolve": evolve,
                "mutation": "perturb",
                "seed": 0,
                "status": "done",
                "ranks": 1,
                "fitness": "training",
            }
        )
    (out / "campaign.json").write_text(json.dumps({"protocol": f"{name}.yaml", "evaluation_seed": 1, "runs": runs}))
    return out


def _p_improvement(x, y):
    """P(X > Y) + P(X = Y) / 2 over all pairs, in float64 (the point estimate rliable bootstraps)."""
    x, y = np.asarray(x, np.float64)[:, None], np.asarray(y, np.float64)[None, :]
    return float(((x > y) + 0.5 * (x == y)).mean())


def test_report_over_two_campaigns_fills_the_paper_table(tmp_path):
    rng = np.random.default_rng(0)
    base, rand, pbrl = (rng.normal(m, 1, 8).round(3).tolist() for m in (0.0, 0.5, 1.0))
    a = _campaign(
        tmp_path,
        "campaign_ppo_humanoid",
        "humanoid",
        "ppo",
        {"ppo_baseline": (8, False, "auto", base), "pbrl_p8": (8, True, "auto", pbrl)},
    )
    follow = rng.normal(2.0, 1, 8).round(3).tolist()
    b = _campaign(
        tmp_path,
        "followup",
        "humanoid",
        "ppo",
        {"ppo_random": (8, False, "sample", rand), "pbrl_p8": (8, True, "auto", follow)},
    )
    c = _campaign(tmp_path, "cheetah", "halfcheetah", "sac", {"pbrl_p4": (4, True, "auto", [1.0, 2.0, 3.0, 4.0])})
    out = tmp_path / "combined"
    assert main(["report", str(a), str(b), str(c), "--out", str(out), "--reps", "200"]) == 0
    text = (out / "report.md").read_text()
    table = text[text.index("## The paper's table") :]
    cells = [re.split(r"(?<!\\)\|", line) for line in table.splitlines() if line.startswith("| ") and "---" not in line]
    rows = {c[1].strip(): [x.strip() for x in c[2:5]] for c in cells}
    ppo_humanoid = rows["Humanoid"][0]
    # the shared variant name is kept apart, not pooled
    assert (
        "pbrl_p8 (1 run(s) of \\|P\\|=8)" in ppo_humanoid and "pbrl_p8@followup (1 run(s) of \\|P\\|=8)" in ppo_humanoid
    )
    for name, scores in (("pbrl_p8", pbrl), ("pbrl_p8@followup", follow)):
        cell = ppo_humanoid.split(name + " (")[1].split("<br>")[0]
        # one run against one run: the delivered policies' comparison, with no interval to print
        got_base = re.search(r"P\(run > baseline ppo_baseline run\) ([0-9.]+) \(one run on a side: no interval\)", cell)
        got_rand = re.search(r"P\(run > random search ppo_random run\) ([0-9.]+) \(one run on a side", cell)
        assert float(got_base.group(1)) == _p_improvement([max(scores)], [max(base)])
        assert float(got_rand.group(1)) == _p_improvement([max(scores)], [max(rand)])
        # both campaigns ran seed 0: the seed-paired count beside each P, one pair, p 1/2 when ahead
        ahead = int(max(scores) > max(rand))
        assert f"ahead at {ahead} of 1 shared seed(s) (sign test p {0.5 if ahead else 1.0:.3f})" in cell
    assert "*paper: PBRL better*" in ppo_humanoid
    assert rows["Humanoid"][1].startswith(
        "not run<br>*paper: comparable (PBRL with 4 members below"
    )  # SAC on Humanoid: no campaign here
    assert "franka_nut_pick" not in text and rows["Franka Nut Pick"][0].startswith("not run")
    # a task outside the paper is an extra row; P(>) needs equal agent counts and a reference run
    assert "no baseline run" in rows["halfcheetah (not in the paper)"][1]
    assert "## humanoid" in text and "## halfcheetah" in text


def test_several_campaigns_need_an_out_folder(tmp_path, capsys):
    a = _campaign(tmp_path, "a", "humanoid", "ppo", {"pbrl_p4": (4, True, "auto", [1.0, 2.0, 3.0, 4.0])})
    assert main(["report", str(a), str(a)]) == 2
    assert "needs --out" in capsys.readouterr().err


def test_a_report_of_runs_without_a_recording_draws_no_empty_legend(tmp_path):
    """Runs with no ``run.rrd`` (here: written by hand) have no learning curve: the panel says so,
    and matplotlib is not asked for a legend of no labelled lines (its "No artists" warning)."""
    import warnings

    a = _campaign(tmp_path, "a", "humanoid", "ppo", {"pbrl_p4": (4, True, "auto", [1.0, 2.0, 3.0, 4.0])})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main(["report", str(a), "--out", str(tmp_path / "report"), "--reps", "50"]) == 0
    assert [str(w.message) for w in caught] == []
    assert (tmp_path / "report" / "learning_curves.png").is_file()
