"""The calibration ball in one depth image, in clutter, with or without an empty-scene background.

1. **Candidates.**  The depth image becomes an organised point cloud (OpenCV
   camera frame, metres, depth offset applied).  Each point's surface normal
   and curvature come from a 5 × 5-smoothed point image (central
   differences).  Only points curved like the ball along both image axes vote
   (planes and walls have no curvature, poles and tripod legs none along
   them), each for a centre ``p − R n`` one ball radius behind the surface:
   the points of a ball of radius R all vote for its centre.  The densest vote
   cells are the candidates (a known-radius Hough transform).  With a
   background capture the points within ``margin`` of the empty scene do not
   vote.
2. **Fit.**  Around each candidate, RANSAC with the known radius
   (``calibration.sphere.ransac_sphere``) and a robust geometric least-squares
   fit (scipy ``least_squares``, soft-L1 loss) on the points the ball's front
   cap explains, leaving out the grazing rim where flying pixels and multipath
   live.  The covariance of the centre is (JᵀJ)⁻¹ σ².
3. **Verification in the image.**  The fitted ball is projected: inside its
   silhouette every pixel's measured range is compared with the range to the
   ball's front surface.  A pixel agrees, sees something *in front* (an
   occluder), sees *through* the ball (the ball is not there: a plane or a
   pole fitted by a sphere) or has no depth.  A candidate that is seen through
   is not the ball; a ball hidden more than ``max_occlusion`` is refused with
   that reason rather than fitted to what hides it.

Pixels are (u, v); points OpenCV camera metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from calibration.backproject import depth_to_metres, depth_to_points_image, pixel_rays
from calibration.camera import CameraCalibration
from calibration.intrinsics import ray_angles
from calibration.sphere import ransac_sphere, refine_sphere
from calibration.sphereoutline import ball_outline
from tracking.errors import CalibrationError

#: Smoothing window of the point image before normals, pixels.
SMOOTH = 5
#: Half-baseline of the central differences giving the normals, pixels.
NORMAL_STEP = 2
#: A depth step above this (plus 2 % of the range) between neighbours is an edge: no normal across it, metres.
EDGE_JUMP = 0.03
#: Vote cell, as a fraction of the radius.
VOTE_CELL = 0.25
#: Candidates examined per image.
CANDIDATES = 8
#: Vote cells seeding the peak search (point-like neighbourhoods, most votes first).
SEED_CELLS = 120
#: A peak's votes within r must be at least this share of those within 3 r (see vote_peaks).
POINT_RATIO = 0.4
#: A pixel votes when its curvature along u and v lies within this range of a ball's 1/R (planes give 0, poles 0 along them).
CURVATURE_RANGE = (0.4, 2.5)
#: Silhouette pixels whose ray meets the ball more obliquely than this are the rim (not used), degrees.
RIM_ANGLE_DEG = 65.0
#: A candidate seen through on more than this share of its silhouette is not a ball.
MAX_SEE_THROUGH = 0.15
#: A free-radius fit off the known radius by more than this share is not the ball.
MAX_FREE_RADIUS_ERROR = 0.3
#: Fewest share of the silhouette's unhidden part whose depth agrees with the ball (the rest missing or seen through).
MIN_AGREE = 0.8
#: Fewest silhouette pixels for a verdict.
MIN_SILHOUETTE = 20
#: The outline's direction replaces the depth fit's when they differ by more than this many of its σ and ...
OUTLINE_SIGMA = 3.0
#: ... by more than this sideways at the ball, metres.
OUTLINE_MIN_SHIFT = 0.002


class BallOccluded(CalibrationError):
    """The ball was found but something nearer hides too much of it: the position is dropped for this camera."""


@dataclass(frozen=True, eq=False)
class SphereDetection:
    """The ball in one depth image.

    centre : (3,) OpenCV camera frame, metres; covariance : (3, 3) m²
    radius : the known radius used; free_radius : a free-radius fit on the same points (diagnostic), metres
    rms : RMS distance of the fitted points to the surface, metres; points : how many
    agree, occluded, see_through, missing : shares of the ball's silhouette (rim excluded)
    candidates : vote peaks examined
    outline_shift : how far the ball's outline moved the centre sideways from the depth fit's, metres (0: not moved)
    disturbed : how far the free-fit radius is off the known one when the fit was kept despite ``max_radius_error``
        (``disturbed_ok``; its covariance then carries that much along the ray), metres; 0 otherwise
    """

    centre: np.ndarray
    covariance: np.ndarray
    radius: float
    free_radius: float
    rms: float
    points: int
    agree: float
    occluded: float
    see_through: float
    missing: float
    candidates: int
    outline_shift: float = 0.0
    disturbed: float = 0.0

    @property
    def inliers(self) -> int:
        """The points fitted (the name ``calibration.sphere.SphereFit`` uses)."""
        return self.points


def _smoothed_points(points: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Box-filtered (H, W, 3) point image: the mean of the window's valid pixels, NaN where fewer than half are valid."""
    mask = valid.astype(np.float32)
    filled = np.where(valid[..., None], points, 0.0).astype(np.float32)
    k = (SMOOTH, SMOOTH)
    count = cv2.blur(mask, k, borderType=cv2.BORDER_CONSTANT)
    out = np.stack([cv2.blur(np.ascontiguousarray(filled[..., i]), k, borderType=cv2.BORDER_CONSTANT) for i in range(3)], axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = out / count[..., None]
    return np.where((count >= 0.5)[..., None], out, np.nan)


def edge_mask(z: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels next to a depth step larger than EDGE_JUMP + 2 % of the range (or to missing depth)."""
    zz = np.nan_to_num(z, nan=0.0)
    limit = EDGE_JUMP + 0.02 * zz
    edge = ~np.isfinite(z)
    for axis in (0, 1):
        step = np.abs(np.diff(zz, axis=axis)) > (limit[:-1] if axis == 0 else limit[:, :-1])
        if axis == 0:
            edge[1:] |= step
            edge[:-1] |= step
        else:
            edge[:, 1:] |= step
            edge[:, :-1] |= step
    return edge


def normals_image(points: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) unit normals facing the camera and (H, W, 2) curvatures along u and v, 1/m (NaN where unknown),
    from an organised point image: κ_u = ‖n(u + s) − n(u − s)‖ / ‖p(u + s) − p(u − s)‖ (1/R on a ball, 0 on a plane)."""
    valid = np.isfinite(points).all(axis=2) & ~cv2.dilate(edge_mask(z).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    p = _smoothed_points(points, valid)
    s = NORMAL_STEP
    du = np.full_like(p, np.nan)
    dv = np.full_like(p, np.nan)
    du[:, s:-s] = p[:, 2 * s:] - p[:, :-2 * s]
    dv[s:-s] = p[2 * s:] - p[:-2 * s]
    n = np.cross(du, dv)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / np.linalg.norm(n, axis=2, keepdims=True)
    # face the camera: n · (0 − p) > 0
    flip = (n * points).sum(axis=2) > 0
    n = np.where(flip[..., None], -n, n)
    curv = np.full(n.shape[:2] + (2,), np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        curv[:, s:-s, 0] = np.linalg.norm(n[:, 2 * s:] - n[:, :-2 * s], axis=2) / np.linalg.norm(du[:, s:-s], axis=2)
        curv[s:-s, :, 1] = np.linalg.norm(n[2 * s:] - n[:-2 * s], axis=2) / np.linalg.norm(dv[s:-s], axis=2)
    return n, curv


def ball_like(curvature: np.ndarray, radius: float) -> np.ndarray:
    """(H, W) bool: pixels whose curvature along both image axes is that of a ball of ``radius`` (within CURVATURE_RANGE)."""
    lo, hi = CURVATURE_RANGE[0] / radius, CURVATURE_RANGE[1] / radius
    with np.errstate(invalid="ignore"):
        return ((curvature >= lo) & (curvature <= hi)).all(axis=2)


def vote_peaks(points: np.ndarray, normals: np.ndarray, radius: float, count: int = CANDIDATES) -> list[tuple[np.ndarray, float]]:
    """Candidate centres: the densest cells of the votes p − R n, mean-shifted to the votes near each, with their support.

    A peak counts only when its votes gather like a point's: at least POINT_RATIO of the votes within 3 r lie within
    r (a plane's noise-curved pixels leave a sheet of votes, about 1/9; a pole's a line, about 1/3).
    """
    ok = np.isfinite(points).all(axis=1) & np.isfinite(normals).all(axis=1)
    votes = points[ok] - radius * normals[ok]
    if len(votes) < 10:
        return []
    cell = VOTE_CELL * radius
    keys = np.floor(votes / cell).astype(np.int64) + (1 << 20)
    # one int64 per cell (21 bits per axis), so np.unique sorts a flat array
    flat = (keys[:, 0] << 42) | (keys[:, 1] << 21) | keys[:, 2]
    uniq = np.unique(flat)
    tree = cKDTree(votes)
    mask21 = (1 << 21) - 1
    r = 2.0 * cell
    cells = (np.column_stack([(uniq >> 42) & mask21, (uniq >> 21) & mask21, uniq & mask21]) - (1 << 20) + 0.5) * cell
    # Seeds: the cells whose neighbourhood gathers votes like a point, most votes first.  Ranked by raw cell counts,
    # a far ball (its few dozen votes split over a few cells) lost to the sheets of votes of large noisy surfaces.
    near_counts = tree.query_ball_point(cells, r, return_length=True)
    wide_counts = tree.query_ball_point(cells, 3.0 * r, return_length=True)
    pointlike = (near_counts >= 4) & (near_counts >= POINT_RATIO * wide_counts)
    order = np.nonzero(pointlike)[0][np.argsort(near_counts[pointlike], kind="stable")[::-1]]
    found: list[tuple[np.ndarray, float]] = []
    for j in order[:SEED_CELLS]:
        centre = cells[j]
        for _ in range(3):  # mean shift
            near = tree.query_ball_point(centre, r)
            if len(near) < 4:
                break
            centre = votes[near].mean(axis=0)
        support = len(tree.query_ball_point(centre, r))
        spread = len(tree.query_ball_point(centre, 3.0 * r))
        if support >= 4 and support >= POINT_RATIO * spread and all(np.linalg.norm(centre - c) > radius for c, _ in found):
            found.append((centre, float(support)))
    return sorted(found, key=lambda p: -p[1])[:count]


def silhouette(camera: CameraCalibration, range_m: np.ndarray, centre: np.ndarray, radius: float, band: float) -> dict:
    """Compare the measured range (H, W) with the ball's front surface inside its silhouette (rim excluded).

    returns : counts of pixels that agree (within ``band``), see something in front, see beyond, or have no depth
    """
    h, w = range_m.shape
    dist = float(np.linalg.norm(centre))
    if dist <= radius:
        return {"agree": 0, "front": 0, "behind": 0, "missing": 0, "total": 0}
    uv = cv2.projectPoints(centre[None], np.zeros(3), np.zeros(3), camera.matrix, camera.distortions)[0].reshape(2)
    half = camera.matrix[0, 0] * radius / np.sqrt(max(dist**2 - radius**2, 1e-9)) * 1.3 + 3
    u0, u1 = int(max(0, np.floor(uv[0] - half))), int(min(w, np.ceil(uv[0] + half) + 1))
    v0, v1 = int(max(0, np.floor(uv[1] - half))), int(min(h, np.ceil(uv[1] + half) + 1))
    if u1 <= u0 or v1 <= v0:
        return {"agree": 0, "front": 0, "behind": 0, "missing": 0, "total": 0}
    d = pixel_rays(camera)[v0:v1, u0:u1]
    d = d / np.linalg.norm(d, axis=2, keepdims=True)
    # ray o + t d (o = 0) meets |x − c| = R at t = d·c − sqrt((d·c)² − |c|² + R²)
    dc = d @ centre
    disc = dc**2 - dist**2 + radius**2
    inside = disc > 0
    t = dc - np.sqrt(np.where(inside, disc, 0.0))
    # incidence: cos = (c − x)·d / R at the front hit x = t d
    cos_inc = np.where(inside, (dc - t) / radius, 0.0)
    core = inside & (cos_inc > np.cos(np.radians(RIM_ANGLE_DEG)))
    r = range_m[v0:v1, u0:u1]
    seen = core & np.isfinite(r)
    diff = np.where(seen, r - t, 0.0)
    return {"agree": int((seen & (np.abs(diff) <= band)).sum()), "front": int((seen & (diff < -band)).sum()),
            "behind": int((seen & (diff > band)).sum()), "missing": int((core & ~np.isfinite(r)).sum()), "total": int(core.sum())}


def _refine(points: np.ndarray, centre: np.ndarray, radius: float, band: float) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Robust known-radius fit: centre, (3, 3) covariance, RMS, and the points used (front cap, within 2 bands)."""
    def residual(c: np.ndarray, pts: np.ndarray) -> np.ndarray:
        return np.linalg.norm(pts - c, axis=1) - radius

    def jacobian(c: np.ndarray, pts: np.ndarray) -> np.ndarray:
        # ∂(‖p − c‖ − R)/∂c = (c − p) / ‖p − c‖
        return (c - pts) / np.linalg.norm(pts - c, axis=1, keepdims=True)

    pts = points
    for _ in range(2):
        r = residual(centre, points)
        # front cap only: the points face the camera, (c − p)·p > 0 for p on the near half
        facing = ((centre - points) * points).sum(axis=1) / (np.linalg.norm(points, axis=1) * radius) > np.cos(np.radians(RIM_ANGLE_DEG))
        pts = points[(np.abs(r) < 2 * band) & facing]
        if len(pts) < 8:
            raise CalibrationError("too few points on the ball's front")
        sol = least_squares(residual, centre, jac=jacobian, args=(pts,), loss="soft_l1", f_scale=band / 2)
        centre = sol.x
    res = residual(centre, pts)
    sigma2 = float(np.sum(res**2) / max(1, len(pts) - 3))
    jac = jacobian(centre, pts)
    cov = np.linalg.pinv(jac.T @ jac) * sigma2
    return centre, cov, float(np.sqrt(np.mean(res**2))), pts


def _with_outline(camera: CameraCalibration, range_m: np.ndarray, centre: np.ndarray, cov: np.ndarray, radius: float,
                  points: np.ndarray, band: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The depth fit's centre, or — when the ball's outline puts it elsewhere sideways (a range bias varying over the
    ball, ``calibration.sphereoutline``) — the outline's direction with the range refitted on the depth along it.
    returns : centre (3,), covariance (3, 3), the sideways shift applied (metres, 0 when none)"""
    out = ball_outline(camera, range_m, centre, radius)
    if out is None:
        return centre, cov, 0.0
    dist = float(np.linalg.norm(centre))
    angle = float(ray_angles((centre / dist)[None], out.axis[None])[0])
    if angle < OUTLINE_SIGMA * out.sigma or angle * dist < OUTLINE_MIN_SHIFT:
        return centre, cov, 0.0
    a = out.axis
    sol = least_squares(lambda s: np.linalg.norm(points - s[0] * a, axis=1) - radius, [dist], loss="soft_l1", f_scale=band / 2)
    res = sol.fun
    s2 = float(np.sum(res**2) / max(1, len(res) - 1))
    var_along = s2 / max(float(sol.jac[:, 0] @ sol.jac[:, 0]), 1e-12)
    # sideways from the outline's cone axis, along the ray from the depth: Σ = (ρ σ)² (I − a aᵀ) + σ_s² a aᵀ
    outer = np.outer(a, a)
    new_cov = (sol.x[0] * out.sigma) ** 2 * (np.eye(3) - outer) + var_along * outer
    return sol.x[0] * a, new_cov, angle * dist


def find_sphere(camera: CameraCalibration, depth_image: np.ndarray, radius: float, band: float, rng: np.random.Generator,
                background: np.ndarray | None = None, margin: float = 0.05, box: tuple[np.ndarray, np.ndarray] | None = None,
                min_points: int = 60, max_occlusion: float = 0.3, what: str = "sphere", max_radius_error: float | None = None,
                confidence: float = 0.999, max_iterations: int = 2000, disturbed_ok: bool = False) -> SphereDetection:
    """The ball of known ``radius`` (metres) in one depth image (uint16 mm or float m), OpenCV camera frame.

    confidence, max_iterations : the RANSAC sphere fit of each candidate (``ransac_confidence``, ``ransac_max_iterations``)

    max_radius_error : a fit whose free radius is off ``radius`` by more than this (metres) is not used — the surface
        is not the whole front of the ball (a rim cut by an edge, a patch of something else merged in); None: only the
        loose MAX_FREE_RADIUS_ERROR test
    disturbed_ok : keep such a fit when no undisturbed one is found, with its range uncertain by the radius error
        (on the tof labs, a far ball whose range bias grows toward its rim: free radius 5-12 mm small, centre as far off)

    band : inlier distance to the surface, metres;  background : the empty scene's depth image, optional
    box : (lower, upper) camera-frame crop box, metres, optional;  max_occlusion : share of the silhouette that may be hidden
    Raises BallOccluded when the ball is hidden more than ``max_occlusion``, CalibrationError naming ``what`` when absent.
    """
    pts_img = depth_to_points_image(camera, depth_image)
    z = depth_to_metres(depth_image)
    range_m = np.linalg.norm(pts_img, axis=2)
    normals, curvature = normals_image(pts_img, z)
    keep = np.isfinite(pts_img).all(axis=2)
    if background is not None:
        zb = depth_to_metres(background)
        keep &= ~(np.isfinite(zb) & (z > zb - margin))
    if box is not None:
        keep &= np.all((pts_img >= box[0]) & (pts_img <= box[1]), axis=2)
    cloud = pts_img[keep]
    voters = keep & ball_like(curvature, radius)
    if len(cloud) < min_points:
        raise CalibrationError(f"{what}: no ball found (only {len(cloud)} points with depth{' in front of the background' if background is not None else ''})")
    peaks = vote_peaks(pts_img[voters], normals[voters], radius)
    tree = cKDTree(cloud)
    best, reasons, occluded = None, [], None
    for centre0, _support in peaks:
        rough = silhouette(camera, range_m, centre0, radius, 4 * max(band, 0.01))
        if rough["total"] >= MIN_SILHOUETTE and rough["behind"] > 2 * MAX_SEE_THROUGH * rough["total"]:
            reasons.append(f"seen through on {rough['behind'] / rough['total']:.0%}")
            continue  # cheap first look at the raw vote peak: plainly not a ball
        near = cloud[tree.query_ball_point(centre0, radius + 3 * band)]
        if len(near) < min_points:
            reasons.append(f"{len(near)} points")
            continue
        try:
            fit = ransac_sphere(near, rng, band, radius, confidence=confidence, max_iterations=max_iterations,
                                min_inliers=min(min_points, len(near)), what=what)
            centre, cov, rms, used = _refine(near, fit.centre, radius, band)
        except CalibrationError:
            reasons.append("no sphere fit")
            continue
        counts = silhouette(camera, range_m, centre, radius, max(band, 0.01))
        total = counts["total"]
        if total < MIN_SILHOUETTE:
            reasons.append("outside the image")
            continue
        share = {k: counts[k] / total for k in ("agree", "front", "behind", "missing")}
        if share["behind"] > MAX_SEE_THROUGH:
            reasons.append(f"seen through on {share['behind']:.0%}")
            continue
        _, free = refine_sphere(used, centre, radius)
        shown = max(1e-9, 1.0 - share["front"])
        if abs(free - radius) > MAX_FREE_RADIUS_ERROR * radius or share["agree"] / shown < MIN_AGREE:
            reasons.append(f"free-fit radius {free * 1000:.0f} mm, {share['agree'] / shown:.0%} of the visible silhouette agrees")
            continue  # a curved patch of something else (a box corner, furniture) that a known radius bends into a ball
        disturbed = max_radius_error is not None and abs(free - radius) > max_radius_error
        if disturbed and not disturbed_ok:
            reasons.append(f"free-fit radius {free * 1000:.1f} mm, {abs(free - radius) * 1000:.1f} mm off the ball's "
                           f"(limit {max_radius_error * 1000:.1f} mm): a disturbed fit")
            continue
        if share["front"] > max_occlusion:
            occluded = share["front"] if occluded is None else max(occluded, share["front"])
            continue
        if len(used) < min_points:
            reasons.append(f"{len(used)} points on the ball")
            continue
        centre, cov, shift = _with_outline(camera, range_m, centre, cov, radius, used, band)
        if disturbed:
            # measured on the tuning labs (true cameras): such a centre is off by about the radius error, along the ray
            ray = centre / np.linalg.norm(centre)
            cov = cov + (free - radius) ** 2 * np.outer(ray, ray)
        det = SphereDetection(centre, cov, radius, free, rms, len(used), share["agree"], share["front"],
                              share["behind"], share["missing"], len(peaks), shift, abs(free - radius) if disturbed else 0.0)
        if best is None or (det.disturbed == 0.0, det.agree, det.points) > (best.disturbed == 0.0, best.agree, best.points):
            best = det
    if best is None:
        if occluded is not None:
            raise BallOccluded(f"{what}: the ball is {occluded:.0%} hidden behind something nearer (limit {max_occlusion:.0%}); "
                               "position dropped for this camera")
        why = "; ".join(reasons[:4]) or "no candidate"
        raise CalibrationError(f"{what}: no ball found ({len(peaks)} candidate(s) checked: {why})")
    return best
