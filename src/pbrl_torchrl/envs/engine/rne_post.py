"""``cfrc_ext`` inside ``mujoco.batch.Batch``: an engine plugin that runs ``mj_rnePostConstraint``.

Why this exists: gymnasium's v5 MuJoCo envs call ``mj_rnePostConstraint`` after ``mj_step`` so that
``data.cfrc_ext`` (per-body contact wrenches, in Humanoid's and Ant's observations and contact
costs) is filled in. ``mujoco.batch.Batch`` only offers step/forward/reset, so its bound
``cfrc_ext`` stays zero. A sensor that needs it (an accelerometer) makes ``mj_forward`` compute it,
but at the *first* stage of the step; with the RK4 integrator that Humanoid and Ant use,
gymnasium's value comes from the data the *last* RK stage left behind, which differs by hundreds
of newtons. The only hook that runs at that point is an engine plugin's ``advance`` callback,
which ``mj_advance`` calls at the end of every ``mj_step`` (Euler and RK4 alike), before the
batch copies the bound fields out.

So we register a plugin whose ``advance`` *is* ``mj_rnePostConstraint`` (its ``(m, d)``
parameters are the callback's first two; the third, ``instance``, is ignored by the C calling
convention), taken from the very ``libmujoco`` the bindings loaded. Nothing runs in Python on the
hot path and no compiler is needed. The other callbacks MuJoCo requires (``nstate``, ``init``,
``reset``, ``compute``) must return 0 / do nothing: libm's ``fegetround`` takes no arguments,
has no side effects and returns ``FE_TONEAREST`` (0) under the default rounding mode (checked at
registration). The plugin has no capabilities, so ``compute`` is never called.

``mj_rnePostConstraint`` writes only ``cacc``, ``cfrc_int`` and ``cfrc_ext``, which forward
dynamics never reads, so the physics stays bit-identical to a model without the plugin (the
gymnasium oracle tests check this over thousands of steps).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import threading

import mujoco

PLUGIN_NAME = "pbrl.rne_post_constraint"
_INSTANCE_NAME = "pbrl_rne_post_constraint"

_CALLBACKS = (
    "nstate",
    "nsensordata",
    "init",
    "destroy",
    "copy",
    "reset",
    "compute",
    "advance",
    "visualize",
    "actuator_act_dot",
    "sdf_distance",
    "sdf_gradient",
    "sdf_staticdistance",
    "sdf_attribute",
    "sdf_aabb",
)


class _MjpPlugin(ctypes.Structure):
    """ctypes mirror of ``mjpPlugin`` (mujoco/include/mujoco/mjplugin.h, MuJoCo 4)."""

    _fields_ = [
        ("name", ctypes.c_char_p),
        ("nattribute", ctypes.c_int),
        ("attributes", ctypes.c_void_p),
        ("capabilityflags", ctypes.c_int),
        ("needstage", ctypes.c_int),
    ] + [(name, ctypes.c_void_p) for name in _CALLBACKS]


_lock = threading.Lock()
_keepalive: list[object] = []  # the struct and the name buffer MuJoCo points at


def _libmujoco() -> ctypes.CDLL:
    """The libmujoco the Python bindings already loaded (same file, hence the same plugin table)."""
    directory = os.path.dirname(mujoco.__file__)
    names = sorted(n for n in os.listdir(directory) if n.startswith("libmujoco.so") or n.startswith("libmujoco."))
    if not names:  # pragma: no cover - non-Linux wheels name it differently
        raise RuntimeError(f"cannot find libmujoco next to {mujoco.__file__}")
    return ctypes.CDLL(os.path.join(directory, names[-1]))


def _return_zero_fn() -> int:
    """Address of a side-effect-free C function returning 0 for any arguments."""
    libm = ctypes.CDLL(ctypes.util.find_library("m") or "libm.so.6")
    fn = libm.fegetround
    fn.restype = ctypes.c_int
    if fn() != 0:
        raise RuntimeError("the FPU rounding mode is not round-to-nearest; cannot register the rnePost plugin")
    return ctypes.cast(fn, ctypes.c_void_p).value


def ensure_registered() -> str:
    """Registers the plugin once per process; returns its name."""
    with _lock:
        lib = _libmujoco()
        lib.mjp_getPlugin.restype = ctypes.c_void_p
        lib.mjp_getPlugin.argtypes = [ctypes.c_char_p, ctypes.POINTER(ctypes.c_int)]
        slot = ctypes.c_int(-1)
        if lib.mjp_getPlugin(PLUGIN_NAME.encode(), ctypes.byref(slot)):
            return PLUGIN_NAME
        plugin = _MjpPlugin()
        lib.mjp_defaultPlugin(ctypes.byref(plugin))
        name = ctypes.create_string_buffer(PLUGIN_NAME.encode())
        plugin.name = ctypes.cast(name, ctypes.c_char_p)
        zero = _return_zero_fn()
        plugin.nstate = plugin.init = plugin.reset = plugin.compute = zero
        plugin.advance = ctypes.cast(lib.mj_rnePostConstraint, ctypes.c_void_p).value
        lib.mjp_registerPlugin.restype = ctypes.c_int
        if lib.mjp_registerPlugin(ctypes.byref(plugin)) < 0:  # pragma: no cover
            raise RuntimeError("mjp_registerPlugin failed")
        _keepalive.extend([plugin, name])
        return PLUGIN_NAME


def add_to_spec(spec: mujoco.MjSpec) -> None:
    """Adds the plugin instance to ``spec`` so that every ``mj_step`` ends with ``mj_rnePostConstraint``."""
    ensure_registered()
    if any(p.name == _INSTANCE_NAME for p in spec.plugins):
        return
    spec.activate_plugin(PLUGIN_NAME)
    spec.add_plugin(name=_INSTANCE_NAME, plugin_name=PLUGIN_NAME, active=True)


def has_plugin(model: mujoco.MjModel) -> bool:
    """Whether ``model`` was compiled with the plugin (so ``cfrc_ext`` is filled after each step)."""
    if model.nplugin == 0:
        return False
    lib = _libmujoco()
    lib.mjp_getPlugin.restype = ctypes.c_void_p
    lib.mjp_getPlugin.argtypes = [ctypes.c_char_p, ctypes.POINTER(ctypes.c_int)]
    slot = ctypes.c_int(-1)
    if not lib.mjp_getPlugin(PLUGIN_NAME.encode(), ctypes.byref(slot)):
        return False
    return int(slot.value) in {int(s) for s in model.plugin}
