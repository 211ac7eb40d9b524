"""Mixed exploration: the per-env sigma schedule, clamping, immediate effect of a mutation or an
exploit on the noise, and the uniform warm-up."""

import pytest
import torch
from tensordict import TensorDict

from pbrl_torchrl.modules.exploration import MixedGaussianNoise, mixed_sigmas, uniform_actions
from pbrl_torchrl.objectives.ddpg import DDPGSettings, PopulationDDPG, ddpg_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.population import exploit_

N, K, OBS, ACT = 3, 5, 4, 3


def hyperparameters():
    return TensorDict(
        {
            "actor_lr": torch.tensor([1e-4, 2e-4, 3e-4], dtype=torch.float64),
            "critic_lr": torch.tensor([1e-4, 2e-4, 3e-4], dtype=torch.float64),
            "sigma_min": torch.tensor([0.01, 0.05, 0.1], dtype=torch.float64),
            "sigma_max": torch.tensor([0.5, 0.8, 1.0], dtype=torch.float64),
        },
        [N],
    )


def test_sigma_schedule_is_the_papers_linspace_per_member():
    hp = hyperparameters()
    sig = mixed_sigmas(hp["sigma_min"], hp["sigma_max"], K)
    assert sig.shape == (N, K)
    for m in range(N):
        lo, hi = float(hp["sigma_min"][m]), float(hp["sigma_max"][m])
        for i in range(K):  # paper: sigma_i = sigma_min + (i - 1) / (N - 1) (sigma_max - sigma_min), i = 1..N
            assert sig[m, i].item() == pytest.approx(lo + i / (K - 1) * (hi - lo), abs=1e-12)
        torch.testing.assert_close(sig[m], torch.linspace(lo, hi, K, dtype=torch.float64))
    assert torch.equal(mixed_sigmas(hp["sigma_min"], hp["sigma_max"], 1)[:, 0], hp["sigma_min"])


def test_noise_module_adds_each_envs_sigma_and_clamps():
    hp = hyperparameters()
    noise = MixedGaussianNoise(hp, N, generator=torch.Generator().manual_seed(0))
    action = torch.zeros(N * K, ACT)
    out = noise(TensorDict({"action": action.clone()}, [N * K]))["action"]
    eps = torch.randn(N, K, ACT, generator=torch.Generator().manual_seed(0))
    expected = (mixed_sigmas(hp["sigma_min"], hp["sigma_max"], K).float().unsqueeze(-1) * eps).clamp(-1, 1)
    torch.testing.assert_close(out, expected.reshape(N * K, ACT))
    # statistically too: many action dims, the empirical std of env i is sigma_i
    wide = MixedGaussianNoise(hp, N, generator=torch.Generator().manual_seed(1), low=-100, high=100)
    sample = wide.add_noise(torch.zeros(N, K, 20000))
    torch.testing.assert_close(
        sample.std(-1), mixed_sigmas(hp["sigma_min"], hp["sigma_max"], K).float(), rtol=0.03, atol=0
    )
    # clamped to [-1, 1] near the bounds
    near = noise.add_noise(torch.full((N * K, ACT), 0.99))
    assert near.max() <= 1.0 and near.min() >= -1.0 and (near == 1.0).any()


def test_mutated_and_exploited_bounds_take_effect_at_the_next_step():
    settings = DDPGSettings(hidden=[8], batch_size=8, buffer_size=100, warmup_steps=0)
    ddpg = PopulationDDPG(
        AlgorithmSpec(
            N, OBS, ACT, settings, hyperparameters(), envs_per_member=K, space=ddpg_hyperparameter_space(), seed=0
        )
    )
    policy = ddpg.policy()
    obs = TensorDict({"observation": torch.randn(K, OBS).repeat(N, 1)}, [N * K])  # same obs for every member

    def noise_of_next_step():
        det = ddpg.policy(deterministic=True)(obs.clone())["action"].reshape(N, K, ACT)
        state = ddpg.generator.get_state()
        act = policy(obs.clone())["action"].reshape(N, K, ACT)
        ddpg.generator.set_state(state)
        eps = torch.randn(N, K, ACT, generator=ddpg.generator)
        return det, act, eps

    det, act, eps = noise_of_next_step()
    torch.testing.assert_close(act, (det + ddpg.noise_sigmas().float().unsqueeze(-1) * eps).clamp(-1, 1))
    # a mutation written into the hyperparameters is read by the very next env step
    ddpg.hyperparameters["sigma_max"][0] = 0.6
    ddpg.apply_hyperparameters()
    assert ddpg.noise_sigmas()[0, -1].item() == pytest.approx(0.6)
    # exploit: member 1 copies member 2 and gets mutated bounds
    new = TensorDict(
        {
            k: torch.tensor([v], dtype=torch.float64)
            for k, v in {"actor_lr": 2.5e-4, "critic_lr": 2.5e-4, "sigma_min": 0.07, "sigma_max": 0.9}.items()
        },
        [1],
    )
    exploit_(ddpg, torch.tensor([1]), torch.tensor([2]), new)
    torch.testing.assert_close(ddpg.noise_sigmas()[1], torch.linspace(0.07, 0.9, K, dtype=torch.float64))
    det, act, eps = noise_of_next_step()
    torch.testing.assert_close(det[1], det[2])  # the child acts with the parent's weights and normalizer
    torch.testing.assert_close(act[1], (det[1] + torch.linspace(0.07, 0.9, K).unsqueeze(-1) * eps[1]).clamp(-1, 1))


def test_warmup_actions_are_uniform_then_the_actor_takes_over():
    settings = DDPGSettings(hidden=[8], batch_size=8, buffer_size=400, warmup_steps=3)
    ddpg = PopulationDDPG(
        AlgorithmSpec(
            N, OBS, ACT, settings, hyperparameters(), envs_per_member=K, space=ddpg_hyperparameter_space(), seed=0
        )
    )
    policy = ddpg.policy()
    obs = TensorDict({"observation": torch.randn(N * K, OBS)}, [N * K])
    assert ddpg.in_warmup
    state = ddpg.generator.get_state()
    act = policy(obs.clone())["action"]
    ddpg.generator.set_state(state)
    torch.testing.assert_close(act, uniform_actions((N * K, ACT), generator=ddpg.generator))
    many = torch.stack([policy(obs.clone())["action"] for _ in range(200)])
    assert many.min() >= -1 and many.max() <= 1 and many.min() < -0.95 and many.max() > 0.95
    # after `warmup_steps` stored per-env steps, the noisy actor acts
    step = TensorDict(
        {
            "observation": obs["observation"],
            "action": act,
            "next": {
                "observation": obs["observation"],
                "reward": torch.zeros(N * K, 1),
                "done": torch.zeros(N * K, 1, dtype=torch.bool),
                "terminated": torch.zeros(N * K, 1, dtype=torch.bool),
            },
        },
        [N * K],
    )
    for _ in range(3):
        ddpg.update(step.unsqueeze(-1))
    assert not ddpg.in_warmup
    det = ddpg.policy(deterministic=True)(obs.clone())["action"]
    state = ddpg.generator.get_state()
    noisy = policy(obs.clone())["action"]
    ddpg.generator.set_state(state)
    eps = torch.randn(
        N, K, ACT, generator=ddpg.generator
    )  # the actor's action plus each env's noise, not a uniform draw
    expected = (det.reshape(N, K, ACT) + ddpg.noise_sigmas().float().unsqueeze(-1) * eps).clamp(-1, 1)
    torch.testing.assert_close(noisy, expected.reshape(N * K, ACT))
    assert not torch.equal(noisy, det)
    torch.testing.assert_close(ddpg.policy(deterministic=True)(obs.clone())["action"], det)
