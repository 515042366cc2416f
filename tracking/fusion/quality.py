"""Quality weights of sensor observations in [0, 1] (thesis §2.3.1 "Mesure de qualité", fig. 2.13).

Three criteria, each a parabolic curve: image quality from the subject's
distance to the sensor (best inside the sensor's optimal depth band), skeleton
quality from the share of well-identified joints, and joint quality from the
joint's tracking state and its distance to the reference skeleton.  Their
product is smoothed against jitter: it falls at once and rises gradually.
All positions are world coordinates, metres.
"""

from __future__ import annotations

import numpy as np

from tracking.fusion.settings import FusionSettings
from tracking.skeleton import INFERRED, TRACKED


def band_parabola(x: np.ndarray, low: float, high: float, falloff: float) -> np.ndarray:
    """Weight 1 inside [low, high], falling parabolically to 0 at ``falloff`` outside it.

    x : (...) float — the criterion (NaN gives 0)
    returns : (...) float in [0, 1]:  w = max(0, 1 − (e / falloff)²), e = distance outside the band
    (the parabolic confidence curve of thesis figure 2.13)
    """
    x = np.asarray(x, dtype=np.float64)
    outside = np.maximum(low - x, 0.0) + np.maximum(x - high, 0.0)
    w = 1.0 - (outside / max(falloff, 1e-12)) ** 2
    return np.where(np.isfinite(x), np.maximum(w, 0.0), 0.0)       # w ≤ 1 already (clip's upper bound is idle)


def image_quality(distance: np.ndarray, settings: FusionSettings) -> np.ndarray:
    """(...) subject-to-sensor distance, metres → (...) image quality."""
    near, far = settings.depth_band
    return band_parabola(distance, near, far, settings.depth_falloff)


def skeleton_quality(states: np.ndarray, settings: FusionSettings) -> np.ndarray:
    """(..., 25) tracking states → (...) skeleton quality from the share of tracked joints."""
    tracked = np.asarray(states) >= TRACKED
    fraction = np.count_nonzero(tracked, axis=-1) / tracked.shape[-1]      # = .mean(axis=-1), a third of the cost
    return band_parabola(fraction, settings.skeleton_full_fraction, np.inf, settings.skeleton_falloff)


def state_factor(states: np.ndarray, settings: FusionSettings) -> np.ndarray:
    """(...) tracking states → (...) factor: tracked 1, inferred ``inferred_weight``, not tracked 0."""
    s = np.asarray(states, dtype=np.float64)
    return np.where(s >= TRACKED, 1.0, np.where(s >= INFERRED, settings.inferred_weight, 0.0))


def joint_quality(positions: np.ndarray, states: np.ndarray, reference: np.ndarray | None, settings: FusionSettings,
                  slack: np.ndarray | float = 0.0) -> np.ndarray:
    """Per-joint quality from state and distance to the reference joint.

    positions : (..., 25, 3) world m;  states : (..., 25);  reference : (..., 25, 3) world m or None
    (a NaN reference joint leaves the distance term at 1)
    slack : (25,) or scalar m — widens the full-quality band where the reference itself is uncertain
    returns : (..., 25) in [0, 1]; 0 where the position is not finite
    """
    q = state_factor(states, settings)
    if reference is not None:
        diff = np.asarray(positions) - np.asarray(reference)
        d = np.sqrt((diff * diff).sum(axis=-1))                           # |p − ref|, as np.linalg.norm(axis=-1)
        q = q * np.where(np.isfinite(d), band_parabola(d, 0.0, settings.reference_band + np.asarray(slack), settings.reference_falloff), 1.0)
    return np.where(np.isfinite(positions).all(axis=-1), q, 0.0)


def observation_quality(positions: np.ndarray, states: np.ndarray, sensor_position: np.ndarray,
                        reference: np.ndarray | None, settings: FusionSettings, slack: np.ndarray | float = 0.0) -> np.ndarray:
    """Image × skeleton × joint quality of one or many sensor skeletons.

    positions : (..., 25, 3) world m;  states : (..., 25);  sensor_position : (3,) world m
    reference, slack : as for ``joint_quality``
    returns : (..., 25) in [0, 1]
    """
    pos = np.asarray(positions, dtype=np.float64)
    centre = body_centre(pos)
    distance = np.linalg.norm(centre - np.asarray(sensor_position), axis=-1)
    q_image = image_quality(distance, settings)[..., None]
    q_skeleton = skeleton_quality(states, settings)[..., None]
    return q_image * q_skeleton * joint_quality(pos, states, reference, settings, slack)


def body_centre(positions: np.ndarray) -> np.ndarray:
    """(..., 25, 3) joints, NaN where missing → (..., 3) median of the present joints (NaN if none)."""
    from tracking.fusion.correspondence import nanmedian

    return nanmedian(np.where(np.isfinite(positions), positions, np.nan), axis=-2)


def anti_jitter(previous: np.ndarray, current: np.ndarray, rise: float) -> np.ndarray:
    """Quality that drops at once but rises gradually (thesis §2.3.1, end of "Mesure de qualité").

    previous, current : (...) in [0, 1]
    returns : current where it is lower, else previous + rise · (current − previous)
    """
    prev = np.asarray(previous, dtype=np.float64)
    cur = np.asarray(current, dtype=np.float64)
    return np.where(cur < prev, cur, prev + rise * (cur - prev))


def anti_jitter_series(quality: np.ndarray, rise: float, initial: np.ndarray | None = None) -> np.ndarray:
    """``anti_jitter`` applied along time: (T, ...) raw qualities → (T, ...) smoothed ones."""
    q = np.asarray(quality, dtype=np.float64)
    out = np.zeros_like(q)
    prev = np.zeros(q.shape[1:]) if initial is None else np.asarray(initial, dtype=np.float64)
    for i in range(len(q)):
        prev = anti_jitter(prev, q[i], rise)
        out[i] = prev
    return out


def combined_quality(qualities: np.ndarray) -> np.ndarray:
    """(K, ...) per-sensor qualities → (...) chance at least one is right: 1 − Π_k (1 − q_k)."""
    q = np.clip(np.asarray(qualities, dtype=np.float64), 0.0, 1.0)
    return 1.0 - np.prod(1.0 - q, axis=0)
