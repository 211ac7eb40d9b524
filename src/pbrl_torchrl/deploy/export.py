"""Export one PPO population member as a self-contained policy file.

The exported program maps a raw float32 observation ``(B, obs_dim)`` to the deterministic action
``(B, act_dim)`` (the Gaussian mean, exactly what ``PopulationPPO.policy(deterministic=True)``
gives for that member): the member's running observation normalization (mean, std, clip) is
folded in as constants ahead of its MLP. It is written with ``torch.export`` (``.pt2``) and loads
with ``torch.export.load(path).module()``: plain torch, no pbrl_torchrl or TorchRL needed. A JSON
metadata record (env, algorithm, member, obs/action sizes, simulated success rates) is stored in
the same file (``extra_files["meta.json"]``).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import nn

from pbrl_torchrl.checkpoint import CheckpointManager
from pbrl_torchrl.modules.policy import make_mlp

# Per-episode success signal of each task (the progress measure), read at the episode's last step.
SUCCESS_KEYS = {"franka_nut_pick": ("info", "success"), "shadow_hand": ("info", "consecutive_successes")}


class ExportedPolicy(nn.Module):
    """``obs -> MLP(clamp((obs - mean) / std, -clip, clip))``: one member, normalization folded in."""

    def __init__(self, mlp: nn.Module, mean: torch.Tensor, std: torch.Tensor, clip: float | None) -> None:
        super().__init__()
        self.mlp = mlp
        self.register_buffer("mean", mean.to(torch.float32))
        self.register_buffer("std", std.to(torch.float32))
        self.clip = clip

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = (obs - self.mean) / self.std
        if self.clip is not None:
            x = x.clamp(-self.clip, self.clip)
        return self.mlp(x)


def load_run(run_dir: str | Path) -> tuple[dict, dict]:
    """``(config dict, checkpoint state)`` of a run's newest verified checkpoint."""
    _, state = CheckpointManager(Path(run_dir) / "checkpoints").load_latest()
    return state["config"], state


def population_from_state(config: dict, state: dict):
    """Rebuilds the run's :class:`~pbrl_torchrl.objectives.ppo.PopulationPPO` and loads its weights."""
    from pbrl_torchrl.recipes.builders import build_ppo
    from pbrl_torchrl.recipes.config import config_from_dict

    cfg = config_from_dict(config)
    if cfg.algorithm != "ppo":
        raise ValueError(f"export supports PPO populations; this run is {cfg.algorithm!r}")
    alg = state["algorithm"]
    w = alg["params"]["actor_network_params"]["module"]["0"]["module"]["0"]
    obs_dim, act_dim = int(w["0"]["weight"].shape[-1]), int(w[max(w, key=int)]["weight"].shape[-2])
    ppo, _ = build_ppo(cfg, obs_dim, act_dim)
    ppo.load_state_dict(alg)
    return cfg, ppo


def member_module(ppo, member: int) -> ExportedPolicy:
    """The live member ``member`` of ``ppo`` as a plain ``nn.Module`` (weights copied)."""
    s = ppo.settings
    mlp = make_mlp(ppo.obs_dim, ppo.action_dim, s.hidden, s.activation)
    src = ppo.params["actor_network_params"]["module", "0", "module", "0"]
    with torch.no_grad():
        for name, p in mlp.named_parameters():
            layer, kind = name.split(".")
            p.copy_(src[layer, kind][member])
    norm = ppo.normalizer
    if norm.enabled:
        mean = norm.state["mean"][member].to(torch.float32)
        std = (norm.state["var"][member].to(torch.float32) + norm.eps).sqrt()
        clip = float(norm.clip)
    else:
        mean, std, clip = torch.zeros(ppo.obs_dim), torch.ones(ppo.obs_dim), None
    return ExportedPolicy(mlp, mean, std, clip).eval()


@torch.no_grad()
def member_success_rates(
    ppo, cfg, episodes_per_member: int = 16, seed: int = 0, env_kwargs: dict | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(success rate, mean episode return)`` per member: one deterministic episode in each of
    ``episodes_per_member`` envs (the return breaks ties between equal success rates)."""
    from pbrl_torchrl.envs import make_env

    name = cfg.env.name
    n = ppo.num_members
    env = make_env(name, num_envs=n * episodes_per_member, seed=seed, **dict(cfg.env.kwargs, **(env_kwargs or {})))
    policy = ppo.policy(deterministic=True)
    td = env.reset()
    key = SUCCESS_KEYS.get(name)
    steps = env.base_env.max_episode_steps if hasattr(env, "base_env") else env.max_episode_steps
    score = torch.zeros(n * episodes_per_member)
    ret = torch.zeros(n * episodes_per_member)
    ended = torch.zeros(n * episodes_per_member, dtype=torch.bool)
    for _ in range(steps):
        td = policy(td)
        out, td = env.step_and_maybe_reset(td)
        nxt = out["next"]
        val = nxt.get(key).flatten() if key is not None else nxt["reward"].flatten()
        done = nxt["done"].flatten() & ~ended
        score = torch.where(done, val.float(), score)
        if "episode_reward" in nxt.keys():
            ret = torch.where(done, nxt["episode_reward"].flatten().float(), ret)
        ended |= done
    return (score > 0).float().reshape(n, -1).mean(1), ret.reshape(n, -1).mean(1)


def export_member(module: ExportedPolicy, path: str | Path, meta: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    obs = torch.zeros(2, module.mean.numel())
    batch = torch.export.Dim("batch", min=1, max=1 << 20)
    program = torch.export.export(module, (obs,), dynamic_shapes={"obs": {0: batch}})
    torch.export.save(program, str(path), extra_files={"meta.json": json.dumps(meta)})
    return path


def load_exported(path: str | Path) -> tuple[nn.Module, dict]:
    """``(callable obs -> action, metadata)`` of an exported policy (plain ``torch.export.load``)."""
    extra = {"meta.json": ""}
    program = torch.export.load(str(path), extra_files=extra)
    return program.module(), json.loads(extra["meta.json"] or "{}")
