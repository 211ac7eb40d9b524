"""Rerun view of one rollout of an (exported) policy, saved as its own ``.rrd``
(``pbrl evaluate --view DIR``); the drawing is :func:`pbrl_torchrl.logging.rollout.log_rollout`."""

from __future__ import annotations

from pathlib import Path

import rerun as rr
import torch


@torch.no_grad()
def log_policy_rollout(
    policy,
    env_name: str,
    rrd_path: str | Path,
    steps: int | None = None,
    seed: int = 0,
    deployment: bool = False,
    **env_kwargs,
) -> Path:
    """Runs one env with ``policy`` (raw obs -> action) and saves a Rerun recording to ``rrd_path``."""
    from pbrl_torchrl.deploy.evaluate import deployment_variant
    from pbrl_torchrl.envs import make_env
    from pbrl_torchrl.logging.rollout import log_rollout

    kwargs = {"nthread": 1, **(deployment_variant(env_name) if deployment else {}), **env_kwargs}
    env = make_env(env_name, num_envs=1, seed=seed, **kwargs)
    rrd_path = Path(rrd_path)
    rrd_path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("pbrl_rollout")
    rec.save(str(rrd_path))
    try:
        log_rollout(rec, policy, env, steps=steps)
    finally:
        rec.flush()
        rec.disconnect()
        env.close()
    return rrd_path
