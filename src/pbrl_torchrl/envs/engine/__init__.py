"""TensorDict-native batched MuJoCo engine: one MjModel, B simulations, vectorized torch tasks.

See docs/engine.md for the design and how a GPU (MuJoCo Warp) backend plugs in.
"""

from pbrl_torchrl.envs.engine.backend import PhysicsBackend
from pbrl_torchrl.envs.engine.env import MujocoBatchEnv, resolve_batch_shape
from pbrl_torchrl.envs.engine.factory import task_env_factory
from pbrl_torchrl.envs.engine.mjbatch import MjBatchBackend
from pbrl_torchrl.envs.engine.model import build_model
from pbrl_torchrl.envs.engine.task import State, Task

__all__ = [
    "MjBatchBackend",
    "MujocoBatchEnv",
    "PhysicsBackend",
    "State",
    "Task",
    "build_model",
    "resolve_batch_shape",
    "task_env_factory",
]
