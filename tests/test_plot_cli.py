"""`pbrl plot` refuses an unknown metric, labels each curve once, draws a CI band across runs
and marks evolutions; synthetic runs are written with RunLogger directly (no training)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from pbrl_torchrl.cli import _label, main
from pbrl_torchrl.logging import RunLogger
from pbrl_torchrl.plotting import EVOLUTION_GID, bootstrap_ci, evolution_steps, learning_curves_figure, load_runs
from pbrl_torchrl.population.lineage import LineageEvent

OFFSETS = (0.0, 3.0, 10.0)  # per-run level: run r's population mean is it + OFFSETS[r]
SPREAD = 5.0  # members of a run sit at mean -/+ SPREAD, far wider than the runs' CI


@pytest.fixture(autouse=True)
def _rerun_on(monkeypatch):
    monkeypatch.setenv("RERUN", "on")  # real .rrd files (Rerun reads it when a recording is created)


def _exploit_text(child: int, parent: int) -> str:
    """The text PopulationTrainer logs for one replaced member (LineageEvent.describe)."""
    return LineageEvent(0, 0, child, parent, 1.0, 2.0, {"lr": 1e-3}, {"lr": 2e-3}).describe()


def write_run(path, rid, offset=0.0, iters=10, evolutions=(), members=2):
    """``members`` members at ``it + offset -/+ SPREAD`` (even count), env_steps = 100 * it;
    an exploit of two members at each env_steps in ``evolutions``, and one non-evolution event."""
    half = np.linspace(-SPREAD, SPREAD, members)
    with RunLogger(path, members, recording_id=rid, flush_every=3) as lg:
        for it in range(iters):
            lg.log_member_scalars(
                it, 100 * it, {"episode_return": it + offset + half, "loss_objective": np.zeros(members)}
            )
            if 100 * it in evolutions:
                lg.log_event(it, 100 * it, _exploit_text(0, 1))
                lg.log_event(it, 100 * it, _exploit_text(1, 0))
            if it == 5:
                lg.log_event(it, 100 * it, "resumed from the checkpoint of iteration 4")
    return path


def make_run_dir(root, name, rid, size=4, evolve=True, **kw):
    run = root / name
    run.mkdir(parents=True)
    cfg = {"algorithm": "ppo", "env": {"name": "pendulum"}, "population": {"size": size, "evolve": evolve}}
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    write_run(run / "run.rrd", rid, members=size, **kw)
    return run


def _band(ax, i=0):
    """(x, lo, hi) of the i-th shaded band: the fill's outline, split by x."""
    verts = ax.collections[i].get_paths()[0].vertices
    xs = np.unique(verts[:, 0])
    lo = np.array([verts[verts[:, 0] == x, 1].min() for x in xs])
    hi = np.array([verts[verts[:, 0] == x, 1].max() for x in xs])
    return xs, lo, hi


def _legend(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


# -- the metric check and bad inputs -------------------------------------------------------------
def test_unknown_metric_exits_2_with_did_you_mean_and_writes_nothing(tmp_path, capsys):
    run = make_run_dir(tmp_path, "pbrl", "r0")
    out = tmp_path / "plots"
    assert main(["plot", str(run), "--metric", "episode_retrun", "--out", str(out)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert "'episode_retrun'" in lines[0] and "did you mean 'episode_return'?" in lines[0]
    assert "logged metrics: episode_return, loss_objective" in lines[0]
    assert captured.out == "" and not out.exists()
    assert not (run / "plots").exists()


def test_unknown_metric_without_a_close_match_still_lists_the_metrics(tmp_path, capsys):
    run = make_run_dir(tmp_path, "pbrl", "r0")
    assert main(["plot", str(run), "--metric", "zzz", "--out", str(tmp_path / "plots")]) == 2
    err = capsys.readouterr().err
    assert "did you mean" not in err and "logged metrics: episode_return, loss_objective" in err


def test_missing_dir_and_dir_without_rrd_exit_2(tmp_path, capsys):
    assert main(["plot", str(tmp_path / "nope")]) == 2
    assert "no such run directory" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["plot", str(tmp_path / "empty")]) == 2
    assert "no run.rrd" in capsys.readouterr().err


def test_unreadable_segments_are_skipped_with_a_warning(tmp_path, capsys):
    run = make_run_dir(tmp_path, "pbrl", "r0", evolutions=(300,))
    (run / "run.1.rrd").write_bytes(b"")  # a resume that died before its first write
    good = (run / "run.rrd").read_bytes()
    (run / "run.2.rrd").write_bytes(good[:10])  # cut off inside the header
    out = tmp_path / "plots"
    assert main(["plot", str(run), "--out", str(out)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all("skipping unreadable segment" in line for line in err)
    assert "run.1.rrd" in err[0] and "run.2.rrd" in err[1]
    assert (out / "episode_return.png").stat().st_size > 1000


def test_only_an_empty_segment_exits_2(tmp_path, capsys):
    run = tmp_path / "fresh"
    run.mkdir()
    (run / "run.rrd").write_bytes(b"")
    assert main(["plot", str(run), "--out", str(tmp_path / "plots")]) == 2
    err = capsys.readouterr().err
    assert "skipping unreadable segment" in err and "nothing is logged yet" in err
    assert not (tmp_path / "plots").exists()


# -- labels ---------------------------------------------------------------------------------------
def test_labels_say_each_count_once(tmp_path, capsys):
    base = make_run_dir(tmp_path, "base", "b0", evolve=False)
    pbrl = [make_run_dir(tmp_path, f"pbrl{s}", f"p{s}", offset=OFFSETS[s], evolutions=(300,)) for s in range(2)]
    assert _label(base) == "PPO baseline, 4 seeds" and _label(pbrl[0]) == "PBRL-PPO |P|=4"
    runs = {_label(base): [base / "run.rrd"], _label(pbrl[0]): [p / "run.rrd" for p in pbrl]}
    fig = learning_curves_figure({"pendulum": runs})
    ax = fig.axes[0]
    labels = _legend(ax)
    # the baseline has one run (band over its members), the PBRL label two (band = CI across runs):
    # a mixed panel says each band in its legend entry, not in the title
    assert labels == [
        "PPO baseline, 4 seeds (band: min-max over members)",
        "PBRL-PPO |P|=4, 2 runs (band: 95% CI over runs)",
        "evolution",
    ]
    assert ax.get_title() == "pendulum: episode return: mean"
    # and through the CLI, to a PNG
    assert main(["plot", str(base), *map(str, pbrl), "--out", str(tmp_path / "plots")]) == 0
    assert (tmp_path / "plots" / "episode_return.png").stat().st_size > 1000


# -- the band ---------------------------------------------------------------------------------------
def _rliable_ci(values, reps=1000, seed=0, level=0.95):
    """rliable's stratified percentile bootstrap of the mean over axis 0, called directly."""
    import warnings

    from rliable import library as rly

    np.random.seed(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        _, intervals = rly.get_interval_estimates(
            {"m": values},
            lambda s: np.mean(s, axis=0),
            reps=reps,
            confidence_interval_size=level,
            random_state=np.random.RandomState(seed),
        )
    return intervals["m"][0], intervals["m"][1]


def test_bootstrap_ci_is_rliables_bootstrap():
    """The band's bootstrap is rliable's (the one the report's statistics use), seeded."""
    values = np.random.default_rng(3).normal(size=(5, 7))
    lo, hi = _rliable_ci(values)
    got = bootstrap_ci(values, axis=0, n_boot=1000, seed=0, level=0.95)
    np.testing.assert_allclose(got, (lo, hi), rtol=1e-12)
    np.testing.assert_allclose(bootstrap_ci(values.T, axis=1), (lo, hi), rtol=1e-12)  # axis is honoured
    assert (lo < values.mean(axis=0)).all() and (values.mean(axis=0) < hi).all()
    # another level and seed
    np.testing.assert_allclose(
        bootstrap_ci(values, n_boot=300, seed=7, level=0.8), _rliable_ci(values, 300, 7, 0.8), rtol=1e-12
    )
    # a run that has not reached an x (NaN) is left out there: only the runs defined at a point are resampled
    values[1, 3] = np.nan
    got_lo, got_hi = bootstrap_ci(values)
    defined = np.delete(np.arange(7), 3)
    np.testing.assert_allclose((got_lo[defined], got_hi[defined]), _rliable_ci(values[:, defined]), rtol=1e-12)
    np.testing.assert_allclose(
        (got_lo[3], got_hi[3]), np.ravel(_rliable_ci(np.delete(values[:, [3]], 1, axis=0))), rtol=1e-12
    )
    values[:, 5] = np.nan  # no run there: no band
    assert np.isnan(bootstrap_ci(values)[0][5])
    with pytest.raises(ValueError):
        bootstrap_ci(values, level=1.0)


def test_band_across_three_runs_is_the_ci_over_runs_not_members(tmp_path):
    paths = [write_run(tmp_path / f"run{r}.rrd", f"seed{r}", offset=OFFSETS[r]) for r in range(3)]
    fig = learning_curves_figure({"": {"PBRL": paths}}, grid_points=10, ci_level=0.8)  # grid = 0, 100, ..., 900
    ax = fig.axes[0]
    assert _legend(ax) == ["PBRL, 3 runs"]
    assert ax.get_title() == "episode return: mean, shaded 80% CI over runs"
    xs, lo, hi = _band(ax)
    np.testing.assert_array_equal(xs, 100.0 * np.arange(10))
    run_means = np.arange(10)[None, :] + np.asarray(OFFSETS)[:, None]  # [runs, grid]
    exp_lo, exp_hi = _rliable_ci(run_means, level=0.8)
    np.testing.assert_allclose(lo, exp_lo)
    np.testing.assert_allclose(hi, exp_hi)
    # not the member spread (min member .. max member), which is wider on both sides
    assert (lo > np.arange(10) + OFFSETS[0] - SPREAD).all() and (hi < np.arange(10) + OFFSETS[2] + SPREAD).all()
    np.testing.assert_allclose(ax.lines[0].get_ydata(), run_means.mean(axis=0))


def test_one_run_band_is_over_its_members(tmp_path):
    path = write_run(tmp_path / "run.rrd", "one", offset=2.0)
    ax = learning_curves_figure({"": {"PPO": [path]}}, grid_points=10).axes[0]
    assert _legend(ax) == ["PPO"]
    assert ax.get_title() == "episode return: mean, shaded min-max over members"
    _, lo, hi = _band(ax)
    np.testing.assert_allclose(lo, np.arange(10) + 2.0 - SPREAD)
    np.testing.assert_allclose(hi, np.arange(10) + 2.0 + SPREAD)


# -- evolution marks ----------------------------------------------------------------------------------
def test_evolutions_are_marked_on_the_curve(tmp_path):
    path = write_run(tmp_path / "run.rrd", "evo", offset=1.0, evolutions=(300, 600))
    runs, skipped = load_runs([path])
    assert not skipped
    # two exploit lines at 300 are one evolution; the resume event at 500 is none
    np.testing.assert_array_equal(evolution_steps(runs[0].events), [300.0, 600.0])
    np.testing.assert_array_equal(evolution_steps(runs[0].events, "iteration"), [3.0, 6.0])
    ax = learning_curves_figure({"": {"PBRL": [path]}}, grid_points=10).axes[0]
    marks = [line for line in ax.lines if line.get_gid() == EVOLUTION_GID]
    assert len(marks) == 1
    np.testing.assert_array_equal(marks[0].get_xdata(), [300.0, 600.0])
    np.testing.assert_allclose(marks[0].get_ydata(), [3.0 + 1.0, 6.0 + 1.0])  # on the mean curve
    assert _legend(ax) == ["PBRL", "evolution"]
    # a run without evolutions gets no marks and no legend entry
    plain = write_run(tmp_path / "plain.rrd", "plain")
    ax = learning_curves_figure({"": {"PPO": [plain]}}).axes[0]
    assert not [line for line in ax.lines if line.get_gid() == EVOLUTION_GID] and _legend(ax) == ["PPO"]


def test_library_calls_warn_and_skip_an_empty_segment(tmp_path):
    from pbrl_torchrl.plotting import SkippedSegmentWarning, plot_run, plot_runs

    good = write_run(tmp_path / "run.rrd", "r", evolutions=(300,))
    (tmp_path / "run.1.rrd").write_bytes(b"")
    with pytest.warns(SkippedSegmentWarning, match="run.1.rrd"):
        out = plot_runs({"PBRL": [good, tmp_path / "run.1.rrd"]}, out=tmp_path / "curves.png")
    assert out.stat().st_size > 1000
    with pytest.warns(SkippedSegmentWarning):
        assert [p.name for p in plot_run([good, tmp_path / "run.1.rrd"], tmp_path / "figs")] == [
            "episode_return.png",
            "loss_objective.png",
        ]
