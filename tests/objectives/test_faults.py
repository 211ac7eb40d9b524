"""A member whose loss, gradients or observations go non-finite is isolated, skipped and flagged."""

import pytest
import torch
from ppo_batches import N, random_batch

from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.population import PerturbMutation, PopulationTrainer


def make_ppo(fused=True):
    space = ppo_hyperparameter_space()
    return PopulationPPO(
        AlgorithmSpec(
            N,
            3,
            2,
            PPOSettings(hidden=[8, 8], minibatch_size=32, epochs=2, fused_update=fused),
            space.sample(N, torch.Generator().manual_seed(0)),
            space=space,
            seed=0,
        )
    )


@pytest.mark.parametrize("fused", [True, False], ids=["fused", "torchrl"])
def test_nan_observation_in_one_member_leaves_others_bit_identical(fused):
    clean, faulty = make_ppo(fused=fused), make_ppo(fused=fused)
    batch = random_batch(0)
    bad = batch.clone()
    bad["observation"][2, 1, 3, 0] = float("nan")
    clean.update(batch)
    metrics = faulty.update(bad)
    assert faulty.failed.tolist() == [False, False, True, False]
    assert metrics["failed"].tolist() == [0.0, 0.0, 1.0, 0.0]
    for key, p_clean in clean.params.items(True, True):
        p_bad = faulty.params.get(key)
        for i in (0, 1, 3):
            assert torch.equal(p_clean[i], p_bad[i]), f"member {i} {key} affected by member 2's NaN"
        assert torch.isfinite(p_bad[2]).all(), f"member 2 {key} got a non-finite update"
    for key, s_clean in clean.optimizer.state.items(True, True):
        s_bad = faulty.optimizer.state.get(key)
        assert torch.equal(s_clean[[0, 1, 3]], s_bad[[0, 1, 3]]), key
    assert torch.isfinite(faulty.normalizer.state["mean"]).all()
    assert torch.equal(clean.normalizer.state["mean"][[0, 1, 3]], faulty.normalizer.state["mean"][[0, 1, 3]])


@pytest.mark.parametrize("fused", [True, False], ids=["fused", "torchrl"])
def test_nan_gradient_in_one_member_is_skipped_on_that_step(fused):
    """docs/reliability.md: the failed member's update is dropped (parameters, Adam moments and step
    count stay), the others' are bit-identical to a run without the fault (an unpoisoned twin)."""
    ppo, twin = make_ppo(fused=fused), make_ppo(fused=fused)
    ppo.update(random_batch(0))
    twin.update(random_batch(0))
    before = ppo.params.clone()
    adam_before = ppo.optimizer.state.clone()
    first = ppo.optimizer.params[0]

    def poison(grad):
        grad = grad.clone()
        grad[1] = float("nan")
        return grad

    hook = first.register_hook(poison)
    try:
        ppo.update(random_batch(1))
    finally:
        hook.remove()
    twin.update(random_batch(1))
    assert ppo.failed.tolist() == [False, True, False, False] and not twin.failed.any()
    healthy = [0, 2, 3]
    for key, p in ppo.params.items(True, True):
        assert torch.equal(p[1], before.get(key)[1]), f"failed member 1 was updated: {key}"
        assert torch.equal(p[healthy], twin.params.get(key)[healthy]), (
            f"healthy members differ from the unpoisoned run: {key}"
        )
    changed = [
        key for key, p in twin.params.items(True, True) if p.requires_grad and not torch.equal(p[1], before.get(key)[1])
    ]
    assert changed, "the unpoisoned twin's member 1 did not move: the step would prove nothing"
    for key, s in ppo.optimizer.state.items(True, True):
        assert torch.equal(s[1], adam_before.get(key)[1]), f"failed member 1's optimizer state {key} changed"
        assert torch.equal(s[healthy], twin.optimizer.state.get(key)[healthy]), f"healthy optimizer state {key} differs"


@pytest.mark.parametrize("fused", [True, False], ids=["fused", "torchrl"])
def test_failed_member_gets_minus_inf_fitness_and_is_replaced_next_evolution(fused):
    ppo = make_ppo(fused=fused)
    space = ppo.space
    pbt = PopulationTrainer(ppo, space, PerturbMutation(), n_start=0, n_evo=N * 16, seed=0)
    bad = random_batch(0)
    bad["next", "reward"][3, 0, 0, 0] = float("nan")  # e.g. a broken reward in member 3's envs
    ppo.update(bad)
    assert ppo.failed[3]
    batch = random_batch(2)
    batch["next", "done"] = torch.zeros_like(batch["next", "done"])
    batch["next", "done"][:, 0, 5] = True
    batch["next", "episode_reward"] = torch.full_like(batch["next", "reward"], 100.0)  # member 3 scores best...
    batch["next", "episode_reward"][:3] = 1.0
    plan = pbt.step(batch)
    assert plan is not None and plan.children.tolist() == [3]  # ...but failed ranks last
    assert not ppo.failed.any()  # the child inherited its healthy parent's state
    assert torch.isfinite(pbt.fitness.fitness()).all()
