"""Retro-reflective markers in Kinect infrared images: blobs, rays and their intersections (thesis §2.2.3).

Background mask: several IR frames of the scene *without* markers are
thresholded and summed into one binary image of everything that shines
(lamps, shiny fittings), then opened (erosion + dilation) to drop isolated
noisy pixels and dilated by a margin.  With the markers back, bright pixels
outside the mask are grouped by their *outer* contours — a saturated marker
reads dark in its centre on a Kinect v2, so only the outer boundary is
meaningful — and a blob is kept when its radius matches the marker's expected
size at the depth around it.  Its centre starts as the intensity-weighted
centroid and is then refined by fitting a bright disc clipped at saturation to
its edge pixels (``calibration.blobfit``): a centroid of nearly binary pixels
is quantised by the pixel grid.  Every IR
frame of the capture is searched and the blobs of all frames are merged
(a blob found at the same place in several frames is one blob).

Which blob is which marker is decided in 3-D (``calibration.markerset``), not
here.  Rays: each 2-D centre becomes a world ray from its camera; two rays meet
at the mid-point of their shortest segment (thesis eq. 2.5–2.6), several at the
point nearest to all of them in least squares.  Images are (rows = v, cols = u);
3-D is world metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import cv2
import numpy as np

from calibration.backproject import depth_to_metres, rays
from calibration.blobfit import fit_disc_centre
from calibration.camera import CameraCalibration
from tracking.errors import CalibrationError

#: Rays closer to parallel than this (sine of their angle) give no triangulation.
PARALLEL_SINE = 1e-3
#: Depth annulus around a blob used to estimate its distance, in blob radii.
DEPTH_RING = (1.5, 4.0)
#: Blobs of two IR frames closer than this are the same blob, pixels.
MERGE_PX = 2.0


@dataclass(frozen=True)
class MarkerBlob:
    """One bright blob: centre (u, v) px, equivalent radius px, distance estimate m (NaN if unknown), frames it was found in."""

    centre: tuple[float, float]
    radius_px: float
    depth_m: float
    frames: int = 1


def background_mask(ir_frames: list[np.ndarray], threshold: int, open_kernel: int = 3, dilate: int = 2) -> np.ndarray:
    """(H, W) bool mask of pixels that shine without markers (True = ignore), from marker-free IR frames."""
    if not ir_frames:
        raise CalibrationError("robot: no marker-free infrared frames for the background mask")
    # Σ_k [I_k > threshold] > 0, then opening to drop isolated noisy pixels (thesis §2.2.3)
    bright = np.zeros(np.asarray(ir_frames[0]).shape, dtype=np.uint16)
    for frame in ir_frames:
        bright += np.asarray(frame) > threshold
    binary = (bright > 0).astype(np.uint8)
    k = max(1, int(open_kernel))
    binary = cv2.morphologyEx(binary, cv2.MORPH_OPEN, np.ones((k, k), np.uint8))
    if dilate > 0:
        binary = cv2.dilate(binary, np.ones((2 * dilate + 1, 2 * dilate + 1), np.uint8))
    return binary.astype(bool)


def _blob_depth(depth_m: np.ndarray | None, centre: np.ndarray, radius: float) -> float:
    """Distance of a blob from the valid depth in an annulus around it (markers themselves read no depth), metres."""
    if depth_m is None:
        return float("nan")
    h, w = depth_m.shape
    r_out = int(np.ceil(DEPTH_RING[1] * radius + 2))
    u0, v0 = int(round(centre[0])), int(round(centre[1]))
    us, vs = np.arange(max(0, u0 - r_out), min(w, u0 + r_out + 1)), np.arange(max(0, v0 - r_out), min(h, v0 + r_out + 1))
    uu, vv = np.meshgrid(us, vs)
    d = np.hypot(uu - centre[0], vv - centre[1])
    ring = (d >= DEPTH_RING[0] * radius) & (d <= DEPTH_RING[1] * radius + 2)
    z = depth_m[vv[ring], uu[ring]]
    z = z[np.isfinite(z)]
    # The marker's support (the effector) is the nearest surface around it.
    return float(np.percentile(z, 20)) if len(z) >= 3 else float("nan")


def _weighted_centre(ir: np.ndarray, contour: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Intensity-weighted centroid over the blob's filled outer contour grown by one pixel, pixels (u, v).

    The partly lit pixels on the blob's rim carry sub-pixel position; the dark hollow centre weighs
    little but symmetrically, so the centroid stays on the marker's centre.
    """
    x, y, w, h = cv2.boundingRect(contour)
    x0, y0 = max(0, x - 2), max(0, y - 2)
    x1, y1 = min(ir.shape[1], x + w + 2), min(ir.shape[0], y + h + 2)
    region = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.drawContours(region, [contour - [x0, y0]], -1, 1, thickness=cv2.FILLED)
    region = cv2.dilate(region, np.ones((3, 3), np.uint8)).astype(bool)
    patch = ir[y0:y1, x0:x1].astype(np.float64)
    base = np.median(patch[~region]) if (~region).any() else 0.0
    weight = np.where(region, np.clip(patch - base, 0.0, None), 0.0)
    total = weight.sum()
    if total <= 0:
        return fallback
    vv, uu = np.mgrid[y0:y1, x0:x1]
    return np.array([(weight * uu).sum() / total, (weight * vv).sum() / total])


def detect_markers(camera: CameraCalibration, ir: np.ndarray, mask: np.ndarray | None, threshold: int, marker_radius: float,
                   size_ratio: tuple[float, float] = (0.4, 2.5), depth_image: np.ndarray | None = None,
                   default_depth: tuple[float, float] = (0.8, 4.5)) -> list[MarkerBlob]:
    """Marker blobs of one IR image, outside ``mask``, whose size fits a marker of ``marker_radius`` metres.

    The expected radius is f · R / Z with Z from the depth around the blob; without depth, any size a
    marker could have between ``default_depth`` metres is accepted.
    """
    bright = (np.asarray(ir) > threshold)
    if mask is not None:
        bright &= ~mask
    contours, _ = cv2.findContours(bright.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    depth_m = depth_to_metres(depth_image) if depth_image is not None else None
    f = float(np.sqrt(camera.matrix[0, 0] * camera.matrix[1, 1]))
    blobs = []
    for contour in contours:
        m = cv2.moments(contour)
        if m["m00"] <= 0:
            continue
        # contourArea runs through the boundary pixel centres: add half a pixel of perimeter back.
        radius = float(np.sqrt(m["m00"] / np.pi) + 0.5)
        centre = _weighted_centre(np.asarray(ir), contour, np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]]))
        z = _blob_depth(depth_m, centre, radius)
        if np.isfinite(z):
            expected = f * marker_radius / z
            ok = size_ratio[0] * expected <= radius <= size_ratio[1] * expected
        else:
            ok = size_ratio[0] * f * marker_radius / default_depth[1] <= radius <= size_ratio[1] * f * marker_radius / default_depth[0]
        if ok:
            # the saturated disc's edge pixels place it to a few hundredths of a pixel (calibration.blobfit)
            centre = fit_disc_centre(ir, contour, centre, mask)
            blobs.append(MarkerBlob((float(centre[0]), float(centre[1])), radius, z))
    return blobs


def detect_in_frames(camera: CameraCalibration, ir_frames: list[np.ndarray], mask: np.ndarray | None, threshold: int,
                     marker_radius: float, size_ratio: tuple[float, float] = (0.4, 2.5), depth_image: np.ndarray | None = None,
                     merge_px: float = MERGE_PX) -> list[MarkerBlob]:
    """Marker blobs of every IR frame, merged: blobs of different frames within ``merge_px`` pixels are one blob
    (centre and radius averaged, ``frames`` = how many frames saw it).  A blob of only some frames is kept too:
    whether it is a marker is decided by the other cameras (``calibration.markerset``)."""
    merged: list[list[MarkerBlob]] = []
    for ir in ir_frames:
        for blob in detect_markers(camera, ir, mask, threshold, marker_radius, size_ratio, depth_image):
            c = np.asarray(blob.centre)
            near = [g for g in merged if np.hypot(*(np.mean([b.centre for b in g], axis=0) - c)) <= merge_px]
            if near:
                near[0].append(blob)
            else:
                merged.append([blob])
    out = []
    for group in merged:
        depths = [b.depth_m for b in group if np.isfinite(b.depth_m)]
        centre = np.mean([b.centre for b in group], axis=0)
        out.append(MarkerBlob((float(centre[0]), float(centre[1])), float(np.mean([b.radius_px for b in group])),
                              float(np.median(depths)) if depths else float("nan"), len(group)))
    return out


def world_rays(camera: CameraCalibration, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) pixels → camera centre (3,) and (N, 3) unit world ray directions."""
    d = rays(camera, uv) @ camera.R_camera_world  # R^T d, row form
    return camera.position, d / np.linalg.norm(d, axis=1, keepdims=True)


def closest_points(o1: np.ndarray, d1: np.ndarray, o2: np.ndarray, d2: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Mid-point of the shortest segment between two rays and its length, or None for (near-)parallel rays.

    (a0 − b0)·d1 = 0 and (a0 − b0)·d2 = 0 with a0 = o1 + s d1, b0 = o2 + t d2   (thesis eq. 2.5–2.6)
    """
    d1, d2 = d1 / np.linalg.norm(d1), d2 / np.linalg.norm(d2)
    b = d1 @ d2
    denom = 1.0 - b * b
    if denom < PARALLEL_SINE**2:
        return None
    w = o1 - o2
    s = (b * (d2 @ w) - (d1 @ w)) / denom
    t = ((d2 @ w) - b * (d1 @ w)) / denom
    if s <= 0 or t <= 0:
        return None  # the closest approach is behind a camera
    a0, b0 = o1 + s * d1, o2 + t * d2
    return (a0 + b0) / 2.0, float(np.linalg.norm(a0 - b0))


@dataclass(frozen=True, eq=False)
class Triangulation:
    """A triangulated point: ``point`` (3,) world m, pair ``gaps`` kept (m), pairs kept / tried."""

    point: np.ndarray
    gaps: np.ndarray
    pairs_used: int
    pairs_tried: int


def triangulate(origins: list[np.ndarray], directions: list[np.ndarray], max_gap: float, what: str = "marker") -> Triangulation:
    """Average of the pairwise closest-point mid-points of rays whose gap is under ``max_gap`` metres."""
    mids, gaps, tried = [], [], 0
    for i, j in combinations(range(len(origins)), 2):
        tried += 1
        res = closest_points(origins[i], directions[i], origins[j], directions[j])
        if res is not None and res[1] <= max_gap:
            mids.append(res[0])
            gaps.append(res[1])
    if not mids:
        raise CalibrationError(f"{what}: no pair of cameras agrees within {max_gap * 1000:.0f} mm ({tried} pairs tried)")
    return Triangulation(np.mean(mids, axis=0), np.asarray(gaps), len(mids), tried)


def nearest_point(origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(3,) point nearest, in least squares, to K ≥ 2 rays: origins (K, 3), unit directions (K, 3), world metres.

    Σ_k (I − d_k d_kᵀ) p = Σ_k (I − d_k d_kᵀ) o_k   (the multi-view mid-point; two rays give the thesis's eq. 2.5–2.6 point)
    """
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    proj = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    return np.linalg.solve(proj.sum(axis=0), np.einsum("kij,kj->i", proj, o))


def ray_distances(point: np.ndarray, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(K,) distance of ``point`` (3,) to each ray (origins (K, 3), unit directions (K, 3)), metres; inf when it is behind the camera."""
    v = np.asarray(point, dtype=np.float64) - np.asarray(origins, dtype=np.float64)
    along = (v * directions).sum(axis=1)
    perp = np.linalg.norm(v - along[:, None] * directions, axis=1)
    return np.where(along > 0, perp, np.inf)
