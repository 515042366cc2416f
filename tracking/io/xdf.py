"""Read XDF session recordings (ours or LabRecorder's) into skeleton tracks; write them with ``XdfWriter``.

``read_mocap_xdf`` returns one ``MocapTrack`` per sensor ``MoCap`` stream, decoded by
its channel labels (layout A 100/101 channels, layout B, kinect or depth
space), matched to a calibrated sensor by source_id, hostname, then name; the
world-frame skeletons this application records (desc ``role`` = ``fused``) as
``outputs``, never as sensors; every other stream raw.  Times are the
recorder's LSL clock.

Timing decisions (pyxdf 1.17):

- ``synchronize_clocks=True``: pyxdf fits each stream's ClockOffset chunks
  with a robust linear model (handling clock resets) and adds it to the
  sample stamps — the correction LabRecorder's offsets are recorded for.
- ``dejitter_timestamps=False``: pyxdf's de-jittering replaces the stamps of
  a regularly sampled stream by a straight line over the sample *index*
  within segments split only at gaps > 1 s.  A Kinect drops frames and halves
  its rate in low light; a line over the index then compresses every dropped
  interval and shifts later frames early by up to the dropped time.  Fusion
  needs the true capture times, so stamps are kept as sent (plus offsets).
  Our writer also marks MoCap streams ``<synchronization><can_drop_samples>``
  so other tools' default de-jittering leaves them alone.

A file cut off by a crash, or with a corrupted chunk, is first scanned chunk
by chunk (``xdf_chunks.scan_xdf``); pyxdf then reads the complete chunks and
``MocapRecording.problems`` says what was dropped.
"""

from __future__ import annotations

import io
import logging
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyxdf

from tracking.errors import FormatError
from tracking.io.layout import MOCAP_STREAM_TYPE, ChannelMap, mocap_desc
from tracking.io.track import MocapRecording, MocapTrack, RawStream
from tracking.io.xdf_chunks import MAGIC, scan_xdf
from tracking.io.xdf_writer import XdfWriter

__all__ = ["MocapRecording", "MocapTrack", "RawStream", "XdfWriter", "read_mocap_xdf", "load_xdf_streams", "add_mocap_stream",
           "write_mocap_xdf"]

log = logging.getLogger(__name__)

#: ``<desc><role>`` of MoCap streams that hold this application's own world-frame output, not a sensor.
OUTPUT_ROLES = ("fused",)


def _text(d: dict | None, key: str) -> str:
    """First text of ``key`` in a pyxdf-style dict of lists ('' when absent or empty)."""
    if not isinstance(d, dict):
        return ""
    value = d.get(key)
    if isinstance(value, list) and value:
        value = value[0]
    return value.strip() if isinstance(value, str) else ""


def _first_dict(d: dict | None, key: str) -> dict | None:
    if not isinstance(d, dict):
        return None
    value = d.get(key)
    if isinstance(value, list) and value and isinstance(value[0], dict):
        return value[0]
    return None


def _channels(info: dict) -> list[dict]:
    """The ``<desc><channels><channel>`` entries of a pyxdf stream info, as flat dicts."""
    chans = _first_dict(_first_dict(info, "desc"), "channels")
    entries = chans.get("channel", []) if chans else []
    return [{k: _text(ch, k) for k in ("label", "type", "unit")} for ch in entries if isinstance(ch, dict)]


def load_xdf_streams(path: str | os.PathLike) -> tuple[list[dict], dict, tuple[str, ...]]:
    """pyxdf streams (clock-corrected, not de-jittered), file header and repair notes of an XDF file.

    Raises FormatError naming the file when it is missing, not XDF, or has no complete chunk.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FormatError(f"recording {path} does not exist") from None
    except OSError as exc:
        raise FormatError(f"cannot read {path} ({exc.strerror})") from None
    if data[:4] != MAGIC:
        raise FormatError(f"{path} is not an XDF file (it does not start with 'XDF:')")
    scan = scan_xdf(data)
    if not scan.spans:
        raise FormatError(f"{path} holds no complete XDF chunk ({scan.problems[0] if scan.problems else 'it is empty'})")
    source = io.BytesIO(scan.sanitized(data)) if not scan.clean else io.BytesIO(data)
    pyxdf_log = logging.getLogger("pyxdf.pyxdf")
    level = pyxdf_log.level
    pyxdf_log.setLevel(logging.ERROR)  # its per-stream "segments differ" chatter is not actionable here
    try:
        streams, header = pyxdf.load_xdf(source, synchronize_clocks=True, dejitter_timestamps=False, handle_clock_resets=True)
    except Exception as exc:  # pyxdf raises bare ValueError/KeyError/LinAlgError on odd content: one clear error instead
        raise FormatError(f"{path}: pyxdf could not read it ({type(exc).__name__}: {exc})") from None
    finally:
        pyxdf_log.setLevel(level)
    for note in scan.problems:
        log.info("%s: %s", path, note)
    return streams, header or {}, scan.problems


def _track(stream: dict, path: Path, calibration) -> MocapTrack:
    info = stream["info"]
    name, source_id, hostname = _text(info, "name"), _text(info, "source_id"), _text(info, "hostname")
    space_flag = _text(_first_dict(info, "desc"), "space") or None
    try:
        cmap = ChannelMap.from_channels(_channels(info), name, space=space_flag)
        samples = np.asarray(stream["time_series"], dtype=object if _text(info, "channel_format") == "string" else None)
        if samples.size == 0:
            samples = np.zeros((0, cmap.channel_count))
        positions, states, body_ids = cmap.decode(samples)
    except FormatError as exc:
        raise FormatError(f"{path}: {exc}") from None
    times = np.asarray(stream["time_stamps"], dtype=np.float64)
    order = np.argsort(times, kind="stable")
    sensor = None
    if calibration is not None:
        cam = calibration.match_stream(source_id=source_id or None, hostname=hostname or None, name=name or None)
        sensor = cam.name if cam is not None else None
    sender = cmap.sender_timestamps_ms(samples)
    try:
        rate = float(_text(info, "nominal_srate") or 0.0)
    except ValueError:
        rate = 0.0
    return MocapTrack(name, source_id, hostname, sensor, cmap.layout, cmap.space, times[order], positions[order], states[order],
                      body_ids[order], rate, None if sender is None else sender[order],
                      {"stream_id": info.get("stream_id"), "clock_times": list(stream.get("clock_times", [])),
                       "clock_values": list(stream.get("clock_values", []))})


def _raw(stream: dict) -> RawStream:
    info = stream["info"]
    try:
        rate = float(_text(info, "nominal_srate") or 0.0)
    except ValueError:
        rate = 0.0
    labels = tuple(c["label"] for c in _channels(info))
    return RawStream(_text(info, "name"), _text(info, "type"), _text(info, "source_id"), _text(info, "hostname"),
                     _text(info, "channel_format"), rate, labels, np.asarray(stream["time_stamps"], dtype=np.float64),
                     stream["time_series"], info)


def read_mocap_xdf(path: str | os.PathLike, calibration=None, strict: bool = True) -> MocapRecording:
    """Load a recording: one clock-corrected MocapTrack per MoCap stream, other streams raw.

    calibration : a ``calibration.files.Calibration`` to match streams to sensors (``MocapTrack.sensor``)
    strict : a MoCap stream whose channels are not Kinect v2 joints raises FormatError (naming file and stream);
        with ``strict=False`` it is kept raw and noted in ``problems``
    """
    path = Path(path)
    streams, header, problems = load_xdf_streams(path)
    tracks: list[MocapTrack] = []
    raws: list[RawStream] = []
    notes = list(problems)
    outputs: list[MocapTrack] = []
    for stream in streams:
        if _text(stream["info"], "type").lower() == MOCAP_STREAM_TYPE.lower():
            try:
                if _text(_first_dict(stream["info"], "desc"), "role") in OUTPUT_ROLES:
                    outputs.append(replace(_track(stream, path, None), space="world"))
                else:
                    tracks.append(_track(stream, path, calibration))
                continue
            except FormatError as exc:
                if strict:
                    raise
                notes.append(f"kept raw: {exc}")
        raws.append(_raw(stream))
    return MocapRecording(path, tracks, raws, header, tuple(notes), outputs)


def add_mocap_stream(writer: XdfWriter, name: str, source_id: str = "", layout: str = "A", bodies: int = 6,
                     timestamp: bool = False, space: str = "kinect", nominal_srate: float = 30.0,
                     hostname: str | None = None) -> tuple[int, ChannelMap]:
    """Declare a MoCap skeleton stream on ``writer``; returns (stream id, its ChannelMap for encoding)."""
    desc = mocap_desc(layout, bodies, timestamp, space)
    desc["synchronization"] = {"can_drop_samples": "true"}
    cmap = ChannelMap.for_layout(layout, bodies, timestamp, space, stream_name=name)
    sid = writer.add_stream(name, MOCAP_STREAM_TYPE, cmap.channel_count, nominal_srate, "float32", source_id,
                            channels=desc.pop("channels"), desc=desc, hostname=hostname)
    return sid, cmap


def write_mocap_xdf(path: str | os.PathLike, tracks: list[MocapTrack], overwrite: bool = False) -> Path:
    """Write tracks as an XDF recording (each in its own layout and space), e.g. for simulated sessions."""
    with XdfWriter(path, flush_interval=0, overwrite=overwrite) as writer:
        for t in tracks:
            sid, cmap = add_mocap_stream(writer, t.name, t.source_id, t.layout, t.bodies, t.sender_ms is not None, t.space,
                                         t.nominal_rate, t.hostname or None)
            if len(t):
                writer.append(sid, t.times, cmap.encode(t.positions, t.states, t.body_ids, timestamps_ms=t.sender_ms))
    return Path(path)
