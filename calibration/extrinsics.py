"""Coarse extrinsics from one sphere seen at several positions by the cameras (thesis §2.2.2 "Alignement brut").

Each camera finds the ball's centre at each position in its own OpenCV frame
(``locate_sphere``, built on ``calibration.spherefind``: clutter and no
background are fine; a position where the ball is hidden is dropped for that
camera, a NaN row).  The world frame is defined by the positions themselves:
position 1 is the origin, position 2 gives +X, position 3 the +Y side
(orthogonalised), Z = X × Y is up.  Because the ball sits on a stand, its
centre is ``centre_height`` above the floor, so the world origin is the floor
point under position 1 (DESIGN.md: origin on the floor) — the stand must have
the same height at positions 1–3 so that the plane of their centres is level.

Every position a camera saw is used: the cameras' centre sets are aligned to
their consensus (generalised Procrustes, a few rounds of Kabsch, missing
positions skipped), the frame is placed on the consensus, and each camera's
pose T_world_camera is its Kabsch fit to it.  Leave-one-out residuals say how
much each position is trusted.  The 95 % error bounds and the pose covariance
come from a parametric bootstrap of the whole solve: every sample redraws each
centre from its fit covariance plus an isotropic error the fits do not see
(sized so that the residuals are as large as predicted), each camera's focal lengths and principal point from the intrinsics
step's standard deviations, and its depth offset from its standard deviation.
Points are metres; camera frames are OpenCV axes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import brentq

from calibration.camera import CameraCalibration
from calibration.frames import invert_pose, make_pose, matrix_to_rodrigues, transform_points
from calibration.rigid import check_not_collinear, fit_rigid, leave_one_out
from calibration.spherefind import BallOccluded, SphereDetection, find_sphere
from calibration.uncertainty import LENS_RESPONSE, RAY_COVARIANCE, covariance_from_samples, error_bounds, pose_deltas, with_covariance
from tracking.errors import CalibrationError

#: The third position must stand at least this far off the line through the first two (sine of the angle).
MIN_FRAME_SINE = np.sin(np.radians(10.0))
#: Rounds of consensus alignment.
PROCRUSTES_ROUNDS = 10
#: Bootstrap samples of the error bounds.
SAMPLES = 200

__all__ = ["BallOccluded", "CoarseExtrinsics", "coarse_extrinsics", "locate_sphere", "sphere_residuals", "world_from_positions"]


def locate_sphere(camera: CameraCalibration, depth_image: np.ndarray, rng: np.random.Generator, radius: float, band: float,
                  background: np.ndarray | None = None, margin: float = 0.05, box: tuple[np.ndarray, np.ndarray] | None = None,
                  min_points: int = 60, max_occlusion: float = 0.3, what: str = "sphere", max_radius_error: float | None = None,
                  confidence: float = 0.999, max_iterations: int = 2000, disturbed_ok: bool = False) -> SphereDetection:
    """Centre of the calibration ball in one depth image (OpenCV camera frame, metres).

    Raises BallOccluded when something nearer hides more than ``max_occlusion`` of it, CalibrationError naming
    ``what`` when it is not there.
    """
    return find_sphere(camera, depth_image, radius, band, rng, background, margin, box, min_points, max_occlusion, what, max_radius_error,
                       confidence, max_iterations, disturbed_ok)


def world_from_positions(centres: np.ndarray, centre_height: float, what: str = "world frame") -> np.ndarray:
    """(4, 4) T_world_frame from sphere centres (N ≥ 3, 3) given in some frame: origin on the floor under centre 1.

    x̂ = (c2 − c1)/‖·‖ ;  ŷ = (c3 − c1) − ((c3 − c1)·x̂) x̂, normalised ;  ẑ = x̂ × ŷ ;  o = c1 − h ẑ
    """
    c = np.asarray(centres, dtype=np.float64)
    if len(c) < 3:
        raise CalibrationError(f"{what}: need at least 3 sphere positions, got {len(c)}")
    if not np.isfinite(c[:3]).all():
        missing = [str(i + 1) for i in range(3) if not np.isfinite(c[i]).all()]
        raise CalibrationError(f"{what}: no camera saw the ball at position {', '.join(missing)}, which defines the world frame")
    x = c[1] - c[0]
    if np.linalg.norm(x) < 0.2:
        raise CalibrationError(f"{what}: sphere positions 1 and 2 are only {np.linalg.norm(x) * 1000:.0f} mm apart; place them at least 0.2 m apart")
    x /= np.linalg.norm(x)
    v = c[2] - c[0]
    y = v - (v @ x) * x
    if np.linalg.norm(y) < MIN_FRAME_SINE * np.linalg.norm(v):
        raise CalibrationError(f"{what}: sphere positions 1, 2 and 3 are (nearly) collinear, so they cannot define the world's Y axis")
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    origin = c[0] - centre_height * z
    t_frame_world = make_pose(np.column_stack([x, y, z]), origin)  # world → frame
    return invert_pose(t_frame_world)


@dataclass(frozen=True, eq=False)
class CoarseExtrinsics:
    """Coarse extrinsics of every camera.

    poses : name → (4, 4) T_world_camera (OpenCV camera → world), metres
    world_positions : (N, 3) consensus sphere centres in world, metres
    residuals : name → (N,) ‖T c_i − b_i‖, metres (NaN where the camera did not see position i)
    loo : name → (N,) leave-one-out residuals, metres
    bounds : name → (position m, rotation deg) 95 % error bounds;  covariances : name → (6, 6) pose covariance
    extra_sigma : σ (m, per axis) of the centre error the sphere fits do not see, added to their covariances so that the
        residuals are as large as the centres' covariances predict (0 when the fits' own covariances explain them)
    ray_covariances : name → (6, 6) pose covariance left once the pose's response to its own lens error is taken out
    lens_responses : name → (6, 4) that response: pose correction per pixel of (δfx, δfy, δcx, δcy)
    """

    poses: dict[str, np.ndarray]
    world_positions: np.ndarray
    residuals: dict[str, np.ndarray]
    loo: dict[str, np.ndarray]
    centres: dict[str, np.ndarray] = field(default_factory=dict)
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    covariances: dict[str, np.ndarray] = field(default_factory=dict)
    extra_sigma: float = 0.0
    ray_covariances: dict[str, np.ndarray] = field(default_factory=dict)
    lens_responses: dict[str, np.ndarray] = field(default_factory=dict)

    def camera(self, camera: CameraCalibration) -> CameraCalibration:
        """``camera`` with its extrinsics (and pose covariance, when estimated) replaced by this result's."""
        t_cw = invert_pose(self.poses[camera.name])
        placed = replace(camera, rotation=matrix_to_rodrigues(t_cw[:3, :3]), translation=t_cw[:3, 3])
        placed = with_covariance(placed, self.covariances.get(camera.name))
        placed = with_covariance(placed, self.ray_covariances.get(camera.name), RAY_COVARIANCE)
        return with_covariance(placed, self.lens_responses.get(camera.name), LENS_RESPONSE)


def _solve(sets: dict[str, np.ndarray], centre_height: float) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Consensus alignment with missing positions, then the world frame: poses T_world_camera and world centres (N, 3)."""
    names = list(sets)
    seen = {k: np.isfinite(v).all(axis=1) for k, v in sets.items()}
    first = max(names, key=lambda k: seen[k].sum())
    consensus = sets[first].copy()
    poses: dict[str, np.ndarray] = {}
    for _ in range(PROCRUSTES_ROUNDS):
        known = np.isfinite(consensus).all(axis=1)
        poses = {k: fit_rigid(a[seen[k] & known], consensus[seen[k] & known], what=f"extrinsics of camera {k!r}").pose for k, a in sets.items()}
        moved = np.array([np.where(seen[k][:, None], transform_points(poses[k], np.nan_to_num(sets[k])), np.nan) for k in names])
        consensus = _nanmean(moved)
    t_world_cons = world_from_positions(consensus, centre_height, "extrinsics world frame")
    world = transform_points(t_world_cons, consensus)
    return {k: fit_rigid(sets[k][seen[k]], world[seen[k]], what=f"extrinsics of camera {k!r}").pose for k in names}, world


def _extra_sigma(poses: dict[str, np.ndarray], sets: dict[str, np.ndarray], world: np.ndarray, covs: dict[str, np.ndarray]) -> float:
    """σ (m) of an isotropic centre error added to every fit covariance so that the residuals' χ² equals its dof.

    A sphere fit's covariance is its points' noise only; what moves a ball centre on a real capture (multipath from
    the floor, a range error varying with range, a lens error at that pixel) is a few millimetres and has none of
    that covariance's shape.  Scaling the fit covariances to the residuals stretches their long axes by the factor
    their short axes need; an added isotropic term does not.  dof: 3 per observation − 6 per camera − 3 per position
    + 6 (the world frame is set by the positions themselves).
    """
    terms = []
    for k, a in sets.items():
        r3 = poses[k][:3, :3]
        for i in np.nonzero(np.isfinite(a).all(axis=1))[0]:
            terms.append((transform_points(poses[k], a[i]) - world[i], r3 @ covs[k][i] @ r3.T))
    dof = 3 * len(terms) - 6 * len(sets) - 3 * len(world) + 6
    if dof <= 0:
        return 0.0

    def excess(var: float) -> float:
        return sum(float(r @ np.linalg.solve(c + var * np.eye(3), r)) for r, c in terms) - dof

    if excess(0.0) <= 0:
        return 0.0
    # χ²(v) ≤ Σ|r|²/v, so at v = Σ|r|²/dof it is at most dof: the root lies in [0, that]
    high = sum(float(r @ r) for r, _ in terms) / dof
    return float(np.sqrt(brentq(excess, 0.0, high, xtol=1e-12)))


def _nanmean(stack: np.ndarray) -> np.ndarray:
    """Mean over axis 0 ignoring NaN, NaN where every entry is NaN (no warning)."""
    ok = np.isfinite(stack)
    total = np.where(ok, stack, 0.0).sum(axis=0)
    count = ok.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _shift_intrinsics(centres: np.ndarray, camera: CameraCalibration | None, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame centres (N, 3) as they would be with intrinsics off by one draw of their standard deviations:
    the pixel stays, the focal lengths and principal point change, and the range moves by a depth-offset draw.
    Also returns the lens draw (δfx, δfy, δcx, δcy), pixels."""
    if camera is None:
        return centres, np.zeros(4)
    std = np.asarray(camera.extra.get("intrinsics_std", [0.0, 0.0, 0.0, 0.0]), dtype=np.float64)
    off_std = float(camera.extra.get("depth_offset_std", 0.0))
    fx, fy = camera.matrix[0, 0], camera.matrix[1, 1]
    d = rng.normal(size=4) * std
    x, y, z = centres[:, 0], centres[:, 1], centres[:, 2]
    # u = fx x/z + cx fixed;  x' = z (u − cx − δcx) / (fx + δfx), i.e. (fx x − z δcx) / (fx + δfx)
    out = np.column_stack([(fx * x - z * d[2]) / (fx + d[0]), (fy * y - z * d[3]) / (fy + d[1]), z])
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.nan_to_num(out / np.linalg.norm(out, axis=1, keepdims=True))
    return out + rng.normal(scale=off_std) * unit, d


def coarse_extrinsics(centres: dict[str, np.ndarray], centre_height: float, covariances: dict[str, np.ndarray] | None = None,
                      cameras: list[CameraCalibration] | None = None, rng: np.random.Generator | None = None) -> CoarseExtrinsics:
    """Camera poses from sphere centres (each camera: (N, 3) in its OpenCV frame, same position order, NaN rows = not seen).

    covariances : name → (N, 3, 3) centre covariances, m² (default: isotropic 0.5 mm); cameras : their intrinsics'
        standard deviations (``intrinsics_std``, ``depth_offset_std`` in ``extra``) enter the error bounds
    rng : draws the bootstrap samples (default seed 0)
    Raises CalibrationError naming the camera for fewer than 3 positions, collinear positions or a reflected fit.
    """
    names = list(centres)
    if not names:
        raise CalibrationError("extrinsics: no camera saw the sphere")
    rng = np.random.default_rng(0) if rng is None else rng
    n = len(centres[names[0]])
    sets = {}
    for name in names:
        a = np.asarray(centres[name], dtype=np.float64)
        if a.shape != (n, 3):
            raise CalibrationError(f"extrinsics: camera {name!r} has {len(a)} sphere positions, the others {n}")
        ok = np.isfinite(a).all(axis=1)
        if ok.sum() < 3:
            raise CalibrationError(f"extrinsics: camera {name!r} saw the ball at only {int(ok.sum())} position(s), need at least 3")
        check_not_collinear(a[ok], f"extrinsics of camera {name!r}")
        sets[name] = a
    poses, world = _solve(sets, centre_height)
    res, loo = {}, {}
    for k in names:
        ok = np.isfinite(sets[k]).all(axis=1)
        res[k] = np.full(n, np.nan)
        res[k][ok] = np.linalg.norm(transform_points(poses[k], sets[k][ok]) - world[ok], axis=1)
        loo[k] = np.full(n, np.nan)
        if ok.sum() > 3:
            loo[k][ok] = leave_one_out(sets[k][ok], world[ok], what=f"extrinsics of camera {k!r}")
    covs = {k: np.asarray(covariances[k]) if covariances and k in covariances else np.tile(np.eye(3) * 0.0005**2, (n, 1, 1))
            for k in names}
    extra = _extra_sigma(poses, sets, world, covs)
    by_name = {c.name: c for c in cameras or []}
    samples: dict[str, list[np.ndarray]] = {k: [] for k in names}
    lens_draws: dict[str, list[np.ndarray]] = {k: [] for k in names}
    for _ in range(SAMPLES):
        drawn, lens = {}, {}
        for k in names:
            shifted, lens[k] = _shift_intrinsics(np.nan_to_num(sets[k]), by_name.get(k), rng)
            noise = np.array([rng.multivariate_normal(np.zeros(3), c + extra**2 * np.eye(3)) for c in covs[k]])
            drawn[k] = np.where(np.isfinite(sets[k]), shifted + noise, np.nan)
        try:
            p, _ = _solve(drawn, centre_height)
        except CalibrationError:
            continue
        for k in names:
            samples[k].append(p[k])
            lens_draws[k].append(lens[k])
    bounds = {k: error_bounds(poses[k], samples[k]) for k in names}
    cov6 = {k: covariance_from_samples(poses[k], samples[k]) for k in names}
    # A camera's pose partly makes up for its lens error (a focal length off by ε puts every ball ε further sideways and
    # the pose turns to meet them); rays cast through that same lens near the balls (the robot's markers) get both
    # errors back, and they cancel.  So the pose's response to the camera's own lens draw is kept apart: δ = J d + ε.
    response, ray6 = {}, {}
    for k in names:
        deltas, draws = pose_deltas(poses[k], samples[k]), np.array(lens_draws[k]).reshape(-1, 4)
        j = np.linalg.lstsq(draws, deltas, rcond=None)[0] if draws.any() else np.zeros((4, 6))
        response[k] = j.T
        rest = deltas - draws @ j
        ray6[k] = np.cov(rest.T) if len(rest) > 1 else np.zeros((6, 6))
    return CoarseExtrinsics(poses, world, res, loo, sets, bounds, cov6, extra, ray6, response)


def sphere_residuals(cameras: list[CameraCalibration], centres: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Re-measure agreement: world centres per camera → (N, 3) mean centres and each camera's (N,) distance to the mean, metres
    (NaN where a camera did not see a position)."""
    world = {c.name: c.camera_to_world(np.asarray(centres[c.name])) for c in cameras if c.name in centres}
    if not world:
        raise CalibrationError("check: none of the calibrated cameras saw the sphere")
    mean = _nanmean(np.array(list(world.values())))
    return mean, {k: np.linalg.norm(v - mean, axis=1) for k, v in world.items()}
