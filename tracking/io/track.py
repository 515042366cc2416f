"""Recorded skeleton data of one sensor stream (``MocapTrack``) and of a whole session (``MocapRecording``).

A track holds every sample of one MoCap stream, decoded by its channel layout:
positions in the stream's own space (Kinect camera space K in metres, or
depth-image u/v pixels + depth metres), per-joint tracking states and body ids,
on the recorder's LSL clock (seconds, clock offsets already applied).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from tracking.errors import FormatError
from tracking.skeleton import N_JOINTS, SkeletonFrame


@dataclass(frozen=True, eq=False)
class MocapTrack:
    """All samples of one skeleton stream.

    name, source_id, hostname : the stream's LSL identity
    sensor : name of the calibrated camera it matched (``Calibration.match_stream``), or None
    layout : "A" or "B";  space : "kinect" or "depth" (sensor streams) or "world" (a skeleton this application
        recorded, e.g. the fused one: positions in the world frame W, metres)
    times : (N,) float64 — seconds on the recorder's LSL clock (clock-corrected)
    positions : (N, B, 25, 3) float64 — stream space (K metres, or u/v px + depth m); NaN absent
    states : (N, B, 25) float64 — 0 not tracked, 0.5 inferred, 1 tracked
    body_ids : (N, B) int64 — sensor tracking id per body slot, -1 absent
    nominal_rate : float — Hz from the stream header (0 = irregular)
    sender_ms : (N,) float64 sender Unix ms (the client's ``Timestamp`` channel), or None
    """

    name: str
    source_id: str
    hostname: str
    sensor: str | None
    layout: str
    space: str
    times: np.ndarray
    positions: np.ndarray
    states: np.ndarray
    body_ids: np.ndarray
    nominal_rate: float = 0.0
    sender_ms: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        times = np.asarray(self.times, dtype=np.float64).reshape(-1)
        pos = np.asarray(self.positions, dtype=np.float64)
        n = times.size
        if pos.ndim == 3:
            pos = pos[:, None]
        if pos.ndim != 4 or pos.shape[0] != n or pos.shape[2:] != (N_JOINTS, 3):
            raise FormatError(f"track {self.name!r}: positions {np.shape(self.positions)} do not match {n} times of 25 joints")
        try:
            states = np.asarray(self.states, dtype=np.float64).reshape(pos.shape[:3])
            ids = np.asarray(self.body_ids, dtype=np.int64).reshape(n, pos.shape[1])
        except ValueError:
            raise FormatError(f"track {self.name!r}: states {np.shape(self.states)} or body ids {np.shape(self.body_ids)} "
                              f"do not match positions {pos.shape}") from None
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "body_ids", ids)
        if self.sender_ms is not None:
            object.__setattr__(self, "sender_ms", np.asarray(self.sender_ms, dtype=np.float64).reshape(n))

    def __len__(self) -> int:
        return int(self.times.size)

    @property
    def bodies(self) -> int:
        """Number of body slots B."""
        return int(self.positions.shape[1])

    @property
    def key(self) -> str:
        """The sensor name frames carry: the matched camera, else the stream name (plus source_id when set)."""
        if self.sensor:
            return self.sensor
        return f"{self.name}:{self.source_id}" if self.source_id else self.name

    @property
    def frame_name(self) -> str:
        """The ``SkeletonFrame.frame`` of this track's positions ("kinect", "depth" or "world")."""
        return self.space if self.space in ("depth", "world") else "kinect"

    def frames(self) -> Iterator[SkeletonFrame]:
        """One SkeletonFrame per sample and present body slot, in time order."""
        present = self.body_ids >= 0
        for i in range(len(self)):
            for b in np.flatnonzero(present[i]):
                yield SkeletonFrame(float(self.times[i]), self.key, int(self.body_ids[i, b]), self.positions[i, b],
                                    self.states[i, b], self.frame_name, {"stream": self.name, "slot": int(b)})

    def with_times(self, times: np.ndarray) -> MocapTrack:
        """A copy re-timed (e.g. after an offline offset estimate), same samples."""
        return replace(self, times=np.asarray(times, dtype=np.float64))

    def with_sensor(self, sensor: str | None) -> MocapTrack:
        """A copy matched to another camera name."""
        return replace(self, sensor=sensor)


@dataclass(frozen=True, eq=False)
class RawStream:
    """A non-skeleton stream of a recording (markers, fused skeleton, headset, robot…), as recorded.

    times : (N,) float64 — seconds on the recorder's LSL clock (clock-corrected)
    values : (N, C) ndarray for numeric streams, list of N lists of C str for string streams
    labels : channel labels from the header (may be empty strings)
    """

    name: str
    type: str
    source_id: str
    hostname: str
    channel_format: str
    nominal_rate: float
    labels: tuple[str, ...]
    times: np.ndarray
    values: object
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(np.asarray(self.times).size)


@dataclass(frozen=True, eq=False)
class MocapRecording:
    """A loaded session: skeleton tracks, every other stream raw, and what the reader had to repair.

    tracks : the sensors' skeleton streams (Kinect or depth space) — what fusion, resync and analysis consume
    outputs : skeleton streams this application recorded in the world frame (the real-time fused skeleton,
        desc role "fused"); kept apart so they are never mistaken for a sensor
    problems : human-readable notes (truncated tail dropped, corrupted chunk skipped…); empty for a clean file
    """

    path: Path | None
    tracks: list[MocapTrack]
    streams: list[RawStream] = field(default_factory=list)
    header: dict = field(default_factory=dict)
    problems: tuple[str, ...] = ()
    outputs: list[MocapTrack] = field(default_factory=list)

    def stream(self, name: str) -> RawStream:
        """The first raw stream called ``name``; FormatError naming the known ones."""
        for s in self.streams:
            if s.name == name:
                return s
        known = ", ".join(s.name for s in self.streams) or "none"
        raise FormatError(f"{self.path}: no stream named {name!r} (known: {known})")

    def streams_of_type(self, stream_type: str) -> list[RawStream]:
        """Raw streams whose type is ``stream_type`` (case-insensitive)."""
        return [s for s in self.streams if s.type.lower() == stream_type.lower()]

    def track(self, key: str) -> MocapTrack:
        """The sensor track, else the output track, whose ``key`` (matched sensor or stream name) is ``key``."""
        for t in [*self.tracks, *self.outputs]:
            if key in (t.key, t.sensor, t.name):
                return t
        known = ", ".join(t.key for t in [*self.tracks, *self.outputs]) or "none"
        raise FormatError(f"{self.path}: no skeleton track {key!r} (known: {known})")

    def frames(self) -> list[SkeletonFrame]:
        """Every skeleton frame of every track, sorted by time."""
        out = [f for t in self.tracks for f in t.frames()]
        out.sort(key=lambda f: f.time)
        return out
