"""examples/custom_loop.py over torch.distributed ranks: each rank trains a slice of the population;
only the PBT step talks to the other ranks (gathered fitness, the same plan everywhere, members
copied across ranks in one message per rank pair).

    torchrun --nproc-per-node 2 examples/distributed_loop.py --steps 20000
    python examples/distributed_loop.py --steps 20000      # starts 2 local ranks itself (gloo)
"""

import argparse
import os

import torch
import torch.distributed as dist
from torchrl.collectors import Collector

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.population import PerturbMutation, PopulationTrainer
from pbrl_torchrl.population.group import MemberSlices, PopulationGroup


def train(steps: int) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo")  # torchrun's RANK, WORLD_SIZE, MASTER_ADDR/PORT
    n, envs, horizon = 4, 16, 64
    group = PopulationGroup(MemberSlices(n, dist.get_world_size()), dist.get_rank())
    lo, hi = group.lo, group.hi  # this rank's members: global indices [lo, hi)
    space = ppo_hyperparameter_space()
    hp = space.sample(n, torch.Generator().manual_seed(0))[lo:hi]  # member i's draw, wherever it lives
    env = make_env("gym:Pendulum-v1", num_envs=(hi - lo) * envs, seed=1000 * group.rank)
    settings = PPOSettings(hidden=[64, 64], gamma=0.9, reward_scale=0.1)
    ppo = PopulationPPO(AlgorithmSpec.from_env(env, hi - lo, settings, hyperparameters=hp, seed=lo))
    pbt = PopulationTrainer(
        ppo,
        space,
        PerturbMutation(0.8, 1.2),
        group=group,
        n_start=20_000,
        n_evo=10_000,
        seed=0,
        on_event=(lambda it, s, text: print(f"[{s}] {text}")) if group.is_main else None,
    )
    collector = Collector(
        env,
        ppo.policy(),
        frames_per_batch=(hi - lo) * envs * horizon,
        total_frames=(hi - lo) * steps,
        auto_register_policy_transforms=False,
    )
    for batch in collector:
        ppo.update(batch)
        pbt.step(batch)  # every rank calls it at the same step counts: the collectives line up
        fitness = group.all_gather_rows(pbt.fitness.fitness())  # the whole population's, [n]
        if group.rank == 0:
            print(f"steps/member {pbt.env_steps:6d}  fitness {[round(f, 1) for f in fitness.tolist()]}")
    collector.shutdown()
    if group.rank == 0:
        print(pbt.lineage.to_dataframe())  # global and identical on every rank
    dist.destroy_process_group()


def _spawned(rank: int, world: int, port: int, steps: int) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    train(steps)


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=60_000, help="env steps per member")
    args = parser.parse_args()
    if "RANK" in os.environ:  # launched by torchrun
        train(args.steps)
    else:
        import socket

        import torch.multiprocessing as mp

        with socket.socket() as s:  # a free port for the rendezvous
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        mp.start_processes(_spawned, args=(2, port, args.steps), nprocs=2, start_method="spawn")
