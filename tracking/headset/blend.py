"""The cameras' corrections of the headset viewpoint, blended in instead of applied at once.

The viewpoint's position is the Head joint carried to the display time along the cameras' line (p_c, v, t_c,
t_max; ``tracking.fusion.prediction.DisplayPredictor``), plus what the headset accelerometer measured since t_c
(``inertial.py``).  Four sensors at 30 Hz make a new fusion step, and so a new line, at nearly every display
frame, and each new line lands a few millimetres from where the previous one put the head (the joint's noise,
~1 cm per sensor frame).  Applied at once, those jumps made the viewpoint move 5-6 mm per frame beyond the head's
own motion (median; 10-17 mm at the 95th percentile, tuning takes of ``benchmarks/fusion_accuracy.py``): a
world that swims, in a headset.

So a new line's jump J (the new line's display-time head less the previous line's, at the same instant) goes into
an offset o that is shown and then decays, o ← o e^(−Δt/τ): the motion the line and the IMU carry between two
frames is shown at once (no lag is added to a moving head), the cameras' corrections arrive over τ.  That is a
complementary filter: the head's fast motion from the line and the IMU, its position from the cameras.  A line
that keeps jumping the same way (it lags a steady walk, say) would leave o standing at −rate·τ, a lag; the mean
jump rate r (over ``rate_tau_s``) is therefore added back, o ← (o + r Δt) e^(−Δt/τ), which cancels it.  A jump
above ``max_jump_m`` is a new situation (a re-acquired head, a reset line), not noise: it is taken at once and
the offset and rate start afresh.

Chosen on the tuning takes only (lab 401, subjects/seeds 201-210 of ``fusion_accuracy``; τ 0.05-0.2 s, rate
0-1 s): τ = 0.2 s with a 0.5 s rate took the IMU-aided viewpoint's excess motion from 5.0-6.5 to 2.4-3.0 mm per
frame (median), 10.0-16.9 → 4.7-6.3 mm at the 95th percentile, and the head error at display 2.96-4.54 →
2.68-4.31 cm (better on every take), for 1.9 ms less to 4.3 ms more lag (−8.6..+20.1 → −4.3..+23.8 ms).
Without the rate term the same τ added up to 34 ms of lag on a walk.  Without the IMU's share the cameras'
jumps carry the fast motion too, and blending them lagged the head 25-30 ms more on lifting and squat, so the
estimator blends only with the IMU (``HeadPoseEstimator.display_head``).  Hand-written: three vectors and two exponentials; no library does this one step.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

Line = tuple[np.ndarray, np.ndarray, float, float]


def line_at(line: Line, t: float) -> np.ndarray:
    """(3,) the line's value at ``t``: p_c + v (min(t, t_max) − t_c) (as ``DisplayPredictor.predict``)."""
    p, v, t_c, t_max = line
    return p + v * (min(t, t_max) - t_c)


def same_line(a: Line | None, b: Line | None) -> bool:
    return a is b or (a is not None and b is not None and a[2] == b[2] and a[3] == b[3]
                      and np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]))


class CorrectionBlend:
    """The display-time head along the newest line, its jumps from line to line blended in over ``tau_s``.

    ``update(t, line, along)`` once per display frame: ``along(line)`` is the head (3,) at this frame's display
    time along a line (with the IMU's share, or the line alone), None when it cannot be had; returns the blended
    head (3,), or None without a line.  ``tau_s`` 0 turns the blend off (the newest line's value as it is).
    """

    def __init__(self, tau_s: float = 0.2, rate_tau_s: float = 0.5, max_jump_m: float = 0.05):
        if not (tau_s >= 0 and rate_tau_s >= 0 and max_jump_m > 0):
            raise ValueError("tau_s and rate_tau_s must be >= 0, max_jump_m > 0")
        self.tau_s, self.rate_tau_s, self.max_jump_m = float(tau_s), float(rate_tau_s), float(max_jump_m)
        self.reset()

    def reset(self) -> None:
        """Start afresh (a reconnected headset, a lost head): the next line is shown as it is."""
        self._line: Line | None = None
        self._time = math.nan
        self._offset = np.zeros(3)
        self._rate = np.zeros(3)

    @property
    def offset(self) -> np.ndarray:
        """(3,) m, what the shown head is away from the newest line's (a copy)."""
        return self._offset.copy()

    def update(self, t: float, line: Line | None, along: Callable[[Line], np.ndarray | None],
               head: np.ndarray | None = None) -> np.ndarray | None:
        """``head``: ``along(line)`` when the caller has it already (it is not computed again)."""
        if line is None:
            return None
        head = along(line) if head is None else head
        if head is None or not np.isfinite(head).all():
            return None
        if self.tau_s <= 0:
            return np.asarray(head, dtype=np.float64)
        jump = np.zeros(3)
        if self._line is not None and not same_line(line, self._line):
            before = along(self._line)
            if before is not None and np.isfinite(before).all():
                jump = head - before
            if not np.linalg.norm(jump) <= self.max_jump_m:
                self._offset, self._rate, jump = np.zeros(3), np.zeros(3), np.zeros(3)
            self._offset = self._offset - jump
        dt = t - self._time
        if math.isfinite(dt) and dt > 0:
            if self.rate_tau_s > 0:
                self._rate = self._rate + (jump / dt - self._rate) * min(dt / self.rate_tau_s, 1.0)
                self._offset = (self._offset + self._rate * dt) * math.exp(-dt / self.tau_s)
            else:
                self._offset = self._offset * math.exp(-dt / self.tau_s)
        elif not math.isfinite(dt) or dt < 0:     # the first frame, or a clock that went back: nothing to carry
            self._offset, self._rate = np.zeros(3), np.zeros(3)
        self._line, self._time = line, t
        return head + self._offset
