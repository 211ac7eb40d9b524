"""PopulationAdam == torch.optim.Adam per member; per-member clipping == clip_grad_norm_ per member."""

import pytest
import torch

from pbrl_torchrl.objectives.lr_schedule import adapt_learning_rate
from pbrl_torchrl.objectives.optim import PopulationAdam, clip_grad_norm_per_member_, finite_per_member


def test_population_adam_matches_torch_adam_for_each_member():
    torch.manual_seed(0)
    n = 3
    lrs = torch.tensor([1e-3, 5e-3, 2e-2])
    w = torch.nn.Parameter(torch.randn(n, 4, 5))
    b = torch.nn.Parameter(torch.randn(n, 5))
    opt = PopulationAdam([w, b], lr=lrs)
    refs = [(torch.nn.Parameter(w[i].detach().clone()), torch.nn.Parameter(b[i].detach().clone())) for i in range(n)]
    ref_opts = [torch.optim.Adam(list(r), lr=float(lrs[i]), foreach=False) for i, r in enumerate(refs)]
    g = torch.Generator().manual_seed(1)
    for _ in range(25):
        gw, gb = torch.randn(n, 4, 5, generator=g), torch.randn(n, 5, generator=g)
        w.grad, b.grad = gw.clone(), gb.clone()
        opt.step()
        for i in range(n):
            refs[i][0].grad, refs[i][1].grad = gw[i].clone(), gb[i].clone()
            ref_opts[i].step()
    for i in range(n):
        torch.testing.assert_close(w.data[i], refs[i][0].data, rtol=1e-6, atol=1e-7)
        torch.testing.assert_close(b.data[i], refs[i][1].data, rtol=1e-6, atol=1e-7)
        state = ref_opts[i].state[refs[i][0]]
        torch.testing.assert_close(opt.state["exp_avg", "0"][i], state["exp_avg"])
        torch.testing.assert_close(opt.state["exp_avg_sq", "0"][i], state["exp_avg_sq"])
        assert opt.state["step"][i].item() == state["step"].item() == 25


def test_inactive_members_are_untouched():
    w = torch.nn.Parameter(torch.ones(3, 2))
    opt = PopulationAdam([w], lr=0.1)
    w.grad = torch.ones(3, 2)
    before = w.data.clone()
    opt.step(active=torch.tensor([True, False, True]))
    assert torch.equal(w.data[1], before[1]) and opt.state["step"][1] == 0
    assert not torch.equal(w.data[0], before[0]) and opt.state["step"][0] == 1


def test_per_member_clipping_equals_torch_clip_per_member():
    torch.manual_seed(0)
    n = 4
    p1, p2 = torch.nn.Parameter(torch.zeros(n, 3, 3)), torch.nn.Parameter(torch.zeros(n, 7))
    g1, g2 = torch.randn(n, 3, 3), torch.randn(n, 7)
    g1[2] *= 1000  # member 2 explodes: it must not shrink anyone else
    p1.grad, p2.grad = g1.clone(), g2.clone()
    norms = clip_grad_norm_per_member_([p1, p2], max_norm=1.0)
    for i in range(n):
        r1, r2 = torch.nn.Parameter(torch.zeros(3, 3)), torch.nn.Parameter(torch.zeros(7))
        r1.grad, r2.grad = g1[i].clone(), g2[i].clone()
        ref_norm = torch.nn.utils.clip_grad_norm_([r1, r2], max_norm=1.0)
        torch.testing.assert_close(norms[i], ref_norm)
        torch.testing.assert_close(p1.grad[i], r1.grad)
        torch.testing.assert_close(p2.grad[i], r2.grad)


def test_kl_adaptive_lr_rule():
    lr = torch.tensor([1e-3, 1e-3, 1e-3, 1e-6, 1e-2, 1e-3], dtype=torch.float32)
    thr = torch.full((6,), 0.01)
    kl = torch.tensor([0.03, 0.001, 0.01, 0.001, 0.001, float("nan")])
    new = adapt_learning_rate(lr, kl, thr, factor=1.5, min_lr=1e-6, max_lr=1e-2)
    expected = torch.tensor([1e-3 / 1.5, 1.5e-3, 1e-3, 1.5e-6, 1e-2, 1e-3])
    torch.testing.assert_close(new, expected)
    # bounds
    assert adapt_learning_rate(torch.tensor([1e-6]), torch.tensor([1.0]), torch.tensor([0.01])).item() == pytest.approx(
        1e-6, rel=1e-6
    )
    assert adapt_learning_rate(torch.tensor([1e-2]), torch.tensor([0.0]), torch.tensor([0.01])).item() == pytest.approx(
        1e-2, rel=1e-6
    )


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_finite_per_member_flags_exactly_the_members_with_a_non_finite_value(bad):
    """The float64-sum check against an elementwise isfinite, member by member."""
    g = torch.Generator().manual_seed(0)
    tensors = [
        torch.randn(6, 5, 4, generator=g),
        None,
        torch.randn(6, 3, generator=g) * 1e30,
        torch.randn(6, generator=g),
    ]
    tensors[0][1, 2, 3] = bad
    tensors[2][4, 0] = bad
    tensors[3][4] = -bad  # member 4: +inf and -inf (or NaN twice) in different tensors
    expected = torch.stack([torch.isfinite(t.reshape(6, -1)).all(1) for t in tensors if t is not None]).all(0)
    assert expected.tolist() == [True, False, True, True, False, True]
    assert torch.equal(finite_per_member(tensors), expected)


def test_finite_per_member_does_not_overflow_on_large_finite_values():
    big = [torch.full((2, 1000), 3e38), torch.full((2, 10), -3e38), torch.full((2, 100_000), 6e4, dtype=torch.float16)]
    assert finite_per_member(big).all()
