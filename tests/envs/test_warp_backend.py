"""The MuJoCo Warp backend against the CPU engine on the same (Warp-compatible) model.

Runs on Warp's CPU device (``PBRL_WARP_DEVICE=cuda`` runs the same tests on a GPU; see
benchmarks/gpu_check.sh). Skipped when mujoco_warp is not installed; CI installs it (the
``[warp]`` extra) and keeps Warp's kernel cache in ``~/.cache/pbrl/warp`` (scripts/test.sh).

What CI runs, and what it leaves out: every task's oracle (halfcheetah, humanoid, ant,
franka_nut_pick, shadow_hand), quadruped_terrain's heightfield gap and every contract test below
run in CI, but the oracles chain ``CI_STEPS`` = 40 teacher-forced steps instead of 200 (most of
the cost on Warp's CPU device is compiling each model's kernels, once per cache; the stepping
is the rest; they are compiled at -O0, below), so fewer of the states an episode visits are compared and Ant may not reach a
reset (Humanoid does, and the reset path is asserted on it); the state round trip runs on
halfcheetah only, not also on humanoid. ``PBRL_WARP_FULL=1`` runs the full set (200 steps, both
round trips): about twice the time with a warm cache.

The oracle is teacher-forced: before every step both engines are put in the CPU engine's state
(``set_physics_state``, which also recomputes the derived fields), then both step with the same
action, and their outputs are compared. Free-running trajectories are chaotic (Humanoid falls
one way or the other after ~0.3 s from a 1e-7 difference), so only a one-step comparison can be
tight; chaining 200+ of them with the engine's resets covers the states an episode visits.

Tolerance: Warp computes in float32 (eps 1.2e-7) and the CPU engine in float64. One env step is
5 substeps of contact dynamics: the Newton solver in float32 stops at about 1e-6 relative
residual, and contact forces (``cfrc_ext``, observed by Humanoid and Ant) amplify that by the
contact stiffness. Measured worst cases over the runs below are listed per task in docs/engine.md;
the bounds here are about 10x those, far below the differences any modelling bug gives (a wrong
sign, frame or missing force shows up at O(1), as the heightfield case shows).
"""

from __future__ import annotations

import os

import mujoco
import pytest
import torch
from tensordict import TensorDict

pytest.importorskip("mujoco_warp")

from pbrl_torchrl.envs import make_env  # noqa: E402
from pbrl_torchrl.envs.engine import MujocoBatchEnv  # noqa: E402
from pbrl_torchrl.envs.tasks import AntTask, HalfCheetahTask, HumanoidTask  # noqa: E402

TASK_CLASSES = {"ant": AntTask, "halfcheetah": HalfCheetahTask, "humanoid": HumanoidTask}

DEVICE = os.environ.get("PBRL_WARP_DEVICE", "cpu")
if DEVICE.startswith("cuda") and not torch.cuda.is_available():
    pytest.skip("PBRL_WARP_DEVICE=cuda but torch sees no CUDA device", allow_module_level=True)
if DEVICE == "cpu":
    import warp as wp

    # These tests check correctness, not speed: Warp's CPU kernels compiled at -O0 with LLVM's
    # default options make a cold run of this file take 3.6 instead of 6.5 CPU-minutes (Warp's
    # default is -O2 with raised inlining thresholds), with the same errors against the CPU engine
    # to the printed digits (docs/benchmarks.md); the flags are part of Warp's cache key.
    wp.config.optimization_level = 0
    wp.config.cpu_compiler_flags = None

B = 4
FULL = os.environ.get("PBRL_WARP_FULL", "0") not in ("", "0")
STEPS = 200 if FULL else 40  # CI_STEPS: see the module docstring


# per task: (make_env options, spec edit applied to both engines, tolerances). Tolerances bound
# the worst env-step ("max") or, where contact generation differs between the engines (see
# docs/engine.md), the 95th percentile ("q95") plus a loose bound on the worst step. Ant runs as
# gymnasium's, with pyramidal friction cones: MuJoCo Warp 4.0 oriented their friction pyramid
# differently from MuJoCo C (O(0.1) in velocities), 4.2 agrees, and the oracle now checks that.
TIGHT = {"qpos": 2e-5, "obs_rel": 2e-2, "reward": 3e-3}
ORACLE = {
    "halfcheetah": ({}, None, {"qpos": 5e-5, "obs_rel": 3e-3, "reward": 2e-4}),
    "humanoid": ({}, None, TIGHT),
    "ant": ({}, None, {"qpos": 1e-5, "obs_rel": 2e-2, "reward": 2e-4}),
    "franka_nut_pick": ({"plai": False}, None, {"qpos": 7e-5, "obs_rel": 3e-3, "reward": 1e-5}),
    "shadow_hand": ({}, None, {"qpos_q50": 2e-6, "qpos_q95": 5e-3, "qpos": 5e-2, "reward_q95": 2e-3}),
}


def _pair(name: str, num_envs: int = B, seed: int = 3, edit=None, **kw) -> tuple[MujocoBatchEnv, MujocoBatchEnv]:
    """The CPU engine on the Warp-compatible model and the Warp backend, same seed and options;
    ``edit(spec)`` edits the task's MJCF for both (a test variant of the task)."""
    if edit is None:
        cpu = make_env(name, num_envs=num_envs, seed=seed, warp_model=True, **kw)
        gpu = make_env(name, num_envs=num_envs, seed=seed, backend="warp", device=DEVICE, **kw)
        return cpu, gpu
    base = TASK_CLASSES[name]

    class Edited(base):
        def edit_spec(self, spec) -> None:
            super().edit_spec(spec)
            edit(spec)

    env_class = getattr(base, "env_class", None) or MujocoBatchEnv
    cpu = env_class(Edited(**kw), num_envs, seed=seed, warp_model=True)
    gpu = env_class(Edited(**kw), num_envs, seed=seed, backend="warp", device=DEVICE)
    return cpu, gpu


def _action(env: MujocoBatchEnv, g: torch.Generator) -> torch.Tensor:
    low, high = env.action_spec.space.low.cpu(), env.action_spec.space.high.cpu()
    return low + (high - low) * torch.rand(env.action_spec.shape, generator=g)


def _close(a: torch.Tensor, b: torch.Tensor, atol: float, rtol: float) -> float:
    """How far ``a`` is outside ``atol + rtol * |b|`` (<= 0: inside), the worst element."""
    a, b = a.detach().double().cpu(), b.detach().double().cpu()
    return float(((a - b).abs() - (atol + rtol * b.abs())).max())


def run_oracle(name: str, steps: int = STEPS, edit=None, **kw) -> dict[str, float]:
    """Teacher-forced comparison over ``steps`` steps with resets; returns the worst errors
    (and the 95th percentile and median over env-steps, ``*_q95``, ``*_q50``)."""
    cpu, gpu = _pair(name, edit=edit, **kw)
    cpu.reset(), gpu.reset()
    g = torch.Generator().manual_seed(0)
    errs: dict[str, list[torch.Tensor]] = {"qpos": [], "obs": [], "obs_rel": [], "reward": []}
    reset_obs = 0.0
    term_mismatch = resets = 0
    for _ in range(steps):
        q, v = cpu.physics.views["qpos"].clone(), cpu.physics.views["qvel"].clone()
        cpu.set_physics_state(q, v)
        gpu.set_physics_state(q.to(gpu.physics.device), v.to(gpu.physics.device))
        a = _action(cpu, g)
        oc = cpu.step(TensorDict({"action": a}, cpu.batch_size))["next"]
        og = gpu.step(TensorDict({"action": a.to(gpu.device)}, gpu.batch_size))["next"].to("cpu")
        assert not og["info", "unstable"].any() and not oc["info", "unstable"].any()
        errs["qpos"].append((cpu.physics.views["qpos"] - gpu.physics.views["qpos"].cpu()).abs().amax(1))
        d = (oc["observation"] - og["observation"]).abs()
        errs["obs"].append(d.amax(-1).flatten())
        errs["obs_rel"].append((d / (1 + oc["observation"].abs())).amax(-1).flatten())
        errs["reward"].append((oc["reward"] - og["reward"]).abs().flatten())
        term_mismatch += int((oc["terminated"] != og["terminated"]).sum())
        assert torch.equal(oc["truncated"], og["truncated"])  # time limits and counters agree
        # reset the CPU engine's done envs in both (the same draws from the same seeded generator)
        done = oc["done"].reshape(cpu.batch_size)
        resets += int(done.sum())
        rc = cpu.reset(TensorDict({"_reset": done}, cpu.batch_size))
        rg = gpu.reset(TensorDict({"_reset": done.to(gpu.device)}, gpu.batch_size)).to("cpu")
        reset_obs = max(reset_obs, float((rc["observation"] - rg["observation"]).abs().max()))
    out: dict[str, float] = {}
    for key, values in errs.items():
        x = torch.cat(values).double()
        out[key], out[key + "_q95"], out[key + "_q50"] = (
            float(x.max()),
            float(torch.quantile(x, 0.95)),
            float(x.median()),
        )
    out.update(reset_obs=reset_obs, terminated_mismatch=term_mismatch / (steps * cpu.num_envs), resets=resets)
    return out


@pytest.mark.parametrize("name", list(ORACLE))
def test_oracle_matches_cpu_engine(name: str) -> None:
    kw, edit, tolerances = ORACLE[name]
    w = run_oracle(name, edit=edit, **kw)
    print(name, {k: f"{v:.3g}" for k, v in w.items()})
    for key, bound in tolerances.items():
        assert w[key] < bound, (key, w[key], bound)
    assert w["reset_obs"] < 1e-4  # the same draws, rounded to float32 (Franka's reset runs 80 IK iterations)
    assert w["terminated_mismatch"] <= 0.01  # only envs within float32 noise of a health threshold
    if name == "humanoid" or (FULL and name == "ant"):
        assert w["resets"] > 0  # random actions make them fall: the reset path was exercised


def test_humanoid_model_changes_are_reported() -> None:
    cpu, gpu = _pair("humanoid", num_envs=1)
    assert gpu.model_changes == cpu.model_changes and any("PGS -> mjSOL_NEWTON" in c for c in gpu.model_changes)
    assert make_env("humanoid", num_envs=1, seed=0).model_changes == []  # the default CPU model is untouched
    assert make_env("humanoid", num_envs=1, seed=0).mj_model.opt.solver == 0  # still PGS


def test_heightfield_runs_but_contacts_differ() -> None:
    """Documented gap: MuJoCo Warp runs quadruped_terrain's heightfield, but its hfield contacts
    (points, depths, normals) differ from MuJoCo C's for the same state, so the engines disagree
    at O(1) within one step. This pins both halves: it runs stably, and the gap is still there
    (if a MuJoCo Warp release closes it, this fails and quadruped_terrain joins the oracle)."""
    kw = dict(friction_range=None, add_noise=False)
    cpu, gpu = _pair("quadruped_terrain", **kw)
    cpu.reset(), gpu.reset()
    g = torch.Generator().manual_seed(0)
    diff = 0.0
    for _ in range(20):
        q, v = cpu.physics.views["qpos"].clone(), cpu.physics.views["qvel"].clone()
        cpu.set_physics_state(q, v)
        gpu.set_physics_state(q.to(gpu.physics.device), v.to(gpu.physics.device))
        a = _action(cpu, g)
        cpu.step(TensorDict({"action": a}, cpu.batch_size))
        og = gpu.step(TensorDict({"action": a.to(gpu.device)}, gpu.batch_size))["next"]
        assert torch.isfinite(og["observation"]).all()
        diff = max(diff, float((cpu.physics.views["qvel"] - gpu.physics.views["qvel"].cpu()).abs().max()))
    assert diff > 0.1


def test_partial_reset_leaves_other_envs_bit_identical() -> None:
    env = make_env("halfcheetah", num_envs=B, seed=1, backend="warp", device=DEVICE)
    ref = make_env("halfcheetah", num_envs=B, seed=1, backend="warp", device=DEVICE)
    g = torch.Generator().manual_seed(0)
    td, td_ref = env.reset(), ref.reset()
    for t in range(6):
        a = _action(env, g).to(env.device)
        td["action"], td_ref["action"] = a, a.clone()
        out, out_ref = env.step(td)["next"], ref.step(td_ref)["next"]
        if t == 2:  # reset env 1 in one of them only
            mask = torch.tensor([False, True, False, False], device=env.device)
            reset_out = env.reset(TensorDict({"_reset": mask}, env.batch_size))
            assert not torch.equal(reset_out["observation"][1], out["observation"][1])
            assert bool(env.physics.views["qpos"][1].ne(ref.physics.views["qpos"][1]).any())
        keep = [0, 2, 3]
        assert torch.equal(out["observation"][keep], out_ref["observation"][keep])
        assert torch.equal(env.physics.views["qpos"][keep], ref.physics.views["qpos"][keep])
        td, td_ref = out, out_ref
    assert int(env._step_count[1]) == 3 and int(ref._step_count[1]) == 6


def test_seeding_reproduces_and_differs() -> None:
    def rollout(seed: int) -> torch.Tensor:
        env = make_env("halfcheetah", num_envs=B, seed=seed, backend="warp", device=DEVICE)
        g = torch.Generator().manual_seed(0)
        td, obs = env.reset(), []
        for _ in range(5):
            td["action"] = _action(env, g).to(env.device)
            td = env.step(td)["next"]
            obs.append(td["observation"].cpu())
        return torch.stack(obs)

    a, b, c = rollout(7), rollout(7), rollout(8)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


@pytest.mark.parametrize("name", ["halfcheetah", "humanoid"] if FULL else ["halfcheetah"])
def test_env_state_round_trip_is_bit_identical(name: str) -> None:
    """Save mid-episode, run on; load into a fresh env and run the same actions: identical outputs."""
    env = make_env(name, num_envs=B, seed=5, backend="warp", device=DEVICE)
    g = torch.Generator().manual_seed(1)
    td = env.reset()
    for _ in range(4):
        td["action"] = _action(env, g).to(env.device)
        td, td = env.step_and_maybe_reset(td)
    state = env.env_state()
    actions = [_action(env, g).to(env.device) for _ in range(6)]

    def run_on(e: MujocoBatchEnv, td0: TensorDict) -> list[TensorDict]:
        outs = []
        for a in actions:
            td0["action"] = a
            nxt, td0 = e.step_and_maybe_reset(td0)
            outs.append(nxt["next"].clone())
        return outs

    first = run_on(env, td)
    fresh = make_env(name, num_envs=B, seed=99, backend="warp", device=DEVICE)
    fresh.load_env_state(state)
    second = run_on(fresh, fresh.reset())
    for x, y in zip(first, second):
        assert torch.equal(x["observation"], y["observation"])
        assert torch.equal(x["reward"], y["reward"])
        assert torch.equal(x["done"], y["done"])


def test_bad_actions_rejected_like_cpu_engine() -> None:
    cpu, gpu = _pair("halfcheetah", num_envs=2)
    for env in (cpu, gpu):
        td = env.reset()
        bad = torch.zeros(env.action_spec.shape, device=env.device)
        bad[1, 0] = float("nan")
        with pytest.raises(ValueError, match=r"NaN or inf \(flat env indices \[1\]\)"):
            env.step(td.set("action", bad))
        with pytest.raises(ValueError, match=r"action must have shape \(2, 6\)"):
            env.step(td.set("action", torch.zeros(2, 7, device=env.device)))


def test_nan_state_is_quarantined_without_touching_other_envs() -> None:
    env = make_env("halfcheetah", num_envs=B, seed=2, backend="warp", device=DEVICE)
    ref = make_env("halfcheetah", num_envs=B, seed=2, backend="warp", device=DEVICE)
    td, td_ref = env.reset(), ref.reset()
    env.physics.views["qvel"][2, 0] = float("nan")
    a = torch.zeros(env.action_spec.shape, device=env.device)
    out, out_ref = env.step(td.set("action", a))["next"], ref.step(td_ref.set("action", a.clone()))["next"]
    assert out["info", "unstable"].flatten().tolist() == [False, False, True, False]
    assert bool(out["truncated"][2]) and float(out["reward"][2]) == 0.0
    assert torch.isfinite(out["observation"]).all() and torch.isfinite(env.physics.views["qpos"]).all()
    keep = [0, 1, 3]
    assert torch.equal(out["observation"][keep], out_ref["observation"][keep])
    assert env.unstable_count == 1


def test_per_env_model_field_changes_only_that_world() -> None:
    """Per-world friction (what the tasks randomize): a frictionless floor in env 0 only."""
    env = make_env("ant", num_envs=2, seed=0, backend="warp", device=DEVICE)
    env.physics.model_field("geom_friction")[0] = 0.0
    ref = make_env("ant", num_envs=2, seed=0, backend="warp", device=DEVICE)
    td, td_ref = env.reset(), ref.reset()
    a = torch.zeros(env.action_spec.shape, device=env.device)
    for _ in range(15):  # the ant lands on its legs after a few steps
        td = env.step(td.set("action", a))["next"]
        td_ref = ref.step(td_ref.set("action", a.clone()))["next"]
    assert torch.equal(td["observation"][1], td_ref["observation"][1])
    assert not torch.equal(td["observation"][0], td_ref["observation"][0])
    state = env.env_state()
    assert state["physics"]["model_fields"]["geom_friction"].shape == (2, env.mj_model.ngeom, 3)


def test_per_env_mass_and_set_const_match_cpu_engine() -> None:
    """A 3x torso mass in env 0 only, with set_const (what added-mass randomization does): both
    engines agree, and env 0 moves differently from an unmodified env while env 1 does not."""
    cpu, gpu = _pair("halfcheetah", num_envs=2)
    ref = make_env("halfcheetah", num_envs=2, seed=3, backend="warp", device=DEVICE)
    for env in (cpu, gpu):
        env.physics.model_field("body_mass")[0, 1] *= 3.0
        env.physics.set_const(None)
    tds = [e.reset() for e in (cpu, gpu, ref)]
    g = torch.Generator().manual_seed(0)
    for _ in range(8):
        a = _action(cpu, g)
        tds = [e.step(td.set("action", a.to(e.device)))["next"] for e, td in zip((cpu, gpu, ref), tds)]
    q_cpu, q_gpu, q_ref = (e.physics.views["qpos"].cpu() for e in (cpu, gpu, ref))
    assert float((q_cpu - q_gpu).abs().max()) < 1e-4
    assert float((q_gpu[0] - q_ref[0]).abs().max()) > 1e-2
    # env 1 only had its constants recomputed (in float32, where put_model cast MuJoCo's float64)
    assert float((q_gpu[1] - q_ref[1]).abs().max()) < 1e-5


def test_unbatchable_model_field_names_the_field() -> None:
    env = make_env("halfcheetah", num_envs=2, seed=0, backend="warp", device=DEVICE)
    with pytest.raises(ValueError, match="'geom_type' cannot vary per env on MuJoCo Warp"):
        env.physics.model_field("geom_type")


def test_unsupported_feature_error_names_it() -> None:
    """MuJoCo Warp has no noslip solver for the discrete integrator: refused, naming the feature."""

    from pbrl_torchrl.envs.engine.warp_backend import WarpBackend

    model = mujoco.MjModel.from_xml_string(
        '<mujoco><option noslip_iterations="2"/><worldbody><body><freejoint/><geom size=".1"/></body></worldbody></mujoco>'
    )
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE
    with pytest.raises(NotImplementedError, match="MuJoCo Warp .* cannot run this model: noslip solver"):
        WarpBackend(model, 2, DEVICE)
