"""Live drift monitor: notice, from the patient's own skeleton, that a sensor has moved since its calibration.

Each sensor's world-frame joints are compared with the consensus of the *other*
sensors (``calibration.skeleton.leave_one_out_consensus``) over a sliding window:
the robust rigid transform mapping the one onto the other (``robust_rigid``) is
that sensor's disagreement.  Part of it is always there (each sensor sees the
body's front surface from its own side, and its own latency); what a bump
changes is its *pose*, so the monitor compares each window with a baseline
learnt over the first ``baseline_s`` seconds of good data (or given, from an
earlier session with a known-good calibration) and raises an alarm when the
change is larger than the thresholds *and* than ``sigmas`` times its own
uncertainty, for ``sustain_s`` seconds in a row.

The change is reported where it matters: ``shift`` is how far the move displaces
the sensor's view of the subject (the RMS displacement of the window's joints
under the change, metres — a 2° turn of a sensor 3 m away moves the subject it
sees by 10 cm, a roll about its line of sight twists the body it sees) and
``turn`` the rotation, degrees, for the operator.  The uncertainty of each
window's estimate comes from the spread of its per-block estimates (blocks of
``block_s`` seconds, or in a fast window runs of instants holding equal numbers
of joints; skeleton errors are correlated within a frame and across
neighbouring frames, so blocks, not frames, are the independent samples) and
from how far the sensor's disagreement wandered over its baseline while
nothing moved (the RMS shift of the baseline's windows), added in quadrature.
Given the sensors' positions, the monitor first fits their view bias (the
pull toward each sensor along its line of sight, ``tracking.fusion.viewbias``)
on its first ``baseline_s`` seconds and removes it from every instant, those
seconds included: a walk seen near and far, from the front and the side,
otherwise disagrees with a baseline of standing still by that pull alone.

Detectors, documented defaults (``DriftSettings``; chosen on the tuning set of
``benchmarks/skeleton_calibration.py`` only): over an 8 s window, shift > 2 cm
and beyond 3 σ, sustained for 3 s; over a 2 s window, shift > 3 cm beyond 3 σ
for 1 s (a clear knock, named before the 8 s window has left it behind).  The
sensor with the clearest change is left out of the consensus the others are
judged against (explain-away), and so is an alarmed one.
An alarmed sensor's qualities are scaled by ``down_weight`` (the fusion trusts it
less) until it is re-calibrated (``recalibrated``) or the operator dismisses the
alarm (``dismiss``, which also takes the present disagreement as the new baseline).

Inputs are grid-aligned instants: ``add(t, observations (K, 25, 3) world m,
quality (K, 25))`` — the fusion's per-step, mirror-corrected observations of the
subject, or the offline grid of ``tracking.fusion.skeletonobs``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from calibration.skeleton import MIN_QUALITY, leave_one_out_consensus, robust_rigid, weighted_kabsch
from tracking.errors import CalibrationError
from tracking.fusion.viewbias import ViewBias, fit_view_bias
from tracking.skeleton import JOINT_INDEX


@dataclass(frozen=True)
class DriftSettings:
    """The monitor's parameters (``[fusion]`` keys ``drift_*`` in rehabvr.toml).

    Two detectors share one baseline: a *slow* one over ``window_s`` for small moves (alarm when the shift exceeds
    ``shift_m`` and ``sigmas`` standard deviations for ``sustain_s``), and a *fast* one over ``fast_window_s`` for a
    clear knock (shift beyond ``fast_shift_m`` and ``sigmas`` σ for ``fast_sustain_s``).  The shift is the RMS
    displacement of the subject's joints in the sensor's view, so a turn shows through what it does to the body.
    """

    window_s: float = 8.0
    fast_window_s: float = 2.0
    #: How often the estimates are refreshed, s.
    update_s: float = 1.0
    #: Good data that makes the baseline, s (learnt at the start of a session when none is given).
    baseline_s: float = 20.0
    #: Slow detector's shift, m.  Its σ holds how far the disagreement wandered over the baseline, so a walk's wander
    #: needs no margin here: 3 cm missed 9 of 20 of the tuning set's 1.5 cm / 1° bumps, 2 cm 2 (labs 611, 612).  At
    #: 2 cm a knock whose turn and shift cancel where a still subject stands (1.7-2.0 cm in the sensor's view) was
    #: never named; 1.5 cm on the tuning labs 611-613: 0 false alarms in 60 min, 1.5 cm / 1° bumps 29 of 30 within
    #: 20 s (27 of 30 at 2 cm), no alarm on an unbumped sensor.
    shift_m: float = 0.015
    sustain_s: float = 3.0
    #: Fast detector's shift, m.  Its σ (the block spread and the baseline's fast-window wander) is what holds a still
    #: sensor back: on the tuning labs 611-613 a correctly calibrated sensor's fast window never stayed beyond 3 σ for
    #: 1 s.  At 4.5 cm, a knock moving the subject 3-4.5 cm in the sensor's view was left to the slow detector, whose 8 s
    #: window straddles the knock for seconds: 3 cm / 2° within 5 s in 28 of 30 tuning bumps (late ones at 6.2, 9.2 s),
    #: 30 of 30 at 3 cm with no false or wrong-sensor alarm (the benchmark's parts 1, 2); 2.5 cm raised one on an
    #: unbumped sensor in an offline replay of the detector.
    fast_shift_m: float = 0.03
    fast_sustain_s: float = 1.0
    #: Standard deviations of its own estimate a change must exceed.
    sigmas: float = 3.0
    #: Quality factor of an alarmed sensor until it is re-calibrated or the alarm dismissed.
    down_weight: float = 0.2
    #: Jackknife block, s.
    block_s: float = 1.0
    #: Fewest paired joint samples in a window for an estimate.
    min_samples: int = 150


@dataclass(frozen=True)
class DriftEstimate:
    """One sensor's disagreement over one window, relative to its baseline.

    time : end of the window (s);  shift : RMS displacement of the window's joints under the change, m (how far off the
    sensor now sees the subject), shift_sigma its 1σ;  turn : (3,) rotation vector of the change, degrees (world axes),
    turn_sigma the 1σ of its size;  samples : joints the shift was measured at;
    transform : (4, 4) the window's disagreement T_W_W' (not relative to the baseline; None while it is being learnt)
    """

    sensor: str
    time: float
    shift: float
    shift_sigma: float
    turn: np.ndarray
    turn_sigma: float
    samples: int
    transform: np.ndarray | None

    @property
    def shift_m(self) -> float:
        return float(self.shift)

    @property
    def turn_deg(self) -> float:
        return float(np.linalg.norm(self.turn))


@dataclass(frozen=True)
class DriftAlarm:
    """A sensor the monitor believes has moved: since when, by how much, and a sentence for the banner."""

    sensor: str
    since: float
    shift_m: float
    turn_deg: float

    @property
    def message(self) -> str:
        return (f"{self.sensor} seems to have moved (the subject appears {self.shift_m * 100:.1f} cm off in its view, turned "
                f"{self.turn_deg:.1f}°): re-calibrate it from the skeleton, or dismiss")


#: Fewest joint samples of a jackknife block of the monitor's windows.
MIN_BLOCK_SAMPLES = 30


def _window_fit(own: np.ndarray, cons: np.ndarray, weight: np.ndarray, times: np.ndarray, block_s: float, min_samples: int,
                by_count: bool = False):
    """(transform, points, block transforms) of one sensor's joints onto the consensus, or None when too few samples.

    points : (≤ 300, 3) a sample of the window's joints (world m) at which a change is measured
    by_count : the blocks are runs of whole instants holding about equal numbers of samples (as many as the window
        holds ``block_s`` blocks, each of ``MIN_BLOCK_SAMPLES`` or more), not fixed spans of time: a sensor whose
        joints pass in bursts (marching: a 0.5 s block of 100 samples, the next of none) still gets its estimate
    """
    ok = np.isfinite(own).all(axis=-1) & np.isfinite(cons).all(axis=-1) & (weight > 0)
    t_idx, j_idx = np.nonzero(ok)
    if len(t_idx) < min_samples:
        return None
    a, b, w = own[t_idx, j_idx], cons[t_idx, j_idx], weight[t_idx, j_idx]
    try:
        fit = robust_rigid(a, b, w, rounds=3)
    except CalibrationError:
        return None
    if by_count:
        n = min(max(int(round((times[-1] - times[0]) / block_s)), 1), len(t_idx) // MIN_BLOCK_SAMPLES)
        counts = np.bincount(t_idx, minlength=len(times))
        before = np.cumsum(counts) - counts
        # instant i goes to block ⌊(samples before i) · n / total⌋: an instant's joints stay in one block
        block = np.minimum(before * max(n, 1) // len(t_idx), max(n, 1) - 1)[t_idx]
    else:
        block = np.floor((times[t_idx] - times[t_idx].min()) / block_s).astype(np.int64)
    parts = []
    for k in np.unique(block):
        sel = block == k
        if sel.sum() >= MIN_BLOCK_SAMPLES:
            # each block refitted with the window's robust weights (one weighted Kabsch: blocks only measure spread)
            parts.append(weighted_kabsch(a[sel], b[sel], fit.weights[sel]))
    if len(parts) < 3:
        return None
    points = a[:: max(1, len(a) // 300)]
    return fit.pose, points, parts


def displacement(delta: np.ndarray, points: np.ndarray) -> float:
    """RMS distance the change ``delta`` (4, 4) moves ``points`` (N, 3): how far off the sensor now sees the subject, m."""
    moved = points @ delta[:3, :3].T + delta[:3, 3]
    return float(np.sqrt(np.mean(np.sum((moved - points) ** 2, axis=1))))


def relative_change(transform: np.ndarray, baseline: np.ndarray, points: np.ndarray, parts: list[np.ndarray],
                    null_shift: float = 0.0):
    """(shift m, shift σ m, turn (3,) deg, turn σ deg) of ``transform · baseline⁻¹``: what changed since the baseline.

    shift is the RMS displacement of the window's joints under the change; σ from the spread of the per-block changes
    (σ_mean = sd / √n) and ``null_shift``, the RMS shift of the baseline's own windows (how much the disagreement wandered
    while nothing moved), added in quadrature
    """
    inv = np.linalg.inv(baseline)
    delta = transform @ inv
    shift = displacement(delta, points)
    per_block = [part @ inv for part in parts]
    shifts = np.array([displacement(d, points) for d in per_block])
    turns = Rotation.from_matrix(np.array([d[:3, :3] for d in per_block])).as_rotvec(degrees=True)
    n = len(parts)
    # σ² = sd²(block shifts) / n + (RMS shift of the baseline's windows)²
    sigma = float(np.sqrt(np.var(shifts, ddof=1) / n + null_shift ** 2))
    return (shift, sigma, Rotation.from_matrix(delta[:3, :3]).as_rotvec(degrees=True),
            float(np.sqrt(np.sum(np.var(turns, axis=0, ddof=1)) / n)))


#: Fewest well-seen joints for a sensor to count as seeing the subject in an instant (view-bias learning).
MIN_VIEW_JOINTS = 10
#: Facing directions the baseline is kept for (bins of 360 / HEADING_BINS degrees), and the fewest windows of a bin.
HEADING_BINS = 4
MIN_HEADING_FITS = 3
_SL, _SR, _SB, _SS = (JOINT_INDEX[n] for n in ("ShoulderLeft", "ShoulderRight", "SpineBase", "SpineShoulder"))


def heading_bin(consensus: np.ndarray) -> int:
    """Which way the subject faced over a window (bin 0…HEADING_BINS−1 of the horizontal facing, −1 when unknown).

    consensus : (T, 25, 3) world m — facing = the horizontal normal of the shoulder line, circular mean over the window
    """
    across = consensus[:, _SL] - consensus[:, _SR]
    up = consensus[:, _SS] - consensus[:, _SB]
    facing = np.cross(up, across)[:, :2]
    facing = facing[np.isfinite(facing).all(axis=1)]
    if len(facing) == 0:
        return -1
    norm = np.linalg.norm(facing, axis=1, keepdims=True)
    mean = (facing / np.maximum(norm, 1e-9)).mean(axis=0)
    if np.linalg.norm(mean) < 0.5:   # turned around within the window: no one direction
        return -1
    angle = math.atan2(mean[1], mean[0]) % (2 * math.pi)
    return int(angle // (2 * math.pi / HEADING_BINS)) % HEADING_BINS


@dataclass
class _SensorDrift:
    baseline: np.ndarray | None = None
    baseline_fits: list = field(default_factory=list)      # (heading bin or -1, transform, points) while learning
    fast_fits: list = field(default_factory=list)          # the same of the fast windows while learning
    by_heading: dict = field(default_factory=dict)         # heading bin → baseline transform (the subject facing that way)
    null_slow: float = 0.0                                 # RMS shift of the baseline's slow windows from it, m
    null_fast: float = 0.0                                 # the same of its fast windows, m
    over_since: float = math.nan
    fast_since: float = math.nan
    alarm: DriftAlarm | None = None
    last: DriftEstimate | None = None


class DriftMonitor:
    """See the module docstring.  names : the K sensors, in the order of the observations' first axis."""

    def __init__(self, names: list[str] | tuple[str, ...], settings: DriftSettings = DriftSettings(),
                 baselines: dict[str, np.ndarray] | None = None, positions: np.ndarray | None = None) -> None:
        """positions : (K, 3) the sensors' optical centres, world m (their calibration's): with them, the view bias is
        fitted on the first ``baseline_s`` seconds and removed from every instant (``fit_baseline_view_bias``); None
        compares the joints as they come (a ``baselines`` given from elsewhere was learnt that way, so it keeps them so)"""
        self.names = tuple(names)
        self.settings = settings
        self._buffer: deque = deque()
        self._state = {n: _SensorDrift(baseline=None if baselines is None else baselines.get(n)) for n in self.names}
        self._next_update = -math.inf
        self.positions = None if positions is None else np.asarray(positions, dtype=np.float64).reshape(len(self.names), 3)
        #: the view bias removed from every instant (None: none, or not fitted yet)
        self.view_bias: ViewBias | None = None
        # the instants the view bias is fitted on, kept until it is (None: not fitting one)
        self._learning: list | None = [] if self.positions is not None and baselines is None else None

    # -- input ---------------------------------------------------------------------------------------
    def add(self, t: float, observations: np.ndarray, quality: np.ndarray) -> list[DriftAlarm]:
        """One instant of every sensor's subject joints (world m, NaN unseen) and qualities; returns alarms newly raised."""
        obs = np.asarray(observations, dtype=np.float64)
        q = np.asarray(quality, dtype=np.float64)
        if obs.shape != (len(self.names), 25, 3) or q.shape != (len(self.names), 25):
            raise ValueError(f"drift monitor of {len(self.names)} sensors got observations {obs.shape} and qualities {q.shape}")
        if self._learning is None:
            return self._ingest(float(t), obs, q)
        # the first baseline_s seconds in which two sensors see the subject are held back: the view bias is fitted on them,
        # then they are replayed with it removed, so the baselines are learnt from corrected joints too
        seen = ((q >= MIN_QUALITY) & np.isfinite(obs).all(axis=-1)).sum(axis=1) >= MIN_VIEW_JOINTS
        if self._learning or seen.sum() >= 2:
            self._learning.append((float(t), obs, q))
        if not self._learning or t - self._learning[0][0] < self.settings.baseline_s:
            return []
        held, self._learning = self._learning, None
        times = np.array([h[0] for h in held])
        self.view_bias = fit_baseline_view_bias(self.names, self.positions, (times, np.stack([h[1] for h in held], axis=1),
                                                                             np.stack([h[2] for h in held], axis=1)))
        return [alarm for h in held for alarm in self._ingest(*h)]

    def _ingest(self, t: float, obs: np.ndarray, q: np.ndarray) -> list[DriftAlarm]:
        if self.view_bias is not None:
            obs = remove_view_bias(self.view_bias, self.names, self.positions, obs[:, None], q[:, None])[:, 0]
        # each sensor's leave-one-out consensus of this instant, computed once (alarmed sensors left out of it)
        suspects = self._suspects()
        cons = np.full(obs.shape, np.nan)
        cw = np.zeros(q.shape)
        for k in range(len(self.names)):
            c, w = leave_one_out_consensus(obs[:, None], q[:, None], k, exclude=tuple(e for e in suspects if e != k))
            cons[k], cw[k] = c[0], w[0]
        self._buffer.append((float(t), obs, q, cons, cw, suspects))
        while self._buffer and self._buffer[0][0] < t - self.settings.window_s:
            self._buffer.popleft()
        if t < self._next_update:
            return []
        self._next_update = t + self.settings.update_s
        return self._update(float(t))

    def _suspects(self) -> tuple[int, ...]:
        return tuple(k for k, n in enumerate(self.names) if self._state[n].alarm is not None)

    # -- estimation ----------------------------------------------------------------------------------
    def _update(self, t: float) -> list[DriftAlarm]:
        s = self.settings
        if len(self._buffer) < 10:
            return []
        times = np.array([b[0] for b in self._buffer])
        obs = np.stack([b[1] for b in self._buffer], axis=1)        # (K, T, 25, 3)
        q = np.stack([b[2] for b in self._buffer], axis=1)          # (K, T, 25)
        cons = np.stack([b[3] for b in self._buffer], axis=1)       # (K, T, 25, 3): consensus of the others
        cw = np.stack([b[4] for b in self._buffer], axis=1)
        fast = times >= t - s.fast_window_s
        suspects = self._suspects()
        stale = any(b[5] != suspects for b in self._buffer)   # instants whose consensus still held an alarmed sensor

        def judged_without(k: int, excluded: tuple[int, ...], learn: bool):
            c, w = leave_one_out_consensus(obs, q, k, exclude=tuple(e for e in excluded if e != k))
            return self._estimates(k, times, obs[k], q[k], c, w, fast, learn=learn)

        changes = {k: (judged_without(k, suspects, True) if stale and k not in suspects
                       else self._estimates(k, times, obs[k], q[k], cons[k], cw[k], fast)) for k in range(len(self.names))}
        # explain away: when one sensor clearly changed, judge the others against a consensus without it, so one
        # bumped sensor does not make the others look moved
        def significance(k: int) -> float:
            slow_est, fast_est = changes[k]
            best = slow_est.shift_m / max(slow_est.shift_sigma, 1e-4)
            return max(best, fast_est.shift_m / max(fast_est.shift_sigma, 1e-4)) if fast_est is not None else best

        candidates = [k for k in changes if changes[k] is not None and k not in suspects and changes[k][0].transform is not None]
        worst = max(candidates, key=significance, default=None)
        explained = worst is not None and (self._over(changes[worst][0], s.shift_m)
                                           or (changes[worst][1] is not None and self._over(changes[worst][1], s.fast_shift_m)))
        if explained:
            for k in changes:
                if k != worst and k not in suspects:
                    changes[k] = judged_without(k, suspects + (worst,), False)
        # a sensor judged against fewer sensors than its baseline was learnt with (one of them alarmed, or over its
        # threshold now) is shown but raises no alarm: leaving one out of a consensus of three moves the other two's
        # agreement by 1.5-2.5 cm by itself, which a bump-free sensor then reads as its own move (held-out labs
        # 511-513: 2 alarms on unbumped sensors that way); a second bump waits for the first to be re-calibrated or
        # dismissed
        partial = set(suspects) | ({worst} if explained else set())
        raised = []
        for k, name in enumerate(self.names):
            got = changes[k]
            state = self._state[name]
            if got is None:
                state.over_since = state.fast_since = math.nan
                continue
            slow_est, fast_est = got
            if slow_est.transform is None:        # still learning the baseline
                continue
            state.last = slow_est
            slow = self._over(slow_est, s.shift_m)
            quick = fast_est is not None and self._over(fast_est, s.fast_shift_m)
            state.over_since = (state.over_since if math.isfinite(state.over_since) else t) if slow else math.nan
            state.fast_since = (state.fast_since if math.isfinite(state.fast_since) else t) if quick else math.nan
            if state.alarm is not None or (partial - {k}):
                continue
            fired = ((slow and t - state.over_since >= s.sustain_s and slow_est)
                     or (quick and t - state.fast_since >= s.fast_sustain_s and fast_est))
            if fired:
                since = state.over_since if slow and t - state.over_since >= s.sustain_s else state.fast_since
                state.alarm = DriftAlarm(name, since, fired.shift_m, fired.turn_deg)
                raised.append(state.alarm)
        return raised

    def _over(self, est: DriftEstimate, shift_m: float) -> bool:
        return bool(est.shift_m > shift_m and est.shift_m > self.settings.sigmas * est.shift_sigma)

    def _estimates(self, k: int, times: np.ndarray, own: np.ndarray, q: np.ndarray, cons: np.ndarray, cw: np.ndarray,
                   fast: np.ndarray, learn: bool = True) -> tuple[DriftEstimate, DriftEstimate | None] | None:
        """(slow, fast) estimates of sensor k against the consensus ``cons`` relative to its baseline; the slow one has
        transform None while the baseline is being learnt (``learn``: this window counts towards it)."""
        s = self.settings
        name = self.names[k]
        state = self._state[name]
        weight = np.where(q >= MIN_QUALITY, np.sqrt(q * cw), 0.0)
        got = _window_fit(own, cons, weight, times, s.block_s, s.min_samples)
        if got is None:
            return None
        transform, points, parts = got
        t = float(times[-1])
        heading = heading_bin(cons)
        got_fast = _window_fit(own[fast], cons[fast], weight[fast], times[fast], s.block_s / 2, s.min_samples // 3, by_count=True)
        f_heading = heading_bin(cons[fast])
        if state.baseline is None:
            # the baseline: the mean of the windows of the first baseline_s seconds this sensor was usable, and per
            # direction the subject faced (a sensor's view of the body's front surface differs from its view of the back)
            if learn:
                state.baseline_fits.append((heading, transform, points))
                if got_fast is not None:
                    state.fast_fits.append((f_heading, got_fast[0], got_fast[1]))
                if len(state.baseline_fits) * s.update_s >= max(s.baseline_s, 3 * s.update_s):
                    state.baseline = _mean_pose([f for _, f, _ in state.baseline_fits])
                    for b in {h for h, _, _ in state.baseline_fits if h >= 0}:
                        fits = [f for h, f, _ in state.baseline_fits if h == b]
                        if len(fits) >= MIN_HEADING_FITS:
                            state.by_heading[b] = _mean_pose(fits)
                    state.null_slow, state.null_fast = _null_shift(state, state.baseline_fits), _null_shift(state, state.fast_fits)
            return DriftEstimate(name, t, 0.0, 0.0, np.zeros(3), 0.0, len(points), None), None
        base = state.by_heading.get(heading, state.baseline)
        slow = DriftEstimate(name, t, *relative_change(transform, base, points, parts, state.null_slow), len(points), transform)
        if got_fast is None:
            return slow, None
        f_transform, f_points, f_parts = got_fast
        f_base = state.by_heading.get(f_heading, state.baseline)
        return slow, DriftEstimate(name, t, *relative_change(f_transform, f_base, f_points, f_parts, state.null_fast),
                                   len(f_points), f_transform)

    # -- what the app reads and does ------------------------------------------------------------------
    @property
    def alarms(self) -> list[DriftAlarm]:
        return [s.alarm for s in self._state.values() if s.alarm is not None]

    def estimate(self, sensor: str) -> DriftEstimate | None:
        return self._state[sensor].last

    def baseline(self, sensor: str) -> np.ndarray | None:
        """(4, 4) the sensor's baseline disagreement, or None while it is still being learnt."""
        return self._state[sensor].baseline

    def weight(self, sensor: str) -> float:
        """The factor the fusion applies to the sensor's qualities (``down_weight`` while alarmed, else 1)."""
        state = self._state.get(sensor)
        return self.settings.down_weight if state is not None and state.alarm is not None else 1.0

    def dismiss(self, sensor: str) -> None:
        """The operator says the sensor did not move: clear the alarm and take its present disagreement as the baseline."""
        state = self._state[sensor]
        if state.last is not None:
            state.baseline, state.by_heading = state.last.transform, {}
        state.alarm, state.over_since = None, math.nan

    def recalibrated(self, sensor: str) -> None:
        """The sensor's pose was corrected: its disagreement changes, so learn its baseline again."""
        state = self._state[sensor]
        state.alarm, state.over_since, state.fast_since = None, math.nan, math.nan
        state.baseline, state.baseline_fits, state.fast_fits, state.by_heading, state.last = None, [], [], {}, None
        state.null_slow = state.null_fast = 0.0


def _null_shift(state: _SensorDrift, fits: list) -> float:
    """RMS shift of the learning windows ``fits`` [(heading bin, transform, points)] from the baseline they made, m:
    how far the sensor's disagreement wandered while nothing moved (the subject walking, turning, near or far).
    Measured from the mean of them all, not from each heading's own: a heading's baseline holds only the few windows
    that faced that way, and their spread about it says little of how the next window facing that way will differ."""
    if not fits:
        return 0.0
    inv = np.linalg.inv(state.baseline)
    shifts = [displacement(f @ inv, pts) for _, f, pts in fits]
    return float(np.sqrt(np.mean(np.square(shifts))))


def _mean_pose(poses: list[np.ndarray]) -> np.ndarray:
    """The chordal mean of rigid transforms (rotation by scipy's quaternion mean, translation averaged)."""
    rots = Rotation.from_matrix(np.array([p[:3, :3] for p in poses]))
    out = np.eye(4)
    out[:3, :3] = rots.mean().as_matrix()
    out[:3, 3] = np.mean([p[:3, 3] for p in poses], axis=0)
    return out


def fit_baseline_view_bias(names: tuple[str, ...], positions: np.ndarray,
                           baseline: tuple[np.ndarray, np.ndarray, np.ndarray]) -> ViewBias:
    """The sensors' view bias fitted on a window while every calibration was right (all sensors, their consensus as the
    body): ``tracking.fusion.viewbias.fit_view_bias``.

    names : K sensors;  positions : (K, 3) their optical centres, world m;  baseline : (times (T,) s, observations
    (K, T, 25, 3) world m, quality (K, T, 25))
    """
    _, b_obs, b_q = baseline
    reference = leave_one_out_consensus(b_obs, b_q, -1)[0]
    return fit_view_bias(b_obs, b_q, positions, reference, tuple(names))


def remove_view_bias(model: ViewBias, names: tuple[str, ...], positions: np.ndarray, observations: np.ndarray,
                     quality: np.ndarray) -> np.ndarray:
    """(K, T, 25, 3) ``observations`` (world m) with ``model``'s pull removed, the lines of sight and the facing taken
    from every sensor's consensus of each instant.  quality : (K, T, 25)"""
    body = leave_one_out_consensus(observations, quality, -1)[0]
    return model.correct(tuple(names), observations, body, positions)


def without_view_bias(names: tuple[str, ...], positions: np.ndarray, baseline: tuple[np.ndarray, np.ndarray, np.ndarray],
                      *windows: tuple[np.ndarray, np.ndarray, np.ndarray]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The baseline and each window with the sensors' view bias (fitted on the baseline) removed, for the skeleton step.

    A sensor's joints are pulled toward it along its line of sight by an amount that depends on which way the body faces
    it (``tracking.fusion.viewbias``); a rigid fit of one sensor onto the others' consensus absorbs that pull, so a
    baseline and a window in which the subject faced the sensors differently disagree by it even when nothing moved.
    The pull is fitted on the baseline, while every calibration was right (``fit_baseline_view_bias``), and removed
    from the baseline and from every window: the fit then compares the sensor's pose, not the headings.

    names : K sensors;  positions : (K, 3) their optical centres, world m (the calibration's; a moved sensor's old one)
    baseline, windows : (times (T,) s, observations (K, T, 25, 3) world m, quality (K, T, 25))
    returns : [baseline, *windows] in the same form, observations corrected (qualities and times unchanged)
    """
    model = fit_baseline_view_bias(names, positions, baseline)
    return [(times, remove_view_bias(model, names, positions, obs, q), q) for times, obs, q in (baseline, *windows)]


#: Instants handed to the live monitor at most this often (the sensors' own rate), s.
LIVE_PERIOD_S = 1.0 / 30.0
#: A sensor's latest observation older than this is not part of an instant (its frame is from another moment), s.
LIVE_MAX_AGE_S = 0.05


class LiveDrift:
    """The monitor as the real-time fusion runs it: fed from each step's observations, computed on its own thread.

    ``observe(t, names, stamps, observations, quality)`` is called by ``RealtimeFusion.step`` with the sensors that
    brought frames (world m, mirror-corrected, view bias removed); the latest of every sensor make an instant when
    they are at most ``LIVE_MAX_AGE_S`` apart, handed to a worker thread at most every ``LIVE_PERIOD_S`` so the
    display loop never waits for a fit.  ``weights(names)`` is what the step multiplies the qualities by; ``alarms``,
    ``take_new_alarms()`` (for the banner and the recording's markers), ``dismiss`` and ``recalibrated`` pass through.
    """

    def __init__(self, names: list[str] | tuple[str, ...], settings: DriftSettings = DriftSettings(),
                 baselines: dict[str, np.ndarray] | None = None, thread: bool = True, history_s: float = 90.0,
                 positions: np.ndarray | None = None) -> None:
        import queue
        import threading

        self.monitor = DriftMonitor(names, settings, baselines, positions)
        #: the last ``history_s`` seconds of instants, for a re-calibration from the skeleton (``window``)
        self.history_s = float(history_s)
        self._history: deque = deque()
        self._index = {n: k for k, n in enumerate(self.monitor.names)}
        k = len(self.monitor.names)
        self._obs = np.full((k, 25, 3), np.nan)
        self._q = np.zeros((k, 25))
        self._stamp = np.full(k, -np.inf)
        self._last_instant = -np.inf
        self._new: list[DriftAlarm] = []
        self._lock = threading.Lock()
        self._queue: queue.Queue | None = queue.Queue(maxsize=64) if thread else None
        if thread:
            self._worker = threading.Thread(target=self._run, name="drift-monitor", daemon=True)
            self._worker.start()

    def observe(self, t: float, names: list[str], stamps: list[float], observations: np.ndarray, quality: np.ndarray) -> None:
        """One fusion step at ``t`` (s): the sensors with a new frame, their frames' stamps, (K, 25, 3) world m, (K, 25)."""
        for n, stamp, obs, q in zip(names, stamps, observations, quality):
            k = self._index.get(n)
            if k is not None:
                self._obs[k], self._q[k], self._stamp[k] = obs, q, stamp
        newest = float(np.max(self._stamp[np.isfinite(self._stamp)], initial=-np.inf))
        if not np.isfinite(newest) or t - self._last_instant < LIVE_PERIOD_S:
            return
        self._last_instant = t
        fresh = self._stamp >= newest - LIVE_MAX_AGE_S
        obs = np.where(fresh[:, None, None], self._obs, np.nan)
        q = np.where(fresh[:, None], self._q, 0.0)
        with self._lock:
            self._history.append((newest, obs, q))
            while self._history and self._history[0][0] < newest - self.history_s:
                self._history.popleft()
        if self._queue is None:
            self._add(newest, obs, q)
        elif not self._queue.full():   # a worker behind drops instants rather than hold the display loop
            self._queue.put((newest, obs, q))

    def _add(self, t: float, obs: np.ndarray, q: np.ndarray) -> None:
        raised = self.monitor.add(t, obs, q)
        if raised:
            with self._lock:
                self._new.extend(raised)

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            try:
                self._add(*item)
            except Exception as exc:  # a failed fit must not kill the monitor: note it and go on
                import logging

                logging.getLogger(__name__).warning("drift monitor: %s", exc)

    def window(self, start: float, end: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times (T,), observations (K, T, 25, 3) world m, quality (K, T, 25)) of the kept instants in [start, end] s."""
        with self._lock:
            items = [h for h in self._history if start <= h[0] <= end]
        if not items:
            k = len(self.monitor.names)
            return np.zeros(0), np.zeros((k, 0, 25, 3)), np.zeros((k, 0, 25))
        return (np.array([h[0] for h in items]), np.stack([h[1] for h in items], axis=1), np.stack([h[2] for h in items], axis=1))

    def weights(self, names: list[str]) -> np.ndarray:
        """(K,) the factor each named sensor's qualities get this step."""
        return np.array([self.monitor.weight(n) for n in names])

    @property
    def alarms(self) -> list[DriftAlarm]:
        return self.monitor.alarms

    def take_new_alarms(self) -> list[DriftAlarm]:
        """Alarms raised since the last call (each returned once)."""
        with self._lock:
            out, self._new = self._new, []
        return out

    def dismiss(self, sensor: str) -> None:
        self.monitor.dismiss(sensor)

    def recalibrated(self, sensor: str) -> None:
        self.monitor.recalibrated(sensor)

    def close(self) -> None:
        if self._queue is not None:
            self._queue.put(None)
