"""``train.compile``: ``torch.compile`` of a population's update step, with an eager fallback.

Each algorithm builds its optimisation step once, as one function over its member-stacked state
(:class:`~pbrl_torchrl.objectives.update_step.UpdateStep`: forward, gradients, per-member clipping,
the fault mask, every Adam step and the soft target update, written in place). Compiling is
``torch.compile`` of that function, ``fullgraph=True``: one graph for PPO, SAC and DDPG alike.
Nothing of the algorithm is replaced; the step and the policy's :class:`CompilableCall` hold their
compiled function beside the eager one. With ``mode="all"`` the collection policy's network
forward (the algorithm's ``policy_forward``) is compiled as well.

Nothing compiled is state: every hyperparameter the step reads (learning rates, the entropy
coefficient, the variance, target entropies, gamma) is a tensor that exploit and mutation write in
place, and checkpoints hold the same tensors as eager runs. Guards are on the inputs' sizes,
strides and dtypes, so exploit, mutation and a member's failure recompile nothing; a graph is
compiled once per shape (:attr:`CompileStats.graphs` counts them through the backend).

Where compiling fails (no C++ compiler, an op the compiler rejects), one warning line says so and
the step runs eagerly from then on: a graph is built before it runs, so nothing of the failed step
happened, and it is re-run eagerly from its start.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch

__all__ = [
    "COMPILE_MODES",
    "CompilableCall",
    "CompileStats",
    "choose_compile_mode",
    "compile_population",
]

#: the values of ``train.compile`` (recipes/config.py declares the same as a Literal; YAML's false is False)
COMPILE_MODES = (False, "auto", "update", "all")
#: torch.compile's backend when compile_population is not given one
DEFAULT_BACKEND = "inductor"
#: inductor settings for these small steps (docs/benchmarks.md, "The update step against the
#: arithmetic limit"): tanh as 2 / (1 + exp(-2x)) - 1, which its C++ kernels vectorize (its own
#: vectorized tanh ran 3x slower than eager's here), and no size/stride asserts in the generated
#: wrapper (dynamo's guards already check every input's sizes and strides; ~50 calls per step)
INDUCTOR_PATCHES = {"cpp.use_decompose_tanh": True, "size_asserts": False}


@dataclass
class CompileStats:
    """What compiling cost and did, for the run summary and the tests."""

    mode: str | bool = False
    backend: str = "inductor"
    graphs: int = 0  # graphs compiled (the first of each region and shape, then any recompile)
    compile_s: float = 0.0  # seconds inside the backend (graph compilation)
    first_step_s: float | None = None  # wall time of the first compiled step (tracing + compiling + running)
    fallback: str | None = None  # why the step runs eagerly, when compiling failed
    regions: list[str] = field(default_factory=list)
    requested: str | bool = False  # train.compile as configured ("auto" resolves to ``mode``)
    reason: str = ""  # why auto chose ``mode``

    def as_dict(self) -> dict[str, Any]:
        return {
            k: getattr(self, k)
            for k in (
                "mode",
                "requested",
                "reason",
                "backend",
                "graphs",
                "compile_s",
                "first_step_s",
                "fallback",
                "regions",
            )
        }

    def describe(self) -> str:
        """One line for the run's summary."""
        if self.requested == "auto" and self.mode is False:
            return f"train.compile=auto: eager ({self.reason})"
        chosen = f"auto -> {self.mode} ({self.reason})" if self.requested == "auto" else str(self.mode)
        return f"train.compile={chosen}: {self.graphs} graph(s) handed to the compiler, {self.compile_s:.1f} s" + (
            f", fell back to eager ({self.fallback})" if self.fallback else ""
        )


def _inner_backend(backend: str | Callable, cuda_graphs: bool) -> Callable:
    if callable(backend):
        return backend
    if backend == "inductor":
        from torch._inductor.compile_fx import compile_fx

        patches = dict(INDUCTOR_PATCHES)
        if cuda_graphs:  # what torch.compile(mode="reduce-overhead") sets: the step replays as CUDA graphs
            patches["triton.cudagraphs"] = True
        return lambda gm, inputs: compile_fx(gm, inputs, config_patches=patches)
    return torch._dynamo.lookup_backend(backend)


class _Compiler:
    """``torch.compile`` with a backend that counts and times every graph it is handed."""

    def __init__(self, stats: CompileStats, backend: str | Callable, cuda_graphs: bool) -> None:
        self.stats = stats
        self.inner = _inner_backend(backend, cuda_graphs)

    def backend(self, gm: torch.fx.GraphModule, example_inputs):
        self.stats.graphs += 1
        start = time.perf_counter()
        try:
            return self.inner(gm, example_inputs)
        finally:
            self.stats.compile_s += time.perf_counter() - start

    def __call__(self, fn: Callable, name: str) -> Callable:
        self.stats.regions.append(name)
        return torch.compile(fn, backend=self.backend, fullgraph=True, dynamic=False)


# torch.compile asserts that global state (here: the intra-op thread count, which an OpenMP library
# can change under torch) did not change while dynamo traced, and raises "...state changed while
# dynamo tracing, please report a bug" before the compiled graph ran: nothing of the step happened,
# so the thread count is put back and the compiled call is tried once more before falling back.
_STATE_CHANGED = "state changed while dynamo tracing"


def call_retrying_state_changes(fn: Callable, stats: CompileStats, *args, **kwargs):
    threads, graphs = torch.get_num_threads(), stats.graphs
    try:
        return fn(*args, **kwargs)
    except Exception as err:  # noqa: BLE001 - only the state assertion is retried; the rest re-raises
        if _STATE_CHANGED not in f"{err} {getattr(err, 'inner_exception', '')}":
            raise
        torch.set_num_threads(threads)
        stats.graphs = graphs  # the refused trace's graph was never installed: it is compiled again now
        return fn(*args, **kwargs)


class CompilableCall:
    """A function without side effects (a policy's network forward) that ``train.compile=all``
    may compile: ``eager`` until :meth:`compile` is given ``compilable`` (None: it cannot be, and
    stays eager); on a compile failure warns once and runs ``eager`` from then on."""

    def __init__(self, eager: Callable, compilable: Callable | None = None) -> None:
        self.eager, self.compilable = eager, compilable
        self._compiled: Callable | None = None
        self.stats: CompileStats | None = None

    def compile(self, compiler: Callable[[Callable, str], Callable], name: str, stats: CompileStats) -> bool:
        """Compiles ``compilable``; False where there is none."""
        if self.compilable is None:
            return False
        self._compiled, self.stats = compiler(self.compilable, name), stats
        return True

    def __call__(self, *args):
        if self._compiled is None:
            return self.eager(*args)
        try:
            return call_retrying_state_changes(self._compiled, self.stats, *args)
        except Exception as err:  # noqa: BLE001
            self._compiled = None
            warn_fallback(self.stats, err, "the policy forward")
            return self.eager(*args)


def warn_fallback(stats: CompileStats, err: BaseException, what: str) -> None:
    """Records why compiling failed and says so in one warning line."""
    err = getattr(err, "inner_exception", None) or err  # a BackendCompilerFailed names the backend's own error
    text = str(err).strip().splitlines()
    stats.fallback = f"{type(err).__name__}: {text[0][:200] if text else ''}"
    _warn_line(f"train.compile={stats.mode}: torch.compile failed ({stats.fallback}); {what} runs eagerly")


def _warn_line(message: str) -> None:
    """A RuntimeWarning that prints as one line (no source line under it)."""
    warnings.warn_explicit(message, RuntimeWarning, filename="pbrl_torchrl", lineno=0)


def choose_compile_mode(algo, planned_update_steps: int) -> tuple[str | bool, str]:
    """What ``train.compile: auto`` compiles for ``algo`` over a run of ``planned_update_steps``
    update steps, and why: ``"update"`` where the algorithm's measured break-even
    (``algo.COMPILE_BREAK_EVEN``, update steps a cold compile needs to pay back) is reached, else
    eager (``False``). Eager where nothing was measured (another device, an algorithm without a figure)."""
    why_not = algo.update_step.not_compilable
    if why_not is not None:
        return False, why_not
    break_even = getattr(algo, "COMPILE_BREAK_EVEN", None)
    if break_even is None:
        return (
            False,
            f"compiling {type(algo).__name__}'s step is not measured to pay on any budget; train.compile=update compiles it",
        )
    device = torch.device(getattr(algo, "device", "cpu"))
    if device.type != "cpu":
        return False, f"not measured on {device.type}"
    if planned_update_steps < break_even:
        return False, f"{planned_update_steps} planned update steps; compiling pays from {break_even}"
    return "update", f"{planned_update_steps} planned update steps, at least {break_even}"


def compile_population(
    algo,
    mode: str | bool,
    *,
    backend: str | Callable | None = None,
    cuda_graphs: bool | None = None,
    planned_update_steps: int | None = None,
) -> CompileStats:
    """Compiles ``algo``'s update step (``mode``: ``False``, ``"auto"``, ``"update"``, ``"all"``)
    and returns its :class:`CompileStats` (also ``algo.compile_stats``).

    ``algo`` is any population algorithm with an ``update_step``
    (:class:`~pbrl_torchrl.objectives.update_step.UpdateStep`) and, for ``"all"``, a
    ``policy_forward`` (:class:`CompilableCall`). ``"auto"`` asks :func:`choose_compile_mode`
    with ``planned_update_steps`` (required then). A step that cannot be compiled (TorchRL's loss
    modules under vmap) stays eager and ``fallback`` says why, from the algorithm's own words.
    ``cuda_graphs`` (default: the population is on a CUDA device) replays the compiled step as a
    CUDA graph, as ``mode="reduce-overhead"`` does. ``backend`` is torch.compile's,
    :data:`DEFAULT_BACKEND` when not given (the tests use ``"aot_eager"``: the same capture, no
    code generation)."""
    backend = DEFAULT_BACKEND if backend is None else backend
    mode = False if mode in ("false", None) else mode
    if mode not in COMPILE_MODES or mode is True:
        raise ValueError(f"compile mode must be one of {', '.join(map(repr, COMPILE_MODES))}, got {mode!r}")
    requested, reason = mode, ""
    if mode == "auto":
        if planned_update_steps is None:
            raise ValueError("train.compile='auto' needs the run's planned_update_steps to choose")
        mode, reason = choose_compile_mode(algo, planned_update_steps)
    device = torch.device(getattr(algo, "device", "cpu"))
    cuda_graphs = device.type == "cuda" if cuda_graphs is None else cuda_graphs
    name = backend if isinstance(backend, str) else getattr(backend, "__name__", "custom")
    stats = CompileStats(
        mode=mode, backend=name + (" + CUDA graphs" if cuda_graphs else ""), requested=requested, reason=reason
    )
    algo.compile_stats = stats
    if mode is False:
        return stats
    step = algo.update_step
    if step.not_compilable is not None:
        stats.fallback = step.not_compilable
        _warn_line(f"train.compile={mode}: {stats.fallback}; the update runs eagerly")
        return stats
    compiler = _Compiler(stats, backend, cuda_graphs)
    step.stats = stats
    step.compile(compiler, f"{type(algo).__name__}.update_step")
    forward = getattr(algo, "policy_forward", None)
    if mode == "all" and isinstance(forward, CompilableCall):
        forward.compile(compiler, f"{type(algo).__name__}.policy_forward", stats)
    return stats
