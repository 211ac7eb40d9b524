import pytest
import torch

from pbrl_torchrl.population import plan_exploit, quantile_size, rank_members


@pytest.mark.parametrize(
    "n,expected",
    [
        (1, 0),
        (2, 1),
        (3, 1),
        (4, 1),
        (5, 1),
        (6, 1),
        (7, 1),
        (8, 2),
        (9, 2),
        (10, 2),
        (11, 2),
        (12, 3),
        (13, 3),
        (14, 3),
        (15, 3),
        (16, 4),
    ],
)
def test_quantile_sizes(n, expected):
    assert quantile_size(n, 0.25) == expected
    k = quantile_size(n, 0.25)
    assert 2 * k <= n


def test_quantile_size_uses_exact_decimal_arithmetic():
    assert quantile_size(100, 0.29) == 29  # 100 * 0.29 == 28.999999999999996 in floating point
    assert quantile_size(10, 0.3) == 3 and quantile_size(7, 0.5) == 3 and quantile_size(3, 0.1) == 1


def test_quantile_validation():
    with pytest.raises(ValueError, match="quantile must be in"):
        quantile_size(4, 0.6)
    with pytest.raises(ValueError, match="population size must be >= 1"):
        quantile_size(0, 0.25)


def test_plan_replaces_bottom_with_top():
    fitness = torch.tensor([5.0, 1.0, 7.0, 3.0, 2.0, 8.0, 0.0, 6.0], dtype=torch.float64)
    plan = plan_exploit(fitness, 0.25, torch.Generator().manual_seed(0))
    assert set(plan.top.tolist()) == {5, 2}
    assert set(plan.bottom.tolist()) == {6, 1}
    assert set(plan.children.tolist()) == {6, 1}
    assert set(plan.parents.tolist()) <= {5, 2}
    assert plan.ranking.tolist() == [5, 2, 7, 0, 3, 4, 1, 6]


def test_n1_never_plans_and_n2_copies_the_better():
    assert len(plan_exploit(torch.tensor([1.0]), 0.25, torch.Generator())) == 0
    plan = plan_exploit(torch.tensor([1.0, 3.0]), 0.25, torch.Generator())
    assert plan.children.tolist() == [0] and plan.parents.tolist() == [1]
    plan3 = plan_exploit(torch.tensor([2.0, 3.0, 1.0]), 0.25, torch.Generator())
    assert plan3.children.tolist() == [2] and plan3.parents.tolist() == [1]


def test_nan_and_failed_rank_last():
    fitness = torch.tensor([float("nan"), 1.0, float("-inf"), 2.0], dtype=torch.float64)
    ranking = rank_members(fitness, torch.Generator().manual_seed(0))
    assert ranking[:2].tolist() == [3, 1]
    assert set(ranking[2:].tolist()) == {0, 2}


def test_ties_are_broken_randomly_but_reproducibly():
    fitness = torch.zeros(8, dtype=torch.float64)
    firsts = {int(rank_members(fitness, torch.Generator().manual_seed(s))[0]) for s in range(40)}
    assert len(firsts) > 4  # not always member 0
    a = rank_members(fitness, torch.Generator().manual_seed(5))
    b = rank_members(fitness, torch.Generator().manual_seed(5))
    assert torch.equal(a, b)


def test_parents_are_drawn_uniformly_from_top():
    fitness = torch.arange(16, dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    counts = torch.zeros(16)
    for _ in range(500):
        plan = plan_exploit(fitness, 0.25, g)
        counts.index_add_(0, plan.parents, torch.ones(len(plan)))
    top = counts[12:]
    assert counts[:12].sum() == 0
    assert (top / top.sum() - 0.25).abs().max() < 0.03


def test_a_member_without_finite_fitness_is_never_a_parent():
    g = torch.Generator().manual_seed(0)
    assert len(plan_exploit(torch.tensor([float("nan")] * 4, dtype=torch.float64), 0.25, g)) == 0
    plan = plan_exploit(torch.tensor([float("nan"), 1.0, float("-inf"), 3.0], dtype=torch.float64), 0.5, g)
    assert set(plan.parents.tolist()) <= {1, 3} and len(plan) == 2
    assert set(plan.children.tolist()) == {0, 2}
