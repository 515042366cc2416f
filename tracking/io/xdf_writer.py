"""Append-only, crash-safe XDF 1.0 writer (the file layout LabRecorder writes).

No maintained Python package writes XDF (pyxdf reads only; LabRecorder is a
C++ application), so this writer is hand-written on top of ``xdf_chunks``.
It writes, in order: the magic and FileHeader, a StreamHeader per stream
(whenever one is added), Samples chunks, ClockOffset chunks, a Boundary chunk
at least every ``boundary_interval`` seconds, and on ``close()`` a
StreamFooter per stream (first/last timestamp, sample count, clock offsets).

Crash safety: samples are buffered per stream in memory and leave as whole
chunks; every ``flush()`` writes them, then ``file.flush()`` + ``os.fsync``.
A background timer flushes every ``flush_interval`` seconds, and appending
flushes early when a stream buffers ``max_buffered`` samples.  A killed
process therefore loses at most the last interval, and the file on disk is a
sequence of complete chunks, possibly followed by one cut-off chunk, which
``tracking.io.xdf.read_mocap_xdf`` (and pyxdf on the complete prefix) reads.
All methods are thread-safe (one lock).
"""

from __future__ import annotations

import os
import socket
import threading
import time
import uuid
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from xml.etree.ElementTree import Element, SubElement, tostring

import numpy as np

from tracking.errors import FormatError, RehabvrError
from tracking.io import xdf_chunks as xc


@dataclass
class _Stream:
    stream_id: int
    name: str
    channel_count: int
    channel_format: str
    dtype: np.dtype | None
    stamps: list = field(default_factory=list)
    samples: list = field(default_factory=list)
    buffered: int = 0
    first: float | None = None
    last: float | None = None
    count: int = 0
    offsets: list = field(default_factory=list)


def _xml_value(parent: Element, key: str, value: object) -> None:
    """dict → nested elements, list → repeated elements, ``channels`` list → <channels><channel/>…"""
    if key == "channels" and isinstance(value, (list, tuple)):
        node = SubElement(parent, "channels")
        for ch in value:
            _xml_value(node, "channel", ch)
        return
    if isinstance(value, (list, tuple)):
        for item in value:
            _xml_value(parent, key, item)
        return
    node = SubElement(parent, key)
    if isinstance(value, dict):
        for k, v in value.items():
            _xml_value(node, str(k), v)
    elif value is not None:
        node.text = str(value)


def _xml(root_tag: str, fields: dict) -> bytes:
    root = Element(root_tag)
    for k, v in fields.items():
        _xml_value(root, k, v)
    return b'<?xml version="1.0"?>' + tostring(root, encoding="utf-8", xml_declaration=False)


class XdfWriter:
    """Write an XDF file as streams deliver samples.

    path : file to create (``overwrite=False`` refuses to clobber an existing recording)
    flush_interval : seconds between automatic flushes (0 disables the background timer)
    """

    def __init__(self, path: str | os.PathLike, flush_interval: float = 1.0, max_buffered: int = 4096,
                 boundary_interval: float = 10.0, overwrite: bool = False, header: dict | None = None) -> None:
        self.path = Path(path)
        self.flush_interval = float(flush_interval)
        self.max_buffered = int(max_buffered)
        self.boundary_interval = float(boundary_interval)
        self._lock = threading.RLock()
        self._streams: dict[int, _Stream] = {}
        self._closed = False
        self._last_boundary = time.monotonic()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._file = open(self.path, "wb" if overwrite else "xb")
        except FileExistsError:
            raise FormatError(f"{self.path} already exists; a recording is never overwritten (choose another name)") from None
        except OSError as exc:
            raise RehabvrError(f"cannot create {self.path} ({exc.strerror})") from None
        info = {"version": "1.0", "datetime": datetime.now(UTC).isoformat(timespec="seconds"), "writer": "rehabvr"}
        info.update(header or {})
        self._write(xc.MAGIC + xc.chunk(xc.TAG_FILE_HEADER, _xml("info", info)))
        self._sync()
        self._stop = threading.Event()
        self._timer = None
        if self.flush_interval > 0:
            self._timer = threading.Thread(target=self._auto_flush, name=f"xdf-flush-{self.path.name}", daemon=True)
            self._timer.start()

    # ----------------------------------------------------------------- streams

    def add_stream(self, name: str, type: str, channel_count: int, nominal_srate: float, channel_format: str = "float32",
                   source_id: str = "", channels: list[dict] | None = None, desc: dict | None = None,
                   hostname: str | None = None, info: dict | None = None) -> int:
        """Declare a stream (writes its StreamHeader now); returns its stream id.

        channels : per-channel dicts (label, type, unit…) written as ``<desc><channels><channel>``
        desc : further ``<desc>`` content (nested dicts / lists)
        hostname : the host the stream came from (default: this machine), as LabRecorder records it
        info : extra ``<info>`` fields (created_at, uid, session_id…)
        """
        if channel_format not in xc.CHANNEL_FORMATS:
            raise FormatError(f"{self.path}: unknown XDF channel_format {channel_format!r}")
        if int(channel_count) < 1:
            raise FormatError(f"{self.path}: stream {name!r} needs at least one channel")
        if channels is not None and len(channels) != int(channel_count):
            raise FormatError(f"{self.path}: stream {name!r} has {channel_count} channels but {len(channels)} channel descriptions")
        with self._lock:
            self._check_open()
            stream_id = len(self._streams) + 1
            fields = {
                "name": name, "type": type, "channel_count": int(channel_count), "nominal_srate": repr(float(nominal_srate)),
                "channel_format": channel_format, "source_id": source_id, "version": "1.1", "created_at": "0",
                "uid": str(uuid.uuid4()), "session_id": "default", "hostname": hostname or socket.gethostname(),
            }
            fields.update(info or {})
            body: dict = {}
            if channels is not None:
                body["channels"] = list(channels)
            body.update({k: v for k, v in (desc or {}).items() if not (k == "channels" and channels is not None)})
            fields["desc"] = body
            self._write(xc.chunk(xc.TAG_STREAM_HEADER, _xml("info", fields), stream_id))
            self._streams[stream_id] = _Stream(stream_id, name, int(channel_count), channel_format, xc.CHANNEL_FORMATS[channel_format])
            self._sync()
            return stream_id

    def append(self, stream_id: int, timestamps, samples) -> None:
        """Buffer samples of a stream: timestamps (N,) seconds, samples (N, C) numbers or N lists of C strings."""
        with self._lock:
            self._check_open()
            s = self._stream(stream_id)
            stamps = np.atleast_1d(np.asarray(timestamps, dtype=np.float64))
            if s.dtype is None:
                rows = [[samples]] if isinstance(samples, str) else [[x] if isinstance(x, str) else list(x) for x in samples]
                if len(rows) != stamps.size or any(len(r) != s.channel_count for r in rows):
                    raise FormatError(f"{self.path}: stream {s.name!r} got {len(rows)} string samples for {stamps.size} timestamps "
                                      f"(each needs {s.channel_count} values)")
                s.samples.append([[str(v) for v in r] for r in rows])
            else:
                values = np.asarray(samples)
                if values.ndim == 1 and stamps.size == 1:
                    values = values[None, :]
                if values.shape != (stamps.size, s.channel_count):
                    raise FormatError(f"{self.path}: stream {s.name!r} got samples of shape {values.shape} for {stamps.size} "
                                      f"timestamps of {s.channel_count} channels")
                s.samples.append(values.astype(s.dtype))
            if stamps.size == 0:
                s.samples.pop()
                return
            s.stamps.append(stamps)
            s.buffered += stamps.size
            s.count += stamps.size
            s.first = float(stamps[0]) if s.first is None else s.first
            s.last = float(stamps[-1])
            if s.buffered >= self.max_buffered:
                self.flush()

    def clock_offset(self, stream_id: int, collection_time: float, offset: float) -> None:
        """Record a clock offset measurement (recorder clock time, offset s) as LabRecorder does."""
        with self._lock:
            self._check_open()
            s = self._stream(stream_id)
            if not (np.isfinite(collection_time) and np.isfinite(offset)):
                raise FormatError(f"{self.path}: stream {s.name!r} clock offset must be finite")
            s.offsets.append((float(collection_time), float(offset)))
            self._write(xc.clock_offset_chunk(stream_id, float(collection_time), float(offset)))

    # ----------------------------------------------------------------- flushing

    def flush(self) -> None:
        """Write every buffered sample as one Samples chunk per stream, then flush and fsync the file."""
        with self._lock:
            if self._closed:
                return
            for s in self._streams.values():
                if not s.buffered:
                    continue
                stamps = np.concatenate(s.stamps)
                if s.dtype is None:
                    data = xc.string_samples_chunk(s.stream_id, stamps, [row for part in s.samples for row in part])
                else:
                    data = xc.numeric_samples_chunk(s.stream_id, s.dtype, stamps, np.concatenate(s.samples))
                self._write(data)
                s.stamps, s.samples, s.buffered = [], [], 0
            if time.monotonic() - self._last_boundary >= self.boundary_interval:
                self._write(xc.boundary_chunk())
                self._last_boundary = time.monotonic()
            self._sync()

    def close(self) -> None:
        """Flush, write each stream's footer, and close (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self.flush()
            for s in self._streams.values():
                footer = {
                    "first_timestamp": repr(s.first if s.first is not None else 0.0),
                    "last_timestamp": repr(s.last if s.last is not None else 0.0),
                    "sample_count": s.count,
                    "clock_offsets": {"offset": [{"time": repr(t), "value": repr(v)} for t, v in s.offsets]},
                }
                self._write(xc.chunk(xc.TAG_STREAM_FOOTER, _xml("info", footer), s.stream_id))
            self._write(xc.boundary_chunk())
            self._sync()
            self._closed = True
            self._file.close()
        self._stop.set()
        if self._timer is not None and self._timer is not threading.current_thread():
            self._timer.join(timeout=5.0)

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> XdfWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ----------------------------------------------------------------- internals

    def _auto_flush(self) -> None:
        while not self._stop.wait(self.flush_interval):
            try:
                self.flush()
            except (OSError, RehabvrError):  # the disk is gone: the next explicit call reports it
                return

    def _stream(self, stream_id: int) -> _Stream:
        try:
            return self._streams[stream_id]
        except KeyError:
            raise FormatError(f"{self.path}: no stream with id {stream_id}") from None

    def _check_open(self) -> None:
        if self._closed:
            raise FormatError(f"{self.path}: the XDF writer is closed")

    def _write(self, data: bytes) -> None:
        try:
            self._file.write(data)
        except OSError as exc:
            raise RehabvrError(f"cannot write {self.path} ({exc.strerror})") from None

    def _sync(self) -> None:
        try:
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError as exc:
            raise RehabvrError(f"cannot write {self.path} ({exc.strerror})") from None
