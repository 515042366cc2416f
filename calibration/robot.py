"""Cable-robot frame in the world from three effector markers (thesis §2.2.3).

Repeated at every robot start-up (its frame is where the effector started), so
it uses one IR frame per camera and takes well under a second of compute.
Marker positions in the robot frame are the effector-frame positions (known by
design) carried by the effector pose the robot reports; in the images they are
told apart by their heights.  ``T_world_robot`` is the Kabsch fit robot → world.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calibration.camera import CameraCalibration
from calibration.frames import transform_points
from calibration.markers import background_mask, detect_markers, identify_by_height, triangulate, world_rays
from calibration.rigid import RigidFit, fit_rigid
from tracking.errors import CalibrationError


@dataclass(frozen=True)
class RobotView:
    """What one camera captured: marker-free IR frames, one IR frame with markers, optionally its depth image."""

    camera: str
    background_ir: tuple[np.ndarray, ...]
    ir: np.ndarray
    depth: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class RobotResult:
    """T_world_robot fit (pose (4, 4), residuals m), triangulated markers (3, 3) world m, per-marker pair gaps, cameras used/skipped."""

    fit: RigidFit
    markers_world: np.ndarray
    gaps: tuple[np.ndarray, ...]
    cameras_used: tuple[str, ...]
    skipped: dict[str, str] = field(default_factory=dict)

    @property
    def T_world_robot(self) -> np.ndarray:
        return self.fit.pose


def calibrate_robot(cameras: list[CameraCalibration], views: list[RobotView], markers_robot: np.ndarray, threshold: int,
                    open_kernel: int, dilate: int, marker_radius: float, size_ratio: tuple[float, float], min_gap_deg: float,
                    max_gap: float) -> RobotResult:
    """Triangulate the markers from every camera that sees all of them unambiguously, then fit robot → world.

    markers_robot : (3, 3) marker positions in the robot frame, metres, ordered by increasing height
    A camera that sees too few or too many markers is skipped (and reported); fewer than two usable
    cameras is a CalibrationError naming why each camera was skipped.
    """
    by_name = {c.name: c for c in cameras}
    m = np.asarray(markers_robot, dtype=np.float64)
    count = len(m)
    rays: list[tuple[np.ndarray, np.ndarray]] = []
    used, skipped = [], {}
    for view in views:
        cam = by_name.get(view.camera)
        if cam is None:
            raise CalibrationError(f"robot: camera {view.camera!r} of the capture is not in the calibration (run `rehabvr calibrate extrinsics` first)")
        mask = background_mask(list(view.background_ir), threshold, open_kernel, dilate) if view.background_ir else None
        blobs = detect_markers(cam, view.ir, mask, threshold, marker_radius, size_ratio, view.depth)
        try:
            uv = identify_by_height(cam, blobs, count, min_gap_deg)
        except CalibrationError as exc:
            skipped[cam.name] = str(exc).removeprefix("robot: ")
            continue
        rays.append(world_rays(cam, uv))
        used.append(cam.name)
    if len(rays) < 2:
        why = "; ".join(skipped.values()) or "no camera views in the capture"
        raise CalibrationError(f"robot: fewer than two cameras see all {count} markers ({why})")
    points, gaps = [], []
    for k in range(count):
        tri = triangulate([o for o, _ in rays], [d[k] for _, d in rays], max_gap, what=f"robot marker M{k + 1}")
        points.append(tri.point)
        gaps.append(tri.gaps)
    world = np.array(points)
    fit = fit_rigid(m, world, what="robot T_world_robot")
    return RobotResult(fit, world, tuple(gaps), tuple(used), skipped)


def markers_in_robot_frame(markers_effector: np.ndarray, t_robot_effector: np.ndarray) -> np.ndarray:
    """(3, 3) marker positions in the robot frame from their effector-frame design positions and the effector pose."""
    return transform_points(np.asarray(t_robot_effector, dtype=np.float64), np.asarray(markers_effector, dtype=np.float64))
