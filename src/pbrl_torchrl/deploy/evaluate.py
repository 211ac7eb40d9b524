"""Evaluate an exported policy in the "deployment" variant of its task, as the paper's real trials.

The deployment variant of ``franka_nut_pick`` perturbs what a real cell perturbs: observation
noise on the nut pose (the estimated pose of a detector), a one-step action latency, controller
gains perturbed per trial, and randomized nut friction; PLAI stays on. Each trial is one episode
of one env; all trials run in parallel.
"""

from __future__ import annotations

import torch

DEPLOYMENT_VARIANTS: dict[str, dict] = {
    "franka_nut_pick": dict(nut_obs_noise=0.005, action_latency=1, gain_noise=0.2, friction_range=(0.6, 1.4), plai=True),
    "shadow_hand": dict(),
}


@torch.no_grad()
def evaluate_policy(policy, env_name: str, trials: int = 30, seed: int = 0, deployment: bool = True, **env_kwargs) -> torch.Tensor:
    """Per-trial success (Franka: success at the episode end; Shadow Hand: consecutive successes)."""
    from pbrl_torchrl.deploy.export import SUCCESS_KEYS
    from pbrl_torchrl.envs import make_env

    kwargs = dict(DEPLOYMENT_VARIANTS.get(env_name, {}) if deployment else {}, **env_kwargs)
    env = make_env(env_name, num_envs=trials, seed=seed, **kwargs)
    base = getattr(env, "base_env", env)
    key = SUCCESS_KEYS.get(env_name, None)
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
