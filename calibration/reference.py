"""Alignment of a reference marker system (Vicon-like) with the depth cameras' world (thesis §3.2.1).

A ball carrying reference markers is placed at several positions.  At each,
the depth cameras find the ball's centre (sphere fit in each camera, carried to
the world and averaged) and the reference system gives its markers, which lie
on a sphere slightly larger than the ball; the marker sphere's centre is the
ball's.  The rigid fit of reference centres → world centres (eq. 1.6) is
``T_world_reference``.  Metres throughout.
"""

from __future__ import annotations

import numpy as np

from calibration.rigid import RigidFit, fit_rigid, leave_one_out
from calibration.sphere import refine_sphere, sphere_algebraic
from tracking.errors import CalibrationError


def sphere_from_markers(markers: np.ndarray, radius: float | None = None, what: str = "reference ball") -> np.ndarray:
    """(3,) centre of the sphere through (M, 3) markers; free radius needs M ≥ 4, a known ``radius`` M ≥ 3."""
    m = np.asarray(markers, dtype=np.float64).reshape(-1, 3)
    m = m[np.isfinite(m).all(axis=1)]
    need = 3 if radius is not None else 4
    if len(m) < need:
        raise CalibrationError(f"{what}: {len(m)} markers seen, need at least {need} to find the ball's centre")
    if len(m) >= 4:
        c0, r0 = sphere_algebraic(m)
    else:
        c0, r0 = m.mean(axis=0), float(radius)
    if radius is not None and len(m) == 3:
        # Three points and a radius: two mirror solutions; start on the side away from the markers' plane normal guess.
        n = np.cross(m[1] - m[0], m[2] - m[0])
        c0 = m.mean(axis=0) - n / np.linalg.norm(n) * radius * 0.5
    centre, _ = refine_sphere(m, c0, r0 if radius is None else radius, fixed_radius=radius)
    return centre


def align_reference(world_centres: np.ndarray, reference_centres: np.ndarray) -> tuple[RigidFit, np.ndarray]:
    """T_world_reference from (N ≥ 3, 3) ball centres in both systems; also the (N,) leave-one-out residuals, metres."""
    w = np.asarray(world_centres, dtype=np.float64)
    r = np.asarray(reference_centres, dtype=np.float64)
    fit = fit_rigid(r, w, what="reference alignment")
    loo = leave_one_out(r, w, what="reference alignment") if len(w) > 3 else np.full(len(w), np.nan)
    return fit, loo
