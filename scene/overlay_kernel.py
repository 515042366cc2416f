"""The skeleton overlays' and cables' instance matrices (``scene.overlay``) as compiled numba kernels.

Same equations, in the same order, as the numpy reference in ``scene.overlay`` (``segment_matrices_reference``,
``skeleton_matrices_reference``): a joint is a sphere scaled by its radius at the joint; a segment (a bone, a
cable) maps the unit cylinder (z from 0 to 1, radius 1) onto it, with x ⟂ the segment built from a helper axis
(world x, or world y when the segment runs along x) and y = z × x.  The numpy versions cost a few dozen small
array operations per call for 8–25 rows, every frame (the cables) and every operator frame (the fused
skeleton); the kernels do the same arithmetic in one pass.  World W, metres.  Without numba, ``HAVE_NUMBA``
is False and ``scene.overlay`` runs the references.
"""

from __future__ import annotations

import numpy as np

try:  # numba is optional: without it the numpy references run (same results, slower)
    import numba
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None

HAVE_NUMBA = numba is not None


def _segment_into(out, k, sx, sy, sz, vx, vy, vz, length, radius):
    """Write the (4, 4) matrix of the segment from (sx, sy, sz) along (vx, vy, vz) of ``length`` into ``out[k]``."""
    d = max(length, 1e-12)
    z0, z1, z2 = vx / d, vy / d, vz / d
    if abs(z0) < 0.9:
        h0, h1, h2 = 1.0, 0.0, 0.0
    else:
        h0, h1, h2 = 0.0, 1.0, 0.0
    x0 = h1 * z2 - h2 * z1
    x1 = h2 * z0 - h0 * z2
    x2 = h0 * z1 - h1 * z0
    n = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    x0, x1, x2 = x0 / n, x1 / n, x2 / n
    y0 = z1 * x2 - z2 * x1
    y1 = z2 * x0 - z0 * x2
    y2 = z0 * x1 - z1 * x0
    out[k, 0, 0], out[k, 1, 0], out[k, 2, 0] = x0 * radius, x1 * radius, x2 * radius
    out[k, 0, 1], out[k, 1, 1], out[k, 2, 1] = y0 * radius, y1 * radius, y2 * radius
    out[k, 0, 2], out[k, 1, 2], out[k, 2, 2] = z0 * length, z1 * length, z2 * length
    out[k, 0, 3], out[k, 1, 3], out[k, 2, 3] = sx, sy, sz
    out[k, 3, 3] = 1.0


def _segments(starts, vectors, lengths, radius):
    """(K, 4, 4) unit-cylinder → segment matrices; starts, vectors (K, 3), lengths (K,) metres."""
    k_count = starts.shape[0]
    out = np.zeros((k_count, 4, 4))
    for k in range(k_count):
        _segment_into(out, k, starts[k, 0], starts[k, 1], starts[k, 2], vectors[k, 0], vectors[k, 1], vectors[k, 2], lengths[k], radius)
    return out


def _skeleton(p, valid, parents, children, joint_radius, bone_radius):
    """((J, 4, 4) joint spheres, (K, 4, 4) bone cylinders) of one skeleton; p (25, 3) world m, valid (25,) bool
    (rows also need to be finite), parents/children (B,) int64 bone ends; bones shorter than 1 µm are left out."""
    n = p.shape[0]
    ok = np.zeros(n, np.bool_)
    count = 0
    for j in range(n):
        ok[j] = valid[j] and np.isfinite(p[j, 0]) and np.isfinite(p[j, 1]) and np.isfinite(p[j, 2])
        count += ok[j]
    joints = np.zeros((count, 4, 4))
    k = 0
    for j in range(n):
        if ok[j]:
            joints[k, 0, 0] = joints[k, 1, 1] = joints[k, 2, 2] = joint_radius
            joints[k, 3, 3] = 1.0
            joints[k, 0, 3], joints[k, 1, 3], joints[k, 2, 3] = p[j, 0], p[j, 1], p[j, 2]
            k += 1
    bones = np.zeros((parents.shape[0], 4, 4))
    k = 0
    for b in range(parents.shape[0]):
        a, c = parents[b], children[b]
        vx, vy, vz = p[c, 0] - p[a, 0], p[c, 1] - p[a, 1], p[c, 2] - p[a, 2]
        length = np.sqrt(vx * vx + vy * vy + vz * vz)
        if ok[a] and ok[c] and length > 1e-6:
            _segment_into(bones, k, p[a, 0], p[a, 1], p[a, 2], vx, vy, vz, length, bone_radius)
            k += 1
    return joints, bones[:k]


if HAVE_NUMBA:
    _segment_into = numba.njit(cache=True, nogil=True)(_segment_into)
    segments_kernel = numba.njit(cache=True, nogil=True)(_segments)
    skeleton_kernel = numba.njit(cache=True, nogil=True)(_skeleton)
else:  # pragma: no cover
    segments_kernel = skeleton_kernel = None
