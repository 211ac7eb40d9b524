"""Where the tasks' MJCF files come from: gymnasium's own assets, so models match its v5 envs exactly."""

from __future__ import annotations

import os


def gymnasium_asset(filename: str) -> str:
    """Path of ``gymnasium/envs/mujoco/assets/<filename>`` in the installed gymnasium."""
    import gymnasium

    path = os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets", filename)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"gymnasium asset {filename!r} not found at {path}")
    return path
