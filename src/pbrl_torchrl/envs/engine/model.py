"""Builds the one MjModel a MujocoBatchEnv shares among its simulations, from a task's MJCF."""

from __future__ import annotations

import os
import warnings

import mujoco

from pbrl_torchrl.envs.engine import rne_post
from pbrl_torchrl.envs.engine.task import Task


def load_spec(source: str | os.PathLike) -> mujoco.MjSpec:
    """An MjSpec from an MJCF path or an XML string (one starting with ``<``)."""
    if isinstance(source, str) and source.lstrip().startswith("<"):
        return mujoco.MjSpec.from_string(source)
    path = os.fspath(source)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"MJCF file not found: {path}")
    return mujoco.MjSpec.from_file(path)


def build_model(task: Task, rne_plugin: bool = True) -> mujoco.MjModel:
    """Compiles the task's model, adding the rnePost plugin when the task reads ``cfrc_ext``
    (``rne_plugin=False``: never, for MuJoCo Warp, which computes ``cfrc_ext`` itself)."""
    spec = load_spec(task.model_source())
    task.edit_spec(spec)
    if rne_plugin and "cfrc_ext" in task.data_fields:
        rne_post.add_to_spec(spec)
    with warnings.catch_warnings():  # gymnasium's XML files use <compiler settotalmass>, deprecated in MuJoCo 4
        warnings.filterwarnings("ignore", message="compiler attribute 'settotalmass' is deprecated")
        return spec.compile()
