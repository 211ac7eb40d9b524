"""Environments: the batched MuJoCo engine, its tasks, and gymnasium-backed population envs."""

from pbrl_torchrl.envs.registry import check_env_name, is_engine_task, make_env, register_env, registered_envs

__all__ = ["check_env_name", "is_engine_task", "make_env", "register_env", "registered_envs"]
