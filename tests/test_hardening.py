"""Hardening (issue: no lost log rows, resume that always starts, NaN never reaches the simulator,
no traceback for bad input, one process per run, no leftover files)."""

import errno
import os
import shutil
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import torch
from pendulum_overrides import SMALL_WITH_EPISODES as SMALL

from pbrl_torchrl.checkpoint import CheckpointError, CheckpointManager
from pbrl_torchrl.cli import main
from pbrl_torchrl.logging import read_events, read_member_scalars
from pbrl_torchrl.recipes.config import ConfigError, load_config
from pbrl_torchrl.recipes.run_dir import RunLock, RunLockedError
from pbrl_torchrl.recipes.train import RunAlreadyComplete, resume, train

ROOT = Path(__file__).resolve().parents[1]
PENDULUM = str(ROOT / "configs/ppo/pendulum.yaml")


def small(tmp_path, steps=256, *extra, name="r"):
    return load_config(
        PENDULUM, SMALL + [f"train.total_env_steps={steps}", f"train.run_dir={tmp_path}", f"name={name}", *extra]
    )


# -- 1. the log is durable before a checkpoint is declared ----------------------------------------
KILL_AFTER_MANIFEST = r"""
import os, signal, sys
import pbrl_torchrl.checkpoint as ck
from pbrl_torchrl.cli import main
real = ck.CheckpointManager._write_manifest
def write_then_die(self, entries):
    real(self, entries)
    if entries[-1]["iteration"] == int(sys.argv[1]):
        os.kill(os.getpid(), signal.SIGKILL)  # right after the manifest lists this iteration
ck.CheckpointManager._write_manifest = write_then_die
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.parametrize("flush_every", [1, 4])
def test_kill_right_after_a_checkpoint_loses_no_log_row(tmp_path, flush_every):
    script = tmp_path / "die.py"
    script.write_text(KILL_AFTER_MANIFEST)
    args = [
        "train",
        PENDULUM,
        *SMALL,
        "train.total_env_steps=1280",
        f"train.run_dir={tmp_path}",
        "name=k",
        f"train.log_flush_every={flush_every}",
    ]
    proc = subprocess.run(
        [sys.executable, str(script), "6", *args], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    run = tmp_path / "k"
    assert main(["train", "--resume", str(run)]) == 0
    df = read_member_scalars(run)
    for member in range(4):
        its = df[(df.metric == "lr") & (df.member == member)].iteration.tolist()
        assert its == list(range(1, 11)), its  # iteration 6 included, nothing twice
    exploits = [t for t in read_events(run).text if t.startswith("member ") and "<-" in t]
    assert len(exploits) == len((run / "lineage.jsonl").read_text().splitlines()) > 0


# -- 2. empty or truncated segments never stop resume, readback or plot ------------------------------
def test_empty_and_header_only_segments_are_skipped_then_removed_at_resume(tmp_path, capsys):
    run = train(small(tmp_path, 256)).run_dir
    (run / "run.1.rrd").write_bytes(b"")  # a resume killed as it created its segment
    (run / "run.2.rrd").write_bytes((run / "run.rrd").read_bytes()[:12])  # ... or right after the header
    with pytest.warns(RuntimeWarning, match="run.1.rrd: skipped"):
        df = read_member_scalars(run)
    assert sorted(df[(df.metric == "lr") & (df.member == 0)].iteration) == list(range(1, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["plot", str(run), "--metric", "lr", "--out", str(tmp_path / "plots")]) == 0
    summary = resume(run, ["train.total_env_steps=512"])
    assert summary.iterations == 4
    names = sorted(p.name for p in run.glob("run*.rrd"))
    assert names == ["run.1.rrd", "run.rrd"], names  # the empty ones were removed, the resume wrote run.1.rrd
    texts = read_events(run).text.tolist()
    assert any("removed run.2.rrd" in t for t in texts) and any("removed run.1.rrd" in t for t in texts)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # every segment is readable now
        df = read_member_scalars(run)
    assert sorted(df[(df.metric == "lr") & (df.member == 0)].iteration) == list(range(1, 5))


def test_a_killed_segment_gets_its_footer_at_resume(tmp_path):
    from pbrl_torchrl.logging.segments import has_footer

    run = train(small(tmp_path, 256)).run_dir
    data = (run / "run.rrd").read_bytes()
    (run / "run.rrd").write_bytes(data[: len(data) - 200])  # a writer killed before its footer
    assert not has_footer(run / "run.rrd")
    resume(run, ["train.total_env_steps=512"])
    assert has_footer(run / "run.rrd") and has_footer(run / "run.1.rrd")
    rerun = Path(sys.executable).parent / "rerun"  # the CLI rerun-sdk installs
    if not rerun.exists():
        pytest.skip(f"the footers are written, but `rerun rrd verify` was not run: no rerun CLI at {rerun}")
    verify = subprocess.run(
        [str(rerun), "rrd", "verify", str(run / "run.rrd")], capture_output=True, text=True, timeout=120
    )
    assert verify.returncode == 0, verify.stderr[-2000:]


def test_resume_of_a_run_killed_before_its_first_checkpoint_starts_over(tmp_path):
    cfg = small(tmp_path, 256)
    train(cfg)
    run = tmp_path / "r"
    shutil.rmtree(run / "checkpoints")  # as if killed during the first iteration
    (run / "summary.json").unlink()
    summary = resume(run)
    assert summary.iterations == 2
    df = read_member_scalars(run)
    assert sorted(df[(df.metric == "lr") & (df.member == 0)].iteration) == [1, 2]


def test_resume_of_a_finished_run_writes_nothing(tmp_path, capsys):
    run = train(small(tmp_path, 256)).run_dir
    before = sorted(p.name for p in run.rglob("*"))
    with pytest.raises(RunAlreadyComplete, match="already complete"):
        resume(run)
    assert main(["train", "--resume", str(run)]) == 0
    assert "already complete (256 env steps per member" in capsys.readouterr().out
    assert sorted(p.name for p in run.rglob("*")) == before


# -- 3. one member's NaN never reaches the simulator -------------------------------------------------
@pytest.mark.parametrize("algorithm", ["ppo", "sac", "ddpg"])
@pytest.mark.parametrize("env_name", ["halfcheetah", "gym:Pendulum-v1"])
def test_a_nan_observation_of_one_member_keeps_every_env_stepping(algorithm, env_name):
    from pbrl_torchrl.recipes.algorithms import build_algorithm
    from pbrl_torchrl.recipes.builders import build_env

    extra = {
        "ppo": ["ppo.hidden=[16]", "ppo.minibatch_size=8", "ppo.horizon=4"],
        "sac": ["sac.hidden=[16]", "sac.warmup_steps=0", "sac.buffer_size=64", "sac.batch_size=8"],
        "ddpg": ["ddpg.hidden=[16]", "ddpg.warmup_steps=0", "ddpg.buffer_size=64", "ddpg.batch_size=8"],
    }[algorithm]
    cfg = load_config(
        None, [f"algorithm={algorithm}", f"env.name={env_name}", "population.size=3", "env.envs_per_member=2", *extra]
    )
    env = build_env(cfg)
    algo = build_algorithm(cfg, env)
    policy = algo.policy(deterministic=True)
    td = env.reset()
    clean = policy(td.clone()).get("action")
    poisoned = td.clone()
    poisoned["observation"][2, 0] = float("nan")  # member 1 owns envs 2 and 3
    action = policy(poisoned).get("action")
    assert torch.isfinite(action).all()
    assert torch.equal(action[[0, 1, 4, 5]], clean[[0, 1, 4, 5]])  # the other members are untouched
    out = env.step(poisoned.set("action", action))  # the simulator accepts it
    assert torch.isfinite(out["next", "observation"][[0, 1, 3, 4, 5]]).all()
    stochastic = algo.policy()(poisoned.clone()).get("action")
    assert torch.isfinite(stochastic).all()
    env.close()


# -- 4./5. bad input: one line, non-zero exit, nothing written ---------------------------------------
def run_cli(argv, capsys):
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.err


@pytest.mark.parametrize("name", ["../x", "/abs/x", "a/b", "", "..", ".hidden", "x" * 200, "a b"])
def test_a_run_name_is_one_path_component(tmp_path, capsys, name):
    code, err = run_cli(["train", PENDULUM, f"train.run_dir={tmp_path / 'R'}", f"name={name}"], capsys)
    assert code == 2 and "name " in err and "one path component" in err and "Traceback" not in err
    assert not (tmp_path / "R").exists() and not (tmp_path / "x").exists()


def test_config_typos_are_reported_before_torch_is_imported(tmp_path):
    code = (
        "import sys; from pbrl_torchrl.cli import main; rc = main(['train', 'ppo.epoch=3']); "
        "print('torch' in sys.modules, 'torchrl' in sys.modules); sys.exit(rc)"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "did you mean 'ppo.epochs'" in result.stderr
    assert result.stdout.split() == ["False", "False"]  # the seconds of torch imports never happen


def test_counts_accept_integral_floats_and_scientific_notation():
    cfg = load_config(None, ["train.total_env_steps=1e5", "population.n_start=2.5e4", "ppo.initial_lr=3e-4"])
    assert cfg.train.total_env_steps == 100_000 and cfg.population.n_start == 25_000 and cfg.ppo.initial_lr == 3e-4
    with pytest.raises(ConfigError, match="train.total_env_steps must be an integer"):
        load_config(None, ["train.total_env_steps=1.5e0"])


def test_warnings_for_configs_that_cannot_evolve(tmp_path, capsys):
    assert load_config(None, ["population.size=1"]).notes()[0].startswith("population.size=1 cannot evolve")
    notes = load_config(None, ["population.n_start=200000", "train.total_env_steps=150000"]).notes()
    assert notes == ["population.n_start 200000 >= train.total_env_steps 150000: no evolution will happen"]
    assert load_config(None, ["population.size=1", "population.evolve=false"]).notes() == []


def test_a_build_failure_leaves_no_run_folder(tmp_path, capsys):
    sac = str(ROOT / "configs/sac/pendulum.yaml")  # SAC acts in [-1, 1]^d: CartPole's discrete actions fail its build
    code, err = run_cli(["train", sac, "env.name=gym:CartPole-v1", f"train.run_dir={tmp_path}", "name=cp"], capsys)
    assert code == 2 and "continuous" in err and "discrete actions are PPO's only" in err
    assert not (tmp_path / "cp").exists()
    code, _ = run_cli(
        ["train", PENDULUM, *SMALL, "train.total_env_steps=128", f"train.run_dir={tmp_path}", "name=cp"], capsys
    )
    assert code == 0 and (tmp_path / "cp" / "run.rrd").exists() and not (tmp_path / "cp-1").exists()


def test_population_too_large_for_memory_is_refused_with_the_estimate(tmp_path, capsys, monkeypatch):
    import pbrl_torchrl.recipes.run as train_module  # where the run's objects are built

    def never(*args, **kwargs):
        raise AssertionError("built before the memory check")  # main reports it as an internal error, exit 1

    monkeypatch.setattr(train_module, "build_algorithm", never)  # refused before the population is allocated
    monkeypatch.setattr(train_module, "build_env", never)
    code, err = run_cli(["train", PENDULUM, "population.size=10000000", f"train.run_dir={tmp_path}"], capsys)
    assert code == 2 and "needs about" in err and "GiB" in err and "available" in err and "population.size" in err, err
    monkeypatch.undo()
    monkeypatch.setattr(train_module, "build_algorithm", never)  # the replay's estimate needs the env's sizes
    code, err = run_cli(
        ["train", "configs/sac/pendulum.yaml", "sac.buffer_size=100000000000", f"train.run_dir={tmp_path}"], capsys
    )
    assert code == 2 and "replay" in err, err
    assert not any(tmp_path.iterdir())


def test_cuda_on_a_cpu_only_torch_is_refused(tmp_path, capsys):
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    code, err = run_cli(["train", PENDULUM, "env.device=cuda", f"train.run_dir={tmp_path}"], capsys)
    assert code == 2 and "env.device='cuda'" in err and "no CUDA" in err


def test_checkpoints_and_files_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        run = train(small(tmp_path, 128)).run_dir
    finally:
        os.umask(old)
    for path in [*run.glob("checkpoints/*"), run / "config.yaml", run / "summary.json"]:
        assert path.stat().st_mode & 0o777 == 0o644, (path, oct(path.stat().st_mode))


# -- 6. one process per run ----------------------------------------------------------------------
HOLD_LOCK = "import sys, time; from pbrl_torchrl.recipes.run_dir import RunLock; l = RunLock(sys.argv[1]); print('held', flush=True); time.sleep(600)"


def test_a_second_process_on_the_same_run_is_refused_and_sigkill_releases_the_lock(tmp_path, capsys):
    run = train(small(tmp_path, 128)).run_dir
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, str(run)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        code, err = run_cli(["train", "--resume", str(run), "train.total_env_steps=256"], capsys)
        assert code == 2 and f"is in use by pid {holder.pid}" in err and ".lock" in err
        with pytest.raises(RunLockedError):
            RunLock(run)
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert resume(run, ["train.total_env_steps=256"]).iterations == 2  # the kernel released the lock


# -- 7. leftover checkpoint files ----------------------------------------------------------------------
def test_unlisted_checkpoint_files_are_removed(tmp_path):
    run = train(small(tmp_path, 128)).run_dir
    ckpts = run / "checkpoints"
    listed = CheckpointManager(ckpts).entries()[-1]["file"]
    shutil.copy(ckpts / listed, ckpts / "ckpt-000000777.pt")  # complete, never listed (kill before its manifest)
    (ckpts / ".ckpt-000000003.pt.abc.tmp").write_bytes(b"partial")
    resume(run, ["train.total_env_steps=256"])
    names = sorted(p.name for p in ckpts.iterdir())
    assert "ckpt-000000777.pt" not in names and not any(n.endswith(".tmp") for n in names)
    assert names == sorted([e["file"] for e in CheckpointManager(ckpts).entries()] + ["manifest.json"])


def test_a_lost_manifest_with_checkpoint_files_is_refused_not_restarted(tmp_path):
    run = train(small(tmp_path, 128)).run_dir
    (run / "checkpoints" / "manifest.json").unlink()
    with pytest.raises(CheckpointError, match="checkpoint files are there"):
        resume(run)
    assert any((run / "checkpoints").glob("ckpt-*.pt"))  # nothing was deleted


# -- disk full --------------------------------------------------------------------------------------
def test_a_failed_checkpoint_write_keeps_the_previous_one(tmp_path, monkeypatch):
    import pbrl_torchrl.checkpoint as ck

    real = ck.torch.save
    calls = {"n": 0}

    def full_disk(obj, f):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(obj, f)

    monkeypatch.setattr(ck.torch, "save", full_disk)
    with pytest.raises(
        CheckpointError,
        match=r"could not write checkpoint .*ckpt-000000003.pt: No space left on device; "
        r"the previous checkpoint .*ckpt-000000002.pt is intact",
    ):
        train(small(tmp_path, 512))
    manager = CheckpointManager(tmp_path / "r" / "checkpoints")
    assert [e["iteration"] for e in manager.entries()] == [1, 2]
    manager.load_latest()
    assert not list(manager.directory.glob(".*.tmp")) and not (manager.directory / "ckpt-000000003.pt").exists()


def _mount_tmpfs(path: Path, size: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    return (
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True
        ).returncode
        == 0
    )


@pytest.fixture
def small_disk(tmp_path):
    mnt = tmp_path / "disk"
    if not _mount_tmpfs(mnt, "400k"):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_really_full_disk_ends_in_one_message(small_disk):
    args = [
        "train",
        PENDULUM,
        *SMALL,
        "ppo.hidden=[64,64]",
        "train.total_env_steps=4096",
        f"train.run_dir={small_disk}",
        "name=full",
    ]
    result = subprocess.run(
        [sys.executable, "-m", "pbrl_torchrl.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert result.returncode in (1, 2), (result.returncode, result.stderr[-2000:])
    assert (
        "No space left on device" in result.stderr
        and "Traceback" not in result.stderr
        and "panicked" not in result.stderr
    )


def test_a_read_only_run_folder_is_refused(tmp_path, capsys):
    mnt = tmp_path / "ro"
    if not _mount_tmpfs(mnt, "20m"):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        run = train(small(mnt, 128)).run_dir
        assert subprocess.run(["mount", "-o", "remount,ro", str(mnt)], capture_output=True).returncode == 0
        code, err = run_cli(["train", "--resume", str(run), "train.total_env_steps=256"], capsys)
        assert code == 2 and str(run) in err and "Read-only file system" in err
        code, err = run_cli(["train", PENDULUM, f"train.run_dir={mnt}", "name=new"], capsys)
        assert code == 2 and "train.run_dir" in err and "not writable" in err
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)
