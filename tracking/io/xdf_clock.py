"""Recorder-clock times of an XDF stream's samples from its ClockOffset chunks, its header and the chunk order.

An XDF file keeps each sample's stamp as its sender wrote it (seconds on the
sender's LSL clock) and, in ClockOffset chunks, measurements of
``offset = recorder clock − sender clock`` taken at ``collection time`` on the
sender's clock (LabRecorder writes ``now − offset``).  This module turns the
stamps into seconds on the recorder's clock, piece by piece:

- **clock segments**: the offsets are split where their collection times run
  backwards or their value jumps by more than ``RESET_OFFSET_JUMP_S`` (the
  sender PC rebooted, or its clock was stepped); each segment gets a robust
  straight line ``offset(t) = a + b·t`` (Huber loss at 0.1 ms, the threshold
  pyxdf's ``_clock_sync`` uses, through ``scipy.optimize.least_squares``);
- **pieces**: the samples are split where their stamps run backwards by more
  than ``BACKWARD_STAMP_S`` (the sender restarted) and where the clock segment
  of the offsets written before them in the file changes, so samples from
  before and after a reset are never mapped by one line nor interleaved;
- **relative stamps**: the public LSL-KinectV2 client stamps
  ``local_clock() − t_start`` with ``t_start`` read just before it creates its
  outlet, whose ``created_at`` liblsl sets to the sender clock at creation.  A
  piece whose first stamp lies far below ``created_at`` and whose stamps only
  land inside the recording once ``created_at`` is added is placed at
  ``stamp + created_at``, then mapped by the offsets like any other.

pyxdf (``synchronize_clocks=True``) evaluates the offset line at the raw
stamp, which for relative stamps is ``created_at`` seconds away from where
the offsets were measured (a 10 ppm drift over a day of uptime is almost a
second), and assigns samples to clock segments by comparing stamps with
collection times, which relative stamps cannot be; hence this module.  On
ordinary LSL streams the two agree (tests compare them on LabRecorder's
``clock_resets.xdf``).  Times are float64 seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Two consecutive offsets differing by more than this mean the sender's clock was reset or stepped, seconds.
RESET_OFFSET_JUMP_S = 1.0
#: Sample stamps stepping back by more than this mean the sender restarted its clock, seconds.
BACKWARD_STAMP_S = 1.0
#: A first stamp this far below ``created_at`` cannot be on the sender's LSL clock, seconds.
RELATIVE_MARGIN_S = 1.0
#: Samples were recorded while the recorder measured offsets: within this of the offsets' recorder times, seconds.
SPAN_MARGIN_S = 30.0
#: Huber threshold of the offset line, seconds (pyxdf's ``winsor_threshold``).
HUBER_S = 1e-4
#: A clock segment spanning less than this gets a constant offset (its slope would be noise), seconds.
MIN_FIT_SPAN_S = 1.0


@dataclass(frozen=True)
class Piece:
    """Samples ``start:stop`` (file order) of one stream, mapped to the recorder clock by one rule.

    stamping : "lsl" (stamps on the sender's LSL clock), "relative" (stamps count from ``origin``) or
        "unknown" (stamps off the sender's clock and no header to place them: left as recorded)
    origin : sender-clock time of stamp 0, s (``created_at`` for "relative", 0 otherwise, NaN when unknown)
    offset : recorder − sender clock over the piece (mean of the line), s;  drift_ppm : the line's slope × 1e6
    clock_segment : index of the offsets' segment used (-1: the stream has no offsets)
    source : how it was placed — "clock offsets", "header + clock offsets", "header", "none"
    after : recorder time the piece cannot start before (the end of the previous piece), s, or -inf
    """

    start: int
    stop: int
    stamping: str
    origin: float
    offset: float
    drift_ppm: float
    clock_segment: int
    source: str
    after: float = -math.inf

    @property
    def placed(self) -> bool:
        """False when the stamps could not be put on the recorder clock (only correlation can place them)."""
        return self.stamping != "unknown"


def clock_segments(times: np.ndarray, values: np.ndarray) -> list[slice]:
    """Index ranges of the offsets between resets: collection time running backwards or an offset jump."""
    m = times.size
    if m == 0:
        return []
    cut = np.flatnonzero((np.diff(times) < 0) | (np.abs(np.diff(values)) > RESET_OFFSET_JUMP_S)) + 1
    bounds = [0, *cut.tolist(), m]
    return [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:])]


def fit_offset(times: np.ndarray, values: np.ndarray) -> tuple[float, float]:
    """(a, b) of the robust line offset(t) = a + b·t through one clock segment's measurements (s, s/s)."""
    if times.size == 1 or float(np.ptp(times)) < MIN_FIT_SPAN_S:
        return float(np.median(values)), 0.0
    t0 = float(np.mean(times))
    x = times - t0
    slope0, icpt0 = np.polyfit(x, values, 1)

    from scipy.optimize import least_squares   # (here: ~0.5 s CPU of imports on every XDF read otherwise; needed only with clock offsets)

    def residual(p: np.ndarray) -> np.ndarray:
        return p[0] + p[1] * x - values

    # min Σ huber(a' + b x_i − v_i) with x = t − t̄  (pyxdf fits the same model with its own ADMM solver)
    fit = least_squares(residual, np.array([icpt0, slope0]), loss="huber", f_scale=HUBER_S, x_scale=[1e-3, 1e-6])
    a, b = float(fit.x[0]), float(fit.x[1])
    return a - b * t0, b


def _segment_of_samples(n: int, offsets_before: np.ndarray | None, stamps: np.ndarray, times: np.ndarray,
                        seg_of_offset: np.ndarray) -> np.ndarray:
    """(n,) clock segment current when each sample was written: that of the last offset before it (the first before any)."""
    if offsets_before is not None and offsets_before.size == n:
        last = np.clip(np.asarray(offsets_before, dtype=np.int64) - 1, 0, seg_of_offset.size - 1)
        return seg_of_offset[last]
    # no chunk order (bytes not scanned): the segment whose collection times are nearest each stamp, as pyxdf does
    nearest = np.abs(stamps[:, None] - times[None, :]).argmin(axis=1) if n and times.size else np.zeros(n, dtype=np.int64)
    return seg_of_offset[nearest]


def _distance(t: float, lo: float, hi: float) -> float:
    """How far ``t`` lies outside [lo, hi] (0 inside)."""
    return max(lo - t, 0.0, t - hi)


def _nearest_segment(t: float, cands: list[int], ranges: list[tuple[float, float]]) -> tuple[int, float]:
    """(segment, distance s) of the candidate clock segment whose collection times lie nearest sender time ``t``."""
    d = [_distance(t, *ranges[c]) for c in cands]
    i = int(np.argmin(d))
    return cands[i], d[i]


def synchronize(stamps: np.ndarray, clock_times, clock_values, created_at: float = 0.0,
                offsets_before: np.ndarray | None = None, span: tuple[float, float] | None = None
                ) -> tuple[np.ndarray, list[Piece]]:
    """Recorder-clock times (n,) of one stream's samples and the pieces they were mapped in.

    stamps : (n,) float64 — sample stamps as written, file order
    clock_times, clock_values : the stream's ClockOffset chunks (sender-clock collection time, offset), s
    created_at : the stream header's ``created_at`` (sender clock at outlet creation; 0 = unknown)
    offsets_before : (n,) int — ClockOffset chunks of this stream written before each sample (``ScanResult.chunks``)
    span : (first, last) recorder time of the other streams, s — where a stream without offsets must land
    """
    stamps = np.asarray(stamps, dtype=np.float64).reshape(-1)
    n = stamps.size
    tc = np.asarray(clock_times, dtype=np.float64).reshape(-1)
    val = np.asarray(clock_values, dtype=np.float64).reshape(-1)
    if n == 0:
        return stamps.copy(), []
    segs = clock_segments(tc, val)
    fits = [fit_offset(tc[g], val[g]) for g in segs]
    ranges = [(float(tc[g].min()) - SPAN_MARGIN_S, float(tc[g].max()) + SPAN_MARGIN_S) for g in segs]
    if not segs:
        segs_written = np.full(n, -1)
        ranges = [(span[0] - SPAN_MARGIN_S, span[1] + SPAN_MARGIN_S) if span is not None else (-math.inf, math.inf)]
        fits = [(0.0, 0.0)]
    else:
        seg_of_offset = np.concatenate([np.full(g.stop - g.start, k) for k, g in enumerate(segs)])
        segs_written = _segment_of_samples(n, offsets_before, stamps, tc, seg_of_offset)
    # pieces: a restart of the sender's clock (stamps back), or a change of the clock segment current in the file
    restart = np.diff(stamps) < -BACKWARD_STAMP_S
    cut = np.flatnonzero(restart | (np.diff(segs_written) != 0)) + 1
    bounds = [0, *cut.tolist(), n]
    chosen: list[tuple[int, int, int, str, float, str]] = []   # (start, stop, segment, stamping, origin, source)
    relative_sender = origin_lost = False   # origin_lost: a relative sender restarted (its new created_at is not in the file)
    for k, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
        s = stamps[a:b]
        mid = float(np.median(s))
        # the offsets written just before, during and just after the piece may be its segment: the first samples
        # after a reboot are written before the first offset measured on the new clock
        lo = max(int(segs_written[a]), 0)
        hi = min(max(int(segs_written[b - 1]), 0) + 1, len(ranges) - 1)
        cands = list(range(lo, max(hi, lo) + 1))
        restarted = a > 0 and bool(restart[a - 1])

        seg_lsl, d_lsl = _nearest_segment(mid, cands, ranges)
        on_clock = d_lsl == 0.0
        seg_rel, d_rel = _nearest_segment(mid + created_at, cands, ranges) if created_at > 0 else (seg_lsl, math.inf)
        from_header = d_rel == 0.0
        # relative: the first stamp far below created_at (a sample cannot predate its outlet on one clock), unless only
        # the raw stamps fall where the offsets were measured; or, with a small created_at, only stamp + created_at does
        header_says = created_at > 0 and float(s[0]) < created_at - RELATIVE_MARGIN_S
        if k == 0 and ((header_says and (from_header or not on_clock)) or (from_header and not on_clock)):
            relative_sender = True
            chosen.append((a, b, seg_rel, "relative", float(created_at), "header + clock offsets" if segs else "header"))
        elif relative_sender and not restarted and not origin_lost:
            chosen.append((a, b, seg_rel, "relative", float(created_at), "header + clock offsets" if segs else "header"))
        elif relative_sender or not on_clock:
            origin_lost = origin_lost or relative_sender
            # a relative sender after a restart (its new created_at is not in the file), or stamps that fit nowhere
            chosen.append((a, b, seg_lsl, "unknown", math.nan, "none"))
        else:
            chosen.append((a, b, seg_lsl, "lsl", 0.0, "clock offsets" if segs else "none"))
    # join neighbours mapped alike (split only by the file's segment bookkeeping, not by a restart)
    merged: list[list] = []
    for item in chosen:
        unknown = item[3] == "unknown" and merged and merged[-1][3] == "unknown"
        same = merged and (unknown or (merged[-1][2:4] == list(item[2:4]) and merged[-1][4] == item[4]))
        if same and not restart[item[0] - 1]:
            merged[-1][1] = item[1]
        else:
            merged.append(list(item))
    out = stamps.copy()
    pieces: list[Piece] = []
    after = -math.inf
    for a, b, seg, stamping, origin, source in merged:
        icpt, slope = fits[seg] if segs else (0.0, 0.0)
        t_sender = stamps[a:b] + (0.0 if math.isnan(origin) else origin)
        # t_recorder = t_sender + a + b · t_sender   (the offset line, evaluated at the sender-clock time)
        t = t_sender + icpt + slope * t_sender
        out[a:b] = t
        pieces.append(Piece(a, b, stamping, origin, icpt + slope * float(np.mean(t_sender)), slope * 1e6,
                            seg if segs else -1, source, after))
        if stamping != "unknown":
            after = float(t.max())
    return out, pieces


def offsets_before_samples(chunks, stream_id: int) -> np.ndarray:
    """(n,) for each sample of ``stream_id`` in file order: how many of its ClockOffset chunks precede it.

    chunks : ``ScanResult.chunks`` — (tag, stream id, sample count) of every good chunk in file order
    """
    from tracking.io.xdf_chunks import TAG_CLOCK_OFFSET, TAG_SAMPLES

    seen = 0
    parts = []
    for tag, sid, count in chunks:
        if sid != stream_id:
            continue
        if tag == TAG_CLOCK_OFFSET:
            seen += 1
        elif tag == TAG_SAMPLES and count:
            parts.append(np.full(count, seen, dtype=np.int64))
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)
