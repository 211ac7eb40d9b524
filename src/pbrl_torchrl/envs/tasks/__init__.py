"""Built-in batched-engine tasks; importing this package registers them with the env registry."""

from pbrl_torchrl.envs.tasks import (  # noqa: F401  (run the @register_env decorators)  # noqa: F401
    ant,
    franka_nut_pick,
    halfcheetah,
    humanoid,
    quadruped_terrain,  # noqa: F401
    shadow_hand,
)
from pbrl_torchrl.envs.tasks.ant import AntTask
from pbrl_torchrl.envs.tasks.halfcheetah import HalfCheetahTask
from pbrl_torchrl.envs.tasks.humanoid import HumanoidTask

__all__ = ["AntTask", "HalfCheetahTask", "HumanoidTask"]
