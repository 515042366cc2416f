"""Sub-pixel centre of a marker blob: a bright disc, integrated over each pixel and clipped at saturation, fitted to the IR patch.

A retro-reflective marker sphere images as a uniformly bright disc a few
pixels across (≈ 3 px radius at 2.5 m).  Its return is far above the sensor's
full scale, so most of its pixels read saturated and an intensity-weighted
centroid sees little more than which pixels the disc touches: a pixel-grid
quantisation of 0.1 px and more, which at 2.5 m is 0.7 mm sideways per camera.
The pixels the disc's edge only just reaches do not saturate; their values
say how much of them the disc covers.  The model here is

    I(p) = b + min(S − b, A · (S − b) · cover(p; u, v, r))

with b the patch's background level, S its clip level (its brightest value),
A ≥ 0.5 the disc's brightness in units of S − b and cover(p) the area of pixel p
inside the disc of centre (u, v) and radius r.  The fit is a bounded least
squares over the pixels around the blob (scipy ``least_squares``); the area
of a pixel inside the disc is that of the unit square on the inner side of the
disc's tangent line at the pixel (the edge's curvature over one pixel is
ignored: a few hundredths of a pixel at r = 3 px, and the same all round, so
it does not move the centre).  No library fits a clipped disc, hence this
module.  The blob's interior, one pixel in from its outline, is left out: a
saturated Kinect v2 marker can read dark in its centre (hollow), which says
nothing about where its edge is.  Limits: when no edge pixel is left
unsaturated (a very bright marker, A ≳ 20) every centre in a small cell fits
equally well, and the fit is then good to ≈ 0.03 px RMS, not better; a real
marker's edge pixels also dim toward the sphere's limb, which a uniform disc
does not model.  Pixels (u, v), image rows = v.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.optimize import least_squares

#: Pixels around the blob's outline that enter the fit.
MARGIN_PX = 2
#: The fitted centre may move at most this far from the starting centroid, pixels.
MAX_SHIFT_PX = 2.0
#: Brightness bounds of the disc, in units of the patch's clip level above background.
BRIGHTNESS = (0.5, 1000.0)
#: Brightnesses the fit starts from.
START_BRIGHTNESS = (1.5, 4.0, 15.0, 60.0)
#: Cost evaluations per start.
MAX_EVALUATIONS = 100


def square_inside(s: np.ndarray, nx: np.ndarray, ny: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Area of the unit square (centred on 0) on the side n · x ≤ s of a line with unit normal (nx, ny), and its
    derivative with respect to s.

    With a ≥ b the normal's components' sizes, the square's projection on n spans ±(a + b)/2; the area grows
    quadratically, (s + (a + b)/2)² / 2ab, up to s = −(a − b)/2, linearly, 1/2 + s/a, up to (a − b)/2, and
    symmetrically after.
    """
    a = np.maximum(np.abs(nx), np.abs(ny))
    b = np.maximum(np.minimum(np.abs(nx), np.abs(ny)), 1e-9)
    lo, hi = (a - b) / 2.0, (a + b) / 2.0
    sl, sh = np.clip(s, -hi, None) + hi, hi - np.clip(s, None, hi)
    area = np.where(s < -lo, sl**2 / (2.0 * a * b), np.where(s > lo, 1.0 - sh**2 / (2.0 * a * b), 0.5 + s / a))
    slope = np.where(s < -lo, sl / (a * b), np.where(s > lo, sh / (a * b), 1.0 / a))
    return np.clip(area, 0.0, 1.0), slope


def disc_cover(u: np.ndarray, v: np.ndarray, centre: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Share of each pixel (centres ``u``, ``v``) inside the disc of ``centre`` (2,) and ``radius``, pixels, and its
    (N, 3) derivatives with respect to (u_c, v_c, radius) (the tangent line's turning left out)."""
    du, dv = u - centre[0], v - centre[1]
    d = np.maximum(np.hypot(du, dv), 1e-9)
    nx, ny = du / d, dv / d
    area, slope = square_inside(radius - d, nx, ny)
    # s = r − |p − c|: ∂s/∂c = n, ∂s/∂r = 1
    return area, slope[:, None] * np.stack([nx, ny, np.ones_like(nx)], axis=1)


def fit_disc_centre(ir: np.ndarray, contour: np.ndarray, start: np.ndarray, ignore: np.ndarray | None = None) -> np.ndarray:
    """(2,) sub-pixel centre (u, v) of the blob of outer ``contour`` in ``ir``, starting from ``start`` (2,).

    ignore : (H, W) bool, pixels left out of the fit (the background mask); other bright blobs in the patch are
        left out too.  Returns ``start`` when the patch has no contrast or the fit fails.
    """
    ir = np.asarray(ir)
    s0 = np.asarray(start, dtype=np.float64)
    x, y, w, h = cv2.boundingRect(contour)
    pad = MARGIN_PX + 1
    x0, y0 = max(0, x - pad), max(0, y - pad)
    x1, y1 = min(ir.shape[1], x + w + pad), min(ir.shape[0], y + h + pad)
    patch = ir[y0:y1, x0:x1].astype(np.float64)
    filled = np.zeros(patch.shape, np.uint8)
    cv2.drawContours(filled, [contour - [x0, y0]], -1, 1, thickness=cv2.FILLED)
    grown = cv2.dilate(filled, np.ones((2 * MARGIN_PX + 1, 2 * MARGIN_PX + 1), np.uint8)).astype(bool)
    inside = filled.astype(bool)
    base = float(np.median(patch[~grown])) if (~grown).any() else 0.0
    span = float(patch[inside].max()) - base if inside.any() else 0.0
    if span <= 0:
        return s0
    # The ring around the outline, its inner edge included.  Not the interior (it may be hollow), another bright blob
    # of the patch or a masked pixel.
    interior = cv2.erode(filled, np.ones((3, 3), np.uint8)).astype(bool)
    _, labels = cv2.connectedComponents((patch > base + 0.5 * span).astype(np.uint8), connectivity=8)
    own = np.unique(labels[cv2.dilate(filled, np.ones((3, 3), np.uint8)).astype(bool)])
    use = grown & ~interior & ~((labels > 0) & ~np.isin(labels, own))
    if ignore is not None:
        use &= ~np.asarray(ignore)[y0:y1, x0:x1]
    vv, uu = np.nonzero(use)
    u, v, z = uu + float(x0), vv + float(y0), (patch[use] - base) / span
    if len(z) < 6:
        return s0

    def model(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # I = min(1, A · cover) in units of S − b above the background; p = (u_c, v_c, r, ln A)
        area, grad = disc_cover(u, v, p[:2], p[2])
        lit = np.exp(p[3]) * area
        return lit, grad, lit < 1.0

    def residuals(p: np.ndarray) -> np.ndarray:
        return np.minimum(1.0, model(p)[0]) - z

    def jacobian(p: np.ndarray) -> np.ndarray:
        lit, grad, free = model(p)
        return np.where(free[:, None], np.hstack([np.exp(p[3]) * grad, lit[:, None]]), 0.0)

    r0 = float(np.sqrt(inside.sum() / np.pi))
    lo = [s0[0] - MAX_SHIFT_PX, s0[1] - MAX_SHIFT_PX, 0.3, np.log(BRIGHTNESS[0])]
    hi = [s0[0] + MAX_SHIFT_PX, s0[1] + MAX_SHIFT_PX, 3.0 * r0 + 2.0, np.log(BRIGHTNESS[1])]
    best = None
    # A brighter disc only saturates more pixels, so the clip leaves the brightness loosely tied to the data and the
    # cost has local minima along it: a few starts, the lowest cost kept.
    for a0 in START_BRIGHTNESS:
        p0 = np.clip([s0[0], s0[1], r0, np.log(a0)], lo, hi)
        try:
            sol = least_squares(residuals, p0, jac=jacobian, bounds=(lo, hi), x_scale=[0.1, 0.1, 0.1, 0.5], max_nfev=MAX_EVALUATIONS)
        except (ValueError, np.linalg.LinAlgError):
            continue
        if np.isfinite(sol.x).all() and (best is None or sol.cost < best.cost):
            best = sol
    return s0 if best is None else np.asarray(best.x[:2])
