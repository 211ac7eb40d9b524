"""The comparison counts runs, not members: each run delivers one policy (the member its own
end-of-run fitness ranks best, never the final evaluation), and P(run of X > run of Y) is
bootstrapped over independent runs. Checked against rliable called directly, against a float64
win rate, and on synthetic run folders whose members are exact copies of one policy, where the
member-level figure would claim a certainty the runs cannot support."""

import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from pbrl_torchrl.cli import main
from pbrl_torchrl.experiments.report import load_campaign
from pbrl_torchrl.experiments.statistics import improvement_probabilities, run_improvement_probability


def _campaign(root: Path, variants: dict[str, tuple[bool, str, list[list[float]], list[int]]]) -> Path:
    """variants: name -> (evolve, init, each run's member scores, each run's delivered member)."""
    out = root / "campaign"
    index = []
    for variant, (evolve, init, runs, delivered) in variants.items():
        for seed, (scores, best) in enumerate(zip(runs, delivered)):
            name = f"{variant}-s{1000 * seed}"
            folder = out / "runs" / name
            folder.mkdir(parents=True)
            population = {"size": len(scores), "evolve": evolve, "init": init, "fitness": {"source": "evaluation"}}
            (folder / "config.yaml").write_text(
                yaml.safe_dump({"algorithm": "ppo", "env": {"name": "halfcheetah"}, "population": population})
            )
            evaluation = {"episodes_per_member": 4, "seed": 1_000_003, "mean_return": scores, "success_rate": None}
            (folder / "evaluation.json").write_text(json.dumps(evaluation))
            summary = {"env_steps_per_member": 1000, "wall_time_s": 1.0, "evolutions": 3 if evolve else 0}
            summary |= {"best_member": best, "ranked_by": "end-of-run evaluation"}
            (folder / "summary.json").write_text(json.dumps(summary))
            index.append(
                {
                    "name": name,
                    "variant": variant,
                    "task": "halfcheetah",
                    "algorithm": "ppo",
                    "population": len(scores),
                    "evolve": evolve,
                    "mutation": "perturb",
                    "seed": 1000 * seed,
                    "status": "done",
                    "ranks": 1,
                }
            )
    (out / "campaign.json").write_text(json.dumps({"protocol": "p.yaml", "evaluation_seed": 1, "runs": index}))
    return out


def _win_rate(x, y) -> float:
    x, y = np.asarray(x, np.float64)[:, None], np.asarray(y, np.float64)[None, :]
    return float(((x > y) + 0.5 * (x == y)).mean())


def test_matches_rliable_called_directly():
    from rliable import library as rly
    from rliable import metrics

    x, y = np.array([3.0, 1.0, 4.0, 1.5, 5.0]), np.array([2.0, 0.5, 3.5, 1.0])
    np.random.seed(11)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        points, intervals = rly.get_interval_estimates(
            {"x": (x.reshape(-1, 1), y.reshape(-1, 1))},
            metrics.probability_of_improvement,
            reps=500,
            random_state=np.random.RandomState(11),
        )
    p, lo, hi = run_improvement_probability(x, y, reps=500, seed=11)
    assert p == pytest.approx(float(points["x"])) == pytest.approx(_win_rate(x, y))
    assert (lo, hi) == pytest.approx((float(np.ravel(intervals["x"])[0]), float(np.ravel(intervals["x"])[1])))


def test_one_run_on_a_side_has_no_interval():
    p, lo, hi = run_improvement_probability([2.0], [1.0, 3.0])
    assert p == 0.5 and np.isnan(lo) and np.isnan(hi)
    with pytest.raises(ValueError, match="at least one run on each side"):
        run_improvement_probability([], [1.0])


def test_copies_of_one_policy_count_as_one_sample_per_run(tmp_path):
    """Every member of a run is a copy of one policy (what exploits in the last interval made). The
    member-level comparison of one run against one run is then 'certain' (P = 1 with the interval
    [1, 1]); the run-level one has exactly the width of the comparison of the runs' single values."""
    pbt_runs, random_runs = [10.0, 12.0, 5.0], [8.0, 9.0, 11.0]
    member = improvement_probabilities({"pbt": np.full(8, 10.0), "rs": np.full(8, 8.0)}, "rs", reps=200)["pbt"]
    assert member == (1.0, 1.0, 1.0)
    out = _campaign(
        tmp_path,
        {
            "pbrl_p8": (True, "auto", [[v] * 8 for v in pbt_runs], [0, 3, 7]),
            "ppo_random": (False, "sample", [[v] * 8 for v in random_runs], [1, 2, 5]),
        },
    )
    _, variants, _ = load_campaign(out)
    pbt = next(v for v in variants if v.name == "pbrl_p8")
    rs = next(v for v in variants if v.name == "ppo_random")
    assert pbt.run_scores.tolist() == pbt_runs and rs.run_scores.tolist() == random_runs
    run_level = run_improvement_probability(pbt.run_scores, rs.run_scores, reps=300, seed=0)
    assert run_level == run_improvement_probability(pbt_runs, random_runs, reps=300, seed=0)
    assert run_level[0] == pytest.approx(_win_rate(pbt_runs, random_runs))  # 5 of 9 pairs
    pooled = improvement_probabilities({"pbt": pbt.scores, "rs": rs.scores}, "rs", reps=300, seed=0)["pbt"]
    assert pooled[0] == pytest.approx(run_level[0])  # the same point estimate...
    assert pooled[2] - pooled[1] < run_level[2] - run_level[1]  # ...with an interval narrower than the runs allow
    assert main(["report", str(out), "--reps", "300"]) == 0
    text = (out / "report.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| pbrl_p8 | PPO | 3 |"))
    assert f"{run_level[0]:.2f} [{run_level[1]:.2f}, {run_level[2]:.2f}]" in row


def test_the_delivered_policy_is_the_best_by_fitness_not_by_the_final_evaluation(tmp_path):
    # the final evaluation's best member is 2 (9.0); the run's own fitness picked member 0 (4.0)
    out = _campaign(
        tmp_path,
        {
            "pbrl_p4": (True, "auto", [[4.0, 1.0, 9.0, 2.0]], [0]),
            "ppo_random": (False, "sample", [[5.0, 3.0, 3.0, 1.0]], [1]),
        },
    )
    _, variants, _ = load_campaign(out)
    pbt = next(v for v in variants if v.name == "pbrl_p4")
    assert pbt.runs[0].delivered_member == 0 and pbt.run_scores.tolist() == [4.0]
    assert pbt.run_means.tolist() == [4.0]
    assert main(["report", str(out), "--reps", "100"]) == 0
    text = (out / "report.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| pbrl_p4 | PPO | 1 |"))
    cells = [c.strip() for c in re.split(r"(?<!\\)\|", row)[1:-1]]
    # delivered 4.0 against random search's delivered 3.0 (its member 1): a win, with no interval from one run each
    assert cells[6] == "4.0" and cells[8] == "1.00 (one run on a side: no interval)", cells
    assert cells[-1] == "end-of-run evaluation"


def test_a_run_without_a_delivered_member_is_left_out_with_a_note(tmp_path):
    out = _campaign(tmp_path, {"pbrl_p4": (True, "auto", [[1.0, 2.0, 3.0, 4.0]], [0])})
    summary = out / "runs" / "pbrl_p4-s0" / "summary.json"
    data = json.loads(summary.read_text())
    del data["best_member"]
    summary.write_text(json.dumps(data))
    _, variants, notes = load_campaign(out)
    assert variants[0].ranked_runs == [] and any("names no delivered member" in n for n in notes)


def test_the_sign_test_matches_scipy_and_pairs_only_shared_seeds():
    from scipy.stats import binomtest

    from pbrl_torchrl.experiments.statistics import paired_comparison

    pbt = {0: 5.0, 1000: 4.0, 2000: 3.0, 3000: 7.0, 4000: 2.0, 5000: 9.0}
    rs = {0: 4.0, 1000: 1.0, 2000: 3.0, 3000: 6.0, 4000: 2.5}  # no seed 5000: that run has no pair
    c = paired_comparison(pbt, rs)
    assert (c.ahead, c.behind, c.ties, c.pairs) == (3, 1, 1, 5)
    assert c.p_value == pytest.approx(binomtest(3, 4, 0.5, alternative="greater").pvalue)
    assert c.mean_difference == pytest.approx(np.mean([1.0, 3.0, 0.0, 1.0, -0.5]))
    five = paired_comparison({s: 1.0 for s in range(5)}, {s: 0.0 for s in range(5)})
    assert five.p_value == pytest.approx(1 / 32) == pytest.approx(binomtest(5, 5, alternative="greater").pvalue)
    assert paired_comparison({0: 1.0}, {0: 1.0}).p_value == 1.0  # one tie: nothing to test
    empty = paired_comparison({0: 1.0}, {1000: 1.0})
    assert empty.pairs == 0 and np.isnan(empty.mean_difference)


def test_the_report_prints_the_seed_paired_count_and_the_selection_check(tmp_path):
    # PBT ahead at seeds 0 and 2000, behind at 1000; at seed 1000 its fitness picked member 1 (2.0),
    # not the final evaluation's best member 0 (6.0)
    out = _campaign(
        tmp_path,
        {
            "pbrl_p2": (True, "auto", [[9.0, 1.0], [6.0, 2.0], [8.0, 0.0]], [0, 1, 0]),
            "ppo_random": (False, "sample", [[7.0, 0.0], [3.0, 1.0], [5.0, 0.0]], [0, 0, 0]),
        },
    )
    assert main(["report", str(out), "--reps", "100"]) == 0
    text = (out / "report.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| pbrl_p2 | PPO | 3 |"))
    cells = [c.strip() for c in re.split(r"(?<!\\)\|", row)[1:-1]]
    # differences +2, -1, +3: ahead at 2 of 3, p = P(>= 2 of 3 heads) = 0.5, mean +1.33
    assert cells[9] == "2 of 3 (p 0.500, +1.3)", cells
    assert cells[10] == "2 of 3 runs", cells
    rs_row = next(line for line in text.splitlines() if line.startswith("| ppo_random | PPO | 3 |"))
    assert [c.strip() for c in re.split(r"(?<!\\)\|", rs_row)[1:-1]][9:11] == ["-", "3 of 3 runs"]


def test_the_fate_of_random_searchs_best_draw_follows_the_lineage(tmp_path):
    """Random search's seed-0 run delivers draw 2. In the PBT run of that seed, member 3 copies
    member 2 at step 100, then members 2 and 3 are both overwritten by descendants of draw 0
    (member 1 copied 0 at step 100): draw 2's line dies out at step 200, and PBT delivers member 3,
    a descendant of draw 0. At seed 1000 draw 1's line survives in members 1 and 3."""
    from pbrl_torchrl.experiments.draw_fate import draw_fate

    out = _campaign(
        tmp_path,
        {
            "pbrl_p4": (True, "auto", [[5.0, 4.0, 1.0, 6.0], [1.0, 7.0, 2.0, 6.5]], [3, 1]),
            "ppo_random": (False, "sample", [[3.0, 1.0, 4.0, 2.0], [1.0, 5.0, 2.0, 3.0]], [2, 1]),
        },
    )
    events = {
        "pbrl_p4-s0": [(100, 3, 2), (100, 1, 0), (200, 2, 1), (200, 3, 0)],
        "pbrl_p4-s1000": [(100, 3, 1), (200, 0, 3)],
    }
    for run, rows in events.items():
        lines = [json.dumps({"env_steps": s, "child": c, "parent": p}) for s, c, p in rows]
        (out / "runs" / run / "lineage.jsonl").write_text("\n".join(lines) + "\n")
    _, variants, _ = load_campaign(out)
    pbt = next(v for v in variants if v.name == "pbrl_p4")
    rs = next(v for v in variants if v.name == "ppo_random")
    first = draw_fate(pbt.runs[0], rs.runs[0])
    assert (first.best_draw, first.best_draw_alone, first.died_out_at, first.descendants) == (2, 4.0, 200, ())
    assert (first.delivered, first.delivered_origin, first.origin_alone) == (3, 0, 3.0)
    second = draw_fate(pbt.runs[1], rs.runs[1])
    assert (second.died_out_at, second.descendants, second.delivered_origin) == (None, (0, 1, 3), 1)
    assert main(["report", str(out), "--reps", "100"]) == 0
    text = (out / "report.md").read_text()
    assert "| 0 | 2, 4.0 | died out at 200 env steps | 3, 6.0 | 0 | 3.0 |" in text
    assert "| 1000 | 1, 5.0 | members 0, 1, 3 | 1, 7.0 | 1 | 5.0 |" in text
    assert "descends from random search's best draw at 1 of 2 seeds" in text
    # a PBT run over another search space does not start from random search's draws: no row for it
    from pbrl_torchrl.experiments.draw_fate import draw_fate_table, same_draws

    config = out / "runs" / "pbrl_p4-s1000" / "config.yaml"
    data = yaml.safe_load(config.read_text())
    data["population"]["hyperparameters"] = {"clip_epsilon": {"low": 0.1, "high": 0.3}}
    config.write_text(yaml.safe_dump(data))
    assert same_draws(pbt.runs[0], rs.runs[0]) and not same_draws(pbt.runs[1], rs.runs[1])
    rows = draw_fate_table(pbt.runs, rs.runs, str)
    assert [r.split(" | ")[0] for r in rows if r.startswith("| 0") or r.startswith("| 1000")] == ["| 0"]


def test_the_paper_table_names_halving_as_halving_not_as_the_default_baseline():
    """A halving run's final rung starts from the rung before it (``init: from_run``), which
    reads as "default" like the paper's baseline: the cell must still call it successive halving."""
    from pbrl_torchrl.experiments.paper_table import paper_table
    from pbrl_torchrl.experiments.report import VariantData
    from pbrl_torchrl.run_figures import RunRecord

    def variant(name, evolve, init, delivered, halving=None):
        v = VariantData("humanoid", name, "ppo", 2, evolve, "perturb" if evolve else "none", halving=halving)
        v.init = init
        for seed, score in delivered.items():
            info = {"seed": seed, "population": 2}
            v.runs.append(
                RunRecord(
                    f"{name}-s{seed}",
                    Path("."),
                    info,
                    {"mean_return": [score, 0.0]},
                    {"best_member": 0},
                    [],
                    None,
                    None,
                )
            )
        return v

    pbt = variant("pbrl_p2", True, "sample", {0: 3.0, 1000: 5.0})
    random = variant("random", False, "sample", {0: 4.0, 1000: 4.0})
    halving = variant("halving", False, "default", {0: 1.0, 1000: 2.0}, halving={"sizes": [4, 2]})
    cell = next(line for line in paper_table([pbt, random, halving], reps=50) if line.startswith("| Humanoid"))
    assert "baseline halving" not in cell and "no baseline run" in cell
    # P over runs (Mann-Whitney, two runs a side): 1/2 and 1; seed-paired: ahead at 1 of 2 and at 2 of 2
    assert (
        "P(run > random search random run) 0.50 [" in cell
        and "ahead at 1 of 2 shared seed(s) (sign test p 0.750)" in cell
    )
    assert "P(run > successive halving halving run) 1.00 [" in cell
    assert "ahead at 2 of 2 shared seed(s) (sign test p 0.250)" in cell
