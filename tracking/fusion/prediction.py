"""Display-time prediction of the real-time fused joints (world W, metres, seconds on the LSL clock).

A real-time step fuses each sensor's latest frame.  That frame was captured
its sensor's latency before its stamp (``viewbias.ViewBias.latency``, a
calibration product), and it has waited for the step since its stamp, so the
fused estimate describes the body at an earlier instant t_obs (per joint, ``described_time`` below), not at
the step's time t.  The headset shows a frame at a display time t_d later still (50–100 ms after the
capture with a Kinect's latency).  The fused joints are carried to t_d along the straight line that fits the
filter's own recent estimates best (least squares over the last ``window_s`` of steps):

    x(t_d) = a + b (t_d + ℓ − t̄),    (a, b) = argmin Σ_i |x̂_i − a − b (t_i − t̄)|²,   ℓ = mean_i (t_i − t_obs,i)

with t_i the steps' times, t̄ their mean and t_obs,i the instant step i's estimate describes.  The line is
fitted on the steps' times, which are regular, not on the t_obs, which jump by ±12 ms from step to step with the sensors whose frames a step happened to use while
the estimate (a blend of every sensor's latest frame) moves smoothly: regressed on t_obs the slope comes out
attenuated and the prediction lags.  ℓ, the estimates' mean age, carries the line to the display time.

That instant is not the mean capture time of the step's frames, mean_k (stamp_k − latency_k): the filter blends them
with its prior (the previous estimate carried by its velocity), and weighs them by quality, so the sensors seen
best and the steps with more frames count more, and the prior is carried by only ``velocity_drift`` (κ = 0.7)
of the filter's velocity (``motion.MotionModel.drift``), so on a steady motion it falls behind by (1 − κ) v Δt a
step (``described_time``).  Per joint, with g the step's gain for a Gaussian prior of variance V (the previous
particles' spread plus the transition noise, per axis) and an observation of precision Q / σ_obs² (the summed
quality, ``filter.combine_observations``):

    τ_n = (1 − g) (τ_{n−1} + κ Δt) + g c_n,   c_n = Σ_k q_k (stamp_k − latency_k) / Σ_k q_k,   g = (Q/σ²) / (Q/σ² + 1/V)

(the posterior mean of a Gaussian prior and likelihood, Bar-Shalom, Li & Kirubarajan 2001, §5.2; κ Δt = 0 for a
coasting joint, which does not drift).  In steady state the estimate is (1 − κ) Δt (1 − g) / g older than its
frames: 5–15 ms at 75 Hz.  Taking the plain mean of the step's captures instead left the fused head 4–11 ms
later than the t_obs it was carried from on the tuning takes (lab 401).

The line, not the filter's per-step velocity (an exponential average of step-to-step differences): at the
app's 75 Hz steps that velocity carries ~1 m/s of noise, which over a 90 ms horizon is centimetres of jitter
(a seeded walk: 4.7 cm mean joint error without prediction, 8.4 cm predicting with it); the line over 0.2 s
averages ~15 estimates and, evaluated at t_d, has no lag on a steady motion.  Without a latency calibration
the latencies count as 0 (the frames' waiting time is still removed).  Hand-written (a few lines of least
squares on a ring buffer; no library does this incrementally for 25 joints).
"""

from __future__ import annotations

import numpy as np

from tracking.skeleton import N_JOINTS

#: The prediction never reaches further ahead of the newest estimate than this (a stalled input must not fling
#: the head away), s.
MAX_HORIZON_S = 0.25
#: Estimates kept (a ring buffer); more than a window at the app's step rate.
CAPACITY = 64


def described_time(previous: np.ndarray, advance: np.ndarray | float, captures: np.ndarray, qualities: np.ndarray,
                   prior_variance: np.ndarray, observation_sigma: float) -> np.ndarray:
    """The instant each joint's estimate describes after a filter step, s (LSL clock).

    previous : (J,) the instant before the step (NaN: none yet);  advance : (J,) or scalar, how far the prior is
    carried in time, κ Δt s (0 for a joint that does not drift)
    captures : (K,) capture time of each observation (stamp − latency), s;  qualities : (K, J) the weights the step
    used (0 = not used);  prior_variance : (J,) per-axis variance of the prior, m² (inf: no prior)
    observation_sigma : σ_obs of the Gaussian likelihood, m
    returns : (J,) — τ_n = (1 − g)(τ_{n−1} + κΔt) + g c_n (module docstring); τ_{n−1} + κΔt for a joint not observed
    """
    q = np.asarray(qualities, dtype=np.float64)
    carried = np.asarray(previous, dtype=np.float64) + advance
    if q.size == 0:
        return carried
    total = q.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        # c = Σ q_k c_k / Σ q_k
        c = (q * np.asarray(captures, dtype=np.float64)[:, None]).sum(axis=0) / total
        # g = (Q/σ²) / (Q/σ² + 1/V)
        precision = total / (observation_sigma * observation_sigma)
        g = precision / (precision + 1.0 / np.asarray(prior_variance, dtype=np.float64))
    g = np.where(np.isfinite(carried), g, 1.0)
    out = np.where(g >= 1.0, c, (1.0 - g) * carried + g * c)
    return np.where(total > 0, out, carried)


class DisplayPredictor:
    """The fused joints carried to a display time along their least-squares line over the last ``window_s``.

    ``add(t, t_obs, positions (25, 3))`` after every step (at ``t``) that used new frames (``t_obs`` a scalar or one
    instant per joint, (25,)); ``predict(t_d)`` → (25, 3) world m.
    A joint with fewer than two finite estimates in the window is held at its newest estimate (NaN if none).
    """

    def __init__(self, window_s: float = 0.2, joints: int = N_JOINTS):
        self.window_s = float(window_s)
        self._t = np.full(CAPACITY, np.nan)
        self._age = np.full((CAPACITY, joints), np.nan)
        self._x = np.full((CAPACITY, joints, 3), np.nan)
        self._n = 0
        self._cache: tuple[int, tuple[np.ndarray, np.ndarray, float]] | None = None

    def add(self, t: float, t_obs: float | np.ndarray, positions: np.ndarray) -> None:
        """The estimate (25, 3) world m of a step at ``t`` describing the body at ``t_obs`` (s, or (25,) per joint; a
        step not after the previous one, or without any t_obs, is ignored)."""
        t_obs = np.asarray(t_obs, dtype=np.float64)
        if not (np.isfinite(t) and np.isfinite(t_obs).any()) or (self._n and t <= self.newest_time):
            return
        i = self._n % CAPACITY
        self._t[i], self._age[i], self._x[i] = t, t - t_obs, positions
        self._n += 1

    @property
    def newest_time(self) -> float:
        """Time of the newest step added, s (NaN before the first)."""
        return float(self._t[(self._n - 1) % CAPACITY]) if self._n else float("nan")

    def _line(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(a (25, 3), b (25, 3) m/s, t̄ (25,), ℓ (25,) s): every joint's least-squares line over the window and its
        estimates' mean age (cached per add)."""
        if self._cache is not None and self._cache[0] == self._n:
            return self._cache[1]
        newest = self.newest_time
        inside = np.isfinite(self._t) & (self._t >= newest - self.window_s)
        t, x = self._t[inside], self._x[inside]
        ok = np.isfinite(x).all(axis=-1)                                      # (N, 25)
        w = ok.astype(np.float64)
        count = w.sum(axis=0)                                                  # (25,)
        with np.errstate(invalid="ignore", divide="ignore"):
            t_bar = (w * t[:, None]).sum(axis=0) / count                       # per joint
            dt = np.where(ok, t[:, None] - t_bar, 0.0)
            x0 = np.where(ok[..., None], x, 0.0)
            a = x0.sum(axis=0) / count[:, None]
            # b = Σ w (t − t̄)(x − a) / Σ w (t − t̄)²
            b = np.einsum("nj,njc->jc", dt, x0 - a) / (dt**2).sum(axis=0)[:, None]
        flat = ~(count >= 2) | ~np.isfinite(b).all(axis=-1)
        newest_x = self._x[(self._n - 1) % CAPACITY]
        a = np.where(flat[:, None], newest_x, a)
        b = np.where(flat[:, None], 0.0, b)
        t_bar = np.where(flat, newest, t_bar)
        with np.errstate(invalid="ignore", divide="ignore"):
            aged = np.isfinite(self._age[inside])
            age = np.where(aged, self._age[inside], 0.0).sum(axis=0) / aged.sum(axis=0)
        line = (a, b, t_bar, np.where(np.isfinite(age), age, 0.0))
        self._cache = (self._n, line)
        return line

    def anchor(self, joint: int) -> tuple[np.ndarray, np.ndarray, float, float]:
        """(p_c (3,) m, v (3,) m/s, t_c s, t_max s) of one joint's line: ``predict(t)`` is p_c + v (min(t, t_max) − t_c),
        t_c the instant the line's estimates describe on average (for an IMU's share after it,
        ``tracking.headset.inertial``); NaNs before the first estimate."""
        if not self._n:
            return np.full(3, np.nan), np.full(3, np.nan), float("nan"), float("nan")
        a, b, t_bar, age = self._line()
        return a[joint].copy(), b[joint].copy(), float(t_bar[joint] - age[joint]), float(self.newest_time + MAX_HORIZON_S - age[joint])

    def predict(self, t: float, joints: slice | int | np.ndarray = slice(None)) -> np.ndarray:
        """The joints at display time ``t`` (default all: (25, 3) world m; NaN before the first estimate)."""
        if not self._n:
            return np.full(self._x.shape[1:], np.nan)[joints]
        a, b, t_bar, age = self._line()
        target = np.minimum(t + age, self.newest_time + MAX_HORIZON_S)
        return (a + b * (target - t_bar)[:, None])[joints]
