"""Rigid fits between corresponding 3-D point sets (thesis §1.2.3 eq. 1.6, §2.2.2 eq. 2.4).

``fit_rigid(a, b)`` finds R, t minimising Σ ‖R a_i + t − b_i‖² by the SVD of
the cross-covariance (Kabsch; Umeyama's scale is available for diagnostics).
Reflections are rejected by default: a fit whose best orthogonal matrix has
determinant −1 means mirrored or mislabelled correspondences, and is an error.
Points are in whatever frames the caller names; the pose returned is
``T_b_a`` (maps frame-a points into frame b), metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.frames import make_pose, transform_points
from tracking.errors import CalibrationError

#: Point sets whose second singular value (relative to the first) is below this are collinear.
COLLINEAR_RATIO = 1e-3


@dataclass(frozen=True, eq=False)
class RigidFit:
    """A rigid fit ``b ≈ T a``.

    pose : (4, 4) float — T_b_a, metres
    residuals : (N,) float — ‖T a_i − b_i‖, metres
    rms : float — root mean square of residuals, metres
    scale : float — Umeyama scale (1.0 unless asked for), dimensionless
    """

    pose: np.ndarray
    residuals: np.ndarray
    rms: float
    scale: float = 1.0

    @property
    def max_residual(self) -> float:
        return float(self.residuals.max()) if len(self.residuals) else 0.0


def check_not_collinear(points: np.ndarray, what: str) -> None:
    """Raise when (N, 3) points are fewer than three or lie (nearly) on one line."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 3:
        raise CalibrationError(f"{what}: need at least 3 points, got {len(pts)}")
    s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    if s[0] <= 0 or s[1] / s[0] < COLLINEAR_RATIO:
        raise CalibrationError(f"{what}: the points are collinear, so the rotation about their line is undetermined")


def fit_rigid(a: np.ndarray, b: np.ndarray, weights: np.ndarray | None = None, allow_reflection: bool = False,
              with_scale: bool = False, what: str = "rigid fit") -> RigidFit:
    """Kabsch/Umeyama fit of ``b ≈ s R a + t``.

    a, b : (N, 3) float — corresponding points in frames a and b, metres, N ≥ 3, not collinear
    weights : (N,) float or None — non-negative weights
    allow_reflection : bool — False (default) raises CalibrationError when the data demand a reflection
    with_scale : bool — also estimate Umeyama's scale s (reported; pose stays rigid when False)
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise CalibrationError(f"{what}: point sets must both be (N, 3), got {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise CalibrationError(f"{what}: point sets hold NaN or infinite values")
    check_not_collinear(a, what)
    check_not_collinear(b, what)
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    ca, cb = w @ a, w @ b
    da, db = a - ca, b - cb
    # H = Σ w_i (b_i − b̄)(a_i − ā)^T ;  R = U diag(1, 1, det(U V^T)) V^T   (Kabsch / Umeyama 1991)
    h = (db * w[:, None]).T @ da
    u, s, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    if d < 0 and not allow_reflection:
        # A best fit needing det −1 means mirrored data (e.g. swapped labels); the proper rotation would hide it.
        if s[2] > 1e-6 * s[0]:
            raise CalibrationError(f"{what}: the best fit is a reflection (mirrored or mislabelled correspondences)")
    fix = np.diag([1.0, 1.0, d if not allow_reflection else 1.0])
    r = u @ fix @ vt
    var_a = float(w @ (da**2).sum(axis=1))
    scale = float((s * np.diag(fix)).sum() / var_a) if with_scale and var_a > 0 else 1.0
    t = cb - scale * r @ ca
    pose = make_pose(r, t)
    mapped = scale * a @ r.T + t
    res = np.linalg.norm(mapped - b, axis=1)
    return RigidFit(pose, res, float(np.sqrt(np.mean(res**2))), scale)


def leave_one_out(a: np.ndarray, b: np.ndarray, what: str = "leave-one-out") -> np.ndarray:
    """(N,) residual of each point when the rigid fit uses all the others, metres (NaN when the rest is degenerate)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    out = np.full(len(a), np.nan)
    for i in range(len(a)):
        keep = np.arange(len(a)) != i
        try:
            fit = fit_rigid(a[keep], b[keep], what=what)
        except CalibrationError:
            continue
        out[i] = np.linalg.norm(transform_points(fit.pose, a[i]) - b[i])
    return out


def rotation_angle_deg(r: np.ndarray) -> float:
    """Angle of a (3, 3) rotation, degrees."""
    # θ = atan2(‖vee(R − Rᵀ)‖ / 2, (tr R − 1) / 2): accurate near 0 and π, unlike arccos alone
    r = np.asarray(r, dtype=np.float64)
    s = np.linalg.norm([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2.0
    return float(np.degrees(np.arctan2(s, (np.trace(r) - 1.0) / 2.0)))


def pose_difference(t1: np.ndarray, t2: np.ndarray) -> tuple[float, float]:
    """(translation difference, metres; rotation difference, degrees) between two (4, 4) poses."""
    return float(np.linalg.norm(t1[:3, 3] - t2[:3, 3])), rotation_angle_deg(t1[:3, :3].T @ t2[:3, :3])
