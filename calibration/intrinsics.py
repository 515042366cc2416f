"""Depth-camera intrinsics from a holed plate, and the time-of-flight depth offset (thesis §2.2.1).

The holes of every view are found with their grid indices (``calibration.plate``:
a plate partly out of the image or partly hidden counts with the holes it
shows).  Zhang's method (``cv2.calibrateCameraExtended``: k1 k2 p1 p2 k3) gives
a first K, distortion and plate poses; the hole centres are corrected for the
perspective bias of circle centres, views whose error stands out are dropped.

The hole centres seen through a plate of thickness e lie on its mid-plane, so
Zhang's plate pose is the mid-plane's; the plate surface the sensor measures is
e/2 nearer.  A first depth offset is the intercept, against range, of the
per-view median of measured range − range to that front face.  Then the lens,
the offset and every plate pose are refined together on the hole centres and
the measured plate depths (``calibration.platefit``): the depth pins the focal
length's scale, which hole positions alone leave loose on a 512 × 424 image.

Uncertainty: draws from the joint fit's cluster-robust covariance give 95 %
bounds on the focal lengths, the principal point and the depth offset, and on
the direction of the rays through the image corners — where no hole came near
a corner the lens model is extrapolated and that bound shows it (in pixels:
angle × focal length).  Image arrays are (rows = v, columns = u); 3-D in
OpenCV camera axes, metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from calibration.backproject import UNDISTORT_CRITERIA, depth_to_metres, pixel_rays
from calibration.camera import CameraCalibration
from calibration.plate import PlateDetection, PlateGeometry, centre_bias, detect_plate, plate_surface
from calibration.platefit import PlateFit, fit_plate, sample_plate_pixels
from calibration.uncertainty import COVERAGE
from tracking.errors import CalibrationError

__all__ = ["IntrinsicsResult", "PlateDetection", "PlateGeometry", "calibrate_intrinsics", "corner_ray_error_px", "detect_plate",
           "offset_from_views", "plate_front_offset"]

#: Plate ranges must spread this much (std, metres) to separate the depth offset from a scale error.
MIN_RANGE_SPREAD = 0.15
#: Rounds of perspective-bias correction of the hole centres.
BIAS_ROUNDS = 2
#: Pixels of plate kept away from plate and hole edges for the depth-offset estimate.
OFFSET_ERODE = 3
#: A view's depth offset this many robust σ, and at least ODD_OFFSET_M, from the views' median is not the plate's depth.
ODD_OFFSET_MAD = 6.0
ODD_OFFSET_M = 0.03
#: A hole whose reprojection error exceeds max(intrinsics_view_max_px, this × the median hole's) is dropped from its view.
HOLE_MEDIANS = 5.0
#: A focal error shared by every view (a depth-scale error of the plate), 1 σ-like term added in quadrature to the
#: focal bound, percent (see calibrate_intrinsics).
FOCAL_SHARED_PCT = 0.12
#: The joint hole-and-depth fit is kept only when its hole RMS is at most this many times Zhang's (+ 0.05 px).
JOINT_MAX_WORSENING = 1.25
#: Image corners are tested this far inside the border, pixels.
CORNER_INSET = 2.0
#: The image is split into this many cells per side to say which corners held holes.
COVERAGE_CELLS = 4


@dataclass(frozen=True, eq=False)
class IntrinsicsResult:
    """Outcome of an intrinsic calibration of one camera.

    camera : the camera with its new matrix, distortions and depth_offset
    rms_px : overall reprojection RMS, pixels; per_view_px : (V,) per accepted view
    std_intrinsics : (fx, fy, cx, cy, k1, k2, p1, p2, k3) standard deviations (cluster-robust covariance of the joint fit)
    used, rejected : view indices accepted / rejected with reasons;  holes : (V,) holes used per accepted view
    depth_offset_std_mm : spread of per-view offsets, millimetres
    range_scale_ppm : offset growth with range (focal or depth-scale disagreement), parts per million
    focal_bound_pct, principal_bound_px, offset_bound_m, corner_bound_px : 95 % bounds of the errors of
        the focal lengths (worst of fx, fy), the principal point, the depth offset and the corner rays
    corners_covered : how many of the four image corners held holes in an accepted view
    joint_fit : False when the plate's depth disagreed with its holes and Zhang's lens was kept (offset from the views)
    view_offsets_m : (V,) per accepted view, its offset at the pose its holes alone give, minus the fitted offset, m;
        view_offset_sigma_m : their robust spread (it widens offset_bound_m)
    holes_dropped : accepted view index → how many of its labelled holes were dropped as off (the others used)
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
    holes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    focal_bound_pct: float = float("nan")
    principal_bound_px: float = float("nan")
    offset_bound_m: float = float("nan")
    corner_bound_px: float = float("nan")
    corners_covered: int = 0
    parameter_std: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    offset_std_m: float = float("nan")
    joint_fit: bool = True
    view_offsets_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    view_offset_sigma_m: float = 0.0
    holes_dropped: dict[int, int] = field(default_factory=dict)


def _calibrate(obj: list, img: list, size: tuple[int, int], guess: tuple[np.ndarray, np.ndarray] | None = None) -> tuple:
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    if guess is None:
        return cv2.calibrateCameraExtended(obj, img, size, None, None, flags=0, criteria=criteria)
    k, d = guess
    return cv2.calibrateCameraExtended(obj, img, size, k.copy(), d.copy(), flags=cv2.CALIB_USE_INTRINSIC_GUESS, criteria=criteria)


def corner_rays(matrix: np.ndarray, dist: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(4, 3) unit rays through the four image corners (CORNER_INSET inside), OpenCV camera axes."""
    w, h = size
    c = CORNER_INSET
    uv = np.array([[c, c], [w - 1 - c, c], [w - 1 - c, h - 1 - c], [c, h - 1 - c]], dtype=np.float64)
    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), matrix, dist, criteria=UNDISTORT_CRITERIA).reshape(-1, 2)
    d = np.column_stack([xy, np.ones(4)])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def ray_angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) angles between unit rays (N, 3), radians: atan2(‖a × b‖, a · b), exact near zero."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), (a * b).sum(axis=1))


def corner_ray_error_px(a: CameraCalibration, b: CameraCalibration) -> float:
    """Largest angle between two lens models' rays through the image corners, in pixels (angle × a's focal length)."""
    ra, rb = corner_rays(a.matrix, a.distortions, a.size), corner_rays(b.matrix, b.distortions, a.size)
    return float(ray_angles(ra, rb).max() * np.sqrt(a.matrix[0, 0] * a.matrix[1, 1]))


def _corners_covered(points: list[np.ndarray], size: tuple[int, int]) -> int:
    """How many image corner cells (of a COVERAGE_CELLS × COVERAGE_CELLS split) hold at least one hole centre."""
    w, h = size
    allp = np.vstack(points) if points else np.zeros((0, 2))
    cu, cv = np.floor(allp[:, 0] / w * COVERAGE_CELLS), np.floor(allp[:, 1] / h * COVERAGE_CELLS)
    last = COVERAGE_CELLS - 1
    return sum(bool(((cu == i) & (cv == j)).any()) for i, j in ((0, 0), (last, 0), (last, last), (0, last)))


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


def offset_from_views(offsets: np.ndarray, ranges: np.ndarray, with_std: bool = False):
    """Depth offset (m) and range-proportional disagreement c (dimensionless) from per-view offsets at plate ranges (m);
    with ``with_std`` also c's standard error (NaN when c is not estimated).

    A focal-length error scales every plate pose, so it shows up as an offset growing with range:
    offset_i = b + c · range_i.  With views spread in range, the intercept b is the sensor's constant
    bias free of that scale error; otherwise the median of the views is used (c = 0).
    """
    if len(offsets) == 0:
        return (0.0, 0.0, float("nan")) if with_std else (0.0, 0.0)
    if len(offsets) < 6 or np.std(ranges) < MIN_RANGE_SPREAD:
        return (float(np.median(offsets)), 0.0, float("nan")) if with_std else (float(np.median(offsets)), 0.0)
    keep = np.ones(len(offsets), dtype=bool)
    for _ in range(3):
        c, b = np.polyfit(ranges[keep], offsets[keep], 1)
        res = offsets - (b + c * ranges)
        mad = np.median(np.abs(res[keep])) + 1e-4
        keep = np.abs(res) < 4.0 * mad
    if not with_std:
        return float(b), float(c)
    # standard error of the slope: σ_res / sqrt(Σ (r_i − r̄)²)
    r = ranges[keep]
    dof = max(1, keep.sum() - 2)
    sigma = float(np.sqrt(np.sum(((offsets - (b + c * ranges))[keep]) ** 2) / dof))
    return float(b), float(c), sigma / float(np.sqrt(np.sum((r - r.mean()) ** 2)) + 1e-12)


def _offsets(camera: CameraCalibration, images: list[np.ndarray], masks: list[np.ndarray], rvecs, tvecs, thickness: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """Per-view median depth offsets (NaN without plate pixels) and plate ranges, metres."""
    offs, ranges = [], []
    for img, mask, r, t in zip(images, masks, rvecs, tvecs):
        diff = plate_front_offset(camera, img, mask, r, t, thickness)
        offs.append(float(np.median(diff)) if len(diff) else np.nan)
        ranges.append(float(np.linalg.norm(t)))
    return np.asarray(offs), np.asarray(ranges)


def _hole_pose_offset(lens: CameraCalibration, image: np.ndarray, mask: np.ndarray, obj: np.ndarray, centres: np.ndarray,
                      thickness: float) -> float:
    """One view's depth offset (m) at the plate pose its hole centres alone give (``cv2.solvePnP``, lens fixed); NaN if none."""
    ok, r, t = cv2.solvePnP(obj.astype(np.float64), np.asarray(centres, dtype=np.float64).reshape(-1, 2), lens.matrix, lens.distortions)
    if not ok:
        return float("nan")
    diff = plate_front_offset(lens, image, mask, r, t, thickness)
    return float(np.median(diff)) if len(diff) else float("nan")


def _odd_offsets(offsets: np.ndarray) -> np.ndarray:
    """(V,) bool: per-view offsets that are missing or farther than ODD_OFFSET_MAD robust σ (and ODD_OFFSET_M) from their median."""
    finite = np.isfinite(offsets)
    if finite.sum() < 3:
        return ~finite
    med = float(np.median(offsets[finite]))
    sigma = 1.4826 * float(np.median(np.abs(offsets[finite] - med)))
    with np.errstate(invalid="ignore"):
        return ~finite | (np.abs(offsets - med) > max(ODD_OFFSET_MAD * sigma, ODD_OFFSET_M))


def calibrate_intrinsics(camera: CameraCalibration, depth_images: list[np.ndarray], plate: PlateGeometry, min_views: int = 8,
                         view_max_px: float = 0.6, min_holes: int = 12, samples: int = 400,
                         rng: np.random.Generator | None = None) -> IntrinsicsResult:
    """Calibration of one depth camera from depth images of the holed plate: lens and depth offset.

    camera : the camera to update (its name and size are used; its intrinsics are replaced)
    depth_images : (H, W) depth images, uint16 mm or float metres
    min_holes : a view needs this many holes with grid indices;  samples : draws for the 95 % bounds
    returns : IntrinsicsResult; raises CalibrationError naming the camera when too few views are usable
    """
    where = f"intrinsics of camera {camera.name!r}"
    rng = np.random.default_rng(0) if rng is None else rng
    w, h = camera.size
    rejected: dict[int, str] = {}
    views: list[int] = []
    detections: list[PlateDetection] = []
    for i, img in enumerate(depth_images):
        if img.shape != (h, w):
            rejected[i] = f"image is {img.shape[1]}x{img.shape[0]}, expected {w}x{h}"
            continue
        det = detect_plate(img, plate, min_holes)
        if det is None:
            rejected[i] = f"fewer than {min_holes} holes of the {plate.cols}x{plate.rows} plate found"
            continue
        views.append(i)
        detections.append(det)
    if len(views) < min_views:
        raise CalibrationError(f"{where}: only {len(views)} of {len(depth_images)} views show {min_holes} or more of the plate's holes, "
                               f"need {min_views}")
    objects = [plate.grid_points(d.indices) for d in detections]
    keep = list(range(len(views)))
    bias = {k: np.zeros_like(detections[k].centres) for k in keep}
    dropped_holes: dict[int, int] = {}
    # every round after the bias rounds drops a hole or a view, or ends the loop
    for round_ in range(BIAS_ROUNDS + sum(len(d.centres) for d in detections) + 1):
        obj = [objects[k] for k in keep]
        img = [(detections[k].centres - bias[k]).astype(np.float32).reshape(-1, 1, 2) for k in keep]
        rms, k_mat, dist, rvecs, tvecs, std_in, _, per_view = _calibrate(obj, img, (w, h))
        if round_ < BIAS_ROUNDS:
            # Re-calibrate on centres corrected for the perspective bias predicted by the current estimate.
            bias = {k: centre_bias(k_mat, dist, rvecs[j], tvecs[j], plate, objects[k]) for j, k in enumerate(keep)}
            continue
        per_view = per_view.ravel()
        limit = max(view_max_px, 3.0 * float(np.median(per_view)))
        # A few holes of a view can be off (a hole cut by a depth dropout, a glint or the stand, its contour merged with
        # a neighbour's) while the others are right: those holes go, not the view.  Worst hole first, one view at a
        # time, because a bad hole or view bends the lens and inflates every other error; the rest are judged again.
        hole_res = [np.linalg.norm(cv2.projectPoints(o.astype(np.float64), r, t, k_mat, dist)[0].reshape(-1, 2) - im.reshape(-1, 2), axis=1)
                    for o, im, r, t in zip(obj, img, rvecs, tvecs)]
        hole_limit = max(view_max_px, HOLE_MEDIANS * float(np.median(np.concatenate(hole_res))))
        worst_hole = [float(r.max()) for r in hole_res]
        j = int(np.argmax(worst_hole))
        if worst_hole[j] > hole_limit:
            k, bad = keep[j], hole_res[j] > hole_limit
            if (~bad).sum() >= min_holes:
                detections[k] = replace(detections[k], centres=detections[k].centres[~bad], indices=detections[k].indices[~bad])
                objects[k], bias[k] = objects[k][~bad], bias[k][~bad]
                dropped_holes[views[k]] = dropped_holes.get(views[k], 0) + int(bad.sum())
                continue
            rejected[views[k]] = (f"{int(bad.sum())} of its {len(bad)} holes off by more than {hole_limit:.2f} px "
                                  f"(reprojection error {per_view[j]:.2f} px), fewer than {min_holes} left")
            worst = j
        else:
            # One view at a time, the worst first: a badly labelled view bends the lens and inflates every other view's
            # error, so after it goes the others are judged again.
            worst = int(np.argmax(per_view))
            if per_view[worst] <= limit:
                break
            rejected[views[keep[worst]]] = f"reprojection error {per_view[worst]:.2f} px above {limit:.2f} px"
        keep = [k for j, k in enumerate(keep) if j != worst]
        if len(keep) < min_views:
            raise CalibrationError(f"{where}: only {len(keep)} views left after rejecting inconsistent ones, need {min_views}")
    images = [depth_images[views[k]] for k in keep]
    masks = [plate_surface(detections[k]) for k in keep]
    zhang = replace(camera, matrix=k_mat, distortions=dist.ravel()[:5], depth_offset=0.0)
    offs, ranges = _offsets(zhang, images, masks, rvecs, tvecs, plate.thickness)
    # A view whose plate depth disagrees with its holes far beyond the others (sunlight washing the plate out, something
    # in front of it, a depth dropout) is dropped with its reason, not allowed to carry the offset or the lens.
    odd = _odd_offsets(offs)
    if odd.any() and (~odd).sum() >= min_views:
        med = float(np.median(offs[~odd]))
        for j in np.nonzero(odd)[0]:
            what = "no plate depth" if not np.isfinite(offs[j]) else f"plate depth {1000 * (offs[j] - med):+.0f} mm off the other views'"
            rejected[views[keep[j]]] = f"{what} (sunlight or something in front of the plate?)"
        good = np.nonzero(~odd)[0]
        keep, images, masks = [keep[j] for j in good], [images[j] for j in good], [masks[j] for j in good]
        rvecs, tvecs, offs, ranges = [rvecs[j] for j in good], [tvecs[j] for j in good], offs[good], ranges[good]
        per_view = per_view[good]
    has = np.isfinite(offs)
    offset0, slope = offset_from_views(offs[has], ranges[has])
    # Zhang's solution refined jointly on the holes and the plate's measured depth (calibration.platefit), twice:
    # the second time on centres corrected with the refined lens and poses.
    pix_z = [sample_plate_pixels(im, m, rng) for im, m in zip(images, masks)]
    fit = None
    for _ in range(2):
        start = (k_mat, dist, offset0, rvecs, tvecs) if fit is None else (fit.matrix, fit.dist, fit.offset, fit.rvecs, fit.tvecs)
        if fit is not None:
            bias = {k: centre_bias(fit.matrix, fit.dist, fit.rvecs[j], fit.tvecs[j], plate, objects[k]) for j, k in enumerate(keep)}
        fit = fit_plate(*start, [objects[k] for k in keep], [detections[k].centres - bias[k] for k in keep],
                        [p for p, _ in pix_z], [z for _, z in pix_z], plate.thickness)
    joint = bool(fit.rms_px <= JOINT_MAX_WORSENING * float(rms) + 0.05)
    if not joint:
        # The plate's measured depth disagrees with its holes (sunlight or multipath on the plate, a noisy unit): the joint
        # fit bends the lens to fit it.  Zhang's lens stays, with the offset from the views and their own σ.
        has_r = ranges[has]
        resid = offs[has] - (offset0 + slope * has_r)
        n = max(1, int(has.sum()))
        sd = float(np.sqrt(np.sum(resid**2) / max(1, n - 2)))
        # standard error of the intercept: σ √(1/n + r̄² / Σ (r − r̄)²) (of the median when no slope was fitted)
        spread = float(np.sum((has_r - has_r.mean()) ** 2)) if n > 1 else 0.0
        se_b = sd * np.sqrt(1.0 / n + (has_r.mean() ** 2 / spread if slope != 0.0 and spread > 0 else 0.0))
        cov = np.diag(np.concatenate([np.asarray(std_in, dtype=np.float64).ravel()[:9] ** 2, [se_b**2]]))
        fit = PlateFit(k_mat, dist.ravel()[:5], offset0, tuple(rvecs), tuple(tvecs), cov, float("nan"), sd, float(rms), per_view)
    if abs(fit.offset) > 0.2:
        raise CalibrationError(f"{where}: depth offset {fit.offset * 1000:.0f} mm is implausible (check the plate thickness and spacing)")
    # 95 % bounds: draws of (fx fy cx cy k1 k2 p1 p2 k3 b) from the fit's covariance
    x = np.concatenate([[fit.matrix[0, 0], fit.matrix[1, 1], fit.matrix[0, 2], fit.matrix[1, 2]], fit.dist.ravel()[:5], [fit.offset]])
    draws = rng.multivariate_normal(x, fit.covariance, size=samples)
    nominal_rays = corner_rays(fit.matrix, fit.dist, (w, h))
    f_nom = float(np.sqrt(fit.matrix[0, 0] * fit.matrix[1, 1]))
    corner = []
    for d in draws:
        kd = np.array([[d[0], 0, d[2]], [0, d[1], d[3]], [0, 0, 1.0]])
        corner.append(float(ray_angles(corner_rays(kd, d[4:9], (w, h)), nominal_rays).max()) * f_nom)
    focal_bound = float(np.quantile(np.abs(draws[:, :2] / x[:2] - 1).max(axis=1), COVERAGE) * 100)
    pp_bound = float(np.quantile(np.hypot(*(draws[:, 2:4] - x[2:4]).T), COVERAGE))
    off_bound = float(np.quantile(np.abs(draws[:, 9] - x[9]), COVERAGE))
    # An error of the hole centres shared by every view (the same lens-dependent bias of the detection in each) is
    # invisible to a covariance over views, and it moves the focal scale ε, every plate pose by ε·range and the
    # offset by −ε·r̄ (measured on the tuning seeds: focal +0.1…0.27 % with offsets −1…−2.8 mm).  The focal's own
    # 95 % bound stands for the size of that shared error: b's bound = √(bound² + (ε95 r̄)²).
    mean_range = float(np.mean(ranges[has])) if has.any() else 0.0
    off_bound = float(np.hypot(off_bound, focal_bound / 100.0 * mean_range))
    # The plate's measured depth pins the focal length's scale, so a depth error growing with range (multipath on the
    # plate, stronger as the direct return weakens) is a focal error no view can show.  On the tuning labs (tof hard,
    # seeds 0-3, 11, 12: 24 cameras) the focal errors ran +0.01 to +0.21 %, mostly positive, and the covariance's bound
    # missed 3 of 24; FOCAL_SHARED_PCT in quadrature covers 22 of 24.  (The offset's bound above already counts the
    # share of that error it moves, from the covariance's focal bound: its coverage was 94 %.)
    focal_bound = float(np.hypot(focal_bound, FOCAL_SHARED_PCT))
    # The plate's depth against its holes, view by view: each view's pose from its holes alone (the final lens), the
    # plate's measured depth there minus its front face.  Their spread is what one view's holes and depth disagree by
    # (hole centres cut by a dropout, multipath or wiggle on that plate); the joint fit's covariance sees only part of
    # it when it is shared by the views, so it widens the offset's bound (below).
    lens = replace(camera, matrix=fit.matrix, distortions=fit.dist.ravel()[:5], depth_offset=0.0)
    view_offs = np.array([_hole_pose_offset(lens, images[j], masks[j], objects[k], detections[k].centres - bias[k], plate.thickness)
                          for j, k in enumerate(keep)])
    finite = view_offs[np.isfinite(view_offs)]
    view_sigma = 1.4826 * float(np.median(np.abs(finite - np.median(finite)))) if len(finite) >= 3 else 0.0
    std = np.sqrt(np.diag(fit.covariance))
    poses = tuple(np.hstack([cv2.Rodrigues(np.asarray(r))[0], np.asarray(t).reshape(3, 1)]) for r, t in zip(fit.rvecs, fit.tvecs))
    covered = _corners_covered([detections[k].centres for k in keep], (w, h))
    used = tuple(views[k] for k in keep)
    new = replace(camera, matrix=fit.matrix, distortions=fit.dist.ravel()[:5], depth_offset=fit.offset)
    return IntrinsicsResult(new, fit.rms_px, fit.per_view_px, std[:9], used, rejected,
                            float(np.std(offs[has]) * 1000.0) if has.any() else 0.0, poses, slope * 1e6,
                            np.array([len(detections[k].centres) for k in keep]), focal_bound, pp_bound, off_bound,
                            float(np.quantile(corner, COVERAGE)), covered, std[:4], float(std[9]), joint, view_offs - fit.offset,
                            view_sigma, {v: n for v, n in dropped_holes.items() if v in used})
