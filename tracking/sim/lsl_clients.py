"""A simulated take as LabRecorder records it from four sensor PCs: their clocks, their senders' stamps, its XDF.

Every sensor PC has its own LSL clock (seconds since it booted, running
``drift_ppm`` fast or slow against the recorder's), and its sender stamps each
frame in one of three ways:

- ``"lsl"`` — a sender that stamps capture time on its LSL clock (``rehabvr
  sensor-node`` with an SDK): the stamp is the sensor's own timestamp, read on
  the PC's clock;
- ``"lsl-push"`` — a sender that lets liblsl stamp at ``push_sample`` (pylsl's
  default ``local_clock()``), in a frame handler that runs ``handler_delay``
  after the sensor's own stamp: on the PC's LSL clock, but as late as the client;
- ``"client"`` — the public LSL-KinectV2 Windows client, exactly: on start it
  reads ``t_start = local_clock()``, builds the ``EuroMov-Mocap-Kinect`` stream
  description (101 float32 channels, Timestamp first, nominal 15 Hz,
  ``source_id`` = the Kinect's unique id) and creates the outlet, whose
  ``created_at`` liblsl sets to the clock a few milliseconds later; the
  operator clicks "Start broadcast" some time after; every colour+body frame
  handler then pushes the selected body (zeros when none) stamped
  ``local_clock() − t_start``, ``handler_delay`` after the sensor's own stamp,
  with channel 0 the wall-clock time in ms as float32; its marker stream
  ``EuroMov-Markers-Kinect`` says "Start : Start broadcasting" on the same clock.

LabRecorder runs on the recorder PC (clock ``recorder_start`` at the take's
first instant): it writes each stream's header as the outlet advertised it,
pulls samples in chunks as they arrive (``pull_interval``) and every
``offset_interval`` seconds a ClockOffset chunk (collection time ``now −
offset`` on the sender's clock, offset = recorder − sender, measured to
``offset_noise``).  ``write_lab_recording`` writes that file with the
project's ``XdfWriter``, chunks in the order they would reach the disk.
Positions are the simulator's Kinect camera space (metres); times seconds.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from tracking.io.layout import KINECT_CLIENT_NOMINAL_RATE_HZ, KINECT_CLIENT_STREAM_NAME, ChannelMap
from tracking.io.track import MocapTrack
from tracking.io.xdf import add_mocap_stream
from tracking.io.xdf_writer import XdfWriter
from tracking.sources.node import KINECT_CLIENT_ACQUISITION, KINECT_CLIENT_MARKER_STREAM, kinect_client_channels

#: Recorder clock at the take's first instant, s (a PC up for three hours and twenty minutes).
RECORDER_START = 12_000.0
#: Wall-clock Unix time of the recorder's clock zero, ms (the client's Timestamp channel is derived from it).
UNIX_MS_AT_RECORDER_ZERO = 1.75e12
#: LabRecorder's offset measurement period and first measurement after a stream connects, s.
OFFSET_INTERVAL_S = 5.0
#: How often LabRecorder's per-stream thread gets a chunk of samples, s.
PULL_INTERVAL_S = 0.5
#: Network + queueing delay of a sample from the sender to the recorder, s.
TRANSPORT_S = 0.002
#: How a sender stamps its frames (module docstring).
STAMPINGS = ("lsl", "lsl-push", "client")


@dataclass(frozen=True)
class NodeClock:
    """A sensor PC's LSL clock against the recorder's: t_node = boot_offset + (1 + drift) · t_recorder.

    boot_offset : s (how much earlier or later the PC booted, as a clock reading);  drift_ppm : parts per million
    """

    boot_offset: float
    drift_ppm: float = 0.0

    def node(self, t_recorder: np.ndarray | float) -> np.ndarray | float:
        """Recorder-clock time(s) → the same instant on this PC's clock."""
        return self.boot_offset + (1.0 + 1e-6 * self.drift_ppm) * np.asarray(t_recorder, dtype=np.float64)

    def recorder(self, t_node: np.ndarray | float) -> np.ndarray | float:
        """This PC's clock reading(s) → recorder-clock time."""
        return (np.asarray(t_node, dtype=np.float64) - self.boot_offset) / (1.0 + 1e-6 * self.drift_ppm)


@dataclass(frozen=True)
class SenderTiming:
    """How one sensor PC's sender stamps (see module docstring); every time is on the recorder clock unless noted.

    clock : the PC's clock;  started : when the sender created its outlet (client: just after reading t_start)
    creation_delay : created_at − t_start, s (the client builds its 101-channel description in between)
    handler_delay, handler_jitter : the frame handler pushes this long (mean, σ) after the sensor's own stamp, s (the
        PC's: the same for every take it sends; a client and an ``lsl-push`` sender stamp at that push)
    reboot : (down, up) — the PC went down and came back (a new clock ``rebooted``, the sender restarted at ``up``);
        frames in between are lost, LabRecorder's inlet re-attaches to the same stream
    """

    clock: NodeClock
    started: float
    creation_delay: float = 0.004
    handler_delay: float = 0.0
    handler_jitter: float = 0.0
    reboot: tuple[float, float] | None = None
    rebooted: NodeClock | None = None

    def clock_at(self, t_recorder: float) -> NodeClock:
        """The PC's clock at recorder time ``t_recorder`` (the new one after a reboot)."""
        if self.reboot is not None and self.rebooted is not None and t_recorder >= self.reboot[1]:
            return self.rebooted
        return self.clock

    def with_reboot(self, down: float, up: float) -> SenderTiming:
        """The same PC rebooting between recorder times ``down`` and ``up`` (its clock restarts near zero)."""
        uptime = 40.0   # the sender is back 40 s after the PC booted
        return replace(self, reboot=(down, up), rebooted=NodeClock(uptime - up, self.clock.drift_ppm))


def draw_senders(n: int, rng: np.random.Generator, recorder_start: float = RECORDER_START, handler_delay: tuple[float, float] = (0.0, 0.0),
                 handler_jitter: float = 0.0) -> list[SenderTiming]:
    """``n`` sensor PCs: up for 10 minutes to two days when the take starts, ±20 ppm drift, senders started 20–300 s
    before the take, client outlets created 2–10 ms after t_start, handler delay uniform in ``handler_delay`` (min, max) s."""
    out = []
    for _ in range(n):
        uptime = float(rng.uniform(600.0, 172_800.0))
        drift = float(rng.uniform(-20.0, 20.0))
        clock = NodeClock(uptime - (1.0 + 1e-6 * drift) * recorder_start, drift)
        out.append(SenderTiming(clock, recorder_start - float(rng.uniform(20.0, 300.0)), float(rng.uniform(0.002, 0.010)),
                                float(rng.uniform(*handler_delay)), handler_jitter))
    return out


def stamps_of(track: MocapTrack, sender: SenderTiming, stamping: str, rng: np.random.Generator,
              recorder_start: float = RECORDER_START) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps as the sender writes them, recorder time each sample is sent, which frames were sent (N,) bool)
    for a simulated track (times from 0); a rebooting PC loses the frames of its downtime."""
    sensed = recorder_start + track.times   # the sensor's own stamp of each frame, recorder clock
    if stamping not in STAMPINGS:
        raise ValueError(f"stamping must be one of {', '.join(STAMPINGS)}, not {stamping!r}")
    if stamping == "lsl":
        push = sensed
    else:
        jitter = rng.normal(0.0, sender.handler_jitter, sensed.size) if sender.handler_jitter else 0.0
        push = np.maximum.accumulate(sensed + sender.handler_delay + jitter)
    after = np.zeros(push.size, bool)
    if sender.reboot is not None:
        after = push >= sender.reboot[1]
        push = np.where((push > sender.reboot[0]) & ~after, np.nan, push)   # frames while the PC is down are lost
    stamps = np.where(after, sender.clock_at(np.inf).node(push), sender.clock.node(push))
    if stamping == "client":
        # the client: timestamp = local_clock() − localClockStartingPoint, read in the frame handler
        starts = (sender.clock.node(sender.started), sender.clock_at(np.inf).node(sender.reboot[1]) if sender.reboot else 0.0)
        stamps = stamps - np.where(after, starts[1], starts[0])
    keep = np.isfinite(push)
    return np.asarray(stamps)[keep], push[keep], keep


def write_lab_recording(path: str | os.PathLike, tracks: list[MocapTrack], senders: list[SenderTiming], stamping: str,
                        rng: np.random.Generator, recorder_start: float = RECORDER_START, offset_noise: float = 1e-4,
                        header_created_at: bool = True, overwrite: bool = False) -> Path:
    """Write ``tracks`` (simulated, times from the take's start, Kinect space) as LabRecorder would have recorded them.

    stamping : one of ``STAMPINGS`` (module docstring);  header_created_at : False writes created_at = 0, as a reader
    that ignores it sees the file (the benchmark's "before" case)
    """
    events: list[tuple[float, int, str, object]] = []   # (recorder time, order, kind, payload)
    with XdfWriter(path, flush_interval=0, overwrite=overwrite) as writer:
        for k, (track, sender) in enumerate(zip(tracks, senders)):
            source_id = track.source_id or f"KINECT-{k:04d}"
            hostname = track.hostname or f"sensor-pc-{k + 1}"
            created = float(sender.clock.node(sender.started)) + (sender.creation_delay if stamping == "client" else 0.0)
            info = {"created_at": repr(created) if header_created_at else "0"}
            if stamping == "client":
                channels = kinect_client_channels()
                cmap = ChannelMap.from_channels(channels, KINECT_CLIENT_STREAM_NAME)
                sid = writer.add_stream(KINECT_CLIENT_STREAM_NAME, "MoCap", len(channels), KINECT_CLIENT_NOMINAL_RATE_HZ, "float32",
                                        source_id, channels, {"acquisition": KINECT_CLIENT_ACQUISITION}, hostname=hostname, info=info)
                mid = writer.add_stream(KINECT_CLIENT_MARKER_STREAM, "Markers", 1, 0.0, "string", source_id, hostname=hostname, info=info)
            else:
                sid, cmap = add_mocap_stream(writer, track.name, source_id, "A", 1, False, "kinect", track.nominal_rate, hostname)
                mid = None
            stamps, sent, keep = stamps_of(track, sender, stamping, rng, recorder_start)
            if not keep.all():
                track = replace(track, times=track.times[keep], positions=track.positions[keep], states=track.states[keep],
                                body_ids=track.body_ids[keep])
            pos = np.where(np.isfinite(track.positions), track.positions, 0.0)
            ms = None
            if stamping == "client":
                # channel 0: the handler's DateTime.Now in Unix ms as float32 (zero when no body is selected)
                ms = np.where(track.body_ids[:, 0] >= 0, np.float32(UNIX_MS_AT_RECORDER_ZERO + 1e3 * sent), 0.0)
            samples = cmap.encode(pos, track.states, track.body_ids, timestamps_ms=ms)
            arrive = sent + TRANSPORT_S
            # LabRecorder pulls whatever arrived every pull interval
            pulls = np.floor((arrive - arrive[0]) / PULL_INTERVAL_S).astype(int) if len(arrive) else np.zeros(0, int)
            for p in np.unique(pulls):
                sel = pulls == p
                events.append((float(arrive[sel][-1]), len(events), "samples", (sid, stamps[sel], samples[sel])))
            if mid is not None and len(stamps):
                first = float(stamps[0]) - 0.001
                events.append((float(sent[0]), len(events), "samples", (mid, np.array([first]), [["Start : Start broadcasting"]])))
            connect = recorder_start - 1.0   # LabRecorder was started a second before the take
            t_end = recorder_start + (float(track.times[-1]) if len(track) else 0.0)
            down, up = sender.reboot if sender.reboot is not None else (np.inf, np.inf)
            measure = np.arange(connect + OFFSET_INTERVAL_S, t_end + OFFSET_INTERVAL_S, OFFSET_INTERVAL_S)
            # while the PC is down there is nothing to measure; once it is back, the inlet's timer starts again
            measure = np.concatenate([measure[measure < down], np.arange(up + OFFSET_INTERVAL_S, t_end + OFFSET_INTERVAL_S,
                                                                         OFFSET_INTERVAL_S) if np.isfinite(up) else []])
            for t in measure:
                offset = float(t - sender.clock_at(t).node(t)) + float(rng.normal(0.0, offset_noise))
                for stream in (sid, mid):
                    if stream is not None:
                        # LabRecorder: CollectionTime = now − offset (the sender's clock), OffsetValue = offset
                        events.append((float(t), len(events), "offset", (stream, float(t) - offset, offset)))
        for _, _, kind, payload in sorted(events, key=lambda e: (e[0], e[1])):
            if kind == "samples":
                writer.append(*payload)
                writer.flush()
            else:
                writer.clock_offset(*payload)
    return Path(path)

