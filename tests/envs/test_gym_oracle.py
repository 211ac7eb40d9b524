"""Oracle: the batched engine reproduces gymnasium's v5 envs step for step, resets included.

B engine envs run side by side with B ``gymnasium.make(...)`` envs (TimeLimit included). After
every gymnasium reset the engine env is reset through TorchRL's partial ``"_reset"`` path and then
given gymnasium's initial qpos/qvel, so both start each episode from the same state; from there
on only the actions are shared. Actions go up to 20% beyond the bounds, to check that neither side
clips them differently.
"""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
import torch

from pbrl_torchrl.envs import make_env

B = 3
STEPS = 1050  # > max_episode_steps, so HalfCheetah's time-limit truncation is checked too
CASES = [
    ("humanoid", "Humanoid-v5", ("forward", "survive", "ctrl", "contact")),
    ("ant", "Ant-v5", ("forward", "ctrl", "contact", "survive")),
    ("halfcheetah", "HalfCheetah-v5", ("forward", "ctrl")),
]


def _close(actual: torch.Tensor, expected, what: str, atol: float = 1e-6, rtol: float = 1e-6) -> None:
    """assert_close over a (T, B, ...) record, naming the first (step, env) that differs."""
    expected = torch.as_tensor(np.asarray(expected), dtype=actual.dtype)
    bad = ~torch.isclose(actual, expected, atol=atol, rtol=rtol)
    if bad.any():
        t, i = (int(x) for x in bad.reshape(*bad.shape[:2], -1).any(-1).nonzero()[0])
        torch.testing.assert_close(
            actual[t, i], expected[t, i], atol=atol, rtol=rtol, msg=lambda m: f"{what}, step {t}, env {i}: {m}"
        )


@pytest.mark.parametrize("name,gym_id,terms", CASES, ids=[c[0] for c in CASES])
def test_matches_gymnasium_v5(name: str, gym_id: str, terms: tuple[str, ...]) -> None:
    env = make_env(name, num_envs=B, seed=0)
    gyms = [gymnasium.make(gym_id) for _ in range(B)]
    raw = [g.unwrapped for g in gyms]
    rng = np.random.default_rng(1)
    low, high = gyms[0].action_space.low, gyms[0].action_space.high
    assert env.action_spec.space.low[0].numpy().tolist() == low.tolist()

    def sync(ids: list[int], gym_obs: list[np.ndarray]) -> None:
        """Gives engine envs ``ids`` gymnasium's initial state and checks the reset observation."""
        qpos = np.stack([raw[i].data.qpos for i in ids])
        qvel = np.stack([raw[i].data.qvel for i in ids])
        out = env.set_physics_state(qpos, qvel, env_ids=ids)
        expected = np.stack(gym_obs)[None]
        _close(env.task.observation(env.physics.views)[ids][None], expected, "reset obs (float64)", rtol=0.0)
        _close(out["observation"][ids][None], expected.astype(np.float32), "reset obs")

    td = env.reset()
    sync(list(range(B)), [g.reset(seed=100 + i)[0] for i, g in enumerate(gyms)])
    ours: dict[str, list] = {
        k: [] for k in ("qpos", "obs64", "obs", "reward", "terminated", "truncated", "unstable", *terms)
    }
    theirs: dict[str, list] = {k: [] for k in ("qpos", "obs", "reward", "terminated", "truncated", *terms)}
    n_done = 0
    for _ in range(STEPS):
        action = (rng.uniform(1.2 * low, 1.2 * high, size=(B, low.size))).astype(np.float32)
        td["action"] = torch.from_numpy(action)
        td = env.step(td)
        nxt = td["next"]
        ours["qpos"].append(env.physics.views["qpos"].clone())
        ours["obs64"].append(env.task.observation(env.physics.views))
        for key, out_key in (
            ("obs", "observation"),
            ("reward", "reward"),
            ("terminated", "terminated"),
            ("truncated", "truncated"),
            ("unstable", ("info", "unstable")),
        ):
            ours[key].append(nxt[out_key].reshape(B, -1).clone())
        for term in terms:
            ours[term].append(nxt["reward_terms", term].reshape(B, 1).clone())
        steps = [g.step(action[i]) for i, g in enumerate(gyms)]
        theirs["qpos"].append(np.stack([r.data.qpos.copy() for r in raw]))
        theirs["obs"].append(np.stack([s[0] for s in steps]))
        theirs["reward"].append(np.array([[s[1]] for s in steps]))
        theirs["terminated"].append(np.array([[s[2]] for s in steps]))
        theirs["truncated"].append(np.array([[s[3]] for s in steps]))
        for term in terms:
            theirs[term].append(np.array([[s[4][f"reward_{term}"]] for s in steps]))
        done = [i for i, s in enumerate(steps) if s[2] or s[3]]
        td = env.step_mdp(td)
        if done:
            n_done += len(done)
            mask = torch.zeros(B, 1, dtype=torch.bool)
            mask[done] = True
            td["_reset"] = mask
            td = env.reset(td)
            sync(done, [gyms[i].reset()[0] for i in done])

    rec = {k: torch.stack(v) for k, v in ours.items()}
    ref = {k: np.stack(v) for k, v in theirs.items()}
    _close(rec["qpos"], ref["qpos"], "qpos", atol=1e-10, rtol=0.0)  # physics is bit-identical
    _close(rec["obs64"], ref["obs"], "obs (float64)", rtol=0.0)
    _close(rec["obs"], ref["obs"].astype(np.float32), "obs")
    _close(rec["reward"], ref["reward"], "reward")
    for term in terms:
        _close(rec[term], ref[term], f"reward term {term}")
    assert torch.equal(rec["terminated"], torch.from_numpy(ref["terminated"]))
    assert torch.equal(rec["truncated"], torch.from_numpy(ref["truncated"]))
    assert not rec["unstable"].any()
    if name == "halfcheetah":
        assert n_done == B  # exactly one time-limit truncation per env
    else:
        assert n_done > 0  # terminations happened and were reproduced
