"""One rollout of a policy in a batched-engine task, logged to Rerun: the robot (and the nut,
cube or terrain) per step, plus the step's reward, reward terms and task info.

>>> summary = log_rollout(run_logger, policy, env, path="rollout", iteration=120)

The training loop calls this at the end of a run (and every ``train.view_every`` iterations) for
the best member, so the view lives in the run's own ``.rrd`` beside the learning curves;
``pbrl evaluate --view`` calls it for exported policies. Geometry comes from the task's *edited*
model (``Task.edit_spec``: Franka's nut, the quadruped's feet-only collision set), written with
``MjSpec.to_xml`` (asset paths made absolute) to a temporary file; Rerun's MJCF importer skips
heightfields, so a terrain is logged as a mesh (:func:`~pbrl_torchrl.logging.mjcf_view.heightfield_mesh`).
Each view logs the full geometry again (about 8 MB for the Go1, 10 MB for the Franka scene).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import rerun as rr
import torch

from pbrl_torchrl.logging.mjcf_view import (
    MjcfRolloutLogger,
    _recording,
    heightfield_mesh,
    spec_xml_with_absolute_assets,
)

__all__ = ["ROLLOUT_ROOT", "ROLLOUT_TIMELINE", "RolloutSummary", "log_rollout", "supports_rollout_view"]

ROLLOUT_ROOT = "rollout"
ROLLOUT_TIMELINE = "rollout_step"
MAX_TERRAIN_VERTICES = 250_000  # larger heightfields are subsampled for the view (not for physics)


@dataclass
class RolloutSummary:
    path: str  # entity path of this rollout
    steps: int
    episode_return: float
    done: bool
    info: dict[str, float]  # each task info key at the last step (e.g. success, consecutive_successes)


def _base(env):
    return getattr(env, "base_env", env)


def supports_rollout_view(env) -> bool:
    """Whether ``env`` is a batched-engine task (an MJCF model and MuJoCo state to draw)."""
    base = _base(env)
    return hasattr(base, "task") and hasattr(base.task, "model_source") and hasattr(base, "physics")


@torch.no_grad()
def log_rollout(
    rec,
    policy: Callable[[torch.Tensor], torch.Tensor],
    env,
    *,
    path: str = ROLLOUT_ROOT,
    steps: int | None = None,
    env_index: int = 0,
    timeline: str = ROLLOUT_TIMELINE,
    iteration: int | None = None,
) -> RolloutSummary:
    """Runs ``env`` (all its envs) with ``policy`` (raw observation ``[B, obs]`` -> action) for one
    episode of env ``env_index`` (or ``steps`` steps) and logs that env under ``path``.

    ``rec``: a ``rerun.RecordingStream`` or an object holding one (a :class:`RerunRunLog`). With
    ``iteration`` set, the rows also carry the run's ``iteration`` timeline (the view appears at the
    training iteration it shows). Returns the rollout's return, length and final task info.
    """
    if not supports_rollout_view(env):
        raise TypeError(f"log_rollout needs a batched-engine task env, got {type(_base(env)).__name__}")
    from pbrl_torchrl.envs.engine.model import load_spec

    stream = _recording(rec)
    base = _base(env)
    task = base.task
    src = os.fspath(task.model_source())
    spec = load_spec(src)
    task.edit_spec(spec)
    path = path.strip("/")

    def at(t: int) -> None:
        stream.reset_time()
        stream.set_time(timeline, sequence=t)
        if iteration is not None:
            stream.set_time("iteration", sequence=int(iteration))

    at(0)
    terrain = getattr(task, "terrain_map", None)
    if terrain is not None:
        stride = max(1, int(np.ceil(np.sqrt(terrain.heights.size / MAX_TERRAIN_VERTICES))))
        stream.log(f"{path}/terrain", heightfield_mesh(terrain.heights, terrain.config.horizontal_scale, stride=stride))
    episode_return, done, last_info, t = 0.0, False, {}, 0
    view = None
    try:
        with warnings.catch_warnings():  # MuJoCo's note on deprecated compiler attributes of the source XML
            warnings.filterwarnings("ignore", message="compiler attribute", category=UserWarning)
            view = MjcfRolloutLogger(
                stream, spec_xml_with_absolute_assets(spec, src), prefix=f"{path}/robot", timeline=timeline
            )
        td = env.reset()
        view.log_step(0, base.physics.views["qpos"][env_index].numpy())
        limit = steps or base.max_episode_steps
        for t in range(1, limit + 1):
            td["action"] = policy(td["observation"]).to(torch.float32)
            out, td = env.step_and_maybe_reset(td)
            nxt = out["next"]
            at(t)
            # after a done the env has already been reset: draw the final state only if it was not
            if not bool(nxt["done"].flatten()[env_index]):
                view.log_step(t, base.physics.views["qpos"][env_index].numpy())
            reward = float(nxt["reward"].flatten()[env_index])
            episode_return += reward
            stream.log(f"{path}/reward", rr.Scalars(reward))
            terms = nxt.get("reward_terms", None)
            if terms is not None:
                for name, value in terms.items():
                    stream.log(f"{path}/reward_terms/{name}", rr.Scalars(float(value.flatten()[env_index])))
            infos = nxt.get("info", None)
            if infos is not None:
                for key, value in infos.items():
                    last_info[key] = float(value.flatten()[env_index])
                    stream.log(f"{path}/info/{key}", rr.Scalars(last_info[key]))
            if bool(nxt["done"].flatten()[env_index]):
                done = True
                break
    finally:
        if view is not None:
            view.close()
        stream.reset_time()
    return RolloutSummary(path=path, steps=t, episode_return=episode_return, done=done, info=last_info)
