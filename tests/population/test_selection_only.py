"""``population.mutation: none``, the selection-only control: exploits copy the parent's whole
state, its hyperparameters included, and nothing is explored, so every member's values stay one
of the prior's draws and no lineage ever changes them."""

import torch
from ppo_batches import ACT, OBS, N, random_batch

from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.population import NoMutation, PopulationTrainer
from pbrl_torchrl.recipes.builders import build_mutation
from pbrl_torchrl.recipes.config import PopulationConfig


def _ppo():
    space = ppo_hyperparameter_space()
    hp = space.sample(N, torch.Generator().manual_seed(3))
    return PopulationPPO(
        AlgorithmSpec(N, OBS, ACT, PPOSettings(hidden=[8], minibatch_size=32, epochs=1), hp, space=space, seed=0)
    )


def _episodes(batch, returns):
    """Every env of member i ends an episode with return ``returns[i]`` at the batch's last step."""
    done = torch.zeros(*batch.batch_size, 1, dtype=torch.bool)
    done[:, :, -1] = True
    batch["next", "done"] = done
    batch["next", "episode_reward"] = torch.tensor(returns, dtype=torch.float32).view(-1, 1, 1, 1).expand_as(done)
    return batch


def test_the_config_builds_the_selection_only_scheme():
    assert isinstance(build_mutation(PopulationConfig(mutation="none")), NoMutation)


def test_hyperparameters_never_change_and_exploits_copy_the_whole_state():
    ppo = _ppo()
    prior = ppo.hyperparameters.clone()
    draws = {name: set(prior[name].tolist()) for name in ppo.space.names}
    pbt = PopulationTrainer(ppo, ppo.space, NoMutation(), n_start=0, n_evo=1, seed=0)
    lineage_hp = {m: {k: float(prior[k][m]) for k in ppo.space.names} for m in range(N)}
    for i in range(6):
        batch = random_batch(i)
        ppo.update(batch)
        returns = [float((i * 7 + 3 * m) % 5) for m in range(N)]  # a ranking that changes every time
        before = {k: v.clone() for k, v in ppo.member_state().items()}
        hp_before = ppo.hyperparameters.clone()
        plan = pbt.step(_episodes(batch, returns))
        assert plan is not None and len(plan) == 1
        child, parent = int(plan.children[0]), int(plan.parents[0])
        assert child != parent
        after = ppo.member_state()
        for name, state in after.items():  # weights, optimizer moments and counts, normalizer, faults
            for key, leaf in state.items(True, True):
                assert torch.equal(leaf[child], before[name][key][parent]), (name, key)
        # the child takes its parent's values, which are prior draws: nothing new, nothing mutated
        for name in ppo.space.names:
            assert float(ppo.hyperparameters[name][child]) == float(hp_before[name][parent])
            assert set(ppo.hyperparameters[name].tolist()) <= draws[name]
        event = pbt.lineage.events[-1]
        assert event.new_hyperparameters == lineage_hp[parent]
        lineage_hp[child] = lineage_hp[parent]
        for m in range(N):  # each slot holds its lineage's own prior draw
            assert {k: float(ppo.hyperparameters[k][m]) for k in ppo.space.names} == lineage_hp[m]
    assert pbt.num_evolutions == 6
