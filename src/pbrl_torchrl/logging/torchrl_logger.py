"""A TorchRL :class:`~torchrl.record.loggers.Logger` that writes to a :class:`RerunRunLog` ``.rrd`` file.

TorchRL's ``Trainer``, its hooks (``LogScalar``, ``LogValidationReward``, ...) and
``VideoRecorder`` only talk to a ``torchrl.record.loggers.Logger``; this adapter lets
them write into the same Rerun file layout as a population run, so one file (and
:mod:`~pbrl_torchrl.logging.readback`) holds both.

What goes where::

    log_scalar / log_metrics   one value      -> /population/<name>   (read_population_scalars)
                               n_members values -> /members/<name>/mNN (read_member_scalars)
    log_str                    -> /events, text "<name>: <value>"       (read_events)
    log_hparams                -> /hparams, static markdown TextDocument
    log_image                  -> /images/<name>, rr.Image
    log_video                  -> /videos/<name>/step_<step>[/<i>], one rr.Image per frame
    log_histogram              -> /histograms/<name>, rr.BarChart of the counts

Steps: TorchRL passes one integer ``step`` (the ``Trainer`` passes ``collected_frames``,
the total frames over all environments). ``step_map(step) -> (iteration, env_steps)``
places a row on the file's two timelines; the default puts ``step`` on both. To line
TorchRL's rows up with a population run's axes, map to the run's own counters, e.g.
``step_map=lambda step: (pbt.iteration, pbt.env_steps)``. A call without ``step`` uses
the number of earlier calls with that name (as ``CSVLogger`` does).

Names: Rerun entity paths need a safe alphabet, so a name is rewritten once (runs of other
characters become ``_``, a part that looks like a member leaf ``m<digits>`` gets a trailing
``_``); :attr:`TorchRLRerunLogger.metric_names` maps every logged name to its stored one.

Videos are written as raw frames (``rr.Image``), not encoded: it needs no codec
dependency and reads back exactly, at the cost of file size (keep clips short and small).
Each clip gets its own entity, so clips logged at different steps do not overlap on the
extra ``video_time`` timeline (duration, frame / fps), which plays a clip at its frame rate.
The RerunRunLog blueprint has no view of images, videos, histograms or hparams: add one in the
viewer (the entities are in the streams panel).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import torch
from torch import Tensor
from torchrl.record.loggers import Logger

from .rerun_logger import RerunRunLog

__all__ = ["TorchRLRerunLogger", "HPARAMS_PATH", "IMAGES_ROOT", "VIDEOS_ROOT", "HISTOGRAMS_ROOT"]

HPARAMS_PATH = "/hparams"
IMAGES_ROOT = "/images"
VIDEOS_ROOT = "/videos"
HISTOGRAMS_ROOT = "/histograms"

_BAD_CHARS = re.compile(r"[^A-Za-z0-9_.\-]+")
_MEMBER_PART = re.compile(r"^m\d+$")
_COLOR_MODELS = {1: "L", 3: "RGB", 4: "RGBA"}

StepMap = Callable[[int], tuple[int, int]]


def _identity_step_map(step: int) -> tuple[int, int]:
    return step, step


def _safe_name(name: str) -> str:
    """TorchRL names (``"r_training"``, ``"('next', 'reward')"``, ``"eval/return"``) -> a RerunRunLog metric name."""
    parts = []
    for part in str(name).split("/"):
        clean = _BAD_CHARS.sub("_", part)
        if clean != part:
            clean = clean.strip("_")
        if not clean:
            continue
        if _MEMBER_PART.match(clean):
            clean += "_"
        parts.append(clean)
    if not parts:
        raise ValueError(f"name {name!r} has no character usable in an entity path")
    return "/".join(parts)


def _to_numpy(x: Any) -> np.ndarray:
    if isinstance(x, Tensor):
        x = x.detach().cpu()
        return (x.float() if x.dtype == torch.bfloat16 else x).numpy()  # numpy has no bfloat16
    return np.asarray(x)


def _flatten_cfg(cfg: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, val in cfg.items():
        full = f"{prefix}{key}"
        if isinstance(val, Mapping):
            out.update(_flatten_cfg(val, f"{full}."))
        else:
            out[full] = val
    return out


class TorchRLRerunLogger(Logger):
    """TorchRL logger writing a Rerun ``.rrd`` file through a :class:`RerunRunLog` (see module docs).

    Args:
        exp_name: experiment name; the file is ``<log_dir>/<exp_name>.rrd``.
        log_dir: folder of the file (created). Defaults to ``"rerun_logs"``.

    Keyword Args:
        num_members: population size of the wrapped RerunRunLog; a scalar with this many
            values (> 1) is logged per member. Defaults to 1 (everything is a population scalar).
        recording_id: Rerun recording id (random when ``None``).
        flush_every: the RerunRunLog's batching (rows are written every this many iterations).
        step_map: ``step -> (iteration, env_steps)``; defaults to ``(step, step)``.
        video_fps: frame rate of the ``video_time`` timeline when ``log_video`` gets no ``fps``.
        run_logger: log into this existing RerunRunLog instead of opening a file (prefer
            :meth:`from_run_logger`); it is then flushed, not closed, by :meth:`close`.
        close_run_logger: whether :meth:`close` closes the RerunRunLog (finalizing the file).
            Defaults to ``True`` for a file this logger opened, ``False`` for a wrapped one.
    """

    experiment: RerunRunLog

    def __init__(
        self,
        exp_name: str,
        log_dir: str | None = None,
        *,
        num_members: int = 1,
        recording_id: str | None = None,
        flush_every: int = 10,
        step_map: StepMap | None = None,
        video_fps: float = 30.0,
        run_logger: RerunRunLog | None = None,
        close_run_logger: bool | None = None,
    ) -> None:
        if log_dir is None:
            log_dir = str(run_logger.path.parent) if run_logger is not None else "rerun_logs"
        self._given_run_logger = run_logger
        self._run_logger_kwargs = {"num_members": num_members, "recording_id": recording_id, "flush_every": flush_every}
        self.close_run_logger = (run_logger is None) if close_run_logger is None else bool(close_run_logger)
        self.step_map: StepMap = step_map if step_map is not None else _identity_step_map
        self.video_fps = float(video_fps)
        #: every name logged so far -> the metric / entity name it is stored under
        self.metric_names: dict[str, str] = {}
        self._counters: dict[str, int] = {}  # calls per (kind, name): the step of a call without one
        self._clips: set[str] = set()
        super().__init__(exp_name=exp_name, log_dir=log_dir)

    @classmethod
    def from_run_logger(
        cls,
        run_logger: RerunRunLog,
        exp_name: str | None = None,
        *,
        step_map: StepMap | None = None,
        video_fps: float = 30.0,
        close_run_logger: bool = False,
    ) -> TorchRLRerunLogger:
        """Log into the file of an existing run (e.g. the population run's RerunRunLog).

        The run keeps ownership: :meth:`close` only flushes unless ``close_run_logger``.
        """
        return cls(
            exp_name if exp_name is not None else run_logger.path.stem,
            str(run_logger.path.parent),
            step_map=step_map,
            video_fps=video_fps,
            run_logger=run_logger,
            close_run_logger=close_run_logger,
        )

    def _create_experiment(self) -> RerunRunLog:
        if self._given_run_logger is not None:
            return self._given_run_logger
        return RerunRunLog(Path(self.log_dir) / f"{self.exp_name}.rrd", **self._run_logger_kwargs)

    # ------------------------------------------------------------------ helpers

    @property
    def run_logger(self) -> RerunRunLog:
        """The wrapped RerunRunLog (also ``self.experiment``)."""
        return self.experiment

    @property
    def path(self) -> Path:
        return self.experiment.path

    def _name(self, name: str) -> str:
        stored = self.metric_names.get(name)
        if stored is None:
            stored = self.metric_names[name] = _safe_name(name)
        return stored

    def _timelines(self, kind: str, name: str, step: int | None) -> tuple[int, int, int]:
        """(step, iteration, env_steps) of one call; counts calls for the step-less case."""
        key = f"{kind}:{name}"
        count = self._counters.get(key, 0)
        self._counters[key] = count + 1
        step = count if step is None else int(step)
        it, es = self.step_map(step)
        return step, int(it), int(es)

    def _recording(self) -> rr.RecordingStream | None:
        """The stream for media rows, or ``None`` when Rerun is disabled (nothing is written)."""
        if self.experiment.closed:
            raise RuntimeError("TorchRLRerunLogger is closed")
        return self.experiment.recording if self.experiment.enabled else None

    @staticmethod
    def _indexes(it: int, es: int, rows: int) -> list[rr.TimeColumn]:
        return [
            rr.TimeColumn("iteration", sequence=np.full(rows, it, dtype=np.int64)),
            rr.TimeColumn("env_steps", sequence=np.full(rows, es, dtype=np.int64)),
        ]

    @staticmethod
    def _send_frames(rec: rr.RecordingStream, entity: str, frames: np.ndarray, indexes: list[rr.TimeColumn]) -> None:
        """``frames [T, H, W, C]`` -> T ``rr.Image`` rows in one ``send_columns`` (no time context touched:
        the RerunRunLog's stream is shared)."""
        t, h, w, c = frames.shape
        if c not in _COLOR_MODELS:
            raise ValueError(f"images need 1, 3 or 4 channels, got {c}")
        frames = np.ascontiguousarray(frames)
        fmt = rr.components.ImageFormat(
            width=w,
            height=h,
            color_model=_COLOR_MODELS[c],
            channel_datatype=rr.encodings.ChannelDatatype.from_np_dtype(frames.dtype),
        )
        rec.send_columns(
            entity,
            indexes=indexes,
            columns=rr.Image.columns(buffer=frames.reshape(t, -1).view(np.uint8), format=[fmt] * t),
        )

    # ------------------------------------------------------------------ Logger API

    def log_scalar(self, name: str, value: float | Tensor | Sequence[float], step: int | None = None) -> None:
        """One value -> population scalar; ``num_members`` values (> 1) -> one per member. NaN is not logged."""
        metric = self._name(name)
        vals = _to_numpy(value).astype(np.float64).reshape(-1)
        n = self.experiment.num_members
        if vals.size != 1 and (vals.size != n or n == 1):
            raise ValueError(f"{name!r}: expected 1 or num_members={n} values, got {vals.size}")
        _, it, es = self._timelines("scalar", name, step)
        if vals.size == 1:
            self.experiment.log_population_scalars(it, es, {metric: float(vals[0])})
        else:
            self.experiment.log_member_scalars(it, es, {metric: vals})

    def log_str(self, name: str, value: str, step: int | None = None) -> None:
        """A ``TextLog`` row at ``/events`` (``"<name>: <value>"``): shown in the run's event view
        and read back by :func:`~pbrl_torchrl.logging.read_events`."""
        _, it, es = self._timelines("str", name, step)
        self.experiment.log_event(it, es, f"{name}: {value}")

    def log_hparams(self, cfg: Mapping[str, Any] | Any) -> None:
        """Static markdown ``TextDocument`` at ``/hparams``, one ``key: value`` line per (flattened) entry.

        Static because hyperparameters are not on a timeline; logging again replaces the document.
        An OmegaConf ``DictConfig`` is resolved first.
        """
        if not isinstance(cfg, Mapping):
            from omegaconf import OmegaConf  # only a DictConfig gets here

            cfg = OmegaConf.to_container(cfg, resolve=True)
        text = "\n".join(f"- `{k}`: {v}" for k, v in sorted(_flatten_cfg(cfg).items()))
        rec = self._recording()
        if rec is not None:
            rec.log(HPARAMS_PATH, rr.TextDocument(text, media_type="text/markdown"), static=True)

    def log_image(
        self, name: str, image: Tensor | np.ndarray, step: int | None = None, dataformats: str = "CHW"
    ) -> None:
        """``rr.Image`` at ``/images/<name>``; ``dataformats`` is ``"CHW"`` (TorchRL pixels, the default), ``"HWC"`` or ``"HW"``."""
        entity = f"{IMAGES_ROOT}/{self._name(name)}"
        img = _to_numpy(image)
        order = {"CHW": (1, 2, 0), "HWC": (0, 1, 2), "HW": None}
        if dataformats not in order or img.ndim != len(dataformats):
            raise ValueError(f"{name!r}: dataformats must be one of {list(order)} matching shape {img.shape}")
        img = img[..., None] if dataformats == "HW" else img.transpose(order[dataformats])
        _, it, es = self._timelines("image", name, step)
        rec = self._recording()
        if rec is not None:
            self._send_frames(rec, entity, img[None], self._indexes(it, es, 1))

    def log_video(self, name: str, video: Tensor | np.ndarray, step: int | None = None, **kwargs: Any) -> None:
        """A ``[T, C, H, W]`` or ``[N, T, C, H, W]`` clip (TorchRL's ``VideoRecorder`` format) as frames.

        Entity ``/videos/<name>/step_<step>`` (``/<i>`` per clip when ``N > 1``); every frame is at the
        call's ``iteration`` / ``env_steps`` and at ``frame / fps`` on the ``video_time`` timeline.
        ``fps`` defaults to ``video_fps``; other keyword arguments (codec options) do not apply and are ignored.
        """
        fps = float(kwargs.pop("fps", self.video_fps))
        clips = _to_numpy(video)
        shape = clips.shape
        if clips.ndim == 4:
            clips = clips[None]
        if clips.ndim != 5 or clips.shape[2] not in _COLOR_MODELS:
            raise ValueError(f"{name!r}: video must be [(N,) T, C, H, W] with C in 1, 3, 4, got {shape}")
        step, it, es = self._timelines("video", name, step)
        base = f"{VIDEOS_ROOT}/{self._name(name)}/step_{step}"
        k = 1
        entity = base
        while entity in self._clips:  # same name and step twice: keep both clips
            entity = f"{base}_{k}"
            k += 1
        self._clips.add(entity)
        rec = self._recording()
        if rec is None:
            return
        t = clips.shape[1]
        indexes = self._indexes(it, es, t) + [rr.TimeColumn("video_time", duration=np.arange(t) / fps)]
        for i, clip in enumerate(clips):
            target = entity if len(clips) == 1 else f"{entity}/{i}"
            self._send_frames(rec, target, clip.transpose(0, 2, 3, 1), indexes)

    def log_histogram(self, name: str, data: Sequence[float] | Tensor, **kwargs: Any) -> None:
        """``rr.BarChart`` of ``np.histogram(data, bins)`` at ``/histograms/<name>`` (bar positions: bin centers).

        Keyword args as in TorchRL's TensorBoard/W&B loggers: ``step`` and ``bins`` (default 10).
        """
        step = kwargs.pop("step", None)
        bins = kwargs.pop("bins", None) or 10
        entity = f"{HISTOGRAMS_ROOT}/{self._name(name)}"
        counts, edges = np.histogram(_to_numpy(data).astype(np.float64).reshape(-1), bins=bins)
        _, it, es = self._timelines("histogram", name, step)
        rec = self._recording()
        if rec is not None:
            td = rr.encodings.TensorData  # one 1-D tensor per row (a plain 2-D array would be one [1, B] tensor)
            cols = rr.BarChart.columns(
                values=[td(array=counts.astype(np.float64))],
                abscissa=[td(array=(edges[:-1] + edges[1:]) / 2)],
                widths=np.diff(edges).astype(np.float32),
            )
            # widths is a plain batch: one row holds all B of them (columns() would make B rows)
            widths = rr.BarChart.descriptor_widths()
            cols = [c.partition([len(counts)]) if c.component_descriptor() == widths else c for c in cols]
            rec.send_columns(entity, indexes=self._indexes(it, es, 1), columns=cols)

    # ------------------------------------------------------------------ lifecycle

    def flush(self, timeout: float | None = None) -> None:
        """Write every buffered row to the file now (a no-op once closed)."""
        del timeout
        if not self.experiment.closed:
            self.experiment.flush()

    def shutdown(self, timeout: float | None = None) -> None:
        """Flush; close the RerunRunLog (which finalizes the file) if this logger owns it."""
        del timeout
        if self._service_shutdown:
            return
        if self.close_run_logger:
            self.experiment.close()
        else:
            self.flush()
        self._service_shutdown = True

    def _checkpoint_state(self) -> dict[str, Any]:
        return {"counters": dict(self._counters), "clips": sorted(self._clips)}

    def _load_checkpoint_state(self, state_dict: Mapping[str, Any]) -> None:
        self._counters = dict(state_dict.get("counters", {}))
        self._clips = set(state_dict.get("clips", ()))

    def __repr__(self) -> str:
        return f"TorchRLRerunLogger(exp_name={self.exp_name!r}, experiment={self.experiment!r})"


def __getattr__(name: str):
    """``RerunLogger``: the deprecated name of :class:`TorchRLRerunLogger`, kept for one release."""
    if name == "RerunLogger":
        import warnings

        warnings.warn(
            "pbrl_torchrl.logging.RerunLogger is deprecated: use pbrl_torchrl.logging.TorchRLRerunLogger (the same class)",
            DeprecationWarning,
            stacklevel=2,
        )
        return TorchRLRerunLogger
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
