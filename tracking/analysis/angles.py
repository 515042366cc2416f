"""Joint angles a therapist reads, from world-frame skeletons (thesis §3.5).

All functions take joint positions ``(..., 25, 3)`` in the world frame W
(Z up, metres) — one pose or a whole trajectory — and return degrees with
the leading shape, NaN where a needed joint is missing.  They are pure and
cheap, so the app can call them on every fused frame for its live plots.

- leg angle: the angle at the knee between ankle–knee–hip (180° = straight leg),
  the thesis's "angle de la jambe"; knee flexion is 180° minus it;
- back angle: the SpineBase→SpineMid vector against the floor plane (90° = upright);
- hip flexion: the thigh (hip→knee) against the trunk (SpineBase→SpineShoulder),
  0° standing, positive forward in the pelvis's sagittal plane.
"""

from __future__ import annotations

import numpy as np

from tracking.skeleton import Joint

J = Joint
SIDES = ("Left", "Right")


def _angle(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Angle between vectors (..., 3), degrees (NaN for a zero or missing vector)."""
    nu, nv = np.linalg.norm(u, axis=-1), np.linalg.norm(v, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.einsum("...i,...i", u, v) / (nu * nv)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def leg_angle(positions: np.ndarray, side: str) -> np.ndarray:
    """Ankle–knee–hip angle of one leg, degrees (180 = straight); ``side`` is "Left" or "Right"."""
    p = np.asarray(positions, dtype=np.float64)
    knee = p[..., J["Knee" + side], :]
    return _angle(p[..., J["Hip" + side], :] - knee, p[..., J["Ankle" + side], :] - knee)


def knee_flexion(positions: np.ndarray, side: str) -> np.ndarray:
    """Knee flexion, degrees (0 = straight leg)."""
    return 180.0 - leg_angle(positions, side)


def back_angle(positions: np.ndarray) -> np.ndarray:
    """Angle of SpineBase→SpineMid above the floor plane, degrees (90 = upright trunk)."""
    p = np.asarray(positions, dtype=np.float64)
    v = p[..., J.SpineMid, :] - p[..., J.SpineBase, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        s = v[..., 2] / np.linalg.norm(v, axis=-1)
    return np.degrees(np.arcsin(np.clip(s, -1.0, 1.0)))


def trunk_flexion(positions: np.ndarray) -> np.ndarray:
    """Forward lean of the lower back from vertical, degrees (0 upright): 90° − back angle."""
    return 90.0 - back_angle(positions)


def hip_flexion(positions: np.ndarray, side: str) -> np.ndarray:
    """Hip flexion, degrees: angle between the thigh and the downward trunk axis, signed + when the knee is in front.

    The sign uses the pelvis's forward axis (hip line × trunk axis), so a thigh swung backward (extension) is negative.
    """
    p = np.asarray(positions, dtype=np.float64)
    trunk = p[..., J.SpineShoulder, :] - p[..., J.SpineBase, :]
    thigh = p[..., J["Knee" + side], :] - p[..., J["Hip" + side], :]
    left = p[..., J.HipLeft, :] - p[..., J.HipRight, :]
    forward = np.cross(left, trunk)
    angle = _angle(-trunk, thigh)
    sign = np.where(np.einsum("...i,...i", thigh, forward) >= 0, 1.0, -1.0)
    return angle * sign


def joint_angles(positions: np.ndarray) -> dict[str, np.ndarray]:
    """Every angle above by name (``knee_flexion_left`` …, ``back_angle``), degrees, shape (...,)."""
    out = {}
    for side in SIDES:
        s = side.lower()
        out[f"leg_angle_{s}"] = leg_angle(positions, side)
        out[f"knee_flexion_{s}"] = knee_flexion(positions, side)
        out[f"hip_flexion_{s}"] = hip_flexion(positions, side)
    out["back_angle"] = back_angle(positions)
    out["trunk_flexion"] = trunk_flexion(positions)
    return out
