"""The report's statistics against direct computations: numpy's bootstrap with the same draws,
scipy's trimmed mean, pairwise counting, and rliable's own functions called directly."""

import numpy as np
import pytest
import scipy.stats

from pbrl_torchrl.experiments.statistics import aggregate_estimates, improvement_probabilities

X = np.array([3.0, 1.0, 4.0, 1.5, 5.0, 9.0, 2.0, 6.0])
Y = np.array([2.0, 0.5, 4.0, 1.0, 3.0, 2.5, 1.0, 3.5])


def numpy_bootstrap(stat, arrays, reps, seed, level=0.95):
    """rliable's stratified bootstrap for one task, written out: per resample, one draw of agent
    indices per array (each array resampled on its own) from numpy's global generator, then percentiles."""
    np.random.seed(seed)
    values = []
    for _ in range(reps):
        draws = [np.random.choice(len(a), (len(a), 1), replace=True) for a in arrays]
        values.append(stat(*[a.reshape(-1, 1)[idx, 0] for a, idx in zip(arrays, draws)]))
    return np.percentile(values, [50 * (1 - level), 50 * (1 + level)], axis=0)


def test_point_estimates_are_mean_iqm_and_best():
    est = aggregate_estimates({"x": X}, reps=50)["x"]
    assert est["mean"][0] == pytest.approx(X.mean())
    assert est["iqm"][0] == pytest.approx(scipy.stats.trim_mean(X, 0.25))
    assert est["best"][0] == X.max()


def test_intervals_equal_a_numpy_bootstrap_with_the_same_draws():
    est = aggregate_estimates({"x": X}, reps=400, seed=11)["x"]
    lo, hi = numpy_bootstrap(
        lambda s: np.array([s.mean(), scipy.stats.trim_mean(s.ravel(), 0.25), s.max()]), [X], 400, 11
    )
    for i, name in enumerate(("mean", "iqm", "best")):
        assert est[name][1:] == pytest.approx((lo[i], hi[i])), name
    assert est["mean"][1] < X.mean() < est["mean"][2]


def test_probability_of_improvement_is_the_pairwise_win_rate_with_ties_as_half():
    direct = np.mean([(x > y) + 0.5 * (x == y) for x in X for y in Y])
    (p, lo, hi) = improvement_probabilities({"x": X, "y": Y}, "y", reps=300, seed=3)["x"]
    assert p == pytest.approx(direct)
    win = lambda a, b: np.mean((a[:, None] > b[None, :]) + 0.5 * (a[:, None] == b[None, :]))  # noqa: E731
    assert (lo, hi) == pytest.approx(tuple(numpy_bootstrap(win, [X, Y], 300, 3)))


def test_matches_rliable_called_directly():
    from rliable import library as rly
    from rliable import metrics

    np.random.seed(5)
    points, intervals = rly.get_interval_estimates(
        {"x": X.reshape(-1, 1)}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=200
    )
    est = aggregate_estimates({"x": X}, reps=200, seed=5)["x"]["iqm"]
    assert est == pytest.approx((points["x"][0], intervals["x"][0, 0], intervals["x"][1, 0]))


def test_the_global_numpy_generator_is_left_as_it_was():
    np.random.seed(123)
    expected = np.random.rand()
    np.random.seed(123)
    aggregate_estimates({"x": X}, reps=20, seed=9)
    assert np.random.rand() == expected
