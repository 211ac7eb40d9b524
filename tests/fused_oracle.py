"""The oracle both fused off-policy losses are checked with (tests/offpolicy/test_fused_*.py): a
fused population and a reference one (TorchRL's loss under vmap), built identically, fed the same
batches from the same global RNG states, must agree on one step's loss values and gradients and
on every parameter after 3 more full updates (1e-5)."""

import torch
from tensordict import TensorDict

N, K, OBS, ACT = 4, 2, 5, 3


def perturb_targets_(algo, seed: int = 5) -> None:
    """Targets that differ from the online networks (so a mix-up of the two shows)."""
    with torch.no_grad():
        g = torch.Generator().manual_seed(seed)
        for key, value in algo.params.items(True, True):
            if isinstance(key, tuple) and key[0].startswith("target_"):
                value.add_(0.05 * torch.randn(value.shape, generator=g))


def batch(seed: int) -> TensorDict:
    """One collected step of the whole population (``[N * K, 1]``) with dones and terminations."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(N * K, 1, OBS, generator=g)
    done = torch.rand(N * K, 1, 1, generator=g) < 0.25
    term = done & (torch.rand(N * K, 1, 1, generator=g) < 0.5)
    return TensorDict(
        {
            "observation": obs,
            "action": torch.rand(N * K, 1, ACT, generator=g) * 2 - 1,
            "next": {
                "observation": obs + 0.3,
                "reward": torch.randn(N * K, 1, 1, generator=g),
                "done": done,
                "terminated": term,
            },
        },
        [N * K, 1],
    )


def _update_both(fused, ref, steps) -> None:
    for i in steps:
        torch.manual_seed(100 + i)
        fused.update(batch(i))
        torch.manual_seed(100 + i)
        ref.update(batch(i))


def assert_fused_matches_reference(fused, ref, keys: tuple[str, ...]) -> None:
    """``keys``: the loss outputs compared; the loss terms summed for the gradients are
    ``fused.loss_terms``."""
    _update_both(fused, ref, range(6))  # fills the replay past the warm-up
    assert fused.gradient_steps == ref.gradient_steps > 0
    # one step's loss values and gradients on the same prepared sample, from the same RNG state
    sample = fused.prepare(fused.replay.sample(32, generator=torch.Generator().manual_seed(9)))
    torch.manual_seed(7)
    out_f = fused.update_loss(sample)
    torch.manual_seed(7)
    out_r = ref.update_loss(sample.clone())
    for key in keys:
        torch.testing.assert_close(out_f[key], out_r[key], rtol=1e-5, atol=1e-5, msg=key)
    grads = []
    for algo, out in ((fused, out_f), (ref, out_r)):
        for opt in algo.optimizers.values():
            opt.zero_grad()
        sum(out[t] for t in algo.loss_terms).sum().backward()
        grads.append([p.grad.clone() for opt in algo.optimizers.values() for p in opt.params])
    assert len(grads[0]) == len(grads[1]) > 0
    for a, b in zip(*grads):
        assert a.abs().sum() > 0  # every parameter gets a gradient
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    # parameters after 3 more full updates (gradient steps, Adam, soft targets)
    _update_both(fused, ref, range(6, 9))
    for key, value in ref.params.items(True, True):
        torch.testing.assert_close(fused.params.get(key), value, rtol=1e-5, atol=1e-5, msg=str(key))
