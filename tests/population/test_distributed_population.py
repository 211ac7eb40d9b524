"""The population split over torch.distributed ranks (gloo, spawned from pytest): the layout,
plan agreement, bit-exact cross-rank exploit for PPO and SAC, and a dead peer failing fast."""

import dist_workers
import pytest
import torch
import torch.multiprocessing as mp
from tensordict import TensorDict

from pbrl_torchrl.population.distributed import MemberSlices, pack_rows, packed_size, unpack_rows_


def spawn(fn, world, tmp_path, *args):
    mp.start_processes(fn, args=(world, str(tmp_path / "store"), *args), nprocs=world, start_method="spawn", join=True)


def test_slices_are_contiguous_uneven_and_cover_the_population():
    slices = MemberSlices(7, 3)
    assert slices.all_bounds() == [(0, 3), (3, 5), (5, 7)]
    assert [slices.owner(i) for i in range(7)] == [0, 0, 0, 1, 1, 2, 2] == slices.owners().tolist()
    assert MemberSlices(4, 1).all_bounds() == [(0, 4)]
    with pytest.raises(ValueError, match=r"population.size \(2\) must be >= the number of ranks \(3\)"):
        MemberSlices(2, 3)


def test_packing_is_bit_exact_for_every_dtype_and_views():
    g = torch.Generator().manual_seed(0)
    ring = torch.randn(6, 5, generator=g)
    states = {
        "a": TensorDict(
            {"w": torch.randn(5, 3, generator=g), "x": {"i": torch.randint(0, 9, (5, 2), generator=g)}}, [5]
        ),
        "flags": torch.rand(5, generator=g) > 0.5,
        "ring": ring.t(),
        "d": torch.randn(5, 1, dtype=torch.float64, generator=g),
    }
    rows = torch.tensor([4, 1])
    buffer = pack_rows(states, rows)
    assert buffer.dtype == torch.uint8 and buffer.numel() == packed_size(states, 2)
    target = {
        "a": states["a"].clone(),
        "flags": states["flags"].clone(),
        "ring": ring.clone().t(),
        "d": states["d"].clone(),
    }
    unpack_rows_(target, torch.tensor([0, 2]), buffer)
    assert torch.equal(target["a"]["w"][0], states["a"]["w"][4]) and torch.equal(
        target["a"]["x", "i"][2], states["a"]["x", "i"][1]
    )
    assert torch.equal(target["ring"][2], states["ring"][1]) and torch.equal(target["d"][0], states["d"][4])
    assert torch.equal(target["flags"][[0, 2]], states["flags"][[4, 1]])
    assert torch.equal(target["a"]["w"][[1, 3, 4]], states["a"]["w"][[1, 3, 4]])  # other rows untouched
    with pytest.raises(ValueError, match="bytes"):
        unpack_rows_(target, torch.tensor([0]), buffer)


def test_four_ranks_agree_on_plans_and_move_member_state_exactly(tmp_path):
    spawn(dist_workers.plans_and_states, 4, tmp_path)


@pytest.mark.parametrize("kind", ["ppo", "sac"])
def test_cross_rank_exploit_equals_the_one_process_exploit(tmp_path, kind):
    spawn(dist_workers.exploit_matches_one_process, 2, tmp_path, kind)


def test_a_dead_peer_fails_the_next_collective_with_a_message(tmp_path):
    out = tmp_path / "peer.txt"
    # join=False: the spawner's own join would terminate rank 0 as soon as rank 1 dies
    ctx = mp.start_processes(
        dist_workers.peer_dies, args=(2, str(tmp_path / "store"), str(out)), nprocs=2, start_method="spawn", join=False
    )
    for process in ctx.processes:
        process.join(60)  # past the process group's 20 s timeout: a hang leaves rank 0 running (exit code None)
    codes = [p.exitcode for p in ctx.processes]
    for process in ctx.processes:
        if process.is_alive():
            process.kill()
    assert codes == [0, 9]
    message = out.read_text()
    assert "rank 0/2: all_gather failed: another rank stopped" in message and "--resume" in message


@pytest.mark.skipif(not torch.cuda.is_available() or torch.cuda.device_count() < 2, reason="needs 2 CUDA GPUs (nccl)")
def test_nccl_cross_gpu_exploit_is_exact(tmp_path):
    spawn(dist_workers.nccl_exchange, 2, tmp_path)


@pytest.mark.parametrize("kind", ["ppo", "sac"])
def test_state_slices_join_into_the_one_process_state(kind):
    """slice_run_state with each algorithm's STATE_MEMBER_AXES: two slices' state_dicts (replay
    included for SAC, time-major) join into exactly the one-process population's state_dict."""
    from pbrl_torchrl.recipes.distributed import slice_run_state

    full = dist_workers._make(kind, 4, 0)
    parts = [dist_workers._make(kind, 2, 0), dist_workers._make(kind, 2, 2)]
    for i in range(3):
        torch.manual_seed(i)
        full.update(dist_workers._batch(kind, i, 4))
        for lo, part in zip((0, 2), parts):
            part.update(dist_workers._batch(kind, i, 4)[lo * 2 : lo * 2 + 4])
    for lo, part in zip((0, 2), parts):  # the slices hold the full population's rows
        whole = dist_workers._leaves(full)
        for key, leaf in dist_workers._leaves(part).items():
            leaf.data.copy_(whole[key].data[lo : lo + 2])
        for key in part.hyperparameters.keys():
            part.hyperparameters[key].copy_(full.hyperparameters[key][lo : lo + 2])
    states = [({"members": [lo, lo + 2]}, {"algorithm": part.state_dict()}) for lo, part in zip((0, 2), parts)]
    joined = slice_run_state(states, 0, 4, type(full).STATE_MEMBER_AXES)["algorithm"]
    expected = full.state_dict()

    def walk(a, b, path=""):
        if isinstance(b, dict):
            assert set(a) == set(b), path
            return sum(walk(a[k], b[k], f"{path}/{k}") for k in b)
        if isinstance(b, torch.Tensor) and not path.endswith("generator"):
            assert torch.equal(a, b), path
            return 1
        return 0

    checked = walk(joined, expected)
    assert checked > 10
    if kind == "sac":
        assert expected["replay"]["data"]["observation"].shape[1] == 4  # time-major: members on axis 1
        assert torch.equal(joined["replay"]["data"]["observation"], expected["replay"]["data"]["observation"])
        cut = slice_run_state(states, 1, 3, type(full).STATE_MEMBER_AXES)["algorithm"]
        assert torch.equal(cut["replay"]["data"]["observation"], expected["replay"]["data"]["observation"][:, 1:3])
