"""Trajectories to compare: reference captures (C3D, TRC) and tracked skeletons (fused or per sensor).

A ``Trajectory`` is joint positions ``(T, 25, 3)`` of the Kinect v2 joints in
the world frame (Z up, metres; NaN where missing) with their times in
seconds.  Reference files are mapped onto the 25 joints by the TOML mapping
of ``tracking.sim.sources`` (C3D through ``tracking.io.c3d``: Vicon joint centres, or
markers averaged per joint; TRC by marker name).

Times: a file that keeps its time origin (TRC ``TimeOrigin``, C3D
``REHABVR:TIME_ORIGIN``, docs/formats.md) is put back on the clock it was
recorded on (file time + origin), so a fused export, the recording's sensors
and another fused export of the same session share one clock; a file without
one (a Vicon capture) keeps its own zero, and ``validate`` finds the offset.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracking.errors import FormatError
from tracking.skeleton import JOINT_NAMES, N_JOINTS, NOT_TRACKED


@dataclass(frozen=True, eq=False)
class Trajectory:
    """times (T,) s; positions (T, 25, 3) world m; name for tables."""

    times: np.ndarray
    positions: np.ndarray
    name: str = "trajectory"

    def __post_init__(self) -> None:
        t = np.asarray(self.times, dtype=np.float64).reshape(-1)
        p = np.asarray(self.positions, dtype=np.float64)
        if p.shape != (t.size, N_JOINTS, 3):
            raise FormatError(f"{self.name}: positions {p.shape} do not match {t.size} times of 25 joints")
        if t.size < 2:
            raise FormatError(f"{self.name}: needs at least two samples")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "positions", p)

    @property
    def rate(self) -> float:
        return float(1.0 / np.median(np.diff(self.times)))


def load_reference(path: str | os.PathLike, mapping: str | os.PathLike | None = None) -> Trajectory:
    """A reference capture as a Trajectory: ``.c3d`` (``tracking.io.c3d``) or ``.trc``; ``mapping`` maps its points to joints."""
    from tracking.sim.sources import apply_mapping, default_mapping, load_mapping, read_c3d_points, to_z_up

    path = Path(path)
    ext = path.suffix.lower()
    m = load_mapping(mapping) if mapping else None
    if ext == ".c3d":
        labels, points, rate, origin = read_c3d_points(path)
        m = m or default_mapping(labels)
        joints = to_z_up(apply_mapping(labels, points, m, str(path)), m.up or "z") * (m.scale if m.scale is not None else 1.0)
        # C3D frames carry no times: frame k is at k / rate after the first, which is at the origin when one is kept
        return Trajectory((origin or 0.0) + np.arange(points.shape[0]) / rate, joints, path.stem)
    if ext == ".trc":
        from tracking.io.trc import read_trc

        trc = read_trc(path)
        names = list(trc.names)
        m = m or default_mapping(names)
        joints = apply_mapping(names, trc.positions, m, str(path)) * (m.scale if m.scale is not None else 1.0)
        return Trajectory(trc.times + (trc.time_origin or 0.0), joints, path.stem)
    raise FormatError(f"{path}: reference captures must be .c3d or .trc")


def load_tracked(path: str | os.PathLike, calibration=None, progress=None) -> Trajectory:
    """A tracked (fused) skeleton: a ``.trc``/``.c3d`` export, or an ``.xdf`` session fused offline (needs calibration)."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext in (".trc", ".c3d"):
        t = load_reference(path)
        return Trajectory(t.times, t.positions, "Fusion")
    if ext == ".xdf":
        if calibration is None:
            raise FormatError(f"{path}: fusing a recording needs its calibration (--calibration)")
        from tracking.io.xdf import read_mocap_xdf

        recording = read_mocap_xdf(path, calibration)
        fused = fuse(recording, calibration, progress=progress)
        return Trajectory(fused.times, fused.positions, "Fusion")
    raise FormatError(f"{path}: a tracked skeleton must be .trc, .c3d or an .xdf session")


def fuse(recording, calibration, progress=None):
    """Offline fusion through ``tracking.fusion.offline.fuse_recording`` (the fusion engineer's)."""
    try:
        from tracking.fusion.offline import fuse_recording
    except ImportError:
        raise FormatError("offline fusion (tracking.fusion.offline) is not available in this installation") from None
    return fuse_recording(recording, calibration, progress=progress)


def sensor_trajectories(recording, calibration, skipped: dict[str, str] | None = None) -> list[Trajectory]:
    """One world-frame Trajectory per skeleton track of ``recording`` (raw single-sensor data, thesis KA…KD).

    Per frame, the body slot with the most tracked joints is used; not-tracked joints are NaN.
    skipped : filled with track → why it cannot be compared (no calibrated camera, too few samples)
    """
    out = []
    reasons = skipped if skipped is not None else {}
    for track in recording.tracks:
        name = track.sensor or track.key
        try:
            cam = calibration.match_stream(track.source_id, track.hostname, track.name) if track.sensor is None else calibration.camera(track.sensor)
        except Exception:  # a track with no calibrated camera cannot be put in the world frame
            cam = None
        if cam is None:
            reasons[name] = "no camera of the calibration matches it (by source_id, hostname or name)"
            continue
        if len(track) < 2:
            reasons[name] = f"it holds {len(track)} sample{'s' if len(track) != 1 else ''}"
            continue
        score = (track.states > NOT_TRACKED).sum(axis=-1)
        slot = score.argmax(axis=1)
        idx = np.arange(len(track))
        pos = track.positions[idx, slot].copy()
        pos[track.states[idx, slot] <= NOT_TRACKED] = np.nan
        world = _to_world(pos, track.frame_name, cam)
        order = np.argsort(track.times)
        out.append(Trajectory(track.times[order], world[order], name))
    return out


def _to_world(points: np.ndarray, frame: str, camera) -> np.ndarray:
    """Sensor points (Kinect space, or depth-image u/v/depth) → world, through the fusion's conversion when present."""
    if frame == "kinect":
        return camera.kinect_to_world(points)
    from tracking.fusion.align import points_to_world

    return points_to_world(points, frame, camera)


JOINTS = JOINT_NAMES
