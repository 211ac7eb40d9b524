"""Oracle: ``make_env("dmc:<domain>-<task>")`` reproduces dm_control's own env step for step.

B population envs (seed ``s``) run beside B ``dm_control.suite.load(domain, task,
task_kwargs={"random": s + j})`` envs with dm_control's own ``flat_observation=True`` flattening,
fed the same actions. cheetah-run goes past dm_control's 1000-step time limit (one env, marked slow)
and, with ``time_limit=0.5`` s, past two 50-step limits of two envs, so the truncation and the
seeded resets after it are checked too; walker-walk's observation keys are not
in alphabetical order and manipulator's include a matrix, which checks the flattening order.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from dm_control import suite  # noqa: E402

import pbrl_torchrl.envs.dmc  # noqa: F401  (first: it chooses dm_control's headless GL backend)
from pbrl_torchrl.envs import check_env_name, make_env

SEED = 7


def test_dm_control_is_imported_headless_without_a_warning():
    """Where no display exists and MUJOCO_GL is unset, dm_control loads with rendering off: no GLFW
    warning that a headless user cannot act on (a subprocess, so that the import is a first one)."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL")}
    code = "from pbrl_torchrl.envs import make_env; make_env('dmc:cartpole-balance', num_envs=1, seed=0).reset(); import os; print(os.environ['MUJOCO_GL'])"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "disable" and "GLFW" not in result.stderr and "DISPLAY" not in result.stderr, (
        result.stderr
    )


CASES = [  # (task, envs, steps, task kwargs, episode length)
    # past dm_control's own 1000-step time limit: 6-8 s on the shared 2-core machine, hence slow (CI runs it)
    pytest.param("cheetah-run", 1, 1010, {}, 1000, id="cheetah-run", marks=pytest.mark.slow),
    # the same time-limit code with 50-step episodes (0.5 s of 0.01 s control steps), two envs
    pytest.param("cheetah-run", 2, 120, {"time_limit": 0.5}, 50, id="cheetah-run-50-steps"),
    pytest.param("walker-walk", 2, 50, {}, 1000, id="walker-walk"),
    pytest.param("manipulator-bring_ball", 1, 20, {}, 1000, id="manipulator-bring_ball"),
]


def _flat(timestep) -> np.ndarray:
    return timestep.observation["observations"].astype(np.float32)


def _close(actual: torch.Tensor, expected: np.ndarray, what: str) -> None:
    """assert_close (float32 tolerance) over a (T, B, ...) record, naming the first (step, env) that differs."""
    expected_t = torch.as_tensor(expected, dtype=actual.dtype)
    bad = ~torch.isclose(actual, expected_t, atol=1e-5, rtol=1.3e-6)
    if bad.any():
        t, j = (int(x) for x in bad.reshape(*bad.shape[:2], -1).any(-1).nonzero()[0])
        torch.testing.assert_close(actual[t, j], expected_t[t, j], msg=lambda m: f"{what}, step {t}, env {j}: {m}")


@pytest.mark.parametrize("name,num_envs,steps,kwargs,episode", CASES)
def test_matches_dm_control(name: str, num_envs: int, steps: int, kwargs: dict, episode: int) -> None:
    domain, task = name.split("-", 1)
    env = make_env(f"dmc:{name}", num_envs=num_envs, seed=SEED, **kwargs)
    refs = [
        suite.load(
            domain, task, task_kwargs={"random": SEED + j, **kwargs}, environment_kwargs={"flat_observation": True}
        )
        for j in range(num_envs)
    ]
    act_dim = refs[0].action_spec().shape[0]
    assert env.action_spec.shape == (num_envs, act_dim)
    assert env.action_spec.space.low.eq(-1).all() and env.action_spec.space.high.eq(1).all()
    rng = np.random.default_rng(1)

    td = env.reset()
    _close(td["observation"][None], np.stack([_flat(r.reset()) for r in refs])[None], "reset obs")
    keys = ("observation", "reward", "truncated", "terminated", "done", "episode_reward", "step_count")
    ours: dict[str, list] = {k: [] for k in (*keys, "root")}
    theirs: dict[str, list] = {k: [] for k in ("observation", "reward", "last", "return", "root")}
    returns = np.zeros(num_envs)
    for _ in range(steps):
        action = rng.uniform(-1.0, 1.0, size=(num_envs, act_dim)).astype(np.float32)
        td["action"] = torch.from_numpy(action)
        out, td = env.step_and_maybe_reset(td)
        for key in keys:
            ours[key].append(out["next", key].clone())
        ours["root"].append(td["observation"].clone())  # the next step's observation: after a reset if done
        steps_ = [ref.step(action[j].astype(np.float64)) for j, ref in enumerate(refs)]
        returns += [ts.reward for ts in steps_]
        theirs["observation"].append(np.stack([_flat(ts) for ts in steps_]))
        theirs["reward"].append(np.array([[ts.reward] for ts in steps_]))
        theirs["last"].append(np.array([[ts.last()] for ts in steps_]))
        theirs["return"].append(returns[:, None].copy())
        # dm_control's time limit ends an episode; the seeded RandomState then draws the next start
        theirs["root"].append(
            np.stack([_flat(ref.reset()) if ts.last() else _flat(ts) for ref, ts in zip(refs, steps_)])
        )
        returns[[ts.last() for ts in steps_]] = 0.0
    rec = {k: torch.stack(v) for k, v in ours.items()}
    ref = {k: np.stack(v) for k, v in theirs.items()}
    _close(rec["observation"], ref["observation"], "obs")
    _close(rec["reward"], ref["reward"], "reward")
    _close(rec["episode_reward"], ref["return"], "episode_reward")
    _close(rec["root"], ref["root"], "next root obs")
    last = torch.from_numpy(ref["last"])
    assert torch.equal(rec["truncated"], last)  # the time limit's last step has discount 1: a truncation
    assert torch.equal(rec["done"], last)
    assert not rec["terminated"].any()
    ends = list(range(episode - 1, steps, episode))
    assert last.sum() == num_envs * len(ends) and last[ends].all()  # every env ends its episodes on time
    assert (rec["step_count"][ends] == episode).all()
    env.close()


def test_members_get_distinct_seeds() -> None:
    """Env j is seeded seed + j: every env (hence every member's block) starts its own episode."""
    n, k = 2, 2
    env = make_env("dmc:cheetah-run", num_envs=n * k, seed=0)
    obs = env.reset()["observation"]
    for i in range(n * k):
        for j in range(i):
            assert not torch.equal(obs[i], obs[j]), (i, j)
    again = make_env("dmc:cheetah-run", num_envs=1, seed=3).reset()["observation"]
    torch.testing.assert_close(again[0], obs[3])  # env 3 of seed 0 is env 0 of seed 3
    env.close()


@pytest.mark.parametrize("bad", ["dmc:cheetah-walk", "dmc:cheetah", "dmc:nodomain-run", "dmc:"])
def test_unknown_task_names_the_choices(bad: str) -> None:
    with pytest.raises(ValueError, match=r"unknown dm_control task .*'dmc:<domain>-<task>'.*cheetah-run.*walker-walk"):
        check_env_name(bad)
    with pytest.raises(ValueError, match="unknown dm_control task"):
        make_env(bad, num_envs=1)


def test_unknown_env_mentions_dmc() -> None:
    with pytest.raises(ValueError, match="dmc:<domain>-<task>"):
        check_env_name("cheetah-run")


def test_unbounded_actions_are_refused() -> None:
    with pytest.raises(ValueError, match="unbounded actions"):
        make_env("dmc:lqr-lqr_2_1", num_envs=1, seed=0)


@pytest.mark.parametrize("algorithm", ["ppo", "sac", "ddpg"])
def test_recipes_load(algorithm: str) -> None:
    from pathlib import Path

    from pbrl_torchrl.recipes.config import load_config

    path = Path(__file__).resolve().parents[2] / "configs" / algorithm / "dmc_cheetah_run.yaml"
    cfg = load_config(path)
    assert cfg.algorithm == algorithm
    assert cfg.env.name == "dmc:cheetah-run"
    assert cfg.train.threads == 1
