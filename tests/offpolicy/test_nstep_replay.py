"""n-step targets vs a float64 hand reference (terminations, truncations, ring wrap-around), and
per-member replay: members never see each other's transitions; exploit copies a slice exactly."""

import math

import pytest
import torch
from tensordict import TensorDict

from pbrl_torchrl.data import PopulationReplayBuffer
from pbrl_torchrl.data.nstep import nstep_returns
from pbrl_torchrl.population import exploit_

GAMMA = 0.9


def reference_window(rewards, terms, truncs, n, gamma):
    """Plain-Python float64 n-step of one window: (return, steps, terminated, truncated)."""
    ret, steps = 0.0, 0
    for l in range(n):
        ret += gamma**l * float(rewards[l])
        steps += 1
        if terms[l]:
            return ret, steps, True, False
        if truncs[l]:
            return ret, steps, False, True
    return ret, steps, False, False


def test_nstep_returns_match_hand_computed_float64():
    # windows (n=3) covering: no end, termination at each position, truncation at each position,
    # both flags at once (termination wins), truncation followed by termination
    cases = [
        ([1.0, 2.0, 3.0], [0, 0, 0], [0, 0, 0]),
        ([1.0, 2.0, 3.0], [1, 0, 0], [0, 0, 0]),
        ([1.0, 2.0, 3.0], [0, 1, 0], [0, 0, 0]),
        ([1.0, 2.0, 3.0], [0, 0, 1], [0, 0, 0]),
        ([1.0, 2.0, 3.0], [0, 0, 0], [1, 0, 0]),
        ([1.0, 2.0, 3.0], [0, 0, 0], [0, 1, 0]),
        ([1.0, 2.0, 3.0], [0, 0, 0], [0, 0, 1]),
        ([-0.5, 4.0, 7.0], [0, 1, 0], [0, 1, 0]),
        ([0.25, -1.0, 2.0], [0, 0, 1], [0, 1, 0]),
    ]
    r = torch.tensor([c[0] for c in cases], dtype=torch.float64)
    te = torch.tensor([c[1] for c in cases], dtype=torch.bool)
    tr = torch.tensor([c[2] for c in cases], dtype=torch.bool)
    out = nstep_returns(r, te, tr, GAMMA)
    for i, (rew, t1, t2) in enumerate(cases):
        ret, steps, term, trunc = reference_window(rew, t1, t2, 3, GAMMA)
        assert out.returns[i].item() == pytest.approx(ret, abs=1e-12), i
        assert out.steps[i].item() == steps, i
        assert bool(out.terminated[i]) == term and bool(out.truncated[i]) == trunc, i
        assert out.end[i].item() == steps - 1
    # spot-check one value by hand: [1, 2, 3], truncated at step 1 -> 1 + 0.9 * 2, bootstrap after 2 steps
    assert out.returns[5].item() == pytest.approx(2.8) and out.steps[5].item() == 2


def scripted_episodes(num_envs, T, seed):
    """Per env: random episode lengths, each ending in a termination or a truncation (time limit)."""
    g = torch.Generator().manual_seed(seed)
    term = torch.zeros(num_envs, T, dtype=torch.bool)
    trunc = torch.zeros(num_envs, T, dtype=torch.bool)
    for e in range(num_envs):
        t = -1
        while True:
            t += int(torch.randint(1, 6, (1,), generator=g))
            if t >= T:
                break
            if torch.rand(1, generator=g) < 0.5:
                term[e, t] = True
            else:
                trunc[e, t] = True
    return term, trunc


def make_stream(n, k, T, obs_dim, seed=0):
    """A full stream [n, k, T] with member/env/time-tagged observations and the true final
    observation (distinct from the reset observation) at every episode end."""
    g = torch.Generator().manual_seed(seed)
    member = torch.arange(n).view(n, 1, 1, 1).expand(n, k, T + 1, 1).float()
    obs_all = torch.cat([member, torch.randn(n, k, T + 1, obs_dim - 1, generator=g)], -1)  # obs[..., t] at step t
    term, trunc = scripted_episodes(n * k, T, seed)
    term, trunc = term.view(n, k, T), trunc.view(n, k, T)
    done = term | trunc
    final_obs = obs_all[:, :, :T] + 100.0  # what the env returns as next obs at an episode end
    next_obs = torch.where(done.unsqueeze(-1), final_obs, obs_all[:, :, 1:])
    return {
        "obs": obs_all,
        "next_obs": next_obs,
        "action": torch.rand(n, k, T, 2, generator=g) * 2 - 1,
        "reward": torch.randn(n, k, T, generator=g),
        "term": term,
        "trunc": trunc & ~term,
        "done": done,
    }


def step_batch(stream, t):
    n, k = stream["term"].shape[:2]
    return (
        TensorDict(
            {
                "observation": stream["obs"][:, :, t],
                "action": stream["action"][:, :, t],
                "next": {
                    "observation": stream["next_obs"][:, :, t],
                    "reward": stream["reward"][:, :, t, None],
                    "done": stream["done"][:, :, t, None],
                    "terminated": stream["term"][:, :, t, None],
                    "truncated": stream["trunc"][:, :, t, None],
                },
            },
            [n, k],
        )
        .reshape(n * k)
        .unsqueeze(-1)
    )  # the collector's flat [n * k, T=1] layout


def reference_transition(stream, m, e, t, n_step, gamma):
    ret, steps, term, trunc = 0.0, 0, False, False
    for l in range(n_step):
        ret += gamma**l * float(stream["reward"][m, e, t + l].double())
        steps += 1
        if stream["term"][m, e, t + l]:
            term = True
            break
        if stream["trunc"][m, e, t + l]:
            trunc = True
            break
    last = t + steps - 1
    next_obs = stream["next_obs"][m, e, last] if (trunc or not term) else None
    return ret, steps, term, trunc, next_obs


@pytest.mark.parametrize("horizon_chunks", [1, 4])
def test_replay_nstep_samples_match_reference_across_episode_ends_and_wraparound(horizon_chunks):
    n, k, T, obs_dim, n_step = 3, 4, 70, 4, 3
    stream = make_stream(n, k, T, obs_dim)
    # capacity 40 steps < T: the ring wraps; the side ring is large enough to lose nothing
    rb = PopulationReplayBuffer(n, k, obs_dim, 2, capacity=40 * k, n_step=n_step, gamma=GAMMA, final_obs_fraction=0.5)
    for t0 in range(0, T, horizon_chunks):
        chunk = [step_batch(stream, t) for t in range(t0, min(t0 + horizon_chunks, T))]
        rb.extend(torch.cat(chunk, dim=1))
    assert rb.written == T and rb.size == 40
    sample = rb.sample(512, generator=torch.Generator().manual_seed(0))
    oldest = T - rb.size
    checked = {"trunc": 0, "term": 0, "none": 0}
    for m in range(n):
        for b in range(512):
            s = sample[m, b]
            # locate the sampled transition: obs is unique per (member, env, time)
            hits = (stream["obs"][m, :, :T] == s["observation"]).all(-1).nonzero()
            assert hits.shape[0] == 1, "sampled an observation that is not this member's"
            e, t = hits[0].tolist()
            assert oldest <= t <= T - n_step - 1
            ret, steps, term, trunc, next_obs = reference_transition(stream, m, e, t, n_step, GAMMA)
            assert s["next", "reward"].item() == pytest.approx(ret, abs=1e-5)
            assert s["steps_to_next_obs"].item() == steps
            assert bool(s["next", "terminated"]) == term and bool(s["next", "truncated"]) == trunc
            assert bool(s["next", "done"]) == (term or trunc)
            assert torch.equal(s["action"], stream["action"][m, e, t])
            if next_obs is not None:  # bootstrapped: the true next / final observation
                assert torch.equal(s["next", "observation"], next_obs)
            checked["trunc" if trunc else "term" if term else "none"] += 1
    assert min(checked.values()) > 20, checked
    assert rb.finals["lost_final_obs"].sum() == 0


def test_overwritten_final_observation_is_counted_and_not_bootstrapped():
    n, k, T, obs_dim = 2, 4, 60, 3
    stream = make_stream(n, k, T, obs_dim, seed=3)
    # side ring of only k entries: most final observations are overwritten before they are sampled
    rb = PopulationReplayBuffer(n, k, obs_dim, 2, capacity=T * k, n_step=3, gamma=GAMMA, final_obs_fraction=1e-6)
    assert rb.final_capacity == k
    for t in range(T):
        rb.extend(step_batch(stream, t))
    sample = rb.sample(2000, generator=torch.Generator().manual_seed(1))
    assert rb.finals["lost_final_obs"].sum() > 0
    for m in range(n):
        for b in torch.nonzero(sample["next", "truncated"][m, :, 0]).flatten().tolist():
            s = sample[m, b]
            e, t = (stream["obs"][m, :, :T] == s["observation"]).all(-1).nonzero()[0].tolist()
            _, steps, _, _, next_obs = reference_transition(stream, m, e, t, 3, GAMMA)
            assert torch.equal(s["next", "observation"], next_obs)  # every truncation still returned is exact


def test_members_only_sample_their_own_transitions_with_independent_indices():
    n, k, T, obs_dim = 4, 3, 30, 3
    stream = make_stream(n, k, T, obs_dim, seed=5)
    rb = PopulationReplayBuffer(n, k, obs_dim, 2, capacity=T * k, n_step=2, gamma=GAMMA)
    for t in range(T):
        rb.extend(step_batch(stream, t))
    sample = rb.sample(256, generator=torch.Generator().manual_seed(2))
    assert sample.batch_size == torch.Size([n, 256])
    tags = sample["observation"][..., 0]
    next_tags = sample["next", "observation"][..., 0]
    for m in range(n):
        assert torch.all(tags[m] == m), f"member {m} sampled another member's observation"
        assert torch.all((next_tags[m] == m) | (next_tags[m] == m + 100)), f"member {m} got another member's next obs"
    # indices are drawn per member: the members' sampled (env, time) pairs differ
    keys = sample["observation"][..., 1]  # random per (member, env, t): compare positions via the stream
    pos = []
    for m in range(n):
        flat = stream["obs"][m, :, :T, 1].reshape(-1)
        pos.append(torch.tensor([int((flat == v).nonzero()[0]) for v in keys[m]]))
    assert not torch.equal(pos[0], pos[1]) and not torch.equal(pos[2], pos[3])


def test_exploit_copies_a_member_replay_slice_exactly_and_leaves_others_bit_identical():
    n, k, T, obs_dim = 4, 3, 25, 3
    stream = make_stream(n, k, T, obs_dim, seed=7)
    rb = PopulationReplayBuffer(n, k, obs_dim, 2, capacity=20 * k, n_step=3, gamma=GAMMA, final_obs_fraction=0.3)
    for t in range(T):
        rb.extend(step_batch(stream, t))
    before = {name: state.clone() for name, state in rb.member_state().items()}

    class Holder:  # the minimal PopulationMembers around the replay
        num_members = n
        hyperparameters = TensorDict({}, [n])

        def member_state(self):
            return rb.member_state()

        def apply_hyperparameters(self):
            pass

    exploit_(Holder(), torch.tensor([0, 2]), torch.tensor([3, 1]), TensorDict({}, [2]))
    after = rb.member_state()
    for name in before:
        for key, old in before[name].items(True, True):
            new = after[name].get(key)
            assert torch.equal(new[0], old[3]) and torch.equal(new[2], old[1]), f"{name} {key}: child != parent"
            for other in (1, 3):
                assert torch.equal(new[other], old[other]), f"{name} {key}: member {other} changed"
    # the storage itself changed (views write through), and the child now samples the parent's data
    assert torch.all(rb.storage._storage["observation"][: rb.size, 0, :, 0] == 3)
    sample = rb.sample(64, generator=torch.Generator().manual_seed(0))
    assert torch.all(sample["observation"][0, :, 0] == 3) and torch.all(sample["observation"][1, :, 0] == 1)


def test_storage_layout_and_bytes_per_transition():
    rb = PopulationReplayBuffer(2, 8, 348, 17, capacity=8000, n_step=3)
    data = rb.storage._storage
    assert data.batch_size == torch.Size([1000, 2, 8])  # time-major [C, n, k]
    assert set(data.keys()) == {"observation", "action", "reward", "terminated", "truncated"}  # no next obs
    main = 348 * 4 + 17 * 4 + 4 + 1 + 1
    side = rb.final_capacity * (348 * 4 + 8) / 8000 + 16 / 8000
    assert rb.bytes_per_transition() == pytest.approx(main + side)
    assert main < 0.52 * (2 * 348 * 4 + 17 * 4 + 4 + 4)
    assert math.isclose(rb.final_capacity, 0.02 * 8000)


def test_truncation_without_a_usable_final_observation_is_stored_as_terminal():
    n, k, obs_dim = 2, 2, 3
    rb = PopulationReplayBuffer(n, k, obs_dim, 1, capacity=20 * k, n_step=1, gamma=GAMMA)
    for t in range(6):
        obs = torch.full((n * k, 1, obs_dim), float(t))
        nxt_obs = obs + 1
        done = torch.zeros(n * k, 1, 1, dtype=torch.bool)
        unstable = torch.zeros(n * k, 1, 1, dtype=torch.bool)
        if t == 2:
            done[:] = True
            nxt_obs[0] = float("nan")  # member 0, env 0: non-finite final observation
            unstable[3] = True  # member 1, env 1: engine reset after an unstable simulation
        rb.extend(
            TensorDict(
                {
                    "observation": obs,
                    "action": torch.zeros(n * k, 1, 1),
                    "next": {
                        "observation": nxt_obs,
                        "reward": torch.ones(n * k, 1, 1),
                        "done": done,
                        "terminated": torch.zeros(n * k, 1, 1, dtype=torch.bool),
                        "info": {"unstable": unstable},
                    },
                },
                [n * k, 1],
            )
        )
    stored = rb.storage._storage
    assert stored["terminated"][2, :, :, 0].tolist() == [[True, False], [False, True]]
    assert stored["truncated"][2, :, :, 0].tolist() == [[False, True], [True, False]]
    sample = rb.sample(400, generator=torch.Generator().manual_seed(0))
    assert torch.isfinite(sample["next", "observation"]).all()
