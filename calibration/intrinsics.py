"""Depth-camera intrinsics from a holed plate, and the time-of-flight depth offset (thesis §2.2.1).

Each depth image is segmented by depth to keep the plate (the largest surface
in a band around the nearest big surface), the holes are the plate's inner
contours, an ellipse is fitted to each (Fitzgibbon, ``cv2.fitEllipse``; only
its centre is used) and the centres are ordered into the plate's grid through
the homography of the hole grid's outer corners.  Zhang's method
(``cv2.calibrateCameraExtended``: k1 k2 p1 p2 k3) then gives K, the
distortion, per-view errors and parameter standard deviations; views whose
error stands out are dropped and the rest re-calibrated.

The hole centres seen through a plate of thickness e lie on its mid-plane, so
Zhang's plate pose is the mid-plane's; the plate surface the sensor measures is
e/2 nearer.  The depth offset is the median, over plate pixels of every view,
of measured range − range to that front face along the pixel's ray.
Image arrays are (rows = v, columns = u); 3-D in OpenCV camera axes, metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from itertools import combinations

import cv2
import numpy as np

from calibration.backproject import depth_to_metres, pixel_rays
from calibration.camera import CameraCalibration
from tracking.errors import CalibrationError

#: Depth band kept around the plate surface, metres (plate tilt spreads its depth over this).
PLATE_BAND = 0.6
#: A hole contour needs this many points for an ellipse fit.
MIN_CONTOUR_POINTS = 6
#: Grid assignment: a centre farther than this (fraction of the spacing) from its grid node is not a hole.
GRID_TOLERANCE = 0.3
#: Plate ranges must spread this much (std, metres) to separate the depth offset from a scale error.
MIN_RANGE_SPREAD = 0.15
#: Rounds of perspective-bias correction of the hole centres.
BIAS_ROUNDS = 2
#: Pixels of plate kept away from plate and hole edges for the depth-offset estimate.
OFFSET_ERODE = 3


@dataclass(frozen=True)
class PlateGeometry:
    """Holed calibration plate: ``cols`` × ``rows`` holes, ``spacing`` apart, radius and thickness, metres."""

    cols: int
    rows: int
    spacing: float
    hole_radius: float
    thickness: float

    def object_points(self) -> np.ndarray:
        """(rows·cols, 3) float32 hole centres on the mid-plane, plate frame (x along a row, y down the columns), metres."""
        gx, gy = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        return (np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)]) * self.spacing).astype(np.float32)


@dataclass(frozen=True, eq=False)
class PlateDetection:
    """Hole centres of one view in grid order: ``centres`` (rows·cols, 2) px; ``plate_mask`` (H, W) bool."""

    centres: np.ndarray
    plate_mask: np.ndarray


@dataclass(frozen=True, eq=False)
class IntrinsicsResult:
    """Outcome of an intrinsic calibration of one camera.

    camera : the camera with its new matrix, distortions and depth_offset
    rms_px : overall reprojection RMS, pixels; per_view_px : (V,) per accepted view
    std_intrinsics : (fx, fy, cx, cy, k1, k2, p1, p2, k3) standard deviations
    used, rejected : view indices accepted / rejected with reasons
    depth_offset_std_mm : spread of per-view offsets, millimetres
    range_scale_ppm : offset growth with range (focal or depth-scale disagreement), parts per million
    """

    camera: CameraCalibration
    rms_px: float
    per_view_px: np.ndarray
    std_intrinsics: np.ndarray
    used: tuple[int, ...]
    rejected: dict[int, str] = field(default_factory=dict)
    depth_offset_std_mm: float = 0.0
    plate_poses: tuple[np.ndarray, ...] = ()
    range_scale_ppm: float = 0.0


def segment_plate(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) bool mask of the plate: the largest connected surface within a depth band above the nearest return."""
    valid = np.isfinite(depth_m)
    if valid.sum() < 100:
        return np.zeros(depth_m.shape, dtype=bool)
    near = np.nanpercentile(depth_m, 1.0)
    band = valid & (depth_m < near + PLATE_BAND)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(band.astype(np.uint8), connectivity=4)
    if n < 2:
        return np.zeros(depth_m.shape, dtype=bool)
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == biggest


def hole_centres(plate_mask: np.ndarray, min_area: int = 6) -> np.ndarray:
    """(M, 2) centres of the holes of a plate mask: ellipse fits to the inner contours, pixels (u, v)."""
    filled = plate_mask.astype(np.uint8)
    contours, hierarchy = cv2.findContours(filled, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if hierarchy is None:
        return np.zeros((0, 2))
    centres = []
    for contour, h in zip(contours, hierarchy[0]):
        if h[3] < 0 or len(contour) < MIN_CONTOUR_POINTS or cv2.contourArea(contour) < min_area:
            continue  # outer contours and specks
        # The contour runs along the plate pixels bordering the hole; its ellipse centre is the hole's.
        (cx, cy), (a, b), _ = cv2.fitEllipse(contour.astype(np.float32))
        if min(a, b) > 0 and max(a, b) / min(a, b) < 4.0:
            centres.append((cx, cy))
    return np.asarray(centres, dtype=np.float64).reshape(-1, 2)


def order_grid(centres: np.ndarray, cols: int, rows: int) -> np.ndarray | None:
    """Order (cols·rows, 2) hole centres into the grid (row-major), or None when they do not form it.

    The four hull corners spanning the largest quadrilateral are the grid corners; their clockwise
    order in the image (v down) matches the plate frame's (x right, y down), so the labelling never
    mirrors.  Of the four cyclic choices of the first corner, the one whose homography lands every
    centre on a distinct grid node wins (ties: the smallest residual).
    """
    n = cols * rows
    if len(centres) != n:
        return None
    # OpenCV's "clockwise" assumes y up; with the image's y down, clockwise=False runs clockwise on screen.
    hull = cv2.convexHull(centres.astype(np.float32), clockwise=False).reshape(-1, 2).astype(np.float64)
    if len(hull) < 4:
        return None
    best_area, quad = -1.0, None
    for combo in combinations(range(len(hull)), 4):
        q = hull[list(combo)]
        x, y = q[:, 0], q[:, 1]
        area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
        if area > best_area:
            best_area, quad = area, q
    grid_corners = np.array([[0, 0], [cols - 1, 0], [cols - 1, rows - 1], [0, rows - 1]], dtype=np.float64)
    best: tuple[float, np.ndarray] | None = None
    for k in range(4):
        corners = np.roll(quad, -k, axis=0)
        h = cv2.getPerspectiveTransform(corners.astype(np.float32), grid_corners.astype(np.float32))
        g = cv2.perspectiveTransform(centres.reshape(-1, 1, 2), h).reshape(-1, 2)
        idx = np.round(g)
        err = np.abs(g - idx).max()
        inside = (idx[:, 0] >= 0) & (idx[:, 0] < cols) & (idx[:, 1] >= 0) & (idx[:, 1] < rows)
        flat = (idx[:, 1] * cols + idx[:, 0]).astype(int)
        if err > GRID_TOLERANCE or not inside.all() or len(set(flat.tolist())) != n:
            continue
        if best is None or err < best[0]:
            ordered = np.zeros((n, 2))
            ordered[flat] = centres
            best = (err, ordered)
    return None if best is None else best[1]


def detect_plate(depth_image: np.ndarray, plate: PlateGeometry) -> PlateDetection | None:
    """Find the plate's holes in one depth image; None when the full grid is not seen."""
    depth_m = depth_to_metres(depth_image)
    mask = segment_plate(depth_m)
    if mask.sum() < 200:
        return None
    # Fill the plate's outline, then holes = outline − plate: keeps holes cut by flying pixels closed.
    centres = hole_centres(mask)
    ordered = order_grid(centres, plate.cols, plate.rows)
    return None if ordered is None else PlateDetection(ordered, mask)


def centre_bias(camera_matrix: np.ndarray, dist: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, plate: PlateGeometry,
                samples: int = 48) -> np.ndarray:
    """(rows·cols, 2) perspective bias of the detected hole centres, pixels.

    The centre of the ellipse a circle projects to is not the projection of the circle's centre (the
    nearer half looks bigger).  The hole opening seen through the plate is the overlap of its front
    and back circles, whose centre is near the mid-point of their two ellipse centres; the bias is
    that point minus the projected mid-plane centre, to be subtracted from detections.
    """
    obj = plate.object_points().astype(np.float64)
    a = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    ring = np.column_stack([np.cos(a), np.sin(a)]) * plate.hole_radius
    ellipse_centres = np.zeros((len(obj), 2))
    for z in (-plate.thickness / 2.0, plate.thickness / 2.0):
        pts = (obj[:, None, :2] + ring[None]).reshape(-1, 2)
        pts3 = np.column_stack([pts, np.full(len(pts), z)])
        uv, _ = cv2.projectPoints(pts3, rvec, tvec, camera_matrix, dist)
        uv = uv.reshape(len(obj), samples, 2).astype(np.float32)
        ellipse_centres += np.array([cv2.fitEllipse(u)[0] for u in uv]) / 2.0
    centre_uv, _ = cv2.projectPoints(obj, rvec, tvec, camera_matrix, dist)
    return ellipse_centres - centre_uv.reshape(-1, 2)


def _calibrate(obj: list, img: list, size: tuple[int, int]) -> tuple:
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    return cv2.calibrateCameraExtended(obj, img, size, None, None, flags=0, criteria=criteria)


def plate_front_offset(camera: CameraCalibration, depth_image: np.ndarray, mask: np.ndarray, rvec: np.ndarray, tvec: np.ndarray,
                       thickness: float) -> np.ndarray:
    """Per-pixel (measured range − true range to the plate's front face), metres, over eroded plate pixels."""
    r = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0]
    n = r[:, 2]
    p_mid = np.asarray(tvec, dtype=np.float64).reshape(3)
    if n @ p_mid < 0:
        n = -n  # n points away from the camera
    # front face: n·p = n·p_mid − e/2 ; along unit ray û: range = (n·p_mid − e/2) / (n·û)
    d_front = n @ p_mid - thickness / 2.0
    core = cv2.erode(mask.astype(np.uint8), np.ones((2 * OFFSET_ERODE + 1,) * 2, np.uint8)).astype(bool)
    z = depth_to_metres(depth_image)
    keep = core & np.isfinite(z)
    rays = pixel_rays(camera)[keep]
    norm = np.linalg.norm(rays, axis=1)
    measured = z[keep] * norm
    true = d_front / ((rays @ n) / norm)
    return measured - true


def offset_from_views(offsets: np.ndarray, ranges: np.ndarray) -> tuple[float, float]:
    """Depth offset (m) and range-proportional disagreement (dimensionless) from per-view offsets at plate ranges (m).

    A focal-length error scales every plate pose, so it shows up as an offset growing with range:
    offset_i = b + c · range_i.  With views spread in range, the intercept b is the sensor's constant
    bias free of that scale error; otherwise the median of the views is used (c = 0).
    """
    if len(offsets) == 0:
        return 0.0, 0.0
    if len(offsets) < 6 or np.std(ranges) < MIN_RANGE_SPREAD:
        return float(np.median(offsets)), 0.0
    keep = np.ones(len(offsets), dtype=bool)
    for _ in range(3):
        c, b = np.polyfit(ranges[keep], offsets[keep], 1)
        res = offsets - (b + c * ranges)
        mad = np.median(np.abs(res[keep])) + 1e-4
        keep = np.abs(res) < 4.0 * mad
    return float(b), float(c)


def calibrate_intrinsics(camera: CameraCalibration, depth_images: list[np.ndarray], plate: PlateGeometry, min_views: int = 8,
                         view_max_px: float = 0.6) -> IntrinsicsResult:
    """Zhang calibration of one depth camera from depth images of the holed plate, plus its depth offset.

    camera : the camera to update (its name and size are used; its intrinsics are replaced)
    depth_images : (H, W) depth images, uint16 mm or float metres
    returns : IntrinsicsResult; raises CalibrationError naming the camera when too few views are usable
    """
    where = f"intrinsics of camera {camera.name!r}"
    w, h = camera.size
    obj_pts = plate.object_points()
    rejected: dict[int, str] = {}
    views: list[int] = []
    detections: list[PlateDetection] = []
    for i, img in enumerate(depth_images):
        if img.shape != (h, w):
            rejected[i] = f"image is {img.shape[1]}x{img.shape[0]}, expected {w}x{h}"
            continue
        det = detect_plate(img, plate)
        if det is None:
            rejected[i] = f"plate with {plate.cols}x{plate.rows} holes not found"
            continue
        views.append(i)
        detections.append(det)
    if len(views) < min_views:
        raise CalibrationError(f"{where}: only {len(views)} of {len(depth_images)} views show the whole plate, need {min_views}")
    keep = list(range(len(views)))
    bias = {k: np.zeros_like(detections[k].centres) for k in keep}
    for round_ in range(3 + BIAS_ROUNDS):
        obj = [obj_pts] * len(keep)
        img = [(detections[k].centres - bias[k]).astype(np.float32).reshape(-1, 1, 2) for k in keep]
        rms, k_mat, dist, rvecs, tvecs, std_in, _, per_view = _calibrate(obj, img, (w, h))
        if round_ < BIAS_ROUNDS:
            # Re-calibrate on centres corrected for the perspective bias predicted by the current estimate.
            bias = {k: centre_bias(k_mat, dist, rvecs[j], tvecs[j], plate) for j, k in enumerate(keep)}
            continue
        per_view = per_view.ravel()
        limit = max(view_max_px, 3.0 * float(np.median(per_view)))
        bad = [keep[j] for j in np.nonzero(per_view > limit)[0]]
        if not bad:
            break
        for b in bad:
            rejected[views[b]] = f"reprojection error {per_view[keep.index(b)]:.2f} px above {limit:.2f} px"
        keep = [k for k in keep if k not in bad]
        if len(keep) < min_views:
            raise CalibrationError(f"{where}: only {len(keep)} views left after rejecting inconsistent ones, need {min_views}")
    new = replace(camera, matrix=k_mat, distortions=dist.ravel()[:5], depth_offset=0.0)
    offsets, ranges = [], []
    for j, k in enumerate(keep):
        diff = plate_front_offset(new, depth_images[views[k]], detections[k].plate_mask, rvecs[j], tvecs[j], plate.thickness)
        if len(diff):
            offsets.append(float(np.median(diff)))
            ranges.append(float(np.linalg.norm(tvecs[j])))
    offset, slope = offset_from_views(np.asarray(offsets), np.asarray(ranges))
    if abs(offset) > 0.2:
        raise CalibrationError(f"{where}: depth offset {offset * 1000:.0f} mm is implausible (check the plate thickness and spacing)")
    poses = tuple(np.hstack([cv2.Rodrigues(r)[0], t.reshape(3, 1)]) for r, t in zip(rvecs, tvecs))
    return IntrinsicsResult(replace(new, depth_offset=offset), float(rms), per_view, std_in.ravel()[:9],
                            tuple(views[k] for k in keep), rejected, float(np.std(offsets) * 1000.0) if offsets else 0.0, poses,
                            slope * 1e6)
