"""Evaluate an exported policy in the "deployment" variant of its task, as the paper's real trials.

Each task declares its deployment variant and success key where it registers (``register_env``):
``franka_nut_pick``'s perturbs what a real cell perturbs (observation noise on the nut pose, a
one-step action latency, controller gains per trial, nut friction; PLAI stays on). Each trial is
one episode of one env; all trials run in parallel.
"""

from __future__ import annotations

from typing import NamedTuple

import torch


def deployment_variant(env_name: str) -> dict:
    """The task options of ``env_name``'s deployment variant, as the task declared them (``register_env``)."""
    from pbrl_torchrl.envs.registry import task_info

    return dict(task_info(env_name).get("deployment") or {})


class TrialResults(NamedTuple):
    """Per-trial outcome of :func:`evaluate_policy`: ``success`` is the task's success value at the
    trial's end (None where the task declares no success key: gymnasium, dm_control, locomotion),
    ``returns`` the trial's episode return (float64)."""

    success: torch.Tensor | None
    returns: torch.Tensor


@torch.no_grad()
def evaluate_policy(
    policy, env_name: str, trials: int = 30, seed: int = 0, deployment: bool = True, **env_kwargs
) -> TrialResults:
    """``trials`` episodes of ``policy`` (raw observation -> action), one per env, all in parallel,
    in the deployment variant of ``env_name`` (Franka: success at the episode end; Shadow Hand:
    consecutive successes) or, with ``deployment=False``, in the training variant."""
    from pbrl_torchrl.envs import make_env
    from pbrl_torchrl.envs.registry import task_info
    from pbrl_torchrl.recipes.evaluation import episode_step_limit, play_episodes

    kwargs = dict(deployment_variant(env_name) if deployment else {}, **env_kwargs)
    env = make_env(env_name, num_envs=trials, seed=seed, **kwargs)

    def act(td):
        return td.set("action", policy(td["observation"]).to(torch.float32))

    try:
        return TrialResults(
            *play_episodes(env, act, task_info(env_name).get("success_key"), episode_step_limit(env, env_name))
        )
    finally:
        env.close()


def table_row(algorithm: str, agent: str, results: TrialResults) -> dict:
    """One row of :func:`format_table`: successful trials where the task has a success key, else
    the mean episode return and its standard deviation over the trials."""
    from pbrl_torchrl.recipes.evaluation import succeeded

    row = {"algorithm": algorithm, "agent": agent, "trials": len(results.returns)}
    if results.success is not None:
        return {**row, "successes": int(succeeded(results.success).sum())}
    returns = results.returns
    spread = float(returns.std()) if len(returns) > 1 else 0.0
    return {**row, "mean_return": float(returns.mean()), "std_return": spread}


def format_table(rows: list[dict]) -> str:
    """The paper's deployment table: Algorithm | Agent | Successful trials | Success rate, for rows
    with ``successes``; rows of tasks without a success key get the same shape with the mean
    return instead (Algorithm | Agent | Trials | Mean return +- std), in a table of their own."""
    success = [r for r in rows if "successes" in r]
    returns = [r for r in rows if "successes" not in r]
    tables = []
    if success:
        tables.append(
            _table(
                ("Algorithm", "Agent", "Successful trials", "Success rate"),
                [
                    (
                        r["algorithm"],
                        r["agent"],
                        f"{r['successes']}/{r['trials']}",
                        f"{100 * r['successes'] / r['trials']:.1f}%",
                    )
                    for r in success
                ],
            )
        )
    if returns:
        tables.append(
            _table(
                ("Algorithm", "Agent", "Trials", "Mean return +- std"),
                [
                    (r["algorithm"], r["agent"], str(r["trials"]), f"{r['mean_return']:.4g} +- {r['std_return']:.3g}")
                    for r in returns
                ],
            )
        )
    return "\n\n".join(tables)


def _table(head: tuple[str, ...], body: list[tuple[str, ...]]) -> str:
    widths = [max(len(x) for x in col) for col in zip(head, *body)]

    def line(cells) -> str:
        return "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths)) + " |"

    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(head), sep, *map(line, body)])
