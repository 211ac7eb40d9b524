"""Rerun view of one rollout of an (exported) policy: the robot, nut/cube and per-step scalars.

Uses :class:`pbrl_torchrl.logging.mjcf_view.MjcfRolloutLogger` on the task's *edited* model (the
MjSpec edits, e.g. Franka's nut and EE site, are written out with ``MjSpec.to_xml`` to a temporary
file beside the original MJCF so that its mesh paths resolve; it is removed afterwards).
"""

from __future__ import annotations

import os
from pathlib import Path

import rerun as rr
import torch


@torch.no_grad()
def log_policy_rollout(policy, env_name: str, rrd_path: str | Path, steps: int | None = None, seed: int = 0,
                       deployment: bool = False, **env_kwargs) -> Path:
    """Runs one env with ``policy`` (raw obs -> action) and saves a Rerun recording to ``rrd_path``."""
    from pbrl_torchrl.deploy.evaluate import DEPLOYMENT_VARIANTS
    from pbrl_torchrl.envs import make_env
    from pbrl_torchrl.envs.engine.model import load_spec
    from pbrl_torchrl.logging.mjcf_view import MjcfRolloutLogger

    kwargs = dict(DEPLOYMENT_VARIANTS.get(env_name, {}) if deployment else {}, **env_kwargs)
    env = make_env(env_name, num_envs=1, seed=seed, nthread=1, **kwargs)
    base = getattr(env, "base_env", env)
    src = os.fspath(base.task.model_source())
    spec = load_spec(src)
    base.task.edit_spec(spec)
    rrd_path = Path(rrd_path)
    rrd_path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("pbrl_rollout")
    rec.save(str(rrd_path))
    view = MjcfRolloutLogger(rec, spec.to_xml(), prefix="rollout/robot", timeline="step", asset_dir=os.path.dirname(src))
    try:
        td = env.reset()
        view.log_step(0, base.physics.views["qpos"][0].numpy())
        for t in range(1, (steps or base.max_episode_steps) + 1):
            td["action"] = policy(td["observation"]).to(torch.float32)
            out, td = env.step_and_maybe_reset(td)
            nxt = out["next"]
            view.log_step(t, base.physics.views["qpos"][0].numpy())
            rec.set_time("step", sequence=t)
            rec.log("rollout/reward", rr.Scalars(float(nxt["reward"].flatten()[0])))
            for k in base.task.info_keys:
                rec.log(f"rollout/info/{k}", rr.Scalars(float(nxt["info", k].flatten()[0])))
            if bool(nxt["done"].flatten()[0]):
                break
    finally:
        view.close()
        rec.flush()
    return rrd_path
