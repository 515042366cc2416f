"""Coarse extrinsics from one sphere seen at several positions by every camera (thesis §2.2.2 "Alignement brut").

Each camera finds the ball's centre at each position in its own OpenCV frame
(``locate_sphere``).  The world frame is defined by the positions themselves:
position 1 is the origin, position 2 gives +X, position 3 the +Y side
(orthogonalised), Z = X × Y is up.  Because the ball sits on a stand, its
centre is ``centre_height`` above the floor, so the world origin is the floor
point under position 1 (DESIGN.md: origin on the floor) — the stand must have
the same height at every position so that the plane of the centres is level.

With more than three positions every one is used: the cameras' centre sets are
aligned to their consensus (generalised Procrustes, a few rounds of Kabsch),
the frame is placed on the consensus, and each camera's pose T_world_camera is
its Kabsch fit to the consensus.  Leave-one-out residuals say how much each
position is trusted.  Points are metres; camera frames are OpenCV axes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calibration.backproject import depth_to_metres, depth_to_points_image
from calibration.camera import CameraCalibration
from calibration.frames import invert_pose, make_pose, transform_points
from calibration.rigid import check_not_collinear, fit_rigid, leave_one_out
from calibration.sphere import SphereFit, crop_box, ransac_sphere
from tracking.errors import CalibrationError

#: The third position must stand at least this far off the line through the first two (sine of the angle).
MIN_FRAME_SINE = np.sin(np.radians(10.0))
#: Rounds of consensus alignment.
PROCRUSTES_ROUNDS = 10


def sphere_points(camera: CameraCalibration, depth_image: np.ndarray, background: np.ndarray | None = None,
                  margin: float = 0.05, box: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """(M, 3) candidate sphere points of one depth image, OpenCV camera metres.

    background : empty-scene depth image of the same camera; pixels within ``margin`` of it are dropped
    box : (lower, upper) camera-frame crop box, metres, or None for no box
    """
    pts = depth_to_points_image(camera, depth_image)
    keep = np.isfinite(pts).all(axis=2)
    if background is not None:
        z, zb = depth_to_metres(depth_image), depth_to_metres(background)
        keep &= ~(np.isfinite(zb) & (z > zb - margin))
    cloud = pts[keep]
    if box is not None:
        cloud = crop_box(cloud, box[0], box[1])
    return cloud


def locate_sphere(camera: CameraCalibration, depth_image: np.ndarray, rng: np.random.Generator, radius: float, band: float,
                  known_radius: bool = True, background: np.ndarray | None = None, margin: float = 0.05,
                  box: tuple[np.ndarray, np.ndarray] | None = None, min_points: int = 60, confidence: float = 0.999,
                  max_iterations: int = 2000, what: str = "sphere") -> SphereFit:
    """Centre of the calibration ball in one depth image (OpenCV camera frame, metres); CalibrationError naming ``what`` if absent."""
    cloud = sphere_points(camera, depth_image, background, margin, box)
    fit = ransac_sphere(cloud, rng, band, radius if known_radius else None, confidence=confidence, max_iterations=max_iterations,
                        min_inliers=min_points, what=what)
    if abs(fit.free_radius - radius) > 0.3 * radius:
        raise CalibrationError(f"{what}: the fitted ball has radius {fit.free_radius * 1000:.0f} mm, expected {radius * 1000:.0f} mm")
    return fit


def world_from_positions(centres: np.ndarray, centre_height: float, what: str = "world frame") -> np.ndarray:
    """(4, 4) T_world_frame from sphere centres (N ≥ 3, 3) given in some frame: origin on the floor under centre 1.

    x̂ = (c2 − c1)/‖·‖ ;  ŷ = (c3 − c1) − ((c3 − c1)·x̂) x̂, normalised ;  ẑ = x̂ × ŷ ;  o = c1 − h ẑ
    """
    c = np.asarray(centres, dtype=np.float64)
    if len(c) < 3:
        raise CalibrationError(f"{what}: need at least 3 sphere positions, got {len(c)}")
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
    residuals : name → (N,) ‖T c_i − b_i‖, metres;  loo : name → (N,) leave-one-out residuals, metres
    """

    poses: dict[str, np.ndarray]
    world_positions: np.ndarray
    residuals: dict[str, np.ndarray]
    loo: dict[str, np.ndarray]
    centres: dict[str, np.ndarray] = field(default_factory=dict)

    def camera(self, camera: CameraCalibration) -> CameraCalibration:
        """``camera`` with its extrinsics replaced by this result's."""
        from dataclasses import replace

        from calibration.frames import matrix_to_rodrigues

        t_cw = invert_pose(self.poses[camera.name])
        return replace(camera, rotation=matrix_to_rodrigues(t_cw[:3, :3]), translation=t_cw[:3, 3])


def coarse_extrinsics(centres: dict[str, np.ndarray], centre_height: float) -> CoarseExtrinsics:
    """Camera poses from sphere centres (each camera: (N, 3) in its OpenCV frame, same position order).

    Raises CalibrationError naming the camera for fewer than 3 positions, collinear positions or a reflected fit.
    """
    names = list(centres)
    if not names:
        raise CalibrationError("extrinsics: no camera saw the sphere")
    n = len(centres[names[0]])
    for name in names:
        a = np.asarray(centres[name], dtype=np.float64)
        if a.shape != (n, 3):
            raise CalibrationError(f"extrinsics: camera {name!r} has {len(a)} sphere positions, the others {n}")
        check_not_collinear(a, f"extrinsics of camera {name!r}")
    a_sets = {k: np.asarray(v, dtype=np.float64) for k, v in centres.items()}
    # Generalised Procrustes: start in camera 1's frame, then align every camera to the running consensus.
    consensus = a_sets[names[0]].copy()
    poses: dict[str, np.ndarray] = {}
    for _ in range(PROCRUSTES_ROUNDS):
        poses = {k: fit_rigid(a, consensus, what=f"extrinsics of camera {k!r}").pose for k, a in a_sets.items()}
        consensus = np.mean([transform_points(poses[k], a_sets[k]) for k in names], axis=0)
    t_world_cons = world_from_positions(consensus, centre_height, "extrinsics world frame")
    world = transform_points(t_world_cons, consensus)
    out_poses, res, loo = {}, {}, {}
    for k in names:
        fit = fit_rigid(a_sets[k], world, what=f"extrinsics of camera {k!r}")
        out_poses[k] = fit.pose
        res[k] = fit.residuals
        loo[k] = leave_one_out(a_sets[k], world, what=f"extrinsics of camera {k!r}") if n > 3 else np.full(n, np.nan)
    return CoarseExtrinsics(out_poses, world, res, loo, a_sets)


def sphere_residuals(cameras: list[CameraCalibration], centres: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Re-measure agreement: world centres per camera → (N, 3) mean centres and each camera's (N,) distance to the mean, metres."""
    world = {c.name: c.camera_to_world(np.asarray(centres[c.name])) for c in cameras if c.name in centres}
    if not world:
        raise CalibrationError("check: none of the calibrated cameras saw the sphere")
    mean = np.mean(list(world.values()), axis=0)
    return mean, {k: np.linalg.norm(v - mean, axis=1) for k, v in world.items()}
