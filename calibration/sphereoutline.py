"""The ball's direction from its outline in the depth image, which a range bias does not move.

A time-of-flight range bias that varies over the ball (multipath from the
floor below it makes the downward-facing part read long, the upward-facing
part right) is, to a known-radius fit of the depth, the same as a moved
centre: a bias growing linearly across the cap changes every residual as a
shift of the centre would.  Where the ball ends in the image does not depend
on range at all.  The outline is taken where a pixel on the ball has a
4-neighbour that sees something farther (the background behind it) or has no
depth (a time-of-flight sensor drops the rim's mixed pixels), at the mid-point
of the two pixels; a cone through those rays (axis and half-angle, robust
least squares on the angles) gives the direction of the centre.  Edges
against something nearer (an occluder) are not used, nor outline rays far
from the expected rim (a dropout inside the ball).  This is hand-written: OpenCV's circle and ellipse fits work in
distorted pixels and would not give the cone's axis through a distorted lens.
Rays are unit vectors in OpenCV camera axes; angles in radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from calibration.backproject import pixel_rays
from calibration.camera import CameraCalibration
from calibration.intrinsics import ray_angles

#: A pixel within this distance of the fitted sphere's surface, on its near half, is on the ball, metres.
SHELL = 0.03
#: A neighbour this much farther than the ball pixel sees the background behind the ball, metres.
BEHIND = 0.1
#: Outline rays farther than this from the expected rim (pixels) are not the rim (a dropout inside the ball).
RIM_WINDOW_PX = 2.5
#: Azimuth sectors round the centre; the outline must have points in at least MIN_SECTORS of them.
SECTORS = 16
MIN_SECTORS = 12
#: Fewest outline rays for a fit.
MIN_RAYS = 24


@dataclass(frozen=True)
class Outline:
    """The cone fitted to the ball's outline: ``axis`` (3,) unit, ``half_angle`` rad, ``sigma`` (rad, 1 σ of the axis
    direction per component), ``rays`` used and the RMS of their angle residuals (rad)."""

    axis: np.ndarray
    half_angle: float
    sigma: float
    rays: int
    rms: float


def _angles(rays: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """(N,) angles of unit rays (N, 3) from a unit ``axis`` (3,), radians."""
    return ray_angles(rays, np.broadcast_to(axis, rays.shape))


def _basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to ``axis`` and to each other."""
    e1 = np.cross(axis, [0.0, 1.0, 0.0] if abs(axis[1]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


def ball_outline(camera: CameraCalibration, range_m: np.ndarray, centre: np.ndarray, radius: float) -> Outline | None:
    """Cone of the ball's outline around the fitted ``centre`` (3,) (camera frame, m), from the measured range image
    (H, W) metres (NaN = no depth); None when too little of the outline is seen against a background."""
    h, w = range_m.shape
    dist = float(np.linalg.norm(centre))
    if dist <= radius * 1.2:
        return None
    f = float(np.sqrt(camera.matrix[0, 0] * camera.matrix[1, 1]))
    alpha0 = float(np.arcsin(radius / dist))
    u0 = centre / dist
    rays_all = pixel_rays(camera)
    uv = camera.matrix[:2, :2] @ (centre[:2] / centre[2]) + camera.matrix[:2, 2]
    half = f * np.tan(alpha0) * 1.4 + 4
    c0, c1 = int(max(1, np.floor(uv[0] - half))), int(min(w - 1, np.ceil(uv[0] + half) + 1))
    r0, r1 = int(max(1, np.floor(uv[1] - half))), int(min(h - 1, np.ceil(uv[1] + half) + 1))
    if c1 - c0 < 3 or r1 - r0 < 3:
        return None
    d = rays_all[r0 - 1:r1 + 1, c0 - 1:c1 + 1]
    d = d / np.linalg.norm(d, axis=2, keepdims=True)
    rng = range_m[r0 - 1:r1 + 1, c0 - 1:c1 + 1]
    pts = d * rng[..., None]
    on = np.isfinite(rng) & (np.abs(np.linalg.norm(pts - centre, axis=2) - radius) < SHELL) & (rng < dist)
    found = []
    inner = (slice(1, -1), slice(1, -1))
    for dv, du in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        nb_r = np.roll(rng, (-dv, -du), axis=(0, 1))
        nb_d = np.roll(d, (-dv, -du), axis=(0, 1))
        with np.errstate(invalid="ignore"):
            # the ball ends where the neighbour sees farther, or has no depth (the sensor drops the mixed pixels of the rim)
            edge = on & (~np.isfinite(nb_r) | (nb_r > rng + BEHIND))
        e = edge[inner]
        if e.any():
            mid = (d[inner][e] + nb_d[inner][e]) / 2.0
            found.append(mid / np.linalg.norm(mid, axis=1, keepdims=True))
    if not found:
        return None
    rays = np.vstack(found)
    rays = rays[np.abs(_angles(rays, u0) - alpha0) * f < RIM_WINDOW_PX]
    if len(rays) < MIN_RAYS:
        return None
    e1, e2 = _basis(u0)
    az = np.floor((np.arctan2(rays @ e2, rays @ e1) + np.pi) / (2 * np.pi) * SECTORS).astype(int) % SECTORS
    if len(np.unique(az)) < MIN_SECTORS:
        return None

    def axis_of(x: np.ndarray) -> np.ndarray:
        a = u0 + x[0] * e1 + x[1] * e2
        return a / np.linalg.norm(a)

    def residual(x: np.ndarray) -> np.ndarray:
        # angle of each outline ray from the cone's axis minus the cone's half-angle
        return _angles(rays, axis_of(x)) - x[2]

    sol = least_squares(residual, np.array([0.0, 0.0, alpha0]), loss="soft_l1", f_scale=0.5 / f)
    res = sol.fun
    dof = max(1, len(res) - 3)
    s2 = float(np.sum(res**2) / dof)
    cov = np.linalg.pinv(sol.jac.T @ sol.jac) * s2
    sigma = float(np.sqrt(max(cov[0, 0], cov[1, 1])))
    return Outline(axis_of(sol.x), float(sol.x[2]), sigma, len(rays), float(np.sqrt(np.mean(res**2))))
