"""The headset accelerometer's share of the head position at display time.

The cameras' Head joint is carried to the display time along the line of its recent estimates
(``tracking.fusion.prediction.DisplayPredictor``): a position p_c at the instant t_c the line's estimates
describe on average and a velocity v.  The line is right while the head moves steadily; when it speeds up,
slows down or turns back within the ~0.2 s between t_c and the display time t_d, the line overshoots or lags
(+40 to +75 ms of lag on lifting, rotation and squat in the real-time benchmark).  The headset's IMU measures
that change directly, at 1 kHz and a few ms old: the specific force f in the head frame, rotated to the world
by the IMU orientation, minus gravity, is the head's linear acceleration a(s), and

    p(t_d) = p_c + v (t_d − t_c) + ∫_{t_c}^{t_d} (t_d − s) a(s) ds

(the double integral of a from t_c, written as one integral; the line's v is the mean velocity over its
window, i.e. the velocity at t_c).  Past the newest IMU sample a(s) is held for at most HOLD_S, then 0.

What the accelerometer cannot give is removed rather than integrated: a constant bias and the gravity left over
by an orientation error (1° of tilt leaves 0.17 m/s² sideways) are taken out by subtracting the world
acceleration's running mean over ``BIAS_TAU_S`` (a head's mean acceleration over seconds is zero), and the
integral never spans more than MAX_SPAN_S.

The IMU sits on the headset, r ≈ 9 cm in front of and above the Head joint (r_head in the head frame), so what
the accelerometer integrates is the headset's motion, not the joint's: a nodding head moves the IMU by
centimetres while the joint turns in place (tangential α × r and centripetal ω × (ω × r); a 2° nod at 2 Hz is
~0.5 m/s² at 9 cm).  With p_joint = p_imu − R r_head and the line's velocity being the joint's, rigid-body
kinematics gives the joint's share exactly, without differentiating the gyro:

    p(t_d) = p_c + v Δ + ∫ (t_d − s) a(s) ds + (ω_c × R_c r) Δ − (R_d − R_c) r,    Δ = t_d − t_c

(``lever``), R_c, ω_c the orientation and world angular rate at t_c, R_d the orientation at t_d.

World frame W (z up, metres), LSL seconds.  Hand-written: a ring of (time, acceleration) and a trapezoid sum.
"""

from __future__ import annotations

import math

import numpy as np

GRAVITY_M_S2 = 9.80665
#: The running mean removed from the world acceleration (bias, leftover gravity), time constant s.
BIAS_TAU_S = 5.0
#: Past the newest IMU sample, its acceleration is held this long, then taken as 0, s.
HOLD_S = 0.03
#: The integral never reaches back further than this before the display time, s (the line's instant is 0.1-0.2 s
#: back; older means the cameras are stale, and the double integral of noise grows as the span cubed).
MAX_SPAN_S = 0.35
#: Samples kept: more than MAX_SPAN_S at the DK2's 1 kHz (reports of two samples at 500 Hz: one entry each).
CAPACITY = 1024


class InertialAid:
    """World linear accelerations from the headset IMU, and the displacement they add to a line's prediction.

    ``add(t, f_head (3,), R_world_head (3, 3), ω_head (3,))`` for each IMU report (LSL time of its newest sample);
    ``displacement(t_c, t_d)`` → (3,) m, the IMU's; ``lever(t_c, t_d, R_d, r)`` → (3,) m, what turns it into the Head
    joint's; ``ok(t_d)`` says whether recent samples exist.
    """

    def __init__(self, bias_tau_s: float = BIAS_TAU_S):
        self.bias_tau_s = float(bias_tau_s)
        self._t = np.full(CAPACITY, np.nan)
        self._a = np.zeros((CAPACITY, 3))
        self._R = np.tile(np.eye(3), (CAPACITY, 1, 1))     # R_world_head of each sample
        self._w = np.zeros((CAPACITY, 3))                  # world angular rate of each sample, rad/s
        self._n = 0
        self._mean: np.ndarray | None = None

    def reset(self) -> None:
        """Forget every sample (a reconnected headset: its clock and orientation start afresh)."""
        self._t[:] = np.nan
        self._n = 0
        self._mean = None

    @property
    def newest_time(self) -> float:
        return float(self._t[(self._n - 1) % CAPACITY]) if self._n else math.nan

    def add(self, t: float, specific_force_head: np.ndarray, rotation_world_head: np.ndarray,
            rate_head: np.ndarray | None = None) -> None:
        """One IMU sample (or a report's mean) at LSL time ``t``: specific force (3,) m/s², head frame, the
        orientation R_world_head (3, 3) then and the angular rate (3,) rad/s, head frame (for ``lever``; None:
        zero).  Non-finite input and a time not after the previous are ignored."""
        f = np.asarray(specific_force_head, dtype=np.float64)
        R = np.asarray(rotation_world_head, dtype=np.float64)
        w = np.zeros(3) if rate_head is None else np.asarray(rate_head, dtype=np.float64)
        if not (math.isfinite(t) and np.isfinite(f).all() and np.isfinite(R).all() and np.isfinite(w).all()) or (
                self._n and t <= self.newest_time):
            return
        # a = R f − g ẑ   (specific force = acceleration − gravity, gravity = −g ẑ)
        a = R @ f
        a[2] -= GRAVITY_M_S2
        if self._mean is None:
            self._mean = a.copy()
        else:
            # running mean over ~bias_tau_s: m ← m + (a − m) dt / τ
            dt = min(t - self.newest_time, self.bias_tau_s)
            self._mean += (a - self._mean) * (dt / self.bias_tau_s)
        i = self._n % CAPACITY
        self._t[i], self._a[i], self._R[i], self._w[i] = t, a - self._mean, R, R @ w
        self._n += 1

    def ok(self, t_display: float) -> bool:
        """True when the newest sample is recent enough to help at ``t_display`` (within HOLD_S + a few ms)."""
        return self._n > 1 and t_display - self.newest_time <= HOLD_S + 0.02

    def _span(self, t_from: float, t_to: float) -> tuple[float, np.ndarray] | None:
        """(t_from cut to MAX_SPAN_S before t_to, the ring's indices oldest first) of an integral from t_from to t_to,
        or None when there is nothing to integrate (fewer than two samples, a non-finite or empty span)."""
        if not (self._n > 1 and math.isfinite(t_from) and math.isfinite(t_to)) or t_to <= t_from:
            return None
        n = min(self._n, CAPACITY)
        return max(t_from, t_to - MAX_SPAN_S), np.arange(self._n - n, self._n) % CAPACITY

    def lever(self, t_from: float, t_to: float, rotation_to: np.ndarray, r_head: np.ndarray) -> np.ndarray:
        """(ω_c × R_c r) Δ − (R_to − R_c) r, (3,) m: what turns the IMU's displacement from ``t_from`` to ``t_to``
        (``displacement``) into that of a point r_head (3,) m behind it in the head frame (the Head joint: the IMU
        is at +r_head from it), R_c and ω_c those of the newest sample at or before t_from (the same span as
        ``displacement``); zeros when there is none."""
        span = self._span(t_from, t_to)
        if span is None:
            return np.zeros(3)
        t_from, order = span
        k = int(np.searchsorted(self._t[order], t_from, side="right")) - 1
        if k < 0:
            return np.zeros(3)
        i = order[k]
        rc = self._R[i] @ r_head
        (wx, wy, wz), (x, y, z) = self._w[i].tolist(), rc.tolist()
        cross = np.array((wy * z - wz * y, wz * x - wx * z, wx * y - wy * x))    # ω × R r (np.cross costs ~15 µs here)
        return cross * (t_to - t_from) - (np.asarray(rotation_to) @ r_head - rc)

    def displacement(self, t_from: float, t_to: float) -> np.ndarray:
        """∫_{t_from}^{t_to} (t_to − s) a(s) ds, (3,) m: what the accelerations since ``t_from`` add to a position
        carried at constant velocity from ``t_from`` to ``t_to`` (zeros when there are no samples to use)."""
        span = self._span(t_from, t_to)
        if span is None:
            return np.zeros(3)
        t_from, order = span
        ts = self._t[order]
        if ts[-1] <= t_from or ts[0] > t_from + 0.05:   # nothing measured over the span (a new or silent IMU)
            return np.zeros(3)
        # only the span's samples and the one before it (for the value at t_from); slices, not masks (75 times a second)
        after = int(np.searchsorted(ts, t_from, side="right"))      # the first sample after t_from
        lo = max(after - 1, 0)
        ts, acc = ts[lo:], self._a[order[lo:]]
        n, newest, first = len(ts), float(ts[-1]), after - lo
        stop = int(np.searchsorted(ts, t_to, side="left"))           # the first at or after t_to

        def at(t: float) -> np.ndarray:   # the acceleration at t, linear between samples (held beyond the ends)
            k = int(np.searchsorted(ts, t, side="right"))
            if k <= 0 or k >= n:
                return acc[0] if k <= 0 else acc[-1]
            f = (t - ts[k - 1]) / (ts[k] - ts[k - 1])
            return acc[k - 1] + f * (acc[k] - acc[k - 1])

        # the samples after t_from, closed by the value at t_from and, at t_to or past the newest, a hold
        inner = max(stop - first, 0)
        closing = t_to <= newest or newest + HOLD_S > (ts[stop - 1] if inner else t_from)
        s = np.zeros(inner + 1 + closing)
        a = np.zeros((inner + 1 + closing, 3))
        s[0], a[0] = t_from, at(t_from)
        s[1:inner + 1], a[1:inner + 1] = ts[first:first + inner], acc[first:first + inner]
        if t_to <= newest:
            s[-1], a[-1] = t_to, at(t_to)
        elif closing:
            s[-1], a[-1] = min(t_to, newest + HOLD_S), acc[-1]
        # trapezoid of (t_to − s) a(s) over the sampled part; beyond the hold a = 0
        w = (t_to - s)[:, None] * a
        return 0.5 * (np.diff(s) @ (w[1:] + w[:-1]))
