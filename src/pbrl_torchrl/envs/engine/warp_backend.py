"""GPU physics backend: B worlds of one MjModel in MuJoCo Warp, on ``cuda`` (or Warp's ``cpu`` device).

The same :class:`~pbrl_torchrl.envs.engine.backend.PhysicsBackend` contract as the CPU engine, so
neither the env nor any task changes (docs/engine.md, "A GPU backend"):

- The Warp arrays are exposed without copies as float32 torch tensors (``wp.to_torch``) in
  ``raw``. ``views``, what tasks read, are float64 tensors *on the same device*, refreshed from
  ``raw`` after every call by one batched device copy per field (no host round trip). Why not
  hand the float32 arrays to tasks: the protocol promises float64 (task constants, reset noise
  and reward math are float64 and mix with the views), and float32 -> float64 -> float32 is
  exact, so the copies lose nothing. Writes to the state views (``qpos``/``qvel``/``ctrl``, the
  only views tasks and the env write) are pushed back before every step and forward.
- ``step(nstep)``: ``mujoco_warp.step`` ``nstep`` times, captured once per ``nstep`` in a CUDA
  graph and replayed (on Warp's CPU device it is simply called). ``cfrc_ext`` comes from Warp's
  own ``rne_postconstraint`` (``opt.run_rne_postconstraint``), which replaces the CPU engine's
  plugin; as there, it reads zero after a reset or forward.
- ``reset(ids)``: ``mujoco_warp.reset_data`` with a per-world mask, on device. ``forward(ids)``
  runs for every world (one launch is cheaper than a gather), but only the ``ids`` rows of
  ``views`` are refreshed, so the other envs' outputs stay as their last step left them. The
  next step recomputes everything from the state (forward writes no state, not even the warm
  start), so they continue exactly.
- ``model_field(name)``: the first call tiles that Model array to ``(B, ...)`` (MuJoCo Warp reads
  batched model fields as ``field[world % len]``) and returns a float64 mirror of it, pushed
  like the state views; the CUDA graphs are captured again, as they hold the old addresses.

Instability, as the CPU engine: non-finite or ``|x| > mjMAXVAL`` (1e10) in qpos/qvel/qacc (MuJoCo's
own bad-state checks) or a contact/constraint buffer overflow (``Data.overflow``; reaching the
solver's iteration limit is not one: MuJoCo does not warn about it, and Playground's Go1 runs with
``iterations=1`` by design).
"""

from __future__ import annotations

import gc
from collections.abc import Callable, Iterable
from typing import Any

import mujoco
import torch

from pbrl_torchrl.envs.engine.backend import load_model_fields_
from pbrl_torchrl.envs.engine.mjbatch import POST_STEP_FIELDS, STATE_FIELDS

MJ_MAXVAL = 1e10  # mjMAXVAL: above it MuJoCo flags qpos/qvel/qacc as bad (mj_checkPos/Vel/Acc)
#: Data arrays the next step depends on: mjSTATE_INTEGRATION (MuJoCo Warp has no plugin state)
INTEGRATION_FIELDS = (
    "time",
    "qpos",
    "qvel",
    "act",
    "history",
    "plastic",
    "qacc_warmstart",
    "ctrl",
    "qfrc_applied",
    "xfrc_applied",
    "eq_active",
    "mocap_pos",
    "mocap_quat",
    "userdata",
)
#: Model arrays ``mujoco_warp.set_const`` writes per world: batched as soon as any field is, so
#: that each world gets its own derived constants (it indexes them by world id)
SET_CONST_OUTPUTS = (
    "body_subtreemass",
    "body_invweight0",
    "dof_invweight0",
    "tendon_invweight0",
    "actuator_acc0",
    "tendon_length0",
    "geom_aabb",
    "geom_rbound",
    "geom_size",
    "eq_data",
    "cam_pos0",
    "cam_poscom0",
    "cam_mat0",
    "light_pos0",
    "light_poscom0",
    "light_dir0",
)
INSTALL_HINT = "pip install 'pbrl_torchrl[warp]' (mujoco-warp 4.2 with mujoco 4.2, warp-lang 1.20)"


def import_warp() -> tuple[Any, Any]:
    """``(warp, mujoco_warp)``, imported on first use so the package works without them."""
    try:
        import mujoco_warp as mjw
        import warp as wp
    except ImportError as err:
        raise ImportError(f"backend='warp' needs MuJoCo Warp, which is not installed: {INSTALL_HINT}") from err
    wp.config.quiet = True  # no banner on stdout
    wp.config.log_level = wp.LOG_WARNING  # nor one line per kernel module loaded (hundreds per model)
    return wp, mjw


def warp_device_name(device: torch.device) -> str:
    """The Warp device for a torch device: ``cpu`` or ``cuda:<i>`` (``cuda`` means torch's current one)."""
    if device.type == "cpu":
        return "cpu"
    if device.type == "cuda":
        index = (
            device.index
            if device.index is not None
            else (torch.cuda.current_device() if torch.cuda.is_available() else 0)
        )
        return f"cuda:{index}"
    raise ValueError(f"backend='warp' runs on 'cpu' or 'cuda[:i]' devices, got {str(device)!r}")


def put_model_checked(mjw: Any, model: mujoco.MjModel) -> Any:
    """``mujoco_warp.put_model``, with its refusals re-raised naming the feature and the way out."""
    try:
        return mjw.put_model(model)
    except (NotImplementedError, ValueError) as err:
        raise NotImplementedError(
            f"MuJoCo Warp {getattr(mjw, '__version__', '?')} cannot run this model: {err}. "
            "Use backend='mjbatch' (the CPU engine) for this task, or edit the model "
            "(Task.edit_spec) to avoid the feature; see docs/engine.md"
        ) from err


def default_contact_sizes(model: mujoco.MjModel) -> tuple[int, int]:
    """Per-world ``(nconmax, njmax)``: generous, since an overflow marks the world unstable.

    MuJoCo Warp preallocates its contact and constraint buffers; its own default guess (48
    contacts and 64 rows per world for a model without heightfields) leaves little headroom
    for a Humanoid lying on the floor, and an overflow costs the world's episode."""
    nconmax = max(64, 2 * model.ngeom)
    condim = int(model.geom_condim.max()) if model.ngeom else 3
    rows = condim if model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC else max(1, 2 * (condim - 1))
    njmax = nconmax * rows + 2 * (model.njnt + model.ntendon) + 6 * model.neq + model.nv
    return nconmax, njmax


class _Launch:
    """Runs ``fn``: directly on Warp's CPU device; on CUDA eagerly once (kernels compile and load),
    then captured in a CUDA graph and replayed (mjlab does the same, with gc paused in capture)."""

    def __init__(self, wp: Any, device: Any, fn: Callable[[], None]) -> None:
        self.wp, self.device, self.fn = wp, device, fn
        self.graph = None
        self.warmed = False

    def __call__(self) -> None:
        if not self.device.is_cuda:
            self.fn()
            return
        if self.graph is None:
            if not self.warmed:
                self.fn()
                self.warmed = True
                return
            enabled = gc.isenabled()
            gc.disable()  # a collection during capture could free arrays the graph records
            try:
                with self.wp.ScopedCapture(device=self.device) as capture:
                    self.fn()
            finally:
                if enabled:
                    gc.enable()
            self.graph = capture.graph
        self.wp.capture_launch(self.graph)


class WarpBackend:
    """:class:`~pbrl_torchrl.envs.engine.backend.PhysicsBackend` over MuJoCo Warp (see the module docstring).

    Args:
        model: the compiled MjModel, already MuJoCo-Warp compatible (``warp_compat``).
        num_envs: B, the number of worlds.
        device: ``"cpu"`` (Warp's CPU device: slow, for tests) or ``"cuda[:i]"``.
        fields: MjData outputs the task reads besides qpos/qvel/ctrl.
        nconmax: per-world contact capacity (default: generous).
        njmax: per-world constraint-row capacity (default: generous).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        num_envs: int,
        device: str | torch.device = "cpu",
        fields: Iterable[str] = (),
        nconmax: int | None = None,
        njmax: int | None = None,
    ) -> None:
        wp, mjw = import_warp()
        self._wp, self._mjw = wp, mjw
        self.model = model
        self.num_envs = int(num_envs)
        self.wp_device = wp.get_device(warp_device_name(torch.device(device)))
        self.device = torch.device(str(self.wp_device))
        fields = tuple(dict.fromkeys(fields))
        default_ncon, default_nj = default_contact_sizes(model)
        self.nconmax, self.njmax = int(nconmax or default_ncon), int(njmax or default_nj)
        mjd = mujoco.MjData(model)
        with wp.ScopedDevice(self.wp_device):
            self.m = put_model_checked(mjw, model)
            self.m.opt.run_rne_postconstraint = bool(POST_STEP_FIELDS.intersection(fields))
            limits = int(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)
            self._buffer_overflows = int(mjw.OverflowType.ALL) & ~limits
            self.m.opt.warn_overflow = int(self.m.opt.warn_overflow) & ~limits  # no printf per step for those
            self.d = mjw.put_data(model, mjd, nworld=self.num_envs, nconmax=self.nconmax, njmax=self.njmax)
            self._mask = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
            self._wp_mask = wp.from_torch(self._mask)
        missing = [f for f in fields if not hasattr(self.d, f)]
        if missing:
            raise ValueError(f"MuJoCo Warp's Data has no field(s) {missing}; backend='warp' cannot serve this task")
        names = tuple(dict.fromkeys(STATE_FIELDS + fields))
        self.raw: dict[str, torch.Tensor] = {n: wp.to_torch(getattr(self.d, n)) for n in names}
        self.views: dict[str, torch.Tensor] = {
            n: torch.zeros((self.num_envs, *getattr(mjd, n).shape), dtype=torch.float64, device=self.device)
            for n in names
        }
        self._post = [n for n in names if n in POST_STEP_FIELDS]
        self._qacc = wp.to_torch(self.d.qacc)
        self._overflow = wp.to_torch(self.d.overflow)
        self._model_fields: dict[str, torch.Tensor] = {}  # exposed float64 mirrors
        self._model_raw: dict[str, torch.Tensor] = {}  # the Warp arrays they are pushed into
        self._steps: dict[int, _Launch] = {}
        self._forward = self._launch(lambda: mjw.forward(self.m, self.d))
        self._reset = self._launch(lambda: mjw.reset_data(self.m, self.d, reset=self._wp_mask))
        self._pull(None)

    # -- device plumbing -------------------------------------------------------------------
    def _launch(self, fn: Callable[[], None]) -> _Launch:
        return _Launch(self._wp, self.wp_device, fn)

    def _run(self, launch: Callable[[], None]) -> None:
        """Runs Warp work (a :class:`_Launch` or any call) ordered after, and before, torch's
        work on the current stream: the views are torch's, the physics Warp's (no host sync)."""
        wp = self._wp
        if not self.wp_device.is_cuda:
            with wp.ScopedDevice(self.wp_device):
                launch()
            return
        torch_stream = wp.stream_from_torch(torch.cuda.current_stream(self.device))
        warp_stream = wp.get_stream(self.wp_device)
        warp_stream.wait_stream(torch_stream)
        with wp.ScopedDevice(self.wp_device):
            launch()
        torch_stream.wait_stream(warp_stream)

    def _push(self) -> None:
        for name in STATE_FIELDS:
            self.raw[name].copy_(self.views[name].view(self.raw[name].shape))
        for name, mirror in self._model_fields.items():
            self._model_raw[name].copy_(mirror)

    def _pull(self, env_ids: torch.Tensor | None) -> None:
        for name, view in self.views.items():
            raw = self.raw[name].reshape(view.shape)
            if env_ids is None:
                view.copy_(raw)
            else:
                view[env_ids] = raw[env_ids].to(view.dtype)

    def _zero_post(self, env_ids: torch.Tensor | None) -> None:
        for name in self._post:  # as on the CPU engine (and in gymnasium) after reset/forward
            if env_ids is None:
                self.views[name].zero_()
            else:
                self.views[name][env_ids] = 0.0

    # -- PhysicsBackend ----------------------------------------------------------------------
    def step(self, nstep: int) -> torch.Tensor:
        nstep = int(nstep)
        if nstep not in self._steps:
            self._steps[nstep] = self._launch(lambda: [self._mjw.step(self.m, self.d) for _ in range(nstep)])
        self._push()
        self._run(self._steps[nstep])
        self._pull(None)
        q, v = self.raw["qpos"], self.raw["qvel"]
        # NaN fails every comparison, so "not <= MAXVAL" catches NaN, inf and runaway values
        unstable = ~(
            (q.abs() <= MJ_MAXVAL).all(1) & (v.abs() <= MJ_MAXVAL).all(1) & (self._qacc.abs() <= MJ_MAXVAL).all(1)
        )
        # contacts or constraint rows dropped: the step is not trustworthy (MuJoCo's CONTACTFULL/CNSTRFULL)
        unstable |= (self._overflow & self._buffer_overflows) != 0
        self._overflow.zero_()
        return unstable

    def reset(self, env_ids: torch.Tensor | None) -> None:
        if env_ids is None:
            self._mask.fill_(True)
        else:
            self._mask.zero_()
            self._mask[env_ids] = True
        self._run(self._reset)
        self._pull(env_ids)
        self._zero_post(env_ids)

    def forward(self, env_ids: torch.Tensor | None) -> None:
        self._push()
        self._run(self._forward)
        self._pull(env_ids)
        self._zero_post(env_ids)

    def model_field(self, name: str) -> torch.Tensor:
        """A float64 ``(B, ...)`` mirror of the per-world Model array (float32 in Warp), pushed
        before every step, forward and set_const: tasks write float64 values with index
        assignment, which torch refuses into a float32 tensor."""
        if name not in self._model_fields:
            raw = self._wp.to_torch(self._expand(name))
            self._model_raw[name] = raw
            dtype = torch.float64 if raw.dtype == torch.float32 else raw.dtype
            self._model_fields[name] = raw.to(dtype)
        return self._model_fields[name]

    def set_const(self, env_ids: torch.Tensor | None) -> None:
        """``mujoco_warp.set_const`` for every world (recomputing unchanged worlds gives the same values)."""
        if self._model_fields:
            for name in SET_CONST_OUTPUTS:
                if getattr(self.m, name, None) is not None and getattr(self.m, name).size:
                    self._expand(name)
        self._push()
        self._run(lambda: self._mjw.set_const(self.m, self.d))  # eager: it allocates scratch arrays

    # -- per-world model fields ------------------------------------------------------------------
    def _expand(self, name: str) -> Any:
        """Tiles Model array ``name`` (``"opt.<name>"`` for options) to one row per world, in place."""
        from mujoco_warp._src import (  # the Model's array specs say which fields can be batched
            types,
            warp_util,
        )

        owner, attr, cls = (
            (self.m.opt, name[4:], types.Option) if name.startswith("opt.") else (self.m, name, types.Model)
        )
        specs = {f.name: f.type for f in cls.__dataclass_fields__.values() if warp_util.is_array_spec(f.type)}
        if getattr(specs.get(attr), "shape", ())[:1] != ("*",):
            batched = sorted(n for n, t in specs.items() if getattr(t, "shape", ())[:1] == ("*",))
            raise ValueError(
                f"model field {name!r} cannot vary per env on MuJoCo Warp (not a batched Model array); "
                f"fields that can: {batched}"
            )
        old = getattr(owner, attr)
        if old.shape[0] == self.num_envs:
            return old
        wp = self._wp
        new = wp.empty((self.num_envs, *old.shape[1:]), dtype=old.dtype, device=self.wp_device)
        wp.to_torch(new).copy_(wp.to_torch(old).expand(self.num_envs, *wp.to_torch(old).shape[1:]))
        setattr(owner, attr, new)
        for launch in (self._forward, self._reset, *self._steps.values()):
            launch.graph = None  # the graphs hold the old array's address: capture again
        return new

    # -- checkpoints ---------------------------------------------------------------------------
    def _state_arrays(self) -> dict[str, torch.Tensor]:
        out = {}
        for name in INTEGRATION_FIELDS:
            arr = getattr(self.d, name, None)
            if arr is not None and arr.size:
                out[name] = self._wp.to_torch(arr)
        return out

    def get_state(self) -> dict[str, Any]:
        """Copies of the integration state (as MuJoCo Warp stores it: float32, on device), the
        exposed output views (tasks read them between steps; a resume must not recompute them),
        and the per-env model fields a task randomized."""
        state: dict[str, Any] = {name: t.clone() for name, t in self._state_arrays().items()}
        state["derived"] = {name: v.clone() for name, v in self.views.items() if name not in STATE_FIELDS}
        state["model_fields"] = {name: v.clone() for name, v in self._model_fields.items()}
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        """Writes :meth:`get_state` back; the continued run is bit-identical on the same device."""
        load_model_fields_(self, state.get("model_fields"))
        arrays = self._state_arrays()
        for name, value in state.items():
            if name in ("derived", "model_fields"):
                continue
            if name not in arrays or arrays[name].shape != value.shape:
                have = tuple(arrays[name].shape) if name in arrays else None
                raise ValueError(
                    f"physics state {name!r} has shape {tuple(value.shape)}, this MuJoCo Warp batch needs {have}"
                )
            arrays[name].copy_(value)
        for name in STATE_FIELDS:
            self.views[name].copy_(self.raw[name].reshape(self.views[name].shape))
        self.forward(None)
        for name, value in (state.get("derived") or {}).items():
            if name in self.views and self.views[name].shape == value.shape:
                self.views[name].copy_(value)
