"""Built-in batched-engine tasks; importing this package registers them with the env registry."""

from pbrl_torchrl.envs.tasks import ant, halfcheetah, humanoid  # noqa: F401  (run the @register_env decorators)
from pbrl_torchrl.envs.tasks import quadruped_terrain  # noqa: F401
from pbrl_torchrl.envs.tasks import franka_nut_pick, shadow_hand  # noqa: F401
from pbrl_torchrl.envs.tasks.ant import AntTask
from pbrl_torchrl.envs.tasks.halfcheetah import HalfCheetahTask
from pbrl_torchrl.envs.tasks.humanoid import HumanoidTask

__all__ = ["AntTask", "HalfCheetahTask", "HumanoidTask"]
