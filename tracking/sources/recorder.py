"""``SessionRecorder``: everything a session sees, in one append-only XDF file.

Streams written (all times seconds on this process's LSL clock unless noted):

- every sensor stream **as it arrived** (``add_raw_stream`` / ``append_raw``, fed by
  ``LiveIngest``): its own name, source_id, hostname and full header, the
  sender's raw timestamps plus ClockOffset chunks — exactly what LabRecorder
  writes, so our files and LabRecorder's re-fuse the same way;
- sensor frames from any other source (``record_sensor``): one MoCap stream
  per sensor in layout B (six body slots, Kinect camera or depth space);
- the fused skeleton as its own MoCap stream ``rehabvr-fused`` (layout A,
  world frame metres, ``_Conf`` = fusion quality) and ``rehabvr-fused-sigma``
  (per-joint σ in metres and a coasting flag);
- headset orientation ``rehabvr-headset`` (qw, qx, qy, qz, optional x, y, z world m);
- robot effector pose ``rehabvr-robot`` (x, y, z world m, qw, qx, qy, qz, stale)
  and haptic settings ``rehabvr-robot-state`` (JSON text whenever they change);
- operator markers ``rehabvr-markers`` (exercise start/stop, calibration steps,
  network events such as a re-timed sensor).

Every call only queues its data: a writer thread owns the ``XdfWriter``, so
the main loop and the LSL receiver threads never wait for the disk (an fsync
can take hundreds of milliseconds on a busy disk).  ``XdfWriter`` flushes whole
chunks every ``flush_interval`` (≤ 1 s) and fsyncs, so a killed process loses
at most the last interval.  A write that fails is logged and kept in ``error``.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
from pathlib import Path

import numpy as np

from tracking.io.layout import MAX_BODIES, MOCAP_STREAM_TYPE, ChannelMap, mocap_channels
from tracking.errors import RehabvrError
from tracking.io.xdf import XdfWriter, add_mocap_stream
from tracking.skeleton import JOINT_NAMES, N_JOINTS, SkeletonFrame
from tracking.sources.settings import RecordingSettings

log = logging.getLogger(__name__)

FUSED_STREAM = "rehabvr-fused"
FUSED_SIGMA_STREAM = "rehabvr-fused-sigma"
HEADSET_STREAM = "rehabvr-headset"
ROBOT_STREAM = "rehabvr-robot"
ROBOT_STATE_STREAM = "rehabvr-robot-state"
MARKER_STREAM = "rehabvr-markers"


def quaternion_wxyz(r: np.ndarray) -> np.ndarray:
    """(3, 3) rotation → (4,) unit quaternion (w, x, y, z), w ≥ 0.

    Shepperd's method written out (it runs every frame; scipy's ``Rotation.from_matrix`` gives the same
    quaternion up to sign at several times the cost — the tests compare them).
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(r, dtype=np.float64)[:3, :3].tolist()
    trace = m00 + m11 + m22
    if trace > max(m00, m11, m22):
        w = 0.5 * math.sqrt(1.0 + trace)
        q = (w, (m21 - m12) / (4 * w), (m02 - m20) / (4 * w), (m10 - m01) / (4 * w))
    elif m00 >= m11 and m00 >= m22:
        x = 0.5 * math.sqrt(max(1.0 + m00 - m11 - m22, 0.0))
        q = ((m21 - m12) / (4 * x), x, (m01 + m10) / (4 * x), (m02 + m20) / (4 * x))
    elif m11 >= m22:
        y = 0.5 * math.sqrt(max(1.0 - m00 + m11 - m22, 0.0))
        q = ((m02 - m20) / (4 * y), (m01 + m10) / (4 * y), y, (m12 + m21) / (4 * y))
    else:
        z = 0.5 * math.sqrt(max(1.0 - m00 - m11 + m22, 0.0))
        q = ((m10 - m01) / (4 * z), (m02 + m20) / (4 * z), (m12 + m21) / (4 * z), z)
    out = np.array(q)
    out /= np.linalg.norm(out)
    return -out if out[0] < 0 else out


#: The writer thread takes the queued operations this often, s: a hand-off per operation would wake it (and
#: pass the GIL over) several hundred times a second; the file is still flushed and fsynced every flush interval.
HANDOFF_S = 0.05
#: Channels of the fused stream (layout A: X, Y, Z, Conf of each joint).
FUSED_CHANNELS = 4 * N_JOINTS


class _QueuedWriter:
    """The ``XdfWriter`` calls SessionRecorder makes, queued to one writer thread (same method names).

    A call only appends the operation (its data copied) to a list; the writer thread swaps the list out every
    HANDOFF_S (at once for ``flush``/``close``) and runs the operations in the order they were queued.
    ``add_stream`` returns a handle at once; the thread maps it to the file's stream id when it gets there.
    """

    def __init__(self, writer: XdfWriter) -> None:
        self._writer = writer
        self._ops: list = []
        self._wake = threading.Event()
        self._ids: dict[int, int] = {}
        self._next = 1
        self._lock = threading.Lock()
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, name=f"recorder-{writer.path.name}", daemon=True)
        self._thread.start()

    @property
    def closed(self) -> bool:
        return self._writer.closed

    def _put(self, op: tuple, wake: bool = False) -> None:
        with self._lock:
            self._ops.append(op)
        if wake:
            self._wake.set()

    def add_stream(self, *args, **kwargs) -> int:
        with self._lock:
            handle, self._next = self._next, self._next + 1
            self._ops.append(("add", handle, args, kwargs))
        return handle

    def append(self, handle: int, timestamps, samples, owned: bool = False) -> None:
        """Queue samples; ``owned``: ``samples`` is a new array nobody else holds (not copied again)."""
        if owned and isinstance(samples, np.ndarray):
            data = samples
        else:
            data = np.array(samples, copy=True) if isinstance(samples, np.ndarray) else [list(row) for row in samples]
        self._put(("append", handle, (np.array(timestamps, dtype=np.float64, copy=True), data), {}))

    def clock_offset(self, handle: int, collection_time: float, offset: float) -> None:
        self._put(("offset", handle, (float(collection_time), float(offset)), {}))

    def flush(self, timeout: float = 30.0) -> None:
        """Wait until everything queued so far is written and fsynced."""
        done = threading.Event()
        self._put(("flush", done, (), {}), wake=True)
        done.wait(timeout)

    def close(self, timeout: float = 30.0) -> None:
        """Write everything queued, the footers, and close the file; waits up to ``timeout`` s for the disk."""
        done = threading.Event()
        self._put(("close", done, (), {}), wake=True)
        if not done.wait(timeout):
            self.error = f"the recording was still being written {timeout:g} s after close(): its end may be missing"
            log.error("recording %s: %s", self._writer.path, self.error)
        self._thread.join(timeout)

    def _run(self) -> None:
        while True:
            self._wake.wait(HANDOFF_S)
            self._wake.clear()
            with self._lock:
                ops, self._ops = self._ops, []
            for op, target, args, kwargs in ops:
                try:
                    if op == "add":
                        self._ids[target] = self._writer.add_stream(*args, **kwargs)
                    elif op == "append":
                        self._writer.append(self._ids[target], *args)
                    elif op == "offset":
                        self._writer.clock_offset(self._ids[target], *args)
                    elif op == "flush":
                        self._writer.flush()
                    elif op == "close":
                        self._writer.close()
                except (RehabvrError, OSError, ValueError, KeyError) as exc:  # keep recording the other streams
                    if self.error is None:
                        log.error("recording %s: %s", self._writer.path, exc)
                    self.error = str(exc)
                finally:
                    if op in ("flush", "close"):
                        target.set()
                if op == "close":
                    return


class SessionRecorder:
    """One XDF file per session (see module docstring).  Thread-safe; ``close()`` is idempotent.

    path : the .xdf file to create (never overwritten)
    settings : the ``[recording]`` section (flush interval)
    header : extra FileHeader fields (session id, patient code, software version…)
    """

    def __init__(self, path: str | os.PathLike, settings: RecordingSettings = RecordingSettings(), header: dict | None = None,
                 flush_interval: float | None = None) -> None:
        interval = settings.flush_interval if flush_interval is None else flush_interval
        self.path = Path(path)
        self.settings = settings
        self._writer = _QueuedWriter(XdfWriter(self.path, flush_interval=min(max(interval, 0.05), 1.0), header=header))
        self._lock = threading.RLock()
        self._ids: dict[str, int] = {}
        self._sensor_maps: dict[str, ChannelMap] = {}
        self._pending: dict[str, tuple[float, list[SkeletonFrame]]] = {}
        self._raw_keys: set[str] = set()
        self._robot_state: str | None = None
        self._fused_stamp = -math.inf      # the last fused sample's stamp (record_fused keeps them in order)
        self.samples_written = 0

    # -- raw LSL streams (LabRecorder-style) ----------------------------------------------------
    def add_raw_stream(self, name: str, stream_type: str, channel_count: int, nominal_rate: float, source_id: str = "",
                       desc: dict | None = None, sensor: str | None = None, hostname: str = "", key: str | None = None,
                       channel_format: str = "float32", info: dict | None = None) -> int:
        """Declare a stream recorded as it arrived; returns its XDF stream id for ``append_raw``/``clock_offset``.

        info : the sender's own header fields LabRecorder keeps (``created_at``, ``uid``, ``session_id``…): the reader
            places relative-stamp senders (the LSL-KinectV2 client) with ``created_at``
        """
        desc = dict(desc or {})
        channels = desc.pop("channels", None)
        if not isinstance(channels, list) or len(channels) != channel_count:
            channels = None
        if sensor:
            desc["rehabvr"] = {"sensor": sensor}
        desc.setdefault("synchronization", {"can_drop_samples": "true"})
        with self._lock:
            sid = self._writer.add_stream(name, stream_type, channel_count, nominal_rate, channel_format, source_id, channels, desc,
                                          hostname=hostname or None, info=info)
            if key:
                self._raw_keys.add(key)
        return sid

    def append_raw(self, stream_id: int, times: np.ndarray, samples: np.ndarray) -> None:
        """Samples (N, C) with the sender's timestamps (N,) seconds, as pulled from the inlet."""
        self._writer.append(stream_id, times, samples)
        self.samples_written += len(times)

    def clock_offset(self, stream_id: int, now: float, offset: float) -> None:
        """A clock offset measurement of a raw stream: ``now`` local LSL time, ``offset`` s to add to its timestamps.

        Written as LabRecorder writes it: collection time ``now − offset`` (the sender's clock), then the offset.
        """
        self._writer.clock_offset(stream_id, now - offset, offset)

    # -- frames from other sources ---------------------------------------------------------------
    def _stream(self, key: str, create) -> int:
        with self._lock:
            if key not in self._ids:
                self._ids[key] = create()
            return self._ids[key]

    def record_sensor(self, frame: SkeletonFrame) -> None:
        """One body seen by one sensor (Kinect or depth space).  Frames of a stream already recorded raw are skipped."""
        if frame.extras.get("stream") in self._raw_keys or frame.frame not in ("kinect", "depth"):
            return
        with self._lock:
            pending = self._pending.get(frame.sensor)
            if pending is not None and pending[0] != frame.time:
                self._write_sensor(frame.sensor)
                pending = None
            if pending is None:
                self._pending[frame.sensor] = (frame.time, [frame])
            else:
                pending[1].append(frame)

    def _write_sensor(self, sensor: str) -> None:
        t, frames = self._pending.pop(sensor)
        space = frames[0].frame
        key = f"sensor:{sensor}:{space}"
        with self._lock:
            if key not in self._ids:
                self._ids[key], self._sensor_maps[key] = add_mocap_stream(self._writer, sensor, f"rehabvr-recorded:{sensor}", "B",
                                                                          MAX_BODIES, False, space, 0.0)
        sid, cmap = self._ids[key], self._sensor_maps[key]
        frames = frames[:MAX_BODIES]
        pos = np.full((1, MAX_BODIES, 25, 3), np.nan)
        st = np.zeros((1, MAX_BODIES, 25))
        ids = np.full((1, MAX_BODIES), -1, dtype=np.int64)
        for k, f in enumerate(frames):
            pos[0, k], st[0, k], ids[0, k] = f.positions, f.states, max(int(f.body_id), 0)
        self._writer.append(sid, [t], cmap.encode(pos, st, ids))
        self.samples_written += 1

    # -- fused skeleton, headset, robot, markers -------------------------------------------------
    def record_fused(self, fused) -> None:
        """A FusedSkeleton (time, positions (25, 3) world m, sigma (25,) m, coasting (25,), quality (25,)).

        Stamped, as LSL stamps a sample, with the instant it measures: ``fused.describes`` (its frames' capture
        times through the filter, about a sensor latency and a frame before the step) when it has one, else its
        step time; never before the previous sample (a step fed by a later sensor can describe a slightly earlier
        instant).  A consumer comparing the recorded skeleton with a reference then sees no pipeline lag.
        """

        def create_fused() -> int:
            chans = mocap_channels("A")
            return self._writer.add_stream(FUSED_STREAM, MOCAP_STREAM_TYPE, len(chans), 0.0, "float32", FUSED_STREAM, chans,
                                           {"layout": "A", "role": "fused", "frame": "world", "stamps": "described instant",
                                            "synchronization": {"can_drop_samples": "true"}})

        def create_sigma() -> int:
            labels = [{"label": f"{j}_Sigma", "type": "Sigma", "unit": "meters"} for j in JOINT_NAMES]
            labels += [{"label": f"{j}_Coasting", "type": "Flag", "unit": ""} for j in JOINT_NAMES]
            return self._writer.add_stream(FUSED_SIGMA_STREAM, "Quality", len(labels), 0.0, "float32", FUSED_SIGMA_STREAM, labels,
                                           {"role": "fused-sigma"})

        quality = getattr(fused, "quality", None)
        quality = np.ones(N_JOINTS) if quality is None else np.asarray(quality, dtype=np.float64)
        # layout A channel order: X, Y, Z, Conf per joint; Conf = quality in [0, 1] (±inf → 1/0); NaN or inf → 0
        sample = np.concatenate((np.asarray(fused.positions, dtype=np.float64).reshape(N_JOINTS, 3),
                                 np.clip(quality, 0.0, 1.0).reshape(N_JOINTS, 1)), axis=1).reshape(1, FUSED_CHANNELS)
        sample[~np.isfinite(sample)] = 0.0
        t = float(getattr(fused, "describes", fused.time))
        t = float(fused.time) if not math.isfinite(t) else max(t, self._fused_stamp)
        self._fused_stamp = t
        self._writer.append(self._stream(FUSED_STREAM, create_fused), [t], sample, owned=True)
        sigma = np.concatenate([np.asarray(fused.sigma, dtype=np.float64), np.asarray(fused.coasting, dtype=np.float64)])
        self._writer.append(self._stream(FUSED_SIGMA_STREAM, create_sigma), [t], sigma[None], owned=True)
        self.samples_written += 1

    def record_headset(self, t: float, quat: np.ndarray, position: np.ndarray | None = None) -> None:
        """Headset orientation quat (4,) (w, x, y, z; R_world_head) and optional position (3,) world m."""
        labels = ["qw", "qx", "qy", "qz", "x", "y", "z"]

        def create() -> int:
            chans = [{"label": lb, "type": "Orientation" if lb.startswith("q") else "Position",
                      "unit": "" if lb.startswith("q") else "meters"} for lb in labels]
            return self._writer.add_stream(HEADSET_STREAM, "Orientation", len(labels), 0.0, "float32", HEADSET_STREAM, chans,
                                           {"frame": "world", "quaternion_order": "wxyz"})

        pos = np.full(3, np.nan) if position is None else np.asarray(position, dtype=np.float64).reshape(3)
        sample = np.concatenate([np.asarray(quat, dtype=np.float64).reshape(4), pos])
        self._writer.append(self._stream(HEADSET_STREAM, create), [float(t)], sample[None], owned=True)

    def record_robot(self, t: float, pose: np.ndarray, state: dict | None = None, stale: bool = False) -> None:
        """Effector pose (4, 4) T_world_effector (metres) and the haptic settings ``state`` (written when they change)."""
        labels = ["x", "y", "z", "qw", "qx", "qy", "qz", "stale"]

        def create_pose() -> int:
            chans = [{"label": lb, "type": "Position" if lb in "xyz" else "Orientation" if lb.startswith("q") else "Flag",
                      "unit": "meters" if lb in "xyz" else ""} for lb in labels]
            return self._writer.add_stream(ROBOT_STREAM, "Pose", len(labels), 0.0, "float32", ROBOT_STREAM, chans,
                                           {"frame": "world", "quaternion_order": "wxyz"})

        pose = np.asarray(pose, dtype=np.float64)
        sample = np.concatenate([pose[:3, 3], quaternion_wxyz(pose[:3, :3]), [1.0 if stale else 0.0]])
        self._writer.append(self._stream(ROBOT_STREAM, create_pose), [float(t)], sample[None], owned=True)
        if state is not None:
            text = json.dumps(state, sort_keys=True, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v))
            with self._lock:
                if text == self._robot_state:
                    return
                self._robot_state = text

            def create_state() -> int:
                return self._writer.add_stream(ROBOT_STATE_STREAM, "Markers", 1, 0.0, "string", ROBOT_STATE_STREAM,
                                               [{"label": "haptics", "type": "JSON", "unit": ""}])

            self._writer.append(self._stream(ROBOT_STATE_STREAM, create_state), [float(t)], [[text]])

    def marker(self, t: float, text: str) -> None:
        """An operator or system event (exercise start/stop, calibration step, network event)."""

        def create() -> int:
            return self._writer.add_stream(MARKER_STREAM, "Markers", 1, 0.0, "string", MARKER_STREAM,
                                           [{"label": "event", "type": "Marker", "unit": ""}])

        if not math.isfinite(t):
            raise ValueError("marker time must be finite")
        self._writer.append(self._stream(MARKER_STREAM, create), [float(t)], [[str(text)]])

    @property
    def error(self) -> str | None:
        """The last write that failed (the disk filled up, …), or None while everything is recorded."""
        return self._writer.error

    # -- lifetime --------------------------------------------------------------------------------
    def flush(self) -> None:
        """Write everything buffered now (the writer also does so every flush interval)."""
        with self._lock:
            for sensor in list(self._pending):
                self._write_sensor(sensor)
        self._writer.flush()

    def close(self) -> None:
        """Write what is pending, the stream footers, and close the file."""
        if self._writer.closed:
            return
        self.flush()
        self._writer.close()

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
