"""`pbrl campaign` + `pbrl report` end to end on Pendulum: 2 variants x 2 seeds, 2 workers, one
campaign killed mid-run and resumed, then the report and its statistics."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pendulum_overrides import CAMPAIGN_TINY

from pbrl_torchrl.experiments.campaign import EVALUATION_SEED, read_index, run_campaign
from pbrl_torchrl.experiments.report import load_campaign, write_report
from pbrl_torchrl.experiments.statistics import aggregate_estimates, improvement_probabilities
from pbrl_torchrl.logging import segment_paths
from pbrl_torchrl.plotting import load_runs
from pbrl_torchrl.recipes.config import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def protocol(tmp_path: Path, steps: int) -> Path:
    import yaml

    path = tmp_path / "protocol.yaml"
    path.write_text(
        yaml.safe_dump(
            {
                "base": str(ROOT / "configs/ppo/pendulum.yaml"),
                "overrides": [*CAMPAIGN_TINY, f"train.total_env_steps={steps}"],
                "variants": [
                    {"name": "baseline", "runs": 2, "overrides": ["population.size=2", "population.evolve=false"]},
                    {"name": "pbrl", "runs": 2, "overrides": ["population.size=2"]},
                ],
            }
        )
    )
    return path


def test_campaign_killed_mid_run_resumes_and_reports(tmp_path):
    proto, out = protocol(tmp_path, 6000), tmp_path / "campaign"
    # 1. a campaign (one worker) killed while its first run trains, after its first checkpoint
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pbrl_torchrl.cli",
            "campaign",
            str(proto),
            "--out",
            str(out),
            "--workers",
            "1",
            "--episodes",
            "2",
        ],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    manifest = out / "runs" / "baseline-s0" / "checkpoints" / "manifest.json"
    deadline = time.time() + 120
    while time.time() < deadline and not (manifest.is_file() and json.loads(manifest.read_text()).get("entries")):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert manifest.is_file(), "the first run never wrote a checkpoint"
    assert not (out / "runs" / "baseline-s0" / "evaluation.json").exists()
    killed_at = json.loads(manifest.read_text())["entries"][-1]["iteration"]
    assert killed_at < 30  # 6000 steps / 200 per iteration: it was killed mid-run

    # 2. the same command again, two workers: the killed run resumes, the rest start, all finish
    lines = []
    runs = run_campaign(proto, out, workers=2, episodes=2, say=lines.append)
    assert [r.status for r in runs] == ["done"] * 4
    assert "4 runs" in lines[0] and "0 done" in lines[0]
    index = read_index(out)
    assert {r["name"] for r in index["runs"]} == {"baseline-s0", "baseline-s1000", "pbrl-s0", "pbrl-s1000"}
    (run,) = load_runs(segment_paths(out / "runs" / "baseline-s0" / "run.rrd"))[0]
    assert run.events["text"].str.contains(f"resumed from the checkpoint of iteration {killed_at}").any()
    assert run.members["iteration"].max() == 30  # trained to its budget, the rows of both segments read back
    assert json.loads((out / "runs" / "baseline-s0" / "summary.json").read_text())["iterations"] == 30
    for name in ("pbrl-s0", "pbrl-s1000"):
        summary = json.loads((out / "runs" / name / "summary.json").read_text())
        assert summary["evolutions"] >= 3  # n_start = n_evo = 0.2 of the budget
    # a finished campaign is skipped on a third call
    again = []
    run_campaign(proto, out, workers=2, episodes=2, say=again.append)
    assert "(4 done), 0 to train" in again[0]

    # 3. the report: its tables hold the statistics a direct call gives on the evaluation files
    path = write_report(out, reps=200, seed=1)
    text = path.read_text()
    scores = {}
    for variant in ("baseline", "pbrl"):
        evals = [json.loads((out / "runs" / f"{variant}-s{s}" / "evaluation.json").read_text()) for s in (0, 1000)]
        assert all(e["seed"] == EVALUATION_SEED and len(e["mean_return"]) == 2 for e in evals)
        scores[variant] = np.concatenate([e["mean_return"] for e in evals])
    est = aggregate_estimates(scores, reps=200, seed=1)
    prob = improvement_probabilities(scores, "baseline", reps=200, seed=1)["pbrl"]
    for variant in ("baseline", "pbrl"):
        m = est[variant]["mean"]
        assert f"| {m[0]:.1f} [{m[1]:.1f}, {m[2]:.1f}] |" in text
    assert f"{prob[0]:.2f} [{prob[1]:.2f}, {prob[2]:.2f}]" in text and "P(> baseline) [95% CI]" in text
    for png in ("learning_curves.png", "lineage-pbrl-s0.png", "hyperparameters-pbrl-s1000.png"):
        assert (out / png).stat().st_size > 10_000, png
    assert not (out / "lineage-baseline-s0.png").exists()  # no evolution, no lineage
    import rerun as rr

    rr.chunk.RrdReader(str(out / "report.rrd")).stream().collect()
    _, variants, notes = load_campaign(out)
    assert notes == [] and [v.name for v in variants] == ["baseline", "pbrl"]


def test_campaign_refuses_a_folder_of_another_protocol(tmp_path):
    proto = protocol(tmp_path, 200)
    out = tmp_path / "c"
    (out).mkdir()
    (out / "protocol.yaml").write_text("base: something/else.yaml\n")
    with pytest.raises(ConfigError, match="holds a campaign of another protocol"):
        run_campaign(proto, out)


def test_report_of_an_empty_campaign_names_the_problem(tmp_path):
    from pbrl_torchrl.errors import PbrlError

    with pytest.raises(PbrlError, match="not a campaign folder"):
        write_report(tmp_path)
    (tmp_path / "config.yaml").write_text("name: one_run\n")  # a run folder: pbrl plot is named
    with pytest.raises(
        PbrlError, match=rf"^{tmp_path} is one run, not a campaign folder .*`pbrl plot {tmp_path}` draws"
    ):
        write_report(tmp_path)


def test_campaign_runs_each_run_as_torch_distributed_ranks(tmp_path):
    """`--ranks 2`: every run is one population over 2 gloo ranks (checkpoint slices), evaluated
    as a whole afterwards; a rank count above a population's size is refused before any run.
    Its fitness comes from deterministic evaluations, which each rank plays for its own members
    and all ranks gather before ranking."""
    import yaml

    path = tmp_path / "protocol.yaml"
    path.write_text(
        yaml.safe_dump(
            {
                "base": str(ROOT / "configs/ppo/pendulum.yaml"),
                "overrides": [
                    *CAMPAIGN_TINY,
                    "train.total_env_steps=1000",
                    "population.size=2",
                    "population.fitness.source=evaluation",
                    "population.fitness.episodes=1",
                ],
                "variants": [{"name": "pbrl", "runs": 1, "overrides": []}],
            }
        )
    )
    out = tmp_path / "campaign"
    with pytest.raises(ConfigError, match="--ranks 3 > population.size 2 of run pbrl-s0"):
        run_campaign(path, out, ranks=3)
    assert not out.exists()  # refused before the campaign folder is made
    lines = []
    runs = run_campaign(path, out, episodes=2, ranks=2, say=lines.append)
    assert [r.status for r in runs] == ["done"], (out / "logs" / "pbrl-s0.log").read_text()[-3000:]
    assert "1 to train with 1 worker(s), 2 rank(s) each" in lines[0]
    assert read_index(out)["runs"][0]["ranks"] == 2
    manifest = json.loads((out / "runs" / "pbrl-s0" / "checkpoints" / "manifest.json").read_text())
    latest = manifest["entries"][-1]
    assert latest["world_size"] == 2 and len(latest["slices"]) == 2
    evaluation = json.loads((out / "runs" / "pbrl-s0" / "evaluation.json").read_text())
    assert len(evaluation["mean_return"]) == 2 and all(np.isfinite(evaluation["mean_return"]))
    summary = json.loads((out / "runs" / "pbrl-s0" / "summary.json").read_text())
    assert summary["evolutions"] >= 3
    from pbrl_torchrl.deploy.export import load_run

    _, state = load_run(out / "runs" / "pbrl-s0")  # the two slices joined
    evaluated = state["pbt"]["fitness"]["evaluated"]
    assert evaluated.shape == (2,) and np.isfinite(evaluated.numpy()).all()
    last = json.loads((out / "runs" / "pbrl-s0" / "lineage.jsonl").read_text().splitlines()[-1])
    # the last exploit ranked the gathered evaluations; the child inherited its parent's
    assert float(evaluated[last["parent"]]) == last["parent_fitness"] == float(evaluated[last["child"]])


def test_mutation_schemes_are_compared_at_one_size_and_fitness_source():
    from pbrl_torchrl.experiments.report import VariantData, scheme_comparisons

    def v(name, size, mutation, fitness="training", evolve=True):
        return VariantData("halfcheetah", name, "ppo", size, evolve, mutation, fitness)

    group = [
        v("base", 8, "perturb", evolve=False),
        v("p8", 8, "perturb"),
        v("p8_res", 8, "resample"),
        v("p8_dex", 8, "dexpbt"),
        v("p8_eval", 8, "perturb", "evaluation"),
        v("p4", 4, "perturb"),
        v("p8_eval_res", 8, "resample", "evaluation"),
    ]
    found = {
        key: {m: [x.name for x in vs] for m, vs in schemes.items()}
        for key, schemes in scheme_comparisons(group).items()
    }
    assert found == {
        (8, "evaluation"): {"perturb": ["p8_eval"], "resample": ["p8_eval_res"]},
        (8, "training"): {"dexpbt": ["p8_dex"], "perturb": ["p8"], "resample": ["p8_res"]},
    }  # |P| = 4 has one scheme only; the baseline never enters


def test_a_campaign_stopped_with_sigterm_stops_its_workers(tmp_path):
    """`kill PID` (or a scheduler's stop) of `pbrl campaign` must not leave its workers training on,
    orphaned and holding their runs' locks."""
    proto, out = protocol(tmp_path, 60_000), tmp_path / "campaign"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pbrl_torchrl.cli", "campaign", str(proto), "--out", str(out), "--workers", "1"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    config = out / "runs" / "baseline-s0" / "config.yaml"  # written once the worker is training
    deadline = time.time() + 120
    while time.time() < deadline and not config.is_file():
        time.sleep(0.2)
    assert config.is_file(), "the worker never started its run"
    workers = subprocess.run(
        ["pgrep", "-f", f"experiments.campaign {out}"], capture_output=True, text=True
    ).stdout.split()
    assert len(workers) == 1
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 128 + signal.SIGTERM
    deadline = time.time() + 30
    while time.time() < deadline and Path(f"/proc/{workers[0]}").exists():
        time.sleep(0.2)
    assert not Path(f"/proc/{workers[0]}").exists(), "the worker outlived its campaign"
