"""Per-stream time keeping for live sensor streams: clock checks, re-timing and statistics.

Pure logic, no sockets: the ingest feeds it the sample times of each chunk it
pulled (already clock-corrected by liblsl, seconds on this process's LSL clock
when the sender stamps correctly) and the arrival time of the chunk.  From those
it decides whether the sender's timestamps are on its LSL clock at all (the
public LSL-KinectV2 client stamps samples relative to the start of its
broadcast; a node's clock may also jump backwards), re-stamps such a stream on
arrival minus the transport delay (DESIGN.md, "Timestamps a sender got wrong"),
and keeps the numbers the operator window shows: rate, latency, jitter,
dropped frames, clock offset, how much the stream was re-timed and why it is
degraded.  The thesis synchronised its NUCs by NTP (§2.3.3); LSL's clock-offset
probes play that role here.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from tracking.sources.settings import NetworkSettings

MS = 1e3
#: Samples kept per stream for the running statistics.
HISTORY = 256
#: Consecutive samples outside the on-clock window before a stream is declared re-timed.
RETIME_EVIDENCE = 3
#: A sample may seem to arrive this long before it was captured (clock-offset uncertainty) before its
#: sender is judged off-clock, seconds; a sample from the future is impossible on a shared clock.
FUTURE_TOLERANCE = 0.02
#: Sample times may step back this much without counting as a clock jump (clock-offset re-estimates), seconds.
BACKWARD_TOLERANCE = 1e-3


@dataclass(frozen=True)
class SensorStats:
    """What the operator window shows for one stream (times on this process's LSL clock).

    rate_hz : float — measured sample rate over the recent history, Hz
    latency_ms : float — median arrival − capture time, ms (after clock correction / re-timing)
    jitter_ms : float — standard deviation of that latency, ms
    dropped : int — frames missing according to the nominal rate
    clock_offset_ms, clock_uncertainty_ms : float — liblsl's offset estimate and its half round trip, ms
    retimed_ms : float | None — offset applied to re-stamp a stream not on its LSL clock, ms
    state : str — "ok", "degraded", "lost", "refused" or "unknown" (matches no calibrated sensor)
    reasons : tuple[str, ...] — why it is degraded, lost or refused, one sentence each
    """

    stream: str
    sensor: str | None
    source_id: str
    hostname: str
    layout: str
    nominal_rate: float
    state: str = "ok"
    frames: int = 0
    samples: int = 0
    rate_hz: float = 0.0
    latency_ms: float = math.nan
    jitter_ms: float = math.nan
    dropped: int = 0
    bad_samples: int = 0
    clock_offset_ms: float = math.nan
    clock_uncertainty_ms: float = math.nan
    retimed_ms: float | None = None
    restarts: int = 0
    last_arrival: float = math.nan
    reasons: tuple[str, ...] = ()

    @property
    def degraded(self) -> bool:
        return self.state != "ok"


class StreamClock:
    """Turns the sample times of one stream into capture times on the local LSL clock.

    ``stamp(times, arrival)`` takes (N,) float64 sample times (seconds, after
    liblsl's clock correction) and the local time the chunk was pulled; it
    returns (N,) float64 capture times on the local LSL clock.  While the
    sender is on its clock the times pass through unchanged; once it is not
    (times far from arrival, or running backwards) every sample becomes
    ``t_sent + offset`` with ``offset = min over the window of (arrival − t_sent)
    − transport delay``: the minimum removes queueing jitter and keeps the
    sender's own frame spacing.
    """

    def __init__(self, nominal_rate: float, settings: NetworkSettings = NetworkSettings()) -> None:
        self.settings = settings
        self.nominal_rate = float(nominal_rate) if nominal_rate and nominal_rate > 0 else 0.0
        self.retimed = False
        self.offset = 0.0
        self.transport_delay = settings.transport_delay
        self._pairs: collections.deque[tuple[float, float]] = collections.deque()  # (arrival, arrival − sent)
        self._evidence = 0
        self._last_sent = -math.inf
        self._last_out = -math.inf
        self._latency: collections.deque[float] = collections.deque(maxlen=HISTORY)
        self._arrivals: collections.deque[float] = collections.deque(maxlen=HISTORY)
        self._times: collections.deque[float] = collections.deque(maxlen=HISTORY)
        self.samples = 0
        self.dropped = 0
        self.events: collections.deque[str] = collections.deque(maxlen=8)
        self.event_count = 0
        self.backward_jumps = 0

    # -- clock ---------------------------------------------------------------------------------
    def set_transport_delay(self, seconds: float) -> None:
        """Use a measured one-way delay (e.g. half liblsl's probe round trip) when re-timing."""
        if math.isfinite(seconds) and 0.0 <= seconds < 1.0:
            self.transport_delay = float(seconds)

    def _estimate_offset(self, arrival: float) -> float:
        while self._pairs and self._pairs[0][0] < arrival - self.settings.retime_window:
            self._pairs.popleft()
        return min(d for _, d in self._pairs) - self.transport_delay

    def stamp(self, times: np.ndarray, arrival: float) -> np.ndarray:
        """(N,) sample times as sent (clock-corrected) → (N,) capture times on the local LSL clock.

        The on-clock test uses the newest sample of the chunk only: a backlog delivered after a
        network drop has old samples but a fresh last one, and must not be mistaken for a bad clock.
        """
        sent = np.asarray(times, dtype=np.float64).reshape(-1)
        if sent.size == 0:
            return sent
        threshold = self.settings.retime_threshold
        newest_lag = arrival - float(sent[-1])
        if sent.size == 1:   # the usual chunk: one sample (what the diff below gives, in plain floats)
            step = float(sent[0]) - self._last_sent
            backward, jump = step < -BACKWARD_TOLERANCE, -step
        else:
            steps = np.diff(np.concatenate(([self._last_sent], sent)))
            backward = bool((steps < -BACKWARD_TOLERANCE).any())
            jump = float(-steps.min())
        if math.isfinite(self._last_sent) and backward:
            self.backward_jumps += 1
            self._event(f"clock jumped backwards by {jump:.3f} s")
            if not self.retimed:
                self.retimed = True
            self._pairs.clear()
        if not self.retimed:
            self._evidence = self._evidence + 1 if not (-FUTURE_TOLERANCE < newest_lag < threshold) else 0
            if self._evidence >= RETIME_EVIDENCE:
                self.retimed = True
                self._pairs.clear()
                self._event(f"timestamps {newest_lag:+.3f} s off the LSL clock: re-stamped on arrival")
        elif self._pairs and abs(newest_lag - min(d for _, d in self._pairs)) > threshold:
            # the sender restarted its relative clock (or it jumped forward): start a new estimate
            self._pairs.clear()
            self._event("sender clock reset: re-timing offset re-estimated")
        self._last_sent = float(sent[-1])
        out = sent.copy()
        if self.retimed:
            self._pairs.append((arrival, newest_lag))
            self.offset = self._estimate_offset(arrival)
            # t_capture = t_sent + min_window(t_arrival − t_sent) − transport delay   (DESIGN.md, re-timing)
            out = sent + self.offset
        self._record(out, arrival)
        return out

    def restamp(self, times: np.ndarray) -> np.ndarray:
        """Sample times held back while the clock was suspect, mapped with the decision made since."""
        sent = np.asarray(times, dtype=np.float64)
        return sent + self.offset if self.retimed else sent

    def _event(self, text: str) -> None:
        self.events.append(text)
        self.event_count += 1

    @property
    def suspect(self) -> bool:
        """True while the newest samples look off the LSL clock but re-timing has not started yet."""
        return self._evidence > 0 and not self.retimed

    # -- statistics ----------------------------------------------------------------------------
    def _record(self, out: np.ndarray, arrival: float) -> None:
        for t in out:
            if self.nominal_rate and math.isfinite(self._last_out) and t > self._last_out:
                gap = (t - self._last_out) * self.nominal_rate
                if gap > 1.5:
                    self.dropped += int(round(gap)) - 1
            self._last_out = max(self._last_out, float(t))
            self._latency.append(arrival - float(t))
            self._arrivals.append(arrival)
            self._times.append(float(t))
        self.samples += out.size

    def rate(self, now: float) -> float:
        """Samples per second of capture time over the recent history (0 when silent for a second)."""
        if len(self._times) < 2 or now - self._arrivals[-1] > 1.0:
            return 0.0
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) / span if span > 0 else 0.0

    def latency(self) -> tuple[float, float]:
        """(median, standard deviation) of arrival − capture over the history, seconds."""
        if not self._latency:
            return math.nan, math.nan
        lat = np.fromiter(self._latency, dtype=np.float64)
        return float(np.median(lat)), float(np.std(lat))
