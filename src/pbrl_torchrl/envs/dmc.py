"""DeepMind Control Suite tasks for a population, through TorchRL's ``DMControlEnv``.

Names are ``dmc:<domain>-<task>`` (``dmc:cheetah-run``, ``dmc:walker-walk``, ``dmc:ball_in_cup-catch``);
any pair of ``dm_control.suite.ALL_TASKS`` whose actions are bounded is accepted.

One ``SerialEnv`` holds ``n_members * envs_per_member`` ``DMControlEnv`` copies; member ``i`` owns
the contiguous block ``[i * k, (i + 1) * k)`` (see :func:`pbrl_torchrl.population.as_member_major`).
``SerialEnv`` rather than ``DMControlEnv(num_workers=...)``'s ``ParallelEnv``: on a 2-core machine
subprocess round trips cost more than they parallelise, as measured for gymnasium's vector envs
(``envs/gym.py``).

Seeds: env ``j`` is built with dm_control's ``task_kwargs={"random": seed + j}``, so member ``i``'s
envs draw their episodes from seeds ``seed + i*k .. seed + i*k + k - 1`` and env ``j`` replays
``dm_control.suite.load(domain, task, task_kwargs={"random": seed + j})`` exactly. The seeds are
given at construction: a later ``env.set_seed(s)`` goes through TorchRL's seed chain instead.

Episodes end at dm_control's time limit (1000 control steps for most tasks): its last time step has
discount 1, which ``DMControlWrapper`` reports as ``truncated`` (and ``done``).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # torchrl is imported where envs are built: checking a dmc name imports no torch
    from torchrl.envs import EnvBase, Transform


def _choose_headless_gl() -> None:
    """dm_control picks an OpenGL backend when it is first imported; its default, GLFW, warns
    ("The DISPLAY environment variable is missing") wherever no display exists. Nothing in this
    package renders (rollouts are drawn into Rerun from the geometry), so where the user chose no
    backend (``MUJOCO_GL``) and there is no display, rendering is turned off before the import."""
    if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ["MUJOCO_GL"] = "disable"


_choose_headless_gl()

# dm_control's lqr tasks declare their actions bounded by +-1e10, i.e. unbounded: a policy acting in
# [-1, 1] cannot be mapped onto that range, so such tasks are refused.
_MAX_ACTION_BOUND = 1e6


def dmc_tasks() -> list[str]:
    """The ``<domain>-<task>`` pairs of ``dm_control.suite.ALL_TASKS`` (sorted)."""
    from dm_control import suite

    return sorted(f"{domain}-{task}" for domain, task in suite.ALL_TASKS)


def parse_dmc_name(domain_task: str) -> tuple[str, str]:
    """``"cheetah-run"`` -> ``("cheetah", "run")``, case-insensitively (``humanoid_cmu-run`` works);
    ``ValueError`` naming the valid choices otherwise."""
    from dm_control import suite

    by_name = {f"{d}-{t}".lower(): (d, t) for d, t in suite.ALL_TASKS}
    found = by_name.get(domain_task.lower())
    if found is None:
        benchmarking = sorted(f"{d}-{t}" for d, t in suite.BENCHMARKING)
        extra = sorted(f"{d}-{t}" for d, t in suite.EXTRA)
        raise ValueError(
            f"unknown dm_control task {domain_task!r}: names are 'dmc:<domain>-<task>', e.g. 'dmc:cheetah-run'; "
            f"the benchmarking tasks are {benchmarking}, the extra ones {extra}"
        )
    return found


class _DropSettotalmassWarning(logging.Filter):
    """MuJoCo 4 warns through absl, on every load of some suite models (cheetah's among them), that
    their ``settotalmass`` compiler attribute is deprecated: n*k identical lines a user can do nothing
    about. Only that message is dropped."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "settotalmass" not in record.getMessage()


@contextlib.contextmanager
def _quiet_model_loads() -> Iterator[None]:
    absl_logger = logging.getLogger("absl")
    flt = _DropSettotalmassWarning()
    absl_logger.addFilter(flt)
    try:
        yield
    finally:
        absl_logger.removeFilter(flt)


@functools.cache
def _serial_env_class() -> type:
    """TorchRL's ``SerialEnv``, except that a closed one answers ``hasattr`` with ``False``.

    ``SerialEnv.__getattr__`` forwards unknown names to its envs through ``self._envs``; closing it
    (a collector's ``shutdown()`` does) deletes ``_envs``, whose lookup then re-enters
    ``__getattr__``: a ``RecursionError`` rather than an ``AttributeError``, which breaks the run's
    ``hasattr(env, "env_state")`` when it saves its last checkpoint. Defined on first use so that
    importing this module (to check a name) does not import torch."""
    from torchrl.envs import SerialEnv

    class DMCSerialEnv(SerialEnv):
        def __getattr__(self, attr: str) -> Any:
            if attr == "_envs":
                raise AttributeError(f"{type(self).__name__} is closed: it holds no envs")
            return super().__getattr__(attr)

    return DMCSerialEnv


def _flatten_transforms(env: EnvBase) -> list[Transform]:
    """Transforms turning every observation entry into one float32 ``"observation"`` vector, in
    dm_control's own key order (the order of its ``flat_observation=True`` option)."""
    from torchrl.envs import CatTensors, FlattenObservation

    spec = env.observation_spec
    keys = list(spec.keys())  # a Composite keeps dm_control's OrderedDict order
    transforms: list[Transform] = []
    # a few tasks (manipulator, stacker) have matrix entries: flattened row-major like dm_control's ravel()
    for key in keys:
        ndim = len(spec[key].shape) - len(env.batch_size)
        if ndim > 1:
            transforms.append(FlattenObservation(-ndim, -1, in_keys=[key]))
    # sort=False: CatTensors sorts its keys by default; dm_control's order is kept instead
    transforms.append(CatTensors(keys, "observation", sort=False))
    return transforms


def make_dmc_env(domain_task: str, *, num_envs: int, device: str = "cpu", seed: int | None = None, **kwargs) -> EnvBase:
    """A TorchRL env over ``num_envs`` copies of the dm_control task ``domain_task``
    (``"cheetah-run"``): one float32 ``"observation"`` vector, actions in [-1, 1], with
    ``episode_reward`` and ``step_count`` tracked for fitness and logging.

    ``kwargs`` go to ``DMControlEnv``: task options such as ``time_limit`` (seconds) reach the
    task's constructor, ``frame_skip`` repeats each action. Env ``j`` is seeded ``seed + j``."""
    from torchrl.envs import (
        ActionScaling,
        Compose,
        DMControlEnv,
        DoubleToFloat,
        RewardSum,
        StepCounter,
        TransformedEnv,
    )

    if "random" in kwargs:
        raise ValueError("dmc envs are seeded by make_env's seed (env j gets seed + j), not by 'random'")
    if kwargs.get("from_pixels"):
        raise ValueError("dmc envs give flat state observations; from_pixels is not supported")
    domain, task = parse_dmc_name(domain_task)

    def build(random: int | None) -> EnvBase:
        return DMControlEnv(domain, task, random=random, **kwargs)

    seeds = [{"random": None if seed is None else seed + j} for j in range(num_envs)]
    with _quiet_model_loads():
        # one callable with per-env kwargs, not one lambda per env: SerialEnv then builds a single
        # env for its metadata instead of one per env (each dm_control load compiles the model, ~0.3 s)
        base = _serial_env_class()(num_envs, build, create_env_kwargs=seeds, device=device)
        bounds = base.action_spec.space
        if not (bounds.low.abs().max() <= _MAX_ACTION_BOUND and bounds.high.abs().max() <= _MAX_ACTION_BOUND):
            raise ValueError(
                f"dm_control task {domain}-{task} has unbounded actions ([{float(bounds.low.min()):g}, "
                f"{float(bounds.high.max()):g}]); population policies act in [-1, 1]"
            )
        transforms = _flatten_transforms(base)
        # ActionScaling maps [-1, 1] onto the spec's bounds: the identity for most suite tasks
        # (their actuators are already [-1, 1]), not for quadruped's.
        env = TransformedEnv(base, Compose(*transforms, DoubleToFloat(), ActionScaling(), RewardSum(), StepCounter()))
        base.start()  # builds the n*k envs now, while the model-load warning is filtered
    return env
