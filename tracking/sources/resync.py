"""Offline time offsets between the sensor tracks of a recording, by cross-correlating joint speeds.

A sensor whose timestamps were not on its LSL clock (the LSL-KinectV2 client
stamps relative to its broadcast start; a node with a wrong clock) cannot be
fused as recorded.  Joint speeds do not depend on where a sensor stands — a
rigid change of frame keeps them — so no calibration is needed: for each track
the summed speed of the joints it sees is resampled on a uniform grid,
low-pass filtered and normalised, and its lag against a reference track is the
peak of their cross-correlation, refined to a fraction of a sample by a
parabola (Pose2Sim synchronises video cameras the same way).  Each track is
searched on its own time axis, so any clock gap (hundreds of seconds) is found.

``estimate_offsets`` returns, per track key, the seconds to add to that track's
times; ``apply_offsets`` applies the ones that matter and says which.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tracking.io.track import MocapRecording, MocapTrack
from tracking.skeleton import JOINT_NAMES, LEFT_JOINTS, MIRROR

LEFT = np.array(LEFT_JOINTS)
RIGHT = MIRROR[LEFT]
MIDLINE = np.array([j for j in range(len(JOINT_NAMES)) if MIRROR[j] == j])

#: Uniform rate of the speed signals, Hz.
SYNC_RATE = 100.0
#: Low-pass cut-off applied to the speed signals, Hz (human movement lives below it).
CUTOFF_HZ = 6.0
#: A correlation peak below this is too weak to trust: the offset is reported as NaN.
MIN_CORRELATION = 0.3
#: Tracks closer than this to the reference are left alone by ``apply_offsets``, seconds.
MIN_APPLIED_OFFSET = 0.05
#: Longer stretches without the body are left out of the correlation, seconds.
MAX_GAP = 0.15
#: Median-filter window and jump size that mark a single-frame outlier, seconds and metres.
DESPIKE_S = 0.2
DESPIKE_M = 0.12
#: Bodies farther than this from the usual body position are someone else, metres.
MAX_WANDER = 1.0
ROOT_JOINT = 0
#: The tracks must overlap by at least this fraction of the shorter one at the chosen lag.
MIN_OVERLAP = 0.5


@dataclass(frozen=True)
class OffsetEstimate:
    """offset : seconds to add to the track's times; correlation : normalised peak (0–1); reference : track key."""

    offset: float
    correlation: float
    reference: str


def _features(pos: np.ndarray) -> np.ndarray:
    """(N, 25, 3) joints → (N, F, 3) points whose motion ignores left/right swaps (mirror effect, thesis §2.3.1).

    Midline joints, the midpoint of each left/right pair, and each pair's separation as a length on x
    (so a swap, which flips the separation vector, leaves every feature unchanged).
    """
    mid = pos[:, MIDLINE]
    centre = 0.5 * (pos[:, LEFT] + pos[:, RIGHT])
    spread = np.linalg.norm(pos[:, LEFT] - pos[:, RIGHT], axis=-1, keepdims=True)
    spread = np.concatenate([spread, np.zeros_like(spread), np.zeros_like(spread)], axis=-1)
    return np.concatenate([mid, centre, spread], axis=1)


def speed_signal(track: MocapTrack, rate: float = SYNC_RATE) -> tuple[float, np.ndarray]:
    """(t0, (M,) float) — normalised mirror-invariant speed of a track on a uniform grid t0 + k / rate (own clock).

    Feature positions are resampled on the grid (linear interpolation over the samples where they were
    seen) and low-pass filtered *before* differentiating: depth noise differentiated at 30 Hz would
    otherwise swamp the motion.
    """
    times = track.times
    if len(track) < 4:
        return float(times[0]) if len(track) else 0.0, np.zeros(0)
    valid = np.isfinite(track.positions).all(axis=-1) & (track.states > 0)  # (N, B, 25)
    # follow the patient: the body nearest to where bodies usually are (a person crossing the lab is not)
    root = np.where(valid[..., ROOT_JOINT, None], track.positions[:, :, ROOT_JOINT], np.nan)  # (N, B, 3)
    if not np.isfinite(root).any():
        return float(times[0]), np.zeros(0)
    home = np.nanmedian(root.reshape(-1, 3), axis=0)
    dist = np.linalg.norm(root - home, axis=-1)
    slot = np.argmin(np.where(np.isfinite(dist), dist, np.inf), axis=1)
    idx = np.arange(len(track))
    seen = (dist[idx, slot] < MAX_WANDER)[:, None] & valid[idx, slot]
    pos = np.where(seen[..., None], track.positions[idx, slot], np.nan)
    feats = _features(pos).reshape(len(track), -1)  # (N, 3F), NaN where not seen
    grid = np.arange(times[0], times[-1], 1.0 / rate)
    if grid.size < 8:
        return float(times[0]), np.zeros(0)
    present = seen.any(axis=1)
    if present.sum() < 4:  # the body never stays near its usual place (a stream of a moving marker, a passer-by only)
        return float(times[0]), np.zeros(0)
    # grid points farther than MAX_GAP from any sample with the body are gaps (dropouts, body lost)
    near = np.searchsorted(times[present], grid)
    before = times[present][np.clip(near - 1, 0, None)]
    after = times[present][np.clip(near, None, present.sum() - 1)]
    in_gap = np.minimum(np.abs(grid - before), np.abs(after - grid)) > MAX_GAP
    from scipy.ndimage import median_filter   # (imported here: ~1 s of start-up for every XDF read otherwise)
    from scipy.signal import butter, sosfiltfilt

    sos = butter(2, min(CUTOFF_HZ, 0.45 * rate), fs=rate, output="sos")
    width = max(3, int(DESPIKE_S * rate) | 1)
    columns = []
    for col in feats.T:
        ok = np.isfinite(col)
        if ok.sum() < 0.5 * len(col):
            continue
        x = np.interp(grid, times[ok], col[ok])
        med = median_filter(x, size=width, mode="nearest")
        x = np.where(np.abs(x - med) > DESPIKE_M, med, x)  # single-frame gross outliers
        columns.append(sosfiltfilt(sos, x) if x.size > 15 else x)
    if not columns:
        return float(grid[0]), np.zeros(0)
    smooth = np.stack(columns, axis=1)
    # s(t) = Σ_f |d x_f / dt| over the smoothed features (summed feature speed)
    speed = np.abs(np.gradient(smooth, 1.0 / rate, axis=0)).sum(axis=1)
    keep = ~in_gap
    if keep.sum() < 8:
        return float(grid[0]), np.zeros(0)
    sig = np.where(keep, speed - speed[keep].mean(), 0.0)
    std = sig[keep].std()
    return float(grid[0]), sig / std if std > 0 else sig


def lag_scores(ref: np.ndarray, other: np.ndarray, rate: float, max_lag: float | None = None, min_overlap: float = MIN_OVERLAP,
               center: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lags (L,) samples, score (L,), correlation (L,)) of every lag between two signals (see ``lag_between``).

    score is −inf where a lag is not usable (too little overlap, outside ± max_lag of center, no energy).
    """
    if len(ref) < 4 or len(other) < 4:  # (also an empty signal, which has no channel count to reshape by)
        return np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0)
    ref = np.asarray(ref, dtype=np.float64).reshape(len(ref), -1)
    other = np.asarray(other, dtype=np.float64).reshape(len(other), -1)
    m, n = ref.shape[0], other.shape[0]
    from scipy.signal import correlate

    # Σ_c (ref_c ⋆ other_c): one cross-correlation per channel, summed
    xc = sum(correlate(ref[:, c], other[:, c], mode="full", method="fft") for c in range(ref.shape[1]))
    lags = np.arange(-n + 1, m)
    lo, hi = np.maximum(0, lags), np.minimum(m, lags + n)  # overlap in ref indices
    c_ref = np.concatenate(([0.0], np.cumsum((ref**2).sum(axis=1))))
    c_oth = np.concatenate(([0.0], np.cumsum((other**2).sum(axis=1))))
    e_ref = c_ref[hi] - c_ref[lo]
    e_oth = c_oth[hi - lags] - c_oth[lo - lags]
    overlap = hi - lo
    usable = (overlap >= max(20, min_overlap * min(m, n))) & (e_ref > 0) & (e_oth > 0)
    if max_lag is not None:
        usable &= np.abs(lags - center * rate) <= max_lag * rate
    with np.errstate(invalid="ignore", divide="ignore"):
        # ρ(L) = Σ a_{k+L} b_k / sqrt(Σ a² Σ b²) over the overlap, weighted by overlap / shorter length
        corr = xc / np.sqrt(e_ref * e_oth)
        score = np.where(usable, corr * np.sqrt(overlap / min(m, n)), -np.inf)
    return lags, score, corr


def refine_peak(score: np.ndarray, k: int) -> float:
    """Sub-sample position of the peak at index k: the vertex of the parabola through it and its neighbours."""
    if 0 < k < score.size - 1 and np.isfinite(score[k - 1]) and np.isfinite(score[k + 1]):
        a, b, c = score[k - 1], score[k], score[k + 1]
        denom = a - 2 * b + c
        # vertex at k + (a − c) / (2 (a − 2b + c))
        return float(0.5 * (a - c) / denom) if denom < 0 else 0.0
    return 0.0


def lag_between(ref: np.ndarray, other: np.ndarray, rate: float, max_lag: float | None = None,
                min_overlap: float = MIN_OVERLAP, center: float = 0.0) -> tuple[float, float]:
    """(lag s, peak correlation) such that other[k] lines up with ref[k + lag·rate] (grids starting at 0).

    ref, other : (M,) and (N,) signals, or (M, C) and (N, C) with C channels whose correlations are summed
    max_lag : search only lags within ± this of ``center``, seconds (None: every lag)
    The score at each lag is the Pearson-style normalised correlation over the overlapping part only,
    weighted by the overlap fraction so a short chance match cannot beat the true alignment of a whole take.
    """
    lags, score, corr = lag_scores(ref, other, rate, max_lag, min_overlap, center)
    if not np.isfinite(score).any():
        return float("nan"), 0.0
    k = int(np.argmax(score))
    return float((lags[k] + refine_peak(score, k)) / rate), float(corr[k])


def _reference(tracks: list[MocapTrack]) -> int:
    """The track whose time span overlaps most others (ties: most samples) — the best-clocked one."""
    spans = [(t.times[0], t.times[-1]) if len(t) else (np.nan, np.nan) for t in tracks]

    def overlaps(i: int) -> int:
        a0, a1 = spans[i]
        return sum(1 for j, (b0, b1) in enumerate(spans) if j != i and min(a1, b1) > max(a0, b0))

    return max(range(len(tracks)), key=lambda i: (overlaps(i), len(tracks[i])))


def estimate_offset_details(recording: MocapRecording, rate: float = SYNC_RATE, max_lag: float | None = None,
                            reference: str | None = None) -> dict[str, OffsetEstimate]:
    """Per track key: the offset to add to its times so its motion lines up with the reference track."""
    tracks = [t for t in recording.tracks if len(t) >= 4]
    if not tracks:
        return {}
    ref_i = next((i for i, t in enumerate(tracks) if reference in (t.key, t.name, t.sensor)), None) if reference else None
    ref_i = _reference(tracks) if ref_i is None else ref_i
    ref = tracks[ref_i]
    ref_t0, ref_sig = speed_signal(ref, rate)
    out = {ref.key: OffsetEstimate(0.0, 1.0, ref.key)}
    for i, track in enumerate(tracks):
        if i == ref_i:
            continue
        t0, sig = speed_signal(track, rate)
        lag, corr = lag_between(ref_sig, sig, rate, max_lag)
        # other's grid start t0 lines up with reference time ref_t0 + lag  →  offset = ref_t0 + lag − t0
        offset = ref_t0 + lag - t0 if corr >= MIN_CORRELATION else float("nan")
        out[track.key] = OffsetEstimate(float(offset), corr, ref.key)
    if reference is None:
        out = _majority_clock(out)
    return out


def _majority_clock(estimates: dict[str, OffsetEstimate]) -> dict[str, OffsetEstimate]:
    """Re-express offsets relative to the largest group of tracks that already agree (the shared LSL clock)."""
    keys = [k for k, e in estimates.items() if np.isfinite(e.offset)]
    offs = np.array([estimates[k].offset for k in keys])
    groups = [np.abs(offs - o) < MIN_APPLIED_OFFSET for o in offs]
    best = max(range(len(keys)), key=lambda i: (int(groups[i].sum()), -abs(offs[i])))
    shift = float(np.median(offs[groups[best]]))
    ref = keys[best]
    return {k: OffsetEstimate(e.offset - shift if np.isfinite(e.offset) else e.offset, e.correlation, ref) for k, e in estimates.items()}


def estimate_offsets(recording: MocapRecording, rate: float = SYNC_RATE, max_lag: float | None = None) -> dict[str, float]:
    """Per track key: seconds to add to its times (0 for the reference; NaN when the motion does not correlate)."""
    return {k: e.offset for k, e in estimate_offset_details(recording, rate, max_lag).items()}


def apply_offsets(recording: MocapRecording, offsets: dict[str, float], min_offset: float = MIN_APPLIED_OFFSET
                  ) -> tuple[MocapRecording, dict[str, float]]:
    """A copy with every track whose finite offset exceeds ``min_offset`` re-timed; returns it and the offsets applied."""
    applied: dict[str, float] = {}
    tracks = []
    for t in recording.tracks:
        off = offsets.get(t.key, float("nan"))
        if np.isfinite(off) and abs(off) >= min_offset:
            tracks.append(t.with_times(t.times + off))
            applied[t.key] = float(off)
        else:
            tracks.append(t)
    return replace(recording, tracks=tracks), applied


# --------------------------------------------------------------------------- placing a read recording

#: Relative-stamp streams placed by their header are refined by correlation only within ± this, seconds: less than
#: half the shortest gait or repetition period, so a periodic motion cannot pull a stream onto the wrong cycle.
REFINE_WINDOW_S = 0.25
#: A refinement smaller than this is not applied, seconds.  On client streams whose header placement is right (to the
#: 2-10 ms of outlet creation) the correlation still finds offsets — the median of a stream's lags against the other
#: streams: median 13 ms, 95th percentile 52 ms, at most 95 ms over 146 streams (walking, lifting, deep squat and
#: marching, fitting seeds 1-10, the thesis layout; each sensor sees other occlusions, mirrorings and joint biases;
#: no frame-handler delay).  With the PCs' 30-60 ms handler delays, walks reached 167-243 ms (MAX_REFINE_SPREAD_S).
#: So the correlation can only catch a header placement that is off by more than that, never sharpen a good one.
MIN_REFINEMENT_S = 0.15
#: The correlation must peak at least this high against one of the other streams for a refinement to be applied.
MIN_REFINE_CORRELATION = 0.5
#: A refinement is applied only when the stream's lags against at least two other streams (each peaking above
#: MIN_CORRELATION) agree within this, seconds.
#: On walks each sensor's summed joint speed is its own mix of the two legs (the nearer leg is seen, the farther one
#: occluded or inferred), so the pairwise lags of correctly placed streams scatter by a step's fraction: 31-227 ms
#: (median 105) between the three lags of a walking stream, against 6-50 ms on lifting, deep squats and marching,
#: where a stream whose header is 0.2 s off shows 6-50 ms too (fitting seeds 1, 2, 4-9, 14 s takes, the benchmark's
#: lab and handler delays).  Without this check 4 of 32 correct walking streams were moved by 167-243 ms.
MAX_REFINE_SPREAD_S = 0.06


@dataclass(frozen=True)
class Placement:
    """How one skeleton stream was put on the recorder clock (what ``fuse`` prints per stream).

    key : the track's key (sensor or stream name);  source : "clock offsets", "header + clock offsets",
        "header", "correlation (whole take)", "as recorded" — plus " + correlation" when refined
    offset : seconds added to the stamps as written (header origin + clock offset + refinement), first piece
    refinement : the correlation's share of ``offset``, s (0 when not applied);  correlation : its peak (NaN: not tried)
    pieces : pieces the stream was recorded in (a restarted sender makes several);  dropped : pieces left out
    note : one sentence when something needs the user's attention, else ""
    found : the offset the correlation found for the first piece, applied or not, s (NaN: not searched)
    """

    key: str
    source: str
    offset: float
    refinement: float = 0.0
    correlation: float = float("nan")
    pieces: int = 1
    dropped: int = 0
    note: str = ""
    found: float = float("nan")

    def describe(self) -> str:
        """One line: the stream, the offset used and where it comes from."""
        text = f"{self.key}: {self.offset:+.3f} s from {self.source}"
        if self.refinement:
            text += f" (refined {self.refinement * 1e3:+.0f} ms, r {self.correlation:.2f})"
        if self.pieces > 1:
            text += f"; recorded in {self.pieces} pieces (sender restarted), each placed on its own"
        if self.dropped:
            text += f", {self.dropped} left out"
        return text + (f"; {self.note}" if self.note else "")


def _timing(track: MocapTrack) -> dict:
    return track.info.get("timing") or {}


def _stream_of(track: MocapTrack) -> tuple:
    return (track.info.get("stream_id"), track.name, track.source_id, track.hostname)


def _raw_shift(track: MocapTrack) -> float:
    """Seconds the reader added to the stamps of this piece (header origin + clock offset)."""
    t = _timing(track)
    origin = t.get("origin", 0.0)
    return (0.0 if not np.isfinite(origin) else origin) + float(t.get("clock_offset", 0.0))


def _join(pieces: list[MocapTrack]) -> MocapTrack:
    """One track from a stream's placed pieces (time order; a gap stays a gap)."""
    if len(pieces) == 1:
        return pieces[0]
    order = np.argsort(np.concatenate([p.times for p in pieces]), kind="stable")
    cat = {f: np.concatenate([getattr(p, f) for p in pieces])[order] for f in ("times", "positions", "states", "body_ids")}
    sender = None
    if all(p.sender_ms is not None for p in pieces):
        sender = np.concatenate([p.sender_ms for p in pieces])[order]
    info = dict(pieces[0].info, pieces=[_timing(p) for p in pieces])
    return replace(pieces[0], times=cat["times"], positions=cat["positions"], states=cat["states"], body_ids=cat["body_ids"],
                   sender_ms=sender, info=info)


@dataclass(frozen=True)
class _Placed:
    """One piece after ``place_recording``: the re-timed track (None: left out), seconds added, correlation, note."""

    track: MocapTrack | None
    shift: float = 0.0
    correlation: float = float("nan")
    note: str = ""
    found: float = float("nan")   # the lag the correlation found, applied or not


def _refine(t: MocapTrack, signals: dict[int, tuple[float, np.ndarray]], peers: list[MocapTrack], rate: float,
            window: float) -> _Placed:
    """A header-placed piece, refined by the median of its lags against ``peers`` within ± window (when beyond
    MIN_REFINEMENT_S and at least two of those lags agree within MAX_REFINE_SPREAD_S): each pair's correlation
    scatters by tens of ms, their median less."""
    t0, sig = signals[id(t)]
    lags, corrs = [], []
    for p in peers:
        r0, rsig = signals[id(p)]
        # the residual offset within ± window of the header's placement (lags centred where the grids already line up)
        lag, corr = lag_between(rsig, sig, rate, max_lag=window, min_overlap=0.3, center=t0 - r0)
        if np.isfinite(lag) and corr >= MIN_CORRELATION:
            lags.append(r0 + lag - t0)
            corrs.append(corr)
    if not lags or max(corrs) < MIN_REFINE_CORRELATION:
        return _Placed(t, 0.0, float(max(corrs, default=float("nan"))), "")
    lag, corr = float(np.median(lags)), float(np.median(corrs))
    if abs(lag) > window - 1.5 / rate:
        return _Placed(t, 0.0, corr, "the correlation peaks at the window's edge: the header's placement is kept", lag)
    spread = max(lags) - min(lags)
    if abs(lag) >= MIN_REFINEMENT_S and (len(lags) < 2 or spread > MAX_REFINE_SPREAD_S):
        why = (f"its lags against the other streams disagree ({spread * 1e3:.0f} ms apart)" if len(lags) >= 2
               else "only one other stream to compare with")
        return _Placed(t, 0.0, corr, f"the correlation found {lag * 1e3:+.0f} ms but {why}: the header's placement is kept", lag)
    if abs(lag) >= MIN_REFINEMENT_S:
        return _Placed(t.with_times(t.times + lag), lag, corr, "", lag)
    return _Placed(t, 0.0, corr, "", lag)


def _place_unplaced(t: MocapTrack, ref_sig: tuple[float, np.ndarray], rate: float, window: float) -> _Placed:
    """A piece the reader could not place, by the correlation over the whole take (after its stream's previous piece)."""
    t0, sig = speed_signal(t, rate)
    r0, rsig = ref_sig
    lag, corr = lag_between(rsig, sig, rate)
    offset = r0 + lag - t0 if corr >= MIN_CORRELATION else float("nan")
    if np.isfinite(offset) and t.times[0] + offset >= float(_timing(t).get("after", -np.inf)) - window:
        return _Placed(t.with_times(t.times + offset), float(offset), corr,
                       "a piece it could not place was placed by correlating joint speeds over the whole take "
                       "(a periodic motion may alias)", float(offset))
    return _Placed(None, 0.0, corr, "could not be placed (its motion does not correlate with the other sensors')")


def place_recording(recording: MocapRecording, correlate: bool = True, rate: float = SYNC_RATE,
                    window: float = REFINE_WINDOW_S) -> tuple[MocapRecording, list[Placement]]:
    """Refine and join the pieces ``tracking.io.xdf`` placed; returns the recording (one track per stream) and a report.

    - tracks on their LSL clock (clock offsets) stay as they are: they are the reference;
    - tracks placed by their header (relative stamps + ``created_at``) are refined by the joint-speed correlation
      within ± ``window`` s of that placement, when it finds more than ``MIN_REFINEMENT_S``;
    - pieces the reader could not place (a relative sender after a restart, stamps off every clock) are placed by the
      correlation over the whole take (after the previous piece of their stream), or left out when it is too weak;
    - the pieces of each stream are joined into one track (``info["pieces"]`` keeps their timing).
    ``correlate=False`` skips every correlation (unplaced pieces are then left out).
    """
    tracks = list(recording.tracks)
    if not tracks:
        return recording, []
    usable = [t for t in tracks if len(t) >= 4]
    stamping = {id(t): _timing(t).get("stamping", "lsl") for t in tracks}
    anchors = [t for t in usable if stamping[id(t)] == "lsl"]
    headed = [t for t in usable if stamping[id(t)] == "relative"]
    # the reference of unplaced pieces: a stream on its LSL clock, else one placed by its header, else the best overlap
    refs = anchors or headed or usable
    ref = refs[_reference(refs)] if refs else None
    # (only header-placed tracks are refined against them: a recording of LSL-clock streams computes none)
    signals = {id(t): speed_signal(t, rate) for t in anchors + headed} if correlate and headed else {}
    placed: dict[int, _Placed] = {}
    for t in tracks:
        if stamping[id(t)] == "relative" and correlate and len(t) >= 4:
            # against the streams on their LSL clock, else against the other header-placed streams
            peers = anchors or [p for p in headed if _stream_of(p) != _stream_of(t)]
            placed[id(t)] = _refine(t, signals, peers, rate, window)
        elif stamping[id(t)] != "unknown":
            placed[id(t)] = _Placed(t)
        elif correlate and t is ref:
            placed[id(t)] = _Placed(t, note="the others were correlated against it")
        elif correlate and ref is not None and len(t) >= 4:
            placed[id(t)] = _place_unplaced(t, speed_signal(ref, rate), rate, window)
        else:
            placed[id(t)] = _Placed(None, note="could not be placed (no correlation was run)")
    groups: dict[tuple, list[MocapTrack]] = {}
    for t in tracks:
        groups.setdefault(_stream_of(t), []).append(t)
    out_tracks, report = [], []
    for members in groups.values():
        first, got = members[0], placed[id(members[0])]
        timing = _timing(first)
        kept = [placed[id(t)].track for t in members if placed[id(t)].track is not None]
        source = timing.get("source", "as recorded") if timing.get("placed", True) else "correlation (whole take)"
        source = "as recorded" if source == "none" else source
        relative = timing.get("stamping") == "relative"
        if got.shift and relative:
            source += " + correlation"
        notes = [placed[id(t)].note for t in members if placed[id(t)].note]
        if relative and np.isfinite(got.found) and not got.shift and not got.note:
            notes.insert(0, f"the correlation found {got.found * 1e3:+.0f} ms, within its own scatter: not applied")
        report.append(Placement(first.key, source, _raw_shift(first) + got.shift, got.shift if relative else 0.0,
                                got.correlation, len(members), len(members) - len(kept), "; ".join(dict.fromkeys(notes)),
                                got.found))
        if kept:
            joined = _join(kept)
            out_tracks.append(replace(joined, info=dict(joined.info, placement=report[-1])))
    problems = tuple(recording.problems) + tuple(f"{p.key}: {p.note}" for p in report if p.dropped)
    return replace(recording, tracks=out_tracks, problems=problems), report
