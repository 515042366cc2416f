"""The joints' motion model: what the particle filter assumes a joint does between two steps (thesis §2.3.4).

Every implementation of the filter step takes its motion from here — the real-time numpy step
(``RealtimeFusion._advance``), its compiled twin (``stepkernels``), the offline numpy wavefront
(``offline.sequential_filter``), its compiled twin (``kernels.wavefront_step``) and the per-joint loop filter
of the benchmark (``loopfilter``).  The numba kernels receive the numbers as arguments
(``MotionModel.kernel_params``), never as copies of their own.  The model:

- transition: a random walk ``x += drift + σ ε`` with σ = v·dt / 3 (three-sigma rule: a joint moves at most
  v·dt in dt), v = v_max per joint class (trunk, limb, extremity), slowed offline by the offline speed scales; in
  real time with ``adaptive_noise`` a limb's or an extremity's v follows its recent speed (``transition_sigma``,
  ``MotionModel.speed_floor``);
- drift: ``velocity_drift`` × the joint's recent velocity × dt, none while the joint coasts;
- velocity: an exponential moving average of the estimate's finite differences, ``v ← α v_step + (1 − α) v``;
- coasting: a joint without usable observation for longer than ``coast_after`` coasts; each step its velocity
  decays by ``COAST_DECAY`` (the cloud keeps diffusing, its drift is off);
- bone term: the likelihood factor −β (|x − p| − l)², β = 1 / (2σ_bone²), to the parent joint p (in real time the
  parent's previous estimate moved by its velocity; offline the parent fused at the same instant).

World metres, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from tracking.fusion.settings import FusionSettings
from tracking.skeleton import JOINT_NAMES

#: Smoothing factor α of the joint-velocity estimate (exponential moving average per step).
VELOCITY_SMOOTHING = 0.5
#: Factor applied to a coasting joint's velocity at every step (its drift dies out within a few steps).
COAST_DECAY = 0.5
#: Shortest time step of the transition, s (two steps at the same instant still diffuse a little).
MIN_STEP_S = 1e-4
#: Time step of the real-time filter's first step (there is no previous one), s: one 30 Hz sensor frame.
FIRST_STEP_S = 1.0 / 30.0
#: Three-sigma rule: the largest move v_max·dt is this many transition σ.
SIGMAS_PER_MAX_MOVE = 3.0

#: Joints whose speed limit is ``max_speed_trunk``; limb joints use ``max_speed_limb``, the rest ``max_speed_extremity``.
TRUNK_JOINTS = ("SpineBase", "SpineMid", "SpineShoulder", "Neck", "Head")
LIMB_JOINTS = ("ShoulderLeft", "ShoulderRight", "ElbowLeft", "ElbowRight", "HipLeft", "HipRight", "KneeLeft", "KneeRight")

#: Order of ``MotionModel.kernel_params`` (the compiled kernels unpack it in this order).
KERNEL_PARAMS = ("coast_after", "velocity_drift", "smoothing", "coast_decay", "bone_precision", "min_step", "sigmas_per_max_move",
                 "adaptive", "adaptive_gain")


def max_speeds(settings: FusionSettings) -> np.ndarray:
    """(25,) maximum speed of each joint, m/s."""
    return np.array([settings.max_speed_trunk if n in TRUNK_JOINTS else settings.max_speed_limb if n in LIMB_JOINTS
                     else settings.max_speed_extremity for n in JOINT_NAMES])


def offline_speed_scales(settings: FusionSettings) -> np.ndarray:
    """(25,) factor on each joint's maximum speed offline (trunk and head: ``offline_trunk_speed_scale``)."""
    return np.where(np.isin(JOINT_NAMES, TRUNK_JOINTS), settings.offline_trunk_speed_scale, settings.offline_speed_scale)


def bone_precision(sigma: float) -> float:
    """β = 1 / (2σ²), m⁻², of the bone term −β (|x − p| − l)² for a tolerance ``sigma`` m  (thesis §2.3.2, eq. 2.10)."""
    return 1.0 / (2.0 * sigma * sigma)


def transition_sigma(dt: float, v_max: np.ndarray, recent_speed: np.ndarray | None, settings: FusionSettings,
                     sigmas_per_max_move: float = SIGMAS_PER_MAX_MOVE, floor: np.ndarray | None = None) -> np.ndarray:
    """Per-axis standard deviation of the random-walk transition, metres.

    dt : s;  v_max : (J,) m/s;  recent_speed : (J,) m/s or None;  sigmas_per_max_move : the rule's 3
    floor : (J,) m/s, the adaptive speed's floor per joint (default ``settings.min_speed`` for every joint; v_max
    keeps a joint at its maximum)
    The largest step a joint can make in dt is v·dt; by the three-sigma rule σ = v·dt / 3 (thesis §2.3.4),
    with v = v_max, or adaptively v = clip(gain · recent speed, floor, v_max).
    """
    v = np.asarray(v_max, dtype=np.float64)
    if settings.adaptive_noise and recent_speed is not None:
        low = settings.min_speed if floor is None else floor
        v = np.clip(settings.adaptive_gain * np.nan_to_num(recent_speed, nan=np.inf), low, v)
    # σ = v · dt / 3
    return v * max(dt, MIN_STEP_S) / sigmas_per_max_move


@dataclass(frozen=True, eq=False)
class MotionModel:
    """The transition of ``J`` joint filters and their velocity book-keeping (numpy reference).

    v_max : (J,) m/s;  velocity_drift : share of the recent velocity drifted per step;  coast_after : s
    bone_sigma : m, tolerance of the bone term;  settings : the ``[fusion]`` settings it came from (adaptive noise)
    """

    v_max: np.ndarray
    velocity_drift: float
    coast_after: float
    bone_sigma: float
    settings: FusionSettings
    smoothing: float = VELOCITY_SMOOTHING
    coast_decay: float = COAST_DECAY
    sigmas_per_max_move: float = SIGMAS_PER_MAX_MOVE

    @classmethod
    def realtime(cls, settings: FusionSettings) -> MotionModel:
        """The real-time filter's model: the 25 joints at their maximum speeds."""
        return cls(max_speeds(settings), settings.velocity_drift, settings.coast_after, settings.bone_sigma, settings)

    @classmethod
    def offline(cls, settings: FusionSettings, sequences: int = 1) -> MotionModel:
        """The offline filter's model: maximum speeds scaled by the offline speed scales, for ``sequences`` × 25 joints."""
        v_max = np.tile(max_speeds(settings) * offline_speed_scales(settings), sequences)
        return cls(v_max, settings.velocity_drift, settings.coast_after, settings.bone_sigma, settings)

    @property
    def bone_precision(self) -> float:
        """β = 1 / (2σ_bone²), m⁻², of the bone term (``bone_precision``)."""
        return bone_precision(self.bone_sigma)

    def kernel_params(self) -> np.ndarray:
        """(9,) float64: the scalars of the model for the compiled kernels, in ``KERNEL_PARAMS`` order (``adaptive``
        1.0 or 0.0: the real-time transition follows the recent speed above ``speed_floor``, ``transition_sigma``)."""
        s = self.settings
        return np.array([self.coast_after, self.velocity_drift, self.smoothing, self.coast_decay, self.bone_precision, MIN_STEP_S,
                         self.sigmas_per_max_move, float(s.adaptive_noise), s.adaptive_gain])

    @cached_property
    def speed_floor(self) -> np.ndarray:
        """(J,) m/s: the adaptive speed's floor per joint: ``min_speed`` for limbs and extremities, v_max (no
        adaptation) for the trunk and the head.  The head's display-time line is fitted on its estimates, and a
        trunk filter slowed to its recent speed lags a sudden lean: on the tuning takes the head at display was
        0.12–0.15 cm worse with the trunk adaptive (3.98 → 4.13 cm lifting), and the trunk's estimate hardly trembled.
        (Computed once per model: the numpy step asks every step.)"""
        if self.v_max.size % len(JOINT_NAMES):
            return np.asarray(self.v_max, dtype=np.float64).copy()
        trunk = np.tile(np.isin(JOINT_NAMES, TRUNK_JOINTS), self.v_max.size // len(JOINT_NAMES))
        return np.where(trunk, self.v_max, np.minimum(self.settings.min_speed, self.v_max)).astype(np.float64)

    # ------------------------------------------------------------------ transition
    def sigma(self, dt: float, recent_speed: np.ndarray | None = None) -> np.ndarray:
        """(J,) transition σ of one real-time step of ``dt`` s, m (``transition_sigma``; adaptive when configured)."""
        return transition_sigma(dt, self.v_max, recent_speed, self.settings, self.sigmas_per_max_move, self.speed_floor)

    def sigma_per_second(self) -> np.ndarray:
        """(J,) σ of a 1 s step, m; the offline wavefront multiplies it by each grid step: σ = (v_max / 3) · dt."""
        return transition_sigma(1.0, self.v_max, None, self.settings, self.sigmas_per_max_move)

    def coasting(self, now: float | np.ndarray, last_observed: np.ndarray) -> np.ndarray:
        """(J,) bool: no usable observation for longer than ``coast_after`` (now, last_observed: s)."""
        return (now - last_observed) > self.coast_after

    def drift(self, velocity: np.ndarray, dt: float, coasting: np.ndarray) -> np.ndarray:
        """(J, 3) m: the deterministic part of a real-time step, (velocity_drift · v) · dt, none while coasting."""
        d = self.velocity_drift * velocity * dt
        d[coasting] = 0.0
        return d

    def grid_drift(self, velocity: np.ndarray, dt: np.ndarray, still: np.ndarray) -> np.ndarray:
        """(J, 3) m: the same drift for per-joint grid steps ``dt`` (J,) s, computed as (velocity_drift · dt) · v (the
        offline wavefront's rounding order, which its outputs were produced with);  still (J,) bool: no drift."""
        d = (self.velocity_drift * dt)[:, None] * velocity
        d[still] = 0.0
        return d

    # ------------------------------------------------------------------ after the step
    def update_velocity(self, velocity: np.ndarray, estimate: np.ndarray, previous: np.ndarray, dt: float | np.ndarray,
                        use: np.ndarray | None = None) -> None:
        """Smooth (J, 3) ``velocity`` (m/s, in place) with this step's finite difference (estimate − previous) / dt.

        dt : s, a number or (J,);  use : (J,) bool rows allowed to update (default all); rows whose difference is not
        finite keep their velocity.
        """
        dt = np.asarray(dt, dtype=np.float64)
        v = (estimate - previous) / (dt[:, None] if dt.ndim else dt)
        ok = np.isfinite(v).all(axis=1)
        if use is not None:
            ok &= use
        # v ← α v_step + (1 − α) v
        velocity[ok] = self.smoothing * v[ok] + (1 - self.smoothing) * velocity[ok]

    def decay(self, velocity: np.ndarray, coasting: np.ndarray) -> None:
        """A coasting joint's velocity (in place) loses ``1 − coast_decay`` of itself per step."""
        velocity[coasting] *= self.coast_decay
