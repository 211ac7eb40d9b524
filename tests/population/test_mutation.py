import math

import pytest
import torch
from tensordict import TensorDict

from pbrl_torchrl.population import (
    DexPBTMutation,
    Hyperparameter,
    HyperparameterSpace,
    PerturbMutation,
    ResampleMutation,
)

N = 20000


def space(low=0.0001, high=100.0, scale="linear"):
    return HyperparameterSpace(
        [
            Hyperparameter("x", low, high, min(max(1.0, low), high), scale=scale),
            Hyperparameter("y", 1e-4, 1e-2, 1e-3, scale="log"),
        ]
    )


def parents(x=1.0, y=1e-3):
    return TensorDict(
        {"x": torch.full((N,), x, dtype=torch.float64), "y": torch.full((N,), y, dtype=torch.float64)}, [N]
    )


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def test_perturb_continuous_is_uniform_between_factors():
    out = PerturbMutation(0.8, 1.2)(parents(), space(), gen())
    f = out["x"]
    assert f.min() >= 0.8 and f.max() <= 1.2
    assert abs(f.mean().item() - 1.0) < 0.005
    # U(0.8, 1.2) has variance 0.4^2 / 12
    assert abs(f.var().item() - 0.4**2 / 12) < 0.0005
    # every decile is populated about equally (a discrete {0.8, 1.2} draw would fail this)
    hist = torch.histc(f.float(), bins=10, min=0.8, max=1.2)
    assert (hist / N - 0.1).abs().max() < 0.01


def test_perturb_discrete_takes_only_the_two_factors():
    f = PerturbMutation(0.8, 1.2, discrete=True)(parents(), space(), gen())["x"]
    values = set(torch.round(f * 1e6).div(1e6).unique().tolist())
    assert values == {0.8, 1.2}
    assert abs((f == 0.8).double().mean().item() - 0.5) < 0.02


def test_resample_linear_and_log_uniform():
    s = space(low=2.0, high=6.0)
    out = ResampleMutation()(parents(), s, gen())
    x, y = out["x"], out["y"]
    assert x.min() >= 2.0 and x.max() <= 6.0 and abs(x.mean().item() - 4.0) < 0.03
    # log-uniform: log10(y) uniform on [-4, -2], so the median is 1e-3, not 5e-3
    ly = torch.log10(y)
    assert ly.min() >= -4 - 1e-9 and ly.max() <= -2 + 1e-9
    assert abs(ly.mean().item() + 3.0) < 0.02
    assert abs(y.median().item() - 1e-3) < 1e-4


def test_dexpbt_probability_direction_and_magnitude():
    out = DexPBTMutation(prob=0.5, mu_min=1.1, mu_max=1.5)(parents(), space(), gen())
    ratio = out["x"]
    unchanged = ratio == 1.0
    assert abs(unchanged.double().mean().item() - 0.5) < 0.02
    up, down = ratio[ratio > 1], ratio[ratio < 1]
    assert abs(up.numel() / N - 0.25) < 0.02 and abs(down.numel() / N - 0.25) < 0.02
    assert up.min() >= 1.1 and up.max() <= 1.5
    inv = 1 / down
    assert inv.min() >= 1.1 - 1e-9 and inv.max() <= 1.5 + 1e-9
    assert abs(up.mean().item() - 1.3) < 0.01 and abs(inv.mean().item() - 1.3) < 0.01


@pytest.mark.parametrize("mutation", [PerturbMutation(0.5, 3.0), DexPBTMutation(prob=1.0, mu_min=2.0, mu_max=3.0)])
def test_clamping_on_and_off(mutation):
    s = HyperparameterSpace([Hyperparameter("x", 0.9, 1.1, 1.0), Hyperparameter("y", 1e-4, 1e-2, 1e-3, scale="log")])
    p = parents(1.0, 9e-3)
    clamped = mutation(p, s, gen())
    assert clamped["x"].min() >= 0.9 and clamped["x"].max() <= 1.1 and clamped["y"].max() <= 1e-2
    assert (clamped["x"] == 1.1).any() or (clamped["x"] == 0.9).any()
    mutation.clamp = False
    free = mutation(p, s, gen())
    assert free["x"].max() > 1.1 or free["x"].min() < 0.9
    mutation.clamp = True


@pytest.mark.parametrize("mutation", [PerturbMutation(), ResampleMutation(), DexPBTMutation()])
def test_same_seed_same_mutation(mutation):
    a = mutation(parents(), space(), gen(3))
    b = mutation(parents(), space(), gen(3))
    c = mutation(parents(), space(), gen(4))
    assert torch.equal(a["x"], b["x"]) and torch.equal(a["y"], b["y"])
    assert not torch.equal(a["x"], c["x"])


def test_space_validation_messages():
    with pytest.raises(ValueError, match="low .* must be < high"):
        Hyperparameter("lr", 1e-3, 1e-4, 1e-3)
    with pytest.raises(ValueError, match="log scale needs low > 0"):
        Hyperparameter("lr", 0.0, 1e-3, 1e-4, scale="log")
    with pytest.raises(ValueError, match="duplicate"):
        HyperparameterSpace([Hyperparameter("a", 0, 1, 0.5), Hyperparameter("a", 0, 1, 0.5)])
    with pytest.raises(KeyError, match="missing \\['y'\\]"):
        space().check(TensorDict({"x": torch.ones(2, dtype=torch.float64)}, [2]))


def test_prior_sample_log_scale_matches_independent_computation():
    s = HyperparameterSpace([Hyperparameter("lr", 1e-4, 1e-2, 1e-3, scale="log")])
    g = torch.Generator().manual_seed(11)
    got = s.sample(5, g)["lr"]
    u = torch.rand(5, generator=torch.Generator().manual_seed(11), dtype=torch.float64)
    expected = torch.tensor(
        [math.exp(math.log(1e-4) + ui * (math.log(1e-2) - math.log(1e-4))) for ui in u.tolist()], dtype=torch.float64
    )
    torch.testing.assert_close(got, expected, rtol=1e-12, atol=0)


@pytest.mark.parametrize(
    "mutation", [PerturbMutation(), ResampleMutation(), DexPBTMutation()], ids=["perturb", "resample", "dexpbt"]
)
def test_a_frozen_hyperparameter_is_inherited_and_the_others_mutate_exactly_as_before(mutation):
    free = HyperparameterSpace([Hyperparameter("x", 0.1, 10.0, 1.0), Hyperparameter("y", 0.1, 10.0, 1.0)])
    frozen = HyperparameterSpace(
        [Hyperparameter("x", 0.1, 10.0, 1.0), Hyperparameter("y", 0.1, 10.0, 1.0, mutable=False)]
    )
    parents = TensorDict(
        {"x": torch.tensor([2.0, 3.0], dtype=torch.float64), "y": torch.tensor([4.0, 5.0], dtype=torch.float64)}, [2]
    )
    a = mutation(parents, free, torch.Generator().manual_seed(3))
    b = mutation(parents, frozen, torch.Generator().manual_seed(3))
    assert torch.equal(b["y"], parents["y"]) and not torch.equal(a["y"], parents["y"])
    assert torch.equal(a["x"], b["x"])  # same draws for the mutable key
    assert frozen.mutable_names == ["x"]
