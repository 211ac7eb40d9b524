"""A setting tuned per member (``population.hyperparameters.<setting>: {low, high}``) is applied
exactly: member ``i`` of a population whose members hold different values trains as a
population whose setting is member ``i``'s value for everyone (the scalar path, itself
oracle-tested against TorchRL), for PPO, SAC and DDPG, on the fused and TorchRL loss paths.
PPO's coefficients are also read back against TorchRL's ``ClipPPOLoss`` and ``GAE`` built with
the member's own numbers."""

import pytest
import torch
from offpolicy_batches import collected_batch
from ppo_batches import loss_batch
from ppo_batches import random_batch as ppo_batch
from tensordict import TensorDict
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from pbrl_torchrl.objectives.ddpg import DDPGSettings, PopulationDDPG, ddpg_hyperparameter_space
from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.sac import PopulationSAC, SACSettings, sac_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.population import exploit_
from pbrl_torchrl.population.hyperparameters import Hyperparameter, HyperparameterSpace

N, OBS, ACT, K = 4, 3, 2, 2

#: per algorithm: (population, settings, default space, {setting: its members' values})
CASES = {
    "ppo": (
        PopulationPPO,
        PPOSettings,
        ppo_hyperparameter_space,
        {
            "clip_epsilon": [0.05, 0.1, 0.2, 0.35],
            "critic_coeff": [0.2, 0.5, 1.0, 2.0],
            "gamma": [0.9, 0.95, 0.99, 0.999],
            "gae_lambda": [0.8, 0.9, 0.95, 1.0],
            "max_grad_norm": [0.01, 0.05, 0.5, 10.0],
            "initial_lr": [1e-4, 5e-4, 1e-3, 5e-3],
        },
    ),
    "sac": (
        PopulationSAC,
        SACSettings,
        sac_hyperparameter_space,
        {
            "gamma": [0.5, 0.9, 0.99, 0.999],
            "tau": [0.005, 0.05, 0.2, 1.0],
            "max_grad_norm": [0.01, 0.1, 1.0, 100.0],
            "alpha_lr": [1e-4, 1e-3, 1e-2, 0.1],
            "initial_alpha": [0.1, 0.5, 1.0, 2.0],
        },
    ),
    "ddpg": (
        PopulationDDPG,
        DDPGSettings,
        ddpg_hyperparameter_space,
        {"gamma": [0.5, 0.9, 0.99, 0.999], "tau": [0.005, 0.05, 0.2, 1.0], "max_grad_norm": [0.01, 0.1, 1.0, 100.0]},
    ),
}
SETTINGS = {
    "ppo": dict(hidden=[8, 8], horizon=16, minibatch_size=16, epochs=2),
    "sac": dict(hidden=[8, 8], batch_size=16, buffer_size=60, warmup_steps=2, epochs=2),
    "ddpg": dict(hidden=[8, 8], batch_size=16, buffer_size=60, warmup_steps=2, epochs=2),
}


def offpolicy_batch(seed):
    return collected_batch(seed, N, K, OBS, ACT)


def build(algorithm, fused, tuned=None, **setting):
    """A population with the names of ``tuned`` in its space (its members' values), or, with
    ``setting``, the plain settings changed (every member the same)."""
    cls, settings_cls, default_space, _ = CASES[algorithm]
    settings = settings_cls(fused_update=fused, **SETTINGS[algorithm], **setting)
    space = default_space()
    specs = list(space)
    for name, values in (tuned or {}).items():
        start = name in settings_cls.START_SETTINGS  # a start value is drawn, inherited, never mutated
        specs.append(Hyperparameter(name, min(values), max(values), values[0], scale="log", mutable=not start))
    space = HyperparameterSpace(specs)
    hp = space.defaults(N)
    for name, values in (tuned or {}).items():
        hp[name] = torch.tensor(values, dtype=torch.float64)
    return cls(AlgorithmSpec(N, OBS, ACT, settings, hp, space=space, envs_per_member=K, seed=0))


def train(algo, algorithm):
    for i in range(3 if algorithm == "ppo" else 8):
        algo.update(ppo_batch(i, n=N, obs=OBS, act=ACT) if algorithm == "ppo" else offpolicy_batch(i))
    return algo


PAIRS = [(a, name) for a, case in CASES.items() for name in case[3]]


@pytest.mark.parametrize("fused", [True, False], ids=["fused", "torchrl"])
@pytest.mark.parametrize(("algorithm", "name"), PAIRS, ids=[f"{a}-{n}" for a, n in PAIRS])
def test_each_member_trains_as_if_the_setting_were_its_value(algorithm, name, fused):
    values = CASES[algorithm][3][name]
    tuned = train(build(algorithm, fused, {name: values}), algorithm)
    assert tuned.tuned == (name,)
    for i, value in enumerate(values):
        alone = train(build(algorithm, fused, **{name: value}), algorithm)
        for key, got in tuned.params.items(True, True):
            if key == name:  # the loss's own coefficient buffer: the member's value vs the setting's
                continue
            torch.testing.assert_close(
                got[i], alone.params.get(key)[i], atol=2e-5, rtol=1e-4, msg=f"{name} member {i} {key}"
            )
    # the values made a difference: the members did not all train alike
    reference = train(build(algorithm, fused, **{name: values[0]}), algorithm)
    moved = [
        key
        for key, got in tuned.params.items(True, True)
        if key != name and not torch.allclose(got[3], reference.params.get(key)[3], atol=1e-5)
    ]
    assert moved, f"member 3's {name}={values[3]} trained as {values[0]} would"


@pytest.mark.parametrize("fused", [True, False], ids=["fused", "torchrl"])
def test_ppo_coefficients_read_back_against_torchrl_clip_ppo_loss_and_gae(fused):
    values = {"clip_epsilon": [0.05, 0.1, 0.2, 0.35], "critic_coeff": [0.2, 0.5, 1.0, 2.0]}
    values.update(gamma=[0.9, 0.95, 0.99, 0.999], gae_lambda=[0.8, 0.9, 0.95, 1.0])
    ppo = build("ppo", fused, values)
    data = loss_batch(0, N, 64, OBS, ACT)
    out = ppo.minibatch_loss(data)
    prepared = ppo.prepare(ppo_batch(1, n=N, obs=OBS, act=ACT))
    for i in range(N):
        member = ppo.loss.member_networks(i)
        reference = ClipPPOLoss(
            member["actor_network"],
            member["critic_network"],
            clip_epsilon=values["clip_epsilon"][i],
            critic_coeff=values["critic_coeff"][i],
            entropy_bonus=False,
            loss_critic_type="l2",
            normalize_advantage=True,
        )(data[i])
        for key in ("loss_objective", "loss_critic", "clip_fraction"):
            torch.testing.assert_close(out[key][i], reference[key].mean().reshape(()), atol=1e-5, rtol=1e-5)
        gae = GAE(gamma=values["gamma"][i], lmbda=values["gae_lambda"][i], value_network=None, differentiable=False)
        alone = gae(prepared[i].exclude("advantage", "value_target").clone())
        torch.testing.assert_close(prepared[i]["advantage"], alone["advantage"], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(prepared[i]["value_target"], alone["value_target"], atol=1e-5, rtol=1e-5)
    assert len(set(out["clip_fraction"].tolist())) == N  # the bounds differ, so do the fractions


@pytest.mark.parametrize("algorithm", list(CASES))
def test_an_exploit_copies_the_weights_and_the_child_applies_its_new_value(algorithm):
    names = CASES[algorithm][3]
    algo = train(build(algorithm, True, {name: names[name] for name in names}), algorithm)
    child_values = TensorDict({name: torch.tensor([v[1]], dtype=torch.float64) for name, v in names.items()}, [1])
    hp = algo.hyperparameters[[3]].clone()
    hp.update(child_values)
    exploit_(algo, torch.tensor([0]), torch.tensor([3]), hp)
    for key, value in algo.params.items(True, True):
        if key in names or key == ("_value_estimator", "gamma"):  # where the child's new values live
            continue
        assert torch.equal(value[0], value[3]), key
    for name, v in names.items():
        assert algo.hyperparameters[name][0].item() == v[1]
    # the live tensors now hold the child's value
    live = {
        "clip_epsilon": lambda: algo.params["clip_epsilon"],
        "critic_coeff": lambda: algo.params["critic_coeff"],
        "gamma": lambda: algo.gae.gamma.flatten() if algorithm == "ppo" else algo.params[("_value_estimator", "gamma")],
        "gae_lambda": lambda: algo.gae.lmbda.flatten(),
        "max_grad_norm": lambda: algo.update_step.max_grad_norm,
        "tau": lambda: algo.update_step.tau,
        "alpha_lr": lambda: algo.optimizers["alpha"].lr,
    }
    starts = {"initial_lr": lambda: algo.optimizer.lr, "initial_alpha": lambda: algo.params["log_alpha"]}
    for name, v in names.items():
        if name in starts:  # a start value: the child continues the parent's trained lr / log-alpha
            assert torch.equal(starts[name]()[0], starts[name]()[3]), name
            continue
        assert live[name]()[0].item() == pytest.approx(v[1], rel=1e-6), name
    if algorithm != "ppo":  # the replay's n-step returns discount by the member's own gamma too
        assert algo.replay.gamma[0].item() == pytest.approx(names["gamma"][1], rel=1e-6)


def test_a_space_without_the_algorithms_keys_or_with_an_unknown_key_is_refused_in_one_line():
    settings = PPOSettings(hidden=[8])
    extra = HyperparameterSpace([*ppo_hyperparameter_space(), Hyperparameter("learning_rate", 1e-4, 1e-3, 5e-4)])
    with pytest.raises(ValueError, match=r"unknown \['learning_rate'\].*clip_epsilon"):
        PopulationPPO(AlgorithmSpec(N, OBS, ACT, settings, space=extra))
    short = HyperparameterSpace(list(ppo_hyperparameter_space())[:2])
    with pytest.raises(ValueError, match=r"missing \['actor_variance'\]"):
        PopulationPPO(AlgorithmSpec(N, OBS, ACT, settings, space=short))


def test_a_start_value_starts_each_member_and_is_never_mutated():
    ppo = build("ppo", True, {"initial_lr": [1e-4, 5e-4, 1e-3, 5e-3]})
    assert ppo.optimizer.lr.tolist() == pytest.approx([1e-4, 5e-4, 1e-3, 5e-3])
    assert "initial_lr" not in ppo.space.mutable_names
    sac = build("sac", True, {"initial_alpha": [0.1, 0.5, 1.0, 2.0]})
    torch.testing.assert_close(sac.alpha.double(), torch.tensor([0.1, 0.5, 1.0, 2.0], dtype=torch.float64))
    mutated = HyperparameterSpace([*ppo_hyperparameter_space(), Hyperparameter("initial_lr", 1e-4, 1e-3, 5e-4)])
    with pytest.raises(ValueError, match=r"\['initial_lr'\] only start a trained value .*mutable=False"):
        PopulationPPO(AlgorithmSpec(N, OBS, ACT, PPOSettings(hidden=[8]), space=mutated))


def test_critic_coeff_tuned_from_a_zero_setting_still_has_its_buffer():
    values = [0.0, 0.5, 1.0, 2.0]
    tuned = train(build("ppo", True, {"critic_coeff": [1e-3, 0.5, 1.0, 2.0]}, critic_coeff=0.0), "ppo")
    tuned.hyperparameters["critic_coeff"][0] = values[0]  # a member may hold 0 itself
    tuned.apply_hyperparameters()
    assert tuned.params["critic_coeff"].tolist() == values


def test_an_algorithm_that_does_not_apply_a_tunable_setting_refuses_it():
    class PluginPPO(PopulationPPO):
        APPLIES_TUNED_SETTINGS = ()  # a plugin that never reads the tuned values

    space = HyperparameterSpace([*ppo_hyperparameter_space(), Hyperparameter("clip_epsilon", 0.1, 0.3, 0.2)])
    with pytest.raises(ValueError, match=r"unknown \['clip_epsilon'\]"):
        PluginPPO(AlgorithmSpec(N, OBS, ACT, PPOSettings(hidden=[8]), space=space))


def test_an_untuned_setting_stays_one_number():
    ppo = build("ppo", True)
    assert ppo.tuned == () and isinstance(ppo.update_step.max_grad_norm, float)
    assert ppo.gae.gamma.ndim == 0 and ppo.params["clip_epsilon"].tolist() == pytest.approx([0.2] * N)
