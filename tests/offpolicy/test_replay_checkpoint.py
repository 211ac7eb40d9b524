"""Replay checkpoints without a copy: the saved state shares the live memory, a checkpoint file
holds only the filled rows, and it loads back exactly."""

import torch
from tensordict import TensorDict

from pbrl_torchrl.checkpoint import CheckpointManager, load_checkpoint, to_plain
from pbrl_torchrl.data import PopulationReplayBuffer

N, K, OBS, ACT = 2, 4, 6, 3


def filled(steps: int, capacity: int = 4000) -> PopulationReplayBuffer:
    rb = PopulationReplayBuffer(N, K, OBS, ACT, capacity=capacity)
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(N * K, steps, OBS, generator=g)
    rb.extend(
        TensorDict(
            {
                "observation": obs,
                "action": torch.rand(N * K, steps, ACT, generator=g),
                "next": {
                    "observation": obs + 1,
                    "reward": torch.randn(N * K, steps, 1, generator=g),
                    "done": torch.zeros(N * K, steps, 1, dtype=torch.bool),
                    "terminated": torch.zeros(N * K, steps, 1, dtype=torch.bool),
                },
            },
            [N * K, steps],
        )
    )
    return rb


def test_saved_replay_shares_the_live_memory_and_holds_only_filled_rows():
    rb = filled(50)
    state = rb.state_dict(include_data=True)
    assert set(state["data"]) == set(rb._data.keys())  # observation, action, reward, terminated, truncated
    for key, live in rb._data.items():
        saved = state["data"][key]
        assert saved.untyped_storage().data_ptr() == live.untyped_storage().data_ptr(), key  # no copy
        assert saved.untyped_storage().nbytes() == saved.nbytes == live[: rb.size].nbytes, key  # only the filled rows


def test_checkpoint_file_grows_with_the_filled_rows_not_the_capacity(tmp_path):
    data_bytes = []
    for capacity in (400, 40_000):  # the side ring of final observations scales with capacity: subtract it
        rb = filled(20, capacity=capacity)
        with_data = CheckpointManager(tmp_path / f"{capacity}a").save(
            rb.state_dict(include_data=True), iteration=1, env_steps=1
        )
        without = CheckpointManager(tmp_path / f"{capacity}b").save(rb.state_dict(), iteration=1, env_steps=1)
        data_bytes.append(with_data.stat().st_size - without.stat().st_size)
    filled_rows = sum(v[: rb.size].nbytes for v in rb._data.values(True, True))
    # 100x the capacity, the same bytes of data (up to the zip records' alignment); the whole
    # storage of the large buffer would be 500x the filled rows
    assert abs(data_bytes[0] - data_bytes[1]) < 1024
    assert filled_rows <= data_bytes[1] < filled_rows + 4096


def test_zero_copy_state_round_trips(tmp_path):
    rb = filled(30)
    path = CheckpointManager(tmp_path).save(rb.state_dict(include_data=True), iteration=1, env_steps=1)
    fresh = PopulationReplayBuffer(N, K, OBS, ACT, capacity=4000)
    fresh.load_state_dict(load_checkpoint(path))
    assert len(fresh) == len(rb)
    for key, live in rb._data.items(True, True):
        assert torch.equal(fresh._data.get(key)[: rb.size], live[: rb.size]), key


def test_to_plain_copies_by_default():
    t = torch.arange(6.0)
    assert to_plain(t).untyped_storage().data_ptr() != t.untyped_storage().data_ptr()
    view = to_plain(t[:3], copy=False)
    assert view.untyped_storage().data_ptr() == t.untyped_storage().data_ptr() and view.untyped_storage().nbytes() == 12
