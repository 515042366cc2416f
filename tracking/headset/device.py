"""The thin hidapi loop of the headset: open, keep-alive, read reports, reconnect after an unplug.

All byte layouts live in ``packet.py``; this module only moves reports between
the HID handle and the caller.  The handle comes from an *opener* (a callable
returning a hid-like object with ``read``, ``send_feature_report``,
``get_feature_report``, ``set_nonblocking`` and ``close``) so that the real
device (``hid_opener``) and the simulator (``sim.SimulatedHeadset.open``)
share this loop.  Report arrival times are on the LSL clock.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from tracking.errors import DeviceError
from tracking.headset import packet as pk
from tracking.headset.batch import SensorBatch, decode_sensor_batch

log = logging.getLogger(__name__)

READ_SIZE = 64                   # largest input report
MAX_REPORTS_PER_POLL = 256       # bounded work per call (a 1 kHz stream and a 75 Hz loop give ~14)
MAX_BAD_REPORTS_LOGGED = 5
SILENT_AFTER_S = 0.25            # a connected headset with no report for this long is reported silent
READER_PAUSE_S = 0.001           # the reader thread drains what is there, then sleeps this long (one report at 1 kHz)
CATCH_UP_LOCK_S = 0.002          # the loop waits at most this long for the reader thread before catching up itself
MAX_QUEUED_REPORTS = 4096        # reports held for the loop by the reader thread (4 s at 1 kHz); older ones are dropped
#: Up to this many pending reports are decoded and fused one by one (``packet`` decoder → ``add_report``, ~25 µs each);
#: more (after the GIL or the device held the reader back) go through the batch decoder and ``add_batch`` (~100 µs a call).
PER_REPORT_UP_TO = 8
#: ``pump`` catches up (reads and fuses in the calling thread) only when the newest report fed is older than this, s:
#: two IMU samples — the reader thread is then behind (starved of the GIL by the loop), not just between two reports.
CATCH_UP_AFTER_S = 0.002
#: How long ``pump`` waits for a reader thread that holds the device: it is then reading and fusing the very reports the
#: frame needs (its pass is bounded: MAX_REPORTS_PER_POLL non-blocking reads), so waiting costs the loop no CPU, s.
PUMP_LOCK_S = 0.05


class ReportConsumer(Protocol):
    """What ``HeadsetDevice.attach`` feeds: ``headpose.HeadPoseEstimator`` (its IMU filter) is one."""

    def add_report(self, report: pk.SensorReport, host_time: float, connection: int | None = None, publish: bool = True) -> Any: ...
    def add_batch(self, batch: SensorBatch, host_times: np.ndarray, connection: int | None = None) -> Any: ...


class HidLike(Protocol):
    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]: ...
    def send_feature_report(self, data: Any) -> int: ...
    def get_feature_report(self, report_id: int, max_length: int) -> list[int]: ...
    def set_nonblocking(self, flag: int) -> int: ...
    def close(self) -> None: ...


def hid_opener(vendor_id: int = pk.OCULUS_VENDOR_ID, product_ids: tuple[int, ...] = (pk.DK2_PRODUCT_ID, pk.DK1_PRODUCT_ID)) -> Callable[[], HidLike]:
    """An opener for the first Rift found by hidapi; raises OSError when none can be opened."""

    def open_rift() -> HidLike:
        import hid

        for info in hid.enumerate(vendor_id, 0):
            if info.get("product_id") in product_ids and info.get("interface_number", 0) in (0, -1):
                dev = hid.device()
                dev.open_path(info["path"])
                return dev
        raise OSError(f"no Oculus Rift ({vendor_id:04x}:{'/'.join(f'{p:04x}' for p in product_ids)}) found by hidapi")

    return open_rift


@dataclass(frozen=True)
class TimedReport:
    """A decoded report and its arrival time (LSL seconds)."""

    host_time: float
    report: pk.SensorReport
    #: Which connection (1, 2, … after each reconnect) the report came from: a new one means a restarted device clock.
    connection: int = 1


@dataclass(frozen=True, eq=False)
class TimedBatch:
    """Reports of one connection decoded together: ``batch`` (N reports) and their arrival times (N,), LSL seconds."""

    host_times: np.ndarray
    batch: SensorBatch
    connection: int = 1


@dataclass(frozen=True)
class HeadsetStatus:
    """What the operator window shows about the headset."""

    connected: bool
    simulated: bool
    reports: int
    bad_reports: int
    reconnects: int
    last_report_time: float
    message: str


class HeadsetDevice:
    """Non-blocking reader of a Rift's IMU reports.

    ``poll()`` returns the reports that arrived since the last call; it never
    raises for an unplugged device — it marks itself disconnected, retries the
    opener every ``reconnect_interval`` seconds, and re-sends the keep-alive as
    soon as it is back.  The keep-alive is re-sent ``keepalive_margin`` before
    the firmware's interval expires.

    With a consumer ``attach``-ed (the IMU filter), the reports are decoded and fed to it as they are read: on the
    reader thread when there is one (as an HMD runtime runs its sensor fusion at the IMU's rate on its own thread),
    and in ``pump()`` for what that thread could not read yet or when there is no reader thread.  One lock
    (``_io_lock``) covers the handle, the report queue and the consumer: the consumer is fed by one thread at a
    time, in arrival order, and never while another thread reads the device.
    """

    def __init__(self, opener: Callable[[], HidLike], clock: Callable[[], float], *, keepalive_ms: int = pk.DEFAULT_KEEPALIVE_MS,
                 keepalive_margin: float = 0.2, reconnect_interval: float = 0.5, simulated: bool = False, dk1: bool = False,
                 reader_thread: bool = False):
        if not 0 < keepalive_margin < 1:
            raise DeviceError("keep-alive margin must be a fraction of the interval between 0 and 1")
        self._opener = opener
        self._clock = clock
        self.keepalive_ms = keepalive_ms
        self._resend_after = keepalive_ms / 1000.0 * (1.0 - keepalive_margin)
        self.reconnect_interval = reconnect_interval
        self.simulated = simulated
        self.dk1 = dk1
        self._dev: HidLike | None = None
        self._last_keepalive = -math.inf
        self._next_attempt = -math.inf
        self._command_id = 0
        self.reports = 0
        self.bad_reports = 0
        self.reconnects = 0
        self.connections = 0
        self.last_report_time = math.nan
        self.last_error = ""
        self._disconnect_reason = ""
        self.optics = pk.HeadsetOptics()
        self.dropped_reports = 0
        # reader thread: (arrival LSL s, raw bytes, connection) of every report read, for poll_batch to decode
        self._raw: collections.deque = collections.deque()
        self._stop = threading.Event()
        self._io_lock = threading.Lock()   # one thread at a time on the handle (the reader, or the loop catching up)
        self._thread: threading.Thread | None = None
        self._consumer: ReportConsumer | None = None
        #: Reports the attached consumer raised on (they are dropped; the first few are logged).
        self.consumer_errors = 0
        if reader_thread:
            self._thread = threading.Thread(target=self._reader, name="headset-reader", daemon=True)
            self._thread.start()

    # --- connection ------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._dev is not None

    def _connect(self, now: float) -> bool:
        self._next_attempt = now + self.reconnect_interval
        try:
            dev = self._opener()
            dev.set_nonblocking(1)
        except (OSError, ValueError) as exc:
            self.last_error = f"headset not available ({exc})"
            return False
        self._dev = dev
        self.connections += 1
        if self.connections > 1:
            self.reconnects += 1
        self.last_error = ""
        self._disconnect_reason = ""
        self._last_keepalive = -math.inf
        self._read_optics()
        return True

    def _read_optics(self) -> None:
        """Display info and lens profile, for the lens pass; defaults stay when the headset does not answer."""
        display, lens = self.optics.display, self.optics.lenses
        try:
            display = pk.decode_display_info(bytes(self._dev.get_feature_report(pk.DISPLAY_INFO_REPORT_ID, pk.DISPLAY_INFO_REPORT_SIZE)))
            lens = (pk.decode_lens_distortion(bytes(self._dev.get_feature_report(pk.LENS_DISTORTION_REPORT_ID, pk.LENS_DISTORTION_REPORT_SIZE))),)
        except (OSError, ValueError) as exc:   # HeadsetPacketError is a ValueError
            log.info("headset optics not read, using DK2 defaults: %s", exc)
        self.optics = pk.HeadsetOptics(display, lens)

    def _disconnect(self, reason: str, warn: bool = True) -> None:
        if self._dev is not None:
            try:
                self._dev.close()
            except OSError:
                pass
        self._dev = None
        self.last_error = reason
        self._disconnect_reason = reason
        if warn:
            log.warning("headset disconnected: %s", reason)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        self._disconnect("closed", warn=False)

    # --- keep-alive ------------------------------------------------------------------------
    def _keepalive(self, now: float) -> None:
        if now - self._last_keepalive < self._resend_after:
            return
        self._command_id = (self._command_id + 1) & 0xFFFF
        self._dev.send_feature_report(pk.encode_keepalive(pk.KeepAlive(self._command_id, self.keepalive_ms, dk1=self.dk1)))
        self._last_keepalive = now

    def _decode(self, data: bytes) -> pk.SensorReport | None:
        """One input report decoded; a malformed one is counted, logged (the first few) and None."""
        try:
            return pk.decode_input_report(data)
        except pk.HeadsetPacketError as exc:
            self.bad_reports += 1
            if self.bad_reports <= MAX_BAD_REPORTS_LOGGED:
                log.warning("headset report dropped: %s", exc)
            return None

    # --- the loop --------------------------------------------------------------------------
    def poll(self) -> list[TimedReport]:
        """Reports that arrived since the last call, oldest first (empty while disconnected)."""
        now = self._clock()
        if self._dev is None and (now < self._next_attempt or not self._connect(now)):
            return []
        out: list[TimedReport] = []
        try:
            self._keepalive(now)
            for _ in range(MAX_REPORTS_PER_POLL):
                data = self._dev.read(READ_SIZE, 0)
                if not data:
                    break
                arrived = self._clock()
                report = self._decode(bytes(data))
                if report is not None:
                    out.append(TimedReport(arrived, report, self.connections))
        except OSError as exc:
            self._disconnect(f"unplugged or not answering ({exc})")
            self._next_attempt = now + self.reconnect_interval
        self.reports += len(out)
        if out:
            self.last_report_time = out[-1].host_time
        return out

    # --- batches (the main loop's path) -------------------------------------------------------
    def _read_raw(self, now: float, first_wait_ms: int, limit: int) -> None:
        """Connect if needed, keep alive, and queue up to ``limit`` raw reports with their arrival times."""
        if self._dev is None and (now < self._next_attempt or not self._connect(now)):
            return
        try:
            self._keepalive(now)
            wait = first_wait_ms
            for _ in range(limit):
                data = self._dev.read(READ_SIZE, wait)
                if not data:
                    break
                wait = 0
                self._raw.append((self._clock(), bytes(data), self.connections))
        except OSError as exc:
            self._disconnect(f"unplugged or not answering ({exc})")
            self._next_attempt = now + self.reconnect_interval
        while len(self._raw) > MAX_QUEUED_REPORTS:
            self._raw.popleft()
            self.dropped_reports += 1

    def _reader(self) -> None:
        """The reader thread: owns the connection (open, keep-alive, reconnect) and reads the reports as they come, so
        the loop never waits for the device; the loop only picks up what this thread could not read yet."""
        while not self._stop.is_set():
            if self._dev is None and self._clock() < self._next_attempt:
                self._stop.wait(min(self.reconnect_interval, 0.05))
                continue
            with self._io_lock:
                try:
                    self._read_raw(self._clock(), 0, MAX_REPORTS_PER_POLL)
                except Exception as exc:  # a driver failing in an unexpected way: drop the handle and retry later
                    self._disconnect(f"reader failed ({type(exc).__name__}: {exc})")
                    self._next_attempt = self._clock() + self.reconnect_interval
                if self._consumer is not None:
                    self._deliver()
            self._stop.wait(READER_PAUSE_S)

    def _catch_up(self) -> None:
        """In the loop thread: read (non-blocking) what the reader thread has not read yet.

        A long draw call holds Python's GIL (moderngl does), and the reader thread cannot run meanwhile; without
        this the newest IMU report would be as old as the slowest frame.  Normally there is nothing left to read.
        Never opens the device and never waits more than CATCH_UP_LOCK_S for the reader thread.
        """
        if self._dev is None or not self._io_lock.acquire(timeout=CATCH_UP_LOCK_S):
            return
        try:
            self._catch_up_locked()
        finally:
            self._io_lock.release()

    def _catch_up_locked(self) -> None:
        dev = self._dev
        if dev is None:
            return
        try:
            for _ in range(4 * MAX_REPORTS_PER_POLL):
                data = dev.read(READ_SIZE, 0)
                if not data:
                    break
                self._raw.append((self._clock(), bytes(data), self.connections))
        except OSError as exc:
            self._disconnect(f"unplugged or not answering ({exc})")
            self._next_attempt = self._clock() + self.reconnect_interval

    def poll_batch(self) -> list[TimedBatch]:
        """Reports that arrived since the last call, decoded together (``batch.decode_sensor_batch``), one batch per connection.

        With the reader thread the device is read there and this only decodes; without it the device is read here
        (non-blocking, up to MAX_REPORTS_PER_POLL × 4 reports); with it, this also reads what the reader thread
        could not read yet (``_catch_up``).
        """
        if self._thread is None:
            self._read_raw(self._clock(), 0, 4 * MAX_REPORTS_PER_POLL)
        else:
            self._catch_up()
        return self._take_batches()

    def _take(self) -> list[tuple[float, bytes, int]]:
        """Every queued (arrival LSL s, raw bytes, connection), oldest first; the queue is left empty."""
        items = []
        while self._raw:
            items.append(self._raw.popleft())
        return items

    def _take_batches(self, items: list[tuple[float, bytes, int]] | None = None) -> list[TimedBatch]:
        """The queued reports (or ``items``) decoded together, one batch per connection."""
        items = self._take() if items is None else items
        if not items:
            return []
        out: list[TimedBatch] = []
        # one batch per run of reports from the same connection (a replug starts a new one; usually there is one run)
        bounds = [0] + [i for i in range(1, len(items)) if items[i][2] != items[i - 1][2]] + [len(items)]
        for lo, hi in zip(bounds[:-1], bounds[1:]):
            part = items[lo:hi]
            batch = decode_sensor_batch([d for _, d, _ in part])
            times = np.fromiter((t for t, _, _ in part), dtype=np.float64, count=len(part))
            if batch.errors:
                self.bad_reports += len(batch.errors)
                for msg in batch.errors[:max(0, MAX_BAD_REPORTS_LOGGED - self.bad_reports + len(batch.errors))]:
                    log.warning("headset report dropped: %s", msg)
                times = times[batch.kept]
            if len(batch):
                out.append(TimedBatch(times, batch, int(items[lo][2])))
                self.reports += len(batch)
                self.last_report_time = float(times[-1])
        return out

    # --- fusion as the reports come (an attached consumer) ---------------------------------------
    def attach(self, consumer: ReportConsumer) -> None:
        """Feed every report read from now on to ``consumer`` (``add_report`` for a few, ``add_batch`` for many), with
        its arrival time and connection; reports queued before this are fed first.  ``poll``/``poll_batch`` are then
        not to be used (the consumer gets the reports); call ``pump()`` where the fused result is needed."""
        with self._io_lock:
            self._consumer = consumer

    def pump(self, catch_up_after_s: float = CATCH_UP_AFTER_S) -> int:
        """Feed what is pending to the attached consumer now; returns how many reports were fed.

        Without a reader thread: read everything there is and feed it.  With one: only when the newest report fed
        is older than ``catch_up_after_s`` (0: always) — the reader thread is behind, starved of the GIL by a long
        draw call — read what it could not read yet and feed it here.  Waits at most PUMP_LOCK_S for a reader thread
        in the middle of a pass (it is then feeding the consumer itself), and with a reader thread never opens the device
        (``pump`` does nothing while it is disconnected: the reader thread reconnects).
        """
        if self._consumer is None:
            raise DeviceError("HeadsetDevice.pump needs a consumer: attach() one first")
        if self._thread is None:
            with self._io_lock:
                self._read_raw(self._clock(), 0, 4 * MAX_REPORTS_PER_POLL)
                return self._deliver()
        if self._dev is None or self._clock() - self.last_report_time <= catch_up_after_s:
            return 0
        if not self._io_lock.acquire(timeout=PUMP_LOCK_S):
            return 0
        try:
            self._catch_up_locked()
            return self._deliver()
        finally:
            self._io_lock.release()

    def _deliver(self) -> int:
        """With ``_io_lock`` held: decode the queued reports and feed them to the consumer; returns how many were fed."""
        if not self._raw:
            return 0
        items = self._take()
        consumer = self._consumer
        fed = 0
        try:
            if len(items) > PER_REPORT_UP_TO:
                for part in self._take_batches(items):
                    consumer.add_batch(part.batch, part.host_times, part.connection)
                    fed += len(part.batch)
                return fed
            decoded = [(report, arrived, connection) for arrived, data, connection in items
                       if (report := self._decode(data)) is not None]
            last = len(decoded) - 1
            for i, (report, arrived, connection) in enumerate(decoded):
                consumer.add_report(report, arrived, connection, publish=i == last)   # the newest orientation: once
                self.reports += 1
                self.last_report_time = arrived
                fed += 1
        except Exception as exc:  # a filter failing must not kill the reader thread or drop the connection
            self.consumer_errors += 1
            if self.consumer_errors <= MAX_BAD_REPORTS_LOGGED:
                log.warning("headset reports not fused (%s: %s)", type(exc).__name__, exc)
        return fed

    def status(self) -> HeadsetStatus:
        if self.connected:
            silent = not math.isfinite(self.last_report_time) or self._clock() - self.last_report_time > SILENT_AFTER_S
            msg = "connected, no reports" if silent else "streaming"
        elif self._disconnect_reason:
            msg = f"disconnected: {self._disconnect_reason}; retrying every {self.reconnect_interval:g} s"
        else:
            msg = self.last_error or "not connected"
        return HeadsetStatus(self.connected, self.simulated, self.reports, self.bad_reports, self.reconnects, self.last_report_time, msg)

