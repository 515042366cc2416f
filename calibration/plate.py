"""The holed calibration plate in a depth image: its holes and their grid indices (thesis §2.2.1, fig. 2.3).

Each depth image is segmented by depth: the plate is, of the few largest
surfaces in a band above the nearest return, the one whose holes fit the
plate's lattice best (a board beside it can be larger); the holes are the plate's inner
contours and an ellipse is fitted to each (Fitzgibbon, ``cv2.fitEllipse``; only
its centre is used).  The holes found are given their grid indices from the
plate's geometry alone: a seed hole and its nearest neighbours give the two
lattice directions, a homography grid → image fitted to the holes labelled so
far predicts every other node, and holes within ``GRID_TOLERANCE`` of a node
take its indices, round after round.  So a plate partly out of the image, partly
hidden, or with a stray contour that is not a hole still gives every hole it
shows.  Indices start at 0 on the holes seen (a plate is a regular lattice:
which physical hole is (0, 0) changes only the plate frame's origin), and run so
that the plate frame's z points away from the camera (never mirrored).  Images
are (rows = v, columns = u).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from calibration.backproject import depth_to_metres

#: Depth band kept around the plate surface, metres (plate tilt spreads its depth over this).
PLATE_BAND = 0.6
#: Depth bands searched for the plate, nearest first (see plate_candidates).
PLATE_LAYERS = 3
#: A hole contour needs this many points for an ellipse fit.
MIN_CONTOUR_POINTS = 6
#: A centre farther than this (fraction of the local hole spacing) from its grid node is not that hole.
GRID_TOLERANCE = 0.3
#: An inner contour is a hole when its area is within this range of a typical hole's (factor).
HOLE_AREA_RANGE = (0.3, 3.0)
#: Labelling rounds (homography refits).
LABEL_ROUNDS = 12
#: Pixels farther than this from the plate's fitted surface are not the plate (what a hole shows behind it), metres.
FLAT_TOLERANCE = 0.025
#: The plate surface used for depth runs this many hole spacings beyond the outer holes seen (the plate's margin is larger).
SURFACE_PAD = 0.5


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
        return self.grid_points(np.column_stack([gx.ravel(), gy.ravel()]))

    def grid_points(self, indices: np.ndarray) -> np.ndarray:
        """(M, 3) float32 mid-plane positions of holes with grid indices (M, 2) (i along x, j along y), metres."""
        idx = np.asarray(indices, dtype=np.float64).reshape(-1, 2)
        return (np.column_stack([idx, np.zeros(len(idx))]) * self.spacing).astype(np.float32)

    def fits(self, span: tuple[int, int]) -> bool:
        """Whether a block of holes ``span`` = (along i, along j) fits on the plate, either way round."""
        return (span[0] <= self.cols and span[1] <= self.rows) or (span[0] <= self.rows and span[1] <= self.cols)


@dataclass(frozen=True, eq=False)
class PlateDetection:
    """The holes of one view: ``centres`` (M, 2) px with their grid ``indices`` (M, 2) int; ``plate_mask`` (H, W) bool;
    ``found`` = hole contours found (some may not fit the grid)."""

    centres: np.ndarray
    indices: np.ndarray
    plate_mask: np.ndarray
    found: int = 0


def plate_candidates(depth_m: np.ndarray, count: int = 4, layers: int = 1) -> list[np.ndarray]:
    """(H, W) bool masks of the ``count`` largest connected surfaces within a depth band above the nearest return,
    largest first: the plate is one of them (a board or a door beside it can be larger).  With ``layers`` > 1 the
    largest surface is set aside and the band taken again above the nearest return left, and so on, each layer's
    surfaces after the nearer one's (something large standing nearer than the plate, a board beside the camera,
    puts the plate beyond the first band, or cuts it)."""
    valid = np.isfinite(depth_m)
    out: list[np.ndarray] = []
    for _ in range(layers):
        if valid.sum() < 100:
            break
        near = np.percentile(depth_m[valid], 1.0)
        band = valid & (depth_m < near + PLATE_BAND)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(band.astype(np.uint8), connectivity=4)
        if n < 2:
            break
        order = 1 + np.argsort(stats[1:, cv2.CC_STAT_AREA])[::-1][:count]
        out += [labels == k for k in order if stats[k, cv2.CC_STAT_AREA] >= 200]
        valid = valid & (labels != order[0])
    return out


def segment_plate(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) bool mask of the largest connected surface within a depth band above the nearest return."""
    masks = plate_candidates(depth_m, 1)
    return masks[0] if masks else np.zeros(depth_m.shape, dtype=bool)


def hole_centres(plate_mask: np.ndarray, min_area: int = 6, expected: int = 0) -> np.ndarray:
    """(M, 2) centres of the holes of a plate mask: ellipse fits to the inner contours of about a hole's area, pixels
    (u, v); ``expected`` = the plate's hole count (0: the median of every contour's area is a hole's)."""
    filled = plate_mask.astype(np.uint8)
    contours, hierarchy = cv2.findContours(filled, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if hierarchy is None:
        return np.zeros((0, 2))
    found = []
    for contour, h in zip(contours, hierarchy[0]):
        area = cv2.contourArea(contour)
        if h[3] < 0 or len(contour) < MIN_CONTOUR_POINTS or area < min_area:
            continue  # outer contours and specks
        # The contour runs along the plate pixels bordering the hole; its ellipse centre is the hole's.
        (cx, cy), (a, b), _ = cv2.fitEllipse(contour.astype(np.float32))
        if min(a, b) > 0 and max(a, b) / min(a, b) < 4.0:
            found.append((cx, cy, area))
    if not found:
        return np.zeros((0, 2))
    f = np.asarray(found, dtype=np.float64)
    # Dropouts of a noisy depth image make small inner contours too; the holes are the large ones, of about one size
    # (the plate's tilt and range change it by a factor of a few across the plate): the median of the largest
    # plate-full of contours is a hole's, and contours far smaller or larger are not holes.
    ref = float(np.median(np.sort(f[:, 2])[::-1][:expected])) if expected else float(np.median(f[:, 2]))
    keep = (f[:, 2] >= HOLE_AREA_RANGE[0] * ref) & (f[:, 2] <= HOLE_AREA_RANGE[1] * ref)
    return f[keep, :2]


def _seed_bases(pts: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """Candidate lattice bases: a hole with neighbours in opposite pairs, nearest the middle first, and every two of
    its pair steps (a, b) at least 30° apart, b clockwise from a on screen.  Under a tilted view a diagonal step can be
    shorter than an axis, so all are tried (``label_holes`` keeps the most compact labelling: a diagonal basis labels
    the lattice too, but sheared, and the plate geometry would then be wrong)."""
    tree = cKDTree(pts)
    order = np.argsort(np.linalg.norm(pts - np.median(pts, axis=0), axis=1))
    for seed in order[: max(1, len(pts) // 2)]:
        d, idx = tree.query(pts[seed], k=min(9, len(pts)))
        vecs = pts[np.atleast_1d(idx)[1:]] - pts[seed]
        lengths = np.atleast_1d(d)[1:]
        if len(vecs) < 4:
            continue
        near = vecs[lengths < 3.0 * lengths[0]]
        pairs: list[np.ndarray] = []
        for v in near:
            opposite = np.linalg.norm(near + v, axis=1) < GRID_TOLERANCE * np.linalg.norm(v)
            if opposite.any() and not any(np.linalg.norm(v + q) < GRID_TOLERANCE * np.linalg.norm(v) for q in pairs):
                pairs.append(v)
        bases = []
        for i, a in enumerate(pairs):
            for b in pairs[i + 1:]:
                cross = a[0] * b[1] - a[1] * b[0]
                if abs(cross) / (np.linalg.norm(a) * np.linalg.norm(b)) > 0.5:
                    # image axes u right, v down: a × b > 0 turns a clockwise onto b on screen, as x onto y of a plate
                    # whose z faces away from the camera
                    bases.append((int(seed), a, b if cross > 0 else -b))
        if len(bases) >= 1 and len(pairs) >= 2:
            return bases
    return []


def _label_from(pts: np.ndarray, seed: int, a: np.ndarray, b: np.ndarray) -> dict[int, tuple[int, int]]:
    """Grow grid labels from a seed and a basis: homography refits, each taking the centres within tolerance of a node."""
    # first labels: the seed's neighbours, where a m + b n lands them (m, n ∈ {−1, 0, 1})
    ab = np.column_stack([a, b])
    mn = np.linalg.solve(ab, (pts - pts[seed]).T).T
    rounded = np.round(mn)
    close = (np.abs(rounded) <= 1).all(axis=1) & (np.linalg.norm((mn - rounded) @ ab.T, axis=1) < GRID_TOLERANCE * np.linalg.norm(a))
    labels = {int(k): (int(rounded[k, 0]), int(rounded[k, 1])) for k in np.nonzero(close)[0]}
    for _ in range(LABEL_ROUNDS):
        if len(labels) < 4:
            return {}
        keys = list(labels)
        src = np.array([labels[k] for k in keys], dtype=np.float64)
        if np.linalg.matrix_rank(src - src.mean(axis=0)) < 2:
            return {}
        h, _ = cv2.findHomography(src, pts[keys], 0)
        if h is None:
            return {}
        # grid coordinates of every centre through the inverse homography; a node is taken when the centre lies
        # within GRID_TOLERANCE of the local spacing of its predicted image position
        g = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), np.linalg.inv(h)).reshape(-1, 2)
        node = np.round(g)
        at = cv2.perspectiveTransform(node.reshape(-1, 1, 2), h).reshape(-1, 2)
        step = np.minimum(np.linalg.norm(cv2.perspectiveTransform((node + [1, 0]).reshape(-1, 1, 2), h).reshape(-1, 2) - at, axis=1),
                          np.linalg.norm(cv2.perspectiveTransform((node + [0, 1]).reshape(-1, 1, 2), h).reshape(-1, 2) - at, axis=1))
        off = np.linalg.norm(pts - at, axis=1)
        new: dict[int, tuple[int, int]] = {}
        taken: set[tuple[int, int]] = set()
        for k in np.argsort(off):
            key = (int(node[k, 0]), int(node[k, 1]))
            if off[k] < GRID_TOLERANCE * step[k] and key not in taken:
                taken.add(key)
                new[int(k)] = key
        if new == labels:
            break
        labels = new
    return labels


def label_holes(centres: np.ndarray, plate: PlateGeometry, min_holes: int = 9) -> tuple[np.ndarray, np.ndarray] | None:
    """Grid indices of hole centres from the plate's lattice, or None when fewer than ``min_holes`` fit one plate.

    centres : (M, 2) pixels, any order, possibly with strays and missing holes
    returns : (indices (K, 2) int, which (K,) index into ``centres``) for the K holes that fit the lattice; of the
        labellings the candidate bases give, the one with the most holes whose block fits the plate, then the most
        compact (a sheared labelling of a rectangle of holes spans a larger block)
    """
    pts = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    if len(pts) < min_holes:
        return None
    best = None
    for seed, a, b in _seed_bases(pts):
        labels = _label_from(pts, seed, a, b)
        if len(labels) < min_holes:
            continue
        idx = np.array(list(labels.values()), dtype=np.int64)
        span = tuple(int(v) for v in idx.max(axis=0) - idx.min(axis=0) + 1)
        if not plate.fits(span):
            continue
        score = (len(idx), -span[0] * span[1])
        if best is None or score > best[0]:
            best = (score, idx, np.array(list(labels), dtype=np.int64))
    if best is None:
        return None
    _, idx, which = best
    span = idx.max(axis=0) - idx.min(axis=0) + 1
    if not (span[0] <= plate.cols and span[1] <= plate.rows) or (plate.cols > plate.rows and span[0] < span[1]):
        # the lattice labelled a quarter turn from the plate's way round (i down its columns): (i, j) → (j, −i), a
        # rotation in the plate's plane (z still away from the camera), so i runs along the plate's rows again
        idx = np.column_stack([idx[:, 1], -idx[:, 0]])
    order = np.lexsort((idx[:, 0], idx[:, 1]))
    return idx[order] - idx.min(axis=0), which[order]


def flat_part(depth_m: np.ndarray, mask: np.ndarray, tol: float = FLAT_TOLERANCE) -> np.ndarray:
    """(H, W) bool: the pixels of ``mask`` within ``tol`` metres of the smooth surface fitted to it (the plate's plane).

    A plane's inverse depth is linear in the pixel coordinates (a quadratic term takes up the lens distortion);
    a trimmed least-squares fit of it keeps the plate and drops what the depth band let in beside it — above
    all a surface seen *through a hole* a few centimetres to decimetres behind the plate, which otherwise joins
    the plate's region, cuts the hole's contour and moves its centre by pixels.
    """
    vs, us = np.nonzero(mask)
    if len(us) < 50:
        return mask.copy()
    z = depth_m[vs, us]
    u, v = (us - mask.shape[1] / 2.0) / mask.shape[1], (vs - mask.shape[0] / 2.0) / mask.shape[0]
    a = np.column_stack([np.ones_like(u), u, v, u * u, u * v, v * v])
    keep = np.ones(len(z), dtype=bool)
    for _ in range(4):
        coef, *_ = np.linalg.lstsq(a[keep], 1.0 / z[keep], rcond=None)
        dz = z - 1.0 / (a @ coef)
        sigma = 1.4826 * float(np.median(np.abs(dz[keep]))) + 1e-4
        keep = np.abs(dz) < max(3.0 * sigma, 0.01)
    out = np.zeros_like(mask)
    out[vs, us] = np.abs(dz) < tol
    return out


def detect_plate(depth_image: np.ndarray, plate: PlateGeometry, min_holes: int = 9) -> PlateDetection | None:
    """The plate's holes and their grid indices in one depth image; None when fewer than ``min_holes`` are found."""
    depth_m = depth_to_metres(depth_image)
    best = None
    # Of the large surfaces near the camera, the plate is the one whose holes fit its lattice best.
    for band in plate_candidates(depth_m, layers=PLATE_LAYERS):
        # the flat part (holes whole where the band let a surface behind them in); the band itself only when the flat
        # part shows too few holes (a strongly tilted plate at the image border, where the surface model is worst)
        for mask in (flat_part(depth_m, band), band):
            centres = hole_centres(mask, expected=plate.cols * plate.rows)
            labelled = label_holes(centres, plate, min_holes)
            if labelled is None:
                continue
            if best is None or len(labelled[0]) > len(best.indices):
                indices, which = labelled
                best = PlateDetection(centres[which], indices, mask, len(centres))
            break
    return best


def plate_surface(detection: PlateDetection, pad: float = SURFACE_PAD) -> np.ndarray:
    """(H, W) bool: the detection's plate pixels inside the outline of its labelled holes grown by ``pad`` hole spacings.

    The depth band's connected surface holds the plate and whatever touches it in the image at a similar depth
    (its stand, a table edge, the floor at a grazing tilt); those are not on the plate's plane and bias every
    depth measured on "the plate".  The labelled holes give the lattice: a homography grid → image (a few tenths
    of a pixel of lens distortion over half a spacing) maps the block of holes seen, grown by ``pad``, to an image
    quadrilateral that lies on the plate whatever its margin, and pixels outside it are dropped.
    """
    idx = detection.indices.astype(np.float64)
    mask = detection.plate_mask
    h_mat, _ = cv2.findHomography(idx, detection.centres.astype(np.float64), 0)
    if h_mat is None:
        return mask.copy()
    lo, hi = idx.min(axis=0) - pad, idx.max(axis=0) + pad
    quad = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]], dtype=np.float64)
    poly = cv2.perspectiveTransform(quad.reshape(-1, 1, 2), h_mat).reshape(-1, 2)
    inside = np.zeros(mask.shape, dtype=np.uint8)
    cv2.fillConvexPoly(inside, np.round(poly * 16).astype(np.int32), 1, lineType=cv2.LINE_8, shift=4)
    return mask & inside.astype(bool)


def centre_bias(camera_matrix: np.ndarray, dist: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, plate: PlateGeometry,
                obj: np.ndarray | None = None, samples: int = 48) -> np.ndarray:
    """(M, 2) perspective bias of the detected hole centres at mid-plane positions ``obj`` (M, 3) (default: all), pixels.

    The centre of the ellipse a circle projects to is not the projection of the circle's centre (the
    nearer half looks bigger).  The hole opening seen through the plate is the overlap of its front
    and back circles, whose centre is near the mid-point of their two ellipse centres; the bias is
    that point minus the projected mid-plane centre, to be subtracted from detections.
    """
    obj = (plate.object_points() if obj is None else obj).astype(np.float64)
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
