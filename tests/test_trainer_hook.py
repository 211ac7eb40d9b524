"""The PBT hook and the population stepper plug into TorchRL's own Trainer."""

import torch
from torchrl.collectors import Collector
from torchrl.trainers import Trainer

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.objectives.ppo import PopulationPPO, PopulationPPOStepper, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.population import PerturbMutation, PopulationTrainer


def test_population_trainer_hook_on_torchrl_trainer():
    n, k, T = 4, 2, 50
    env = make_env("gym:Pendulum-v1", num_envs=n * k, seed=0)
    space = ppo_hyperparameter_space()
    ppo = PopulationPPO(
        AlgorithmSpec(
            n,
            3,
            1,
            PPOSettings(hidden=[16], minibatch_size=50, epochs=1),
            space.sample(n, torch.Generator().manual_seed(0)),
        )
    )
    collector = Collector(
        env, ppo.policy(), frames_per_batch=n * k * T, total_frames=n * k * T * 6, auto_register_policy_transforms=False
    )
    stepper = PopulationPPOStepper(ppo)
    trainer = Trainer(
        collector=collector,
        total_frames=n * k * T * 6,
        frame_skip=1,
        optim_steps_per_batch=1,
        loss_module=ppo.loss,
        optimization_stepper=stepper,
        progress_bar=False,
        log_interval=10**9,
        save_trainer_interval=10**9,
    )
    # episodes of Pendulum last 200 steps: evolve every 200 per-member steps after 200
    pbt = PopulationTrainer(ppo, space, PerturbMutation(), n_start=200, n_evo=200, seed=0)
    pbt.register(trainer)
    hp_before = ppo.hyperparameters.clone()
    trainer.train()
    assert pbt.iteration == 6 and pbt.env_steps == 6 * k * T
    assert pbt.num_evolutions == 2  # at 400 and 600 per-member steps
    assert len(pbt.lineage) == 2  # one bottom member per evolution for n = 4
    assert stepper.last_metrics is not None and stepper.last_metrics.batch_size == torch.Size([n])
    changed = ppo.hyperparameters["entropy_coeff"] != hp_before["entropy_coeff"]
    assert changed.any()
    # the mutated coefficient reached the loss buffer
    torch.testing.assert_close(ppo.params["entropy_coeff"], ppo.hyperparameters["entropy_coeff"].float())
    collector.shutdown()
