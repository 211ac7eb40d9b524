"""A new task in one file: a 2-D point mass that must reach the origin, on the batched MuJoCo
engine, as `env.name: point_mass`. Use it with `plugins: [point_mass.py]` (point_mass.yaml)."""

from dataclasses import dataclass

import torch

from pbrl_torchrl.envs.engine import State, Task, task_env_factory
from pbrl_torchrl.envs.registry import register_env

XML = """<mujoco><option timestep="0.02"/><worldbody>
  <body name="mass"><joint name="x" type="slide" axis="1 0 0"/><joint name="y" type="slide" axis="0 1 0"/>
    <geom type="sphere" size="0.05" mass="1"/></body></worldbody>
  <actuator><motor joint="x" ctrlrange="-1 1"/><motor joint="y" ctrlrange="-1 1"/></actuator></mujoco>"""


@dataclass
class PointMassTask(Task):
    max_episode_steps: int = 100
    start_radius: float = 1.0
    reward_terms = ("distance", "ctrl")

    def model_source(self) -> str:
        return XML

    def observation(self, s: State) -> torch.Tensor:
        return torch.cat([s["qpos"], s["qvel"]], dim=1)

    def reward(self, s: State, pre, action: torch.Tensor, dt: float):
        distance, ctrl = -s["qpos"].norm(dim=1), -0.01 * action.square().sum(1)
        return distance + ctrl, {"distance": distance, "ctrl": ctrl}

    def reset_state(self, n: int, generator: torch.Generator):
        qpos = (2 * torch.rand(n, 2, generator=generator, dtype=torch.float64) - 1) * self.start_radius
        return qpos.to(self.init_qpos.device), torch.zeros(n, 2, dtype=torch.float64, device=self.init_qpos.device)


make_point_mass = register_env("point_mass")(task_env_factory(PointMassTask))
