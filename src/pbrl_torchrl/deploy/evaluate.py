"""Evaluate an exported policy in the "deployment" variant of its task, as the paper's real trials.

Each task declares its deployment variant and success key where it registers (``register_env``):
``franka_nut_pick``'s perturbs what a real cell perturbs (observation noise on the nut pose, a
one-step action latency, controller gains per trial, nut friction; PLAI stays on). Each trial is
one episode of one env; all trials run in parallel.
"""

from __future__ import annotations

import torch

def deployment_variant(env_name: str) -> dict:
    """The task options of ``env_name``'s deployment variant, as the task declared them (``register_env``)."""
    from pbrl_torchrl.envs.registry import task_info

    return dict(task_info(env_name).get("deployment") or {})


@torch.no_grad()
def evaluate_policy(policy, env_name: str, trials: int = 30, seed: int = 0, deployment: bool = True, **env_kwargs) -> torch.Tensor:
    """Per-trial success (Franka: success at the episode end; Shadow Hand: consecutive successes)."""
    from pbrl_torchrl.envs import make_env
    from pbrl_torchrl.envs.registry import task_info

    kwargs = dict(deployment_variant(env_name) if deployment else {}, **env_kwargs)
    env = make_env(env_name, num_envs=trials, seed=seed, **kwargs)
    base = getattr(env, "base_env", env)
    key = task_info(env_name).get("success_key")
    td = env.reset()
    score = torch.zeros(trials)
    ended = torch.zeros(trials, dtype=torch.bool)
    for _ in range(base.max_episode_steps):
        td["action"] = policy(td["observation"]).to(torch.float32)
        out, td = env.step_and_maybe_reset(td)
        nxt = out["next"]
        val = nxt.get(key).flatten() if key is not None else nxt["reward"].flatten()
        done = nxt["done"].flatten() & ~ended
        score = torch.where(done, val.float(), score)
        ended |= done
        if bool(ended.all()):
            break
    return score


def format_table(rows: list[dict]) -> str:
    """The paper's deployment table: Algorithm | Agent | Successful trials | Success rate."""
    head = ("Algorithm", "Agent", "Successful trials", "Success rate")
    body = [(r["algorithm"], r["agent"], f"{r['successes']}/{r['trials']}", f"{100 * r['successes'] / r['trials']:.1f}%") for r in rows]
    widths = [max(len(x) for x in col) for col in zip(head, *body)]
    line = lambda cells: "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths)) + " |"  # noqa: E731
    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(head), sep, *map(line, body)])
