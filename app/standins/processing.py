"""TEMPORARY stand-ins for fusion, devices, recording, offline analysis until those parts land.

Fusion here is a confidence-weighted average of each sensor's latest frame in
world coordinates (no mirror handling, no particle filter).
"""

from __future__ import annotations

import base64
import io
import struct
import threading
import xml.sax.saxutils as sx
from dataclasses import dataclass

import numpy as np

from tracking.skeleton import JOINT_INDEX, JOINT_NAMES, N_JOINTS, SkeletonFrame


@dataclass(frozen=True, eq=False)
class FusedSkeleton:
    time: float
    positions: np.ndarray
    sigma: np.ndarray
    coasting: np.ndarray
    quality: np.ndarray


class RealtimeFusion:
    def __init__(self, calibration, settings, rng) -> None:
        self.calibration = calibration
        self._latest: dict[str, SkeletonFrame] = {}
        self._last = np.full((N_JOINTS, 3), np.nan)

    def update(self, frame: SkeletonFrame) -> None:
        cam = self.calibration.camera(frame.sensor)
        self._latest[frame.sensor] = frame.with_positions(cam.kinect_to_world(frame.positions), "world")

    def step(self, t: float) -> FusedSkeleton:
        fresh = [f for f in self._latest.values() if t - f.time < 0.3]
        if fresh:
            pos = np.stack([np.nan_to_num(f.positions) for f in fresh])
            w = np.stack([f.states * f.valid for f in fresh])
            total = w.sum(axis=0)
            est = (pos * w[..., None]).sum(axis=0) / np.maximum(total, 1e-9)[:, None]
            seen = total > 0
            self._last[seen] = est[seen]
        else:
            seen = np.zeros(N_JOINTS, bool)
        return FusedSkeleton(t, self._last.copy(), np.where(seen, 0.02, 0.2), ~seen, seen.astype(float))

    def diagnostics(self) -> dict:
        return {name: {"mirror_events": 0, "quality": 1.0} for name in self._latest}


class XdfWriter:
    """Minimal XDF 1.0 writer (file header, stream headers, sample chunks, clock offsets, footers)."""

    def __init__(self, path) -> None:
        self._f = open(path, "wb")
        self._lock = threading.Lock()
        self._streams: dict[int, tuple] = {}
        self._f.write(b"XDF:")
        self._chunk(1, b'<?xml version="1.0"?><info><version>1.0</version></info>')

    def _chunk(self, tag: int, content: bytes) -> None:
        n = len(content) + 2
        self._f.write(struct.pack("<BQ", 8, n) + struct.pack("<H", tag) + content)

    def add_stream(self, name, type, channel_count, nominal_srate, channel_format="float32", source_id="", channels=None, desc=None) -> int:
        with self._lock:
            sid = len(self._streams) + 1
            chans = ""
            if channels:
                chans = "<channels>" + "".join(
                    "<channel>" + "".join(f"<{k}>{sx.escape(str(v))}</{k}>" for k, v in ch.items()) + "</channel>" for ch in channels) + "</channels>"
            xml = (f'<?xml version="1.0"?><info><name>{sx.escape(name)}</name><type>{sx.escape(type)}</type>'
                   f"<channel_count>{channel_count}</channel_count><nominal_srate>{nominal_srate}</nominal_srate>"
                   f"<channel_format>{channel_format}</channel_format><source_id>{sx.escape(source_id)}</source_id>"
                   f"<desc>{chans}</desc></info>")
            self._chunk(2, struct.pack("<I", sid) + xml.encode())
            self._streams[sid] = (channel_count, channel_format, [np.inf, -np.inf, 0])
            return sid

    def append(self, stream_id, timestamps, samples) -> None:
        count, fmt, stats = self._streams[stream_id]
        ts = np.atleast_1d(np.asarray(timestamps, dtype=np.float64))
        body = io.BytesIO()
        body.write(struct.pack("<I", stream_id) + struct.pack("<BQ", 8, len(ts)))
        if fmt == "string":
            for t, s in zip(ts, samples):
                body.write(struct.pack("<Bd", 8, t))
                for v in (s if isinstance(s, (list, tuple)) else [s]):
                    b = str(v).encode()
                    body.write(struct.pack("<BQ", 8, len(b)) + b)
        else:
            arr = np.asarray(samples, dtype=np.float32).reshape(len(ts), count)
            for t, row in zip(ts, arr):
                body.write(struct.pack("<Bd", 8, t) + row.tobytes())
        with self._lock:
            self._chunk(3, body.getvalue())
            stats[0], stats[1], stats[2] = min(stats[0], ts.min()), max(stats[1], ts.max()), stats[2] + len(ts)

    def clock_offset(self, stream_id, collection_time, offset) -> None:
        with self._lock:
            self._chunk(4, struct.pack("<Idd", stream_id, collection_time, offset))

    def flush(self) -> None:
        with self._lock:
            self._f.flush()

    def close(self) -> None:
        with self._lock:
            if self._f.closed:
                return
            for sid, (_c, _f, (t0, t1, n)) in self._streams.items():
                if n:
                    xml = f'<?xml version="1.0"?><info><first_timestamp>{t0}</first_timestamp><last_timestamp>{t1}</last_timestamp><sample_count>{n}</sample_count></info>'
                    self._chunk(6, struct.pack("<I", sid) + xml.encode())
            self._f.close()


def _mocap_channels() -> list[dict]:
    out = []
    for name in JOINT_NAMES:
        out += [{"label": f"{name}_{a}", "type": f"Position{a}", "unit": "meters"} for a in "XYZ"]
        out.append({"label": f"{name}_Conf", "type": "Confidence", "unit": "normalized"})
    return out


class SessionRecorder:
    """Sensors, fused skeleton, headset, robot and markers into one XDF file, flushed every second."""

    def __init__(self, path, calibration=None, settings=None) -> None:
        self.path = path
        self._w = XdfWriter(path)
        self._sensor_ids: dict[str, int] = {}
        self._fused = self._w.add_stream("rehabvr-fused", "MoCap", 100, 0.0, source_id="rehabvr-fused", channels=_mocap_channels())
        self._head = self._w.add_stream("rehabvr-headset", "Orientation", 4, 0.0, source_id="rehabvr-headset")
        self._robot = self._w.add_stream("rehabvr-robot", "Pose", 17, 0.0, source_id="rehabvr-robot")
        self._markers = self._w.add_stream("rehabvr-markers", "Markers", 1, 0.0, "string", source_id="rehabvr-markers")
        self._last_flush = 0.0

    def _maybe_flush(self, t: float) -> None:
        if t - self._last_flush > 1.0:
            self._w.flush()
            self._last_flush = t

    def record_sensor(self, frame: SkeletonFrame) -> None:
        sid = self._sensor_ids.get(frame.sensor)
        if sid is None:
            sid = self._sensor_ids[frame.sensor] = self._w.add_stream(frame.sensor, "MoCap", 100, 30.0, source_id=frame.sensor, channels=_mocap_channels())
        self._w.append(sid, [frame.time], np.concatenate([frame.positions, frame.states[:, None]], 1).reshape(1, -1))
        self._maybe_flush(frame.time)

    def record_fused(self, fused) -> None:
        row = np.concatenate([fused.positions, (~fused.coasting)[:, None].astype(float)], 1).reshape(1, -1)
        self._w.append(self._fused, [fused.time], row)

    def record_headset(self, t: float, quat, position=None) -> None:
        self._w.append(self._head, [t], np.asarray(quat, float).reshape(1, 4))

    def record_robot(self, t: float, pose, state=None, stale: bool = False) -> None:
        self._w.append(self._robot, [t], np.append(np.asarray(pose, float).reshape(-1), float(stale)).reshape(1, 17))

    def marker(self, t: float, text: str) -> None:
        self._w.append(self._markers, [t], [[text]])
        self._w.flush()

    def close(self) -> None:
        self._w.close()


def fuse_recording_file(xdf_path, calibration, rate: float = 30.0, progress=None) -> tuple[np.ndarray, np.ndarray]:
    """Offline stand-in: bin every sensor's world joints on a fixed grid and average them (weights: tracking state)."""
    from tracking.io.xdf import read_mocap_xdf

    recording = read_mocap_xdf(xdf_path, calibration)
    names = {c.name for c in calibration.cameras}
    tracks = [t for t in recording.tracks if t.sensor in names and len(t.times)]
    if not tracks:
        return np.zeros(0), np.zeros((0, N_JOINTS, 3))
    t0 = min(t.times[0] for t in tracks)
    t1 = max(t.times[-1] for t in tracks)
    grid = np.arange(t0, t1, 1.0 / rate)
    acc = np.zeros((len(grid), N_JOINTS, 3))
    wsum = np.zeros((len(grid), N_JOINTS))
    for track in tracks:
        cam = calibration.camera(track.sensor)
        body = int(np.argmax(np.isfinite(track.positions).all(-1).sum(axis=(0, 2))))
        world = cam.kinect_to_world(track.positions[:, body])
        w = track.states[:, body] * np.isfinite(world).all(-1)
        idx = np.clip(np.round((track.times - t0) * rate).astype(int), 0, len(grid) - 1)
        np.add.at(acc, idx, np.nan_to_num(world) * w[..., None])
        np.add.at(wsum, idx, w)
    pos = acc / np.maximum(wsum, 1e-9)[..., None]
    pos[wsum == 0] = np.nan
    return grid - grid[0], pos


def knee_angle(positions: np.ndarray, side: str = "Left") -> np.ndarray:
    """(..., 25, 3) → (...,) knee flexion, degrees (180 minus the hip–knee–ankle angle)."""
    j = JOINT_INDEX
    a = positions[..., j["Hip" + side], :] - positions[..., j["Knee" + side], :]
    b = positions[..., j["Ankle" + side], :] - positions[..., j["Knee" + side], :]
    cos = (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1) + 1e-12)
    return 180.0 - np.degrees(np.arccos(np.clip(cos, -1, 1)))


def back_angle(positions: np.ndarray) -> np.ndarray:
    """(..., 25, 3) → (...,) SpineBase→SpineMid angle from the vertical, degrees."""
    j = JOINT_INDEX
    d = positions[..., j["SpineMid"], :] - positions[..., j["SpineBase"], :]
    return np.degrees(np.arccos(np.clip(d[..., 2] / (np.linalg.norm(d, axis=-1) + 1e-12), -1, 1)))


def write_report(path, times, positions, title="rehabvr session") -> None:
    """Self-contained HTML: knee and back angle curves (matplotlib, embedded PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.5), dpi=90)
    ax.plot(times, knee_angle(positions, "Left"), label="left knee")
    ax.plot(times, knee_angle(positions, "Right"), label="right knee")
    ax.plot(times, back_angle(positions), label="back")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("angle (°)")
    ax.legend()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    img = base64.b64encode(buf.getvalue()).decode()
    html = (f"<!doctype html><html><head><meta charset='utf-8'><title>{sx.escape(title)}</title></head><body>"
            f"<h1>{sx.escape(title)}</h1><p>Stand-in report (the analysis part has not landed).</p>"
            f"<img alt='angles' src='data:image/png;base64,{img}'></body></html>")
    with open(path, "w", encoding="utf-8") as f:
        f.write(html)
