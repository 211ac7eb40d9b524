"""Rerun view of an MJCF robot: geometry logged once with ``rr.mjcf``, then joint transforms per step.

>>> view = MjcfRolloutLogger(rec, "robot.xml", prefix="rollout/robot", timeline="step")
>>> for t, qpos in enumerate(qpos_trajectory):     # qpos of ONE env, MuJoCo layout (nq,)
...     view.log_step(t, qpos)

``rec`` is a :class:`rerun.RecordingStream` or anything with a ``.rec`` / ``.recording`` attribute
holding one (e.g. :class:`pbrl_torchrl.logging.RerunRunLog`). Joint values are read from ``qpos``
through the compiled model's ``jnt_qposadr`` (free joints take position + quaternion, as in MuJoCo).
The MJCF must be a file path (meshes resolve relative to it); an XML string is written to a
temporary file first (in ``asset_dir`` if given, else the system temp dir: then its mesh and
texture paths must be absolute, see :func:`spec_xml_with_absolute_assets`).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence

import mujoco
import numpy as np
import rerun as rr

__all__ = ["MjcfRolloutLogger", "heightfield_mesh", "spec_xml_with_absolute_assets"]


def spec_xml_with_absolute_assets(spec: mujoco.MjSpec, source_path: str | os.PathLike) -> str:
    """``spec.to_xml()`` with its mesh/texture directories made absolute (relative to the MJCF
    file ``source_path``), so the XML loads from any directory (e.g. a temp file)."""
    base = os.path.dirname(os.path.abspath(os.fspath(source_path)))
    for attr in ("meshdir", "texturedir"):
        value = getattr(spec, attr, "") or ""
        if not os.path.isabs(value):
            setattr(spec, attr, os.path.normpath(os.path.join(base, value)))
    return spec.to_xml()


def _recording(rec) -> rr.RecordingStream:
    if isinstance(rec, rr.RecordingStream):
        return rec
    for attr in ("rec", "recording", "_rec"):
        r = getattr(rec, attr, None)
        if isinstance(r, rr.RecordingStream):
            return r
    raise TypeError(f"expected a rerun.RecordingStream or an object holding one, got {type(rec).__name__}")


class MjcfRolloutLogger:
    """Logs an MJCF model's geometry once, then its joint transforms at each :meth:`log_step`.

    Args:
        rec: a RecordingStream (or a RerunRunLog-like object holding one as ``.rec``).
        model_xml_or_path: MJCF file path, or an XML string (written under ``asset_dir``).
        prefix: entity path prefix for the robot (several robots: different prefixes).
        timeline: name of the sequence timeline ``log_step`` writes on.
        frame_prefix: prefix for the transform frame names (default: derived from ``prefix``).
        asset_dir: directory for an XML string's temporary file (so relative mesh paths resolve);
            ``None`` = the system temp dir.
        joints: restrict to these joint names (default: every joint).
    """

    def __init__(
        self,
        rec,
        model_xml_or_path: str | os.PathLike,
        prefix: str = "robot",
        timeline: str = "step",
        frame_prefix: str | None = None,
        asset_dir: str | None = None,
        joints: Sequence[str] | None = None,
    ):
        self.rec = _recording(rec)
        self.prefix = prefix.strip("/")
        self.timeline = timeline
        src = os.fspath(model_xml_or_path)
        self._tmp = None
        if src.lstrip().startswith("<"):
            fd, path = tempfile.mkstemp(suffix=".xml", dir=asset_dir)
            with os.fdopen(fd, "w") as f:
                f.write(src)
            self._tmp = path
            src = path
        self.path = src
        try:
            model = mujoco.MjModel.from_xml_path(src)
            fp = frame_prefix if frame_prefix is not None else self.prefix.replace("/", "_") + "/"
            # static frames under the robot's own prefix: the default /tf_static is shared, so a
            # second robot (or a later rollout view) would replace the first one's fixed offsets
            self.tree = rr.mjcf.MjcfTree.from_file_path(
                src,
                entity_path_prefix=self.prefix,
                frame_prefix=fp,
                static_transform_entity_path=f"{self.prefix}/tf_static",
            )
            self.tree.log_to_recording(self.rec)
        except BaseException:
            self.close()
            raise
        self._joints = []  # (rerun joint, qpos slice)
        for j in self.tree.joints():
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j.name)
            if jid < 0 and j.name.startswith("joint_") and j.name[6:].isdigit():
                jid = int(j.name[6:])
            if jid < 0 or (joints is not None and j.name not in joints):
                continue
            adr = int(model.jnt_qposadr[jid])
            self._joints.append((j, slice(adr, adr + int(j.num_values))))
        self.nq = model.nq

    def log_step(self, step: int, qpos) -> None:
        """Logs every joint's transform for one configuration ``qpos`` (shape ``(nq,)``) at ``step``."""
        q = np.asarray(qpos, dtype=np.float64).reshape(-1)
        if q.size != self.nq:
            raise ValueError(f"qpos must have {self.nq} values, got {q.size}")
        self.rec.set_time(self.timeline, sequence=int(step))
        for joint, sl in self._joints:
            self.rec.log(f"{self.prefix}/joint_transforms/{joint.name}", joint.compute_transform(q[sl], clamp=False))

    def close(self) -> None:
        if self._tmp is not None and os.path.exists(self._tmp):
            os.remove(self._tmp)
            self._tmp = None


def heightfield_mesh(heights: np.ndarray, spacing: float, origin=(0.0, 0.0, 0.0), stride: int = 1) -> rr.Mesh3D:
    """A ``rr.Mesh3D`` of a heightfield ``heights[iy, ix]`` sampled every ``spacing`` metres."""
    h = np.asarray(heights)[::stride, ::stride]
    ny, nx = h.shape
    xs, ys = np.meshgrid(np.arange(nx) * spacing * stride, np.arange(ny) * spacing * stride)
    verts = np.stack([xs + origin[0], ys + origin[1], h + origin[2]], -1).reshape(-1, 3)
    i = (np.arange(ny - 1)[:, None] * nx + np.arange(nx - 1)[None, :]).reshape(-1)
    tri = np.concatenate([np.stack([i, i + 1, i + nx + 1], 1), np.stack([i, i + nx + 1, i + nx], 1)])
    z = verts[:, 2]
    shade = ((z - z.min()) / max(float(np.ptp(z)), 1e-6) * 120 + 80).astype(np.uint8)
    colors = np.stack([shade, shade, (shade * 0.9).astype(np.uint8)], 1)
    return rr.Mesh3D(
        vertex_positions=verts.astype(np.float32), triangle_indices=tri.astype(np.uint32), vertex_colors=colors
    )
