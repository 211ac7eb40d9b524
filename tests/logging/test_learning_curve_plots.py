"""plot_runs / plot_run write real (non-blank) PNGs; forward-fill alignment is correct."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from pbrl_torchrl.logging import RunLogger
from pbrl_torchrl.plotting import aligned_member_curves, plot_run, plot_runs


def _write(path, n, rid, slope, iters=30, nan_every=3):
    rng = np.random.default_rng(sum(rid.encode()))
    with RunLogger(path, n, recording_id=rid, flush_every=7) as lg:
        for it in range(iters):
            ret = slope * it + rng.normal(size=n)
            ret[(np.arange(n) + it) % nan_every == 0] = np.nan  # members finish episodes at different times
            lg.log_member_scalars(it, 512 * it, {"episode_return": ret, "loss_objective": rng.normal(size=n)})
    return path


def _assert_real_png(path):
    assert path.exists() and path.stat().st_size > 2000
    img = np.asarray(Image.open(path).convert("RGB"))
    assert img.shape[0] > 100 and img.shape[1] > 100
    colors = np.unique(img.reshape(-1, 3), axis=0)
    assert len(colors) > 10, f"{path} looks blank ({len(colors)} colours)"
    # something other than white/grey/black is drawn (the curves and bands)
    saturated = (img.max(axis=2).astype(int) - img.min(axis=2)) > 60
    assert saturated.mean() > 0.002


def test_plot_runs_png(tmp_path):
    base = [_write(tmp_path / f"ppo{s}.rrd", 2, f"ppo-{s}", 1.0) for s in range(2)]
    pbrl = [_write(tmp_path / "pbrl.rrd", 4, "pbrl", 2.0)]
    pbrl.append(_write(tmp_path / "pbrl.1.rrd", 4, "pbrl", 2.0, iters=40))  # a segment of the same run
    for band in ("minmax", "std"):
        out = plot_runs(
            {"PPO baseline (2 seeds x 2)": base, "PBRL n=4": pbrl},
            metric="episode_return",
            out=tmp_path / f"curves_{band}.png",
            band=band,
        )
        _assert_real_png(out)
    with pytest.raises(ValueError):
        plot_runs({"x": base}, out=tmp_path / "bad.png", band="iqr")


def test_plot_run_one_png_per_metric(tmp_path):
    path = _write(tmp_path / "run.rrd", 4, "one", 1.0)
    outs = plot_run(path, tmp_path / "figs")
    assert sorted(p.name for p in outs) == ["episode_return.png", "loss_objective.png"]
    for p in outs:
        _assert_real_png(p)


def test_forward_fill_alignment():
    a = (np.array([0.0, 10.0, 20.0]), np.array([1.0, 2.0, 3.0]))
    b = (np.array([5.0, 15.0]), np.array([10.0, 20.0]))
    grid, curves = aligned_member_curves([a, b], grid_points=5)  # grid 0, 5, 10, 15, 20
    np.testing.assert_array_equal(grid, [0.0, 5.0, 10.0, 15.0, 20.0])
    np.testing.assert_array_equal(curves[0], [1.0, 1.0, 2.0, 2.0, 3.0])
    # b: undefined before its first point and after its last one (no flat extension)
    np.testing.assert_array_equal(curves[1], [np.nan, 10.0, 10.0, 20.0, np.nan])
