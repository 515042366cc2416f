"""The avatar's pose solve (``scene.skinning.solve_pose``) as one compiled numba kernel.

Same equations as the numpy reference ``scene.skinning.solve_pose_reference`` (see that module's docstring:
swing + twist / swing-only / held rotations along the kinematic tree, forward kinematics with the calibrated
bone lengths, skinning matrices ``M_j = [R_j S_j | X_j − R_j S_j r_j]``).  The reference walks the 25 joints
in Python with a few dozen small numpy calls each (≈ 0.3 ms per frame); the walk is inherently sequential
(a swing-only joint starts from its parent's rotation), so it is compiled with numba — the library made for
such loops — instead of being batched.  Inputs are lab world W, metres; the arrays below are float64 unless
stated.  Without numba, ``HAVE_NUMBA`` is False and ``solve_pose`` runs the reference.
"""

from __future__ import annotations

import numpy as np

try:  # numba is optional: without it the numpy reference runs (same results, slower)
    import numba
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None

HAVE_NUMBA = numba is not None


def _mm3(a, b, out):
    """out = a @ b for (3, 3) arrays (loops: numba's ``@`` would call BLAS for 9 products)."""
    for u in range(3):
        for v in range(3):
            out[u, v] = a[u, 0] * b[0, v] + a[u, 1] * b[1, v] + a[u, 2] * b[2, v]


if HAVE_NUMBA:
    _mm3 = numba.njit(cache=True, nogil=True)(_mm3)


def _solve(pos, ok, firm, has_prev, prev_R, prev_root, order, parent, primary, twist_a, twist_b, F0, has_F0,
           d0, rest, offsets, bone_of_child, bone_of_primary, lengths, lengths0, min_twist_sin):
    """One pose solve.

    pos : (25, 3) joint positions (NaN allowed where ``ok`` is False); ok, firm : (25,) bool (usable; usable and not coasting)
    has_prev : bool; prev_R : (25, 3, 3) last rotations; prev_root : (3,) last root position
    order : (25,) int64 tree order, parents first; parent, primary : (25,) int64 (−1 = none)
    twist_a, twist_b : (25,) int64 twist reference from joint a to joint b (−1 = none); F0 : (25, 3, 3) rest twist
    frames with has_F0 (25,) bool; d0 : (25, 3) unit rest directions; rest, offsets : (25, 3) rest joints and
    parent offsets; bone_of_child, bone_of_primary : (25,) int64 bone indices (−1 = none); lengths, lengths0 :
    (24,) measured (NaN/≤0 = use rest) and rest bone lengths, metres
    returns : rotations (25, 3, 3), joints (25, 3), matrices (25, 4, 4), known (25,) bool
    """
    n = pos.shape[0]
    R = np.zeros((n, 3, 3))
    X = np.zeros((n, 3))
    M = np.zeros((n, 4, 4))
    known = np.zeros(n, np.bool_)
    ratio = np.ones(lengths.shape[0])
    for b in range(lengths.shape[0]):
        if np.isfinite(lengths[b]) and lengths[b] > 0:
            ratio[b] = lengths[b] / lengths0[b]
    Rp = np.zeros((3, 3))
    F = np.zeros((3, 3))
    a = np.zeros(3)
    d = np.zeros(3)
    r = np.zeros(3)
    sq = np.zeros((3, 3))
    A = np.zeros((3, 3))
    for k in range(n):
        j = order[k]
        p = parent[j]
        for u in range(3):
            for v in range(3):
                Rp[u, v] = R[p, u, v] if p >= 0 else (1.0 if u == v else 0.0)
        c = primary[j]
        if c < 0:
            R[j] = Rp
            continue
        seg_len = 0.0
        for u in range(3):
            d[u] = pos[c, u] - pos[j, u]
            seg_len += d[u] * d[u]
        seg_len = np.sqrt(seg_len)
        if not (ok[j] and ok[c]) or seg_len < 1e-6:
            # fallback: hold the last rotation, else keep the rest pose relative to the parent
            R[j] = prev_R[j] if has_prev else Rp
            continue
        known[j] = True
        for u in range(3):
            d[u] /= seg_len
        ta, tb = twist_a[j], twist_b[j]
        if ta >= 0 and firm[ta] and firm[tb] and has_F0[j]:
            # F(d, s): axis d, twist reference s made orthogonal to it, and their cross product
            along = 0.0
            ref2 = 0.0
            for u in range(3):
                s = pos[tb, u] - pos[ta, u]
                along += s * d[u]
                ref2 += s * s
            rn = 0.0
            for u in range(3):
                r[u] = pos[tb, u] - pos[ta, u] - d[u] * along
                rn += r[u] * r[u]
            rn = np.sqrt(rn)
            if not (rn < min_twist_sin * np.sqrt(ref2) or rn < 1e-12):
                for u in range(3):
                    r[u] /= rn
                    F[u, 0] = d[u]
                    F[u, 1] = r[u]
                F[0, 2] = d[1] * r[2] - d[2] * r[1]
                F[1, 2] = d[2] * r[0] - d[0] * r[2]
                F[2, 2] = d[0] * r[1] - d[1] * r[0]
                # swing + twist in one: R = F(d, s) F(d0, s0)^T
                for u in range(3):
                    for v in range(3):
                        R[j, u, v] = F[u, 0] * F0[j, v, 0] + F[u, 1] * F0[j, v, 1] + F[u, 2] * F0[j, v, 2]
                continue
        # swing only: shortest arc from the parent-carried rest direction a = Rp d0 onto d, twist inherited
        for u in range(3):
            a[u] = Rp[u, 0] * d0[j, 0] + Rp[u, 1] * d0[j, 1] + Rp[u, 2] * d0[j, 2]
        cosang = a[0] * d[0] + a[1] * d[1] + a[2] * d[2]
        if cosang < -1 + 1e-9:  # opposite: half-turn about an axis perpendicular to a
            if abs(a[0]) < 0.9:   # a × x
                ax0, ax1, ax2 = 0.0, a[2], -a[1]
            else:                 # a × y
                ax0, ax1, ax2 = -a[2], 0.0, a[0]
            an = np.sqrt(ax0 * ax0 + ax1 * ax1 + ax2 * ax2)
            ax0, ax1, ax2 = ax0 / an, ax1 / an, ax2 / an
            F[0, 0], F[0, 1], F[0, 2] = 2 * ax0 * ax0 - 1, 2 * ax0 * ax1, 2 * ax0 * ax2
            F[1, 0], F[1, 1], F[1, 2] = 2 * ax1 * ax0, 2 * ax1 * ax1 - 1, 2 * ax1 * ax2
            F[2, 0], F[2, 1], F[2, 2] = 2 * ax2 * ax0, 2 * ax2 * ax1, 2 * ax2 * ax2 - 1
        else:
            # Rodrigues: S = I + [v]x + [v]x^2 / (1 + c), v = a × d
            v0 = a[1] * d[2] - a[2] * d[1]
            v1 = a[2] * d[0] - a[0] * d[2]
            v2 = a[0] * d[1] - a[1] * d[0]
            F[0, 0], F[0, 1], F[0, 2] = 0.0, -v2, v1
            F[1, 0], F[1, 1], F[1, 2] = v2, 0.0, -v0
            F[2, 0], F[2, 1], F[2, 2] = -v1, v0, 0.0
            _mm3(F, F, sq)
            for u in range(3):
                for v in range(3):
                    F[u, v] += sq[u, v] / (1 + cosang)
                F[u, u] += 1.0
        _mm3(F, Rp, R[j])
    # root position: measured, else held, else the mean of what is seen, else the rest root
    root = order[0]
    if ok[root]:
        X[root] = pos[root]
    elif has_prev:
        X[root] = prev_root
    else:
        seen = 0
        for j in range(n):
            if ok[j]:
                X[root] += pos[j]
                seen += 1
        X[root] = X[root] / seen if seen > 0 else rest[root]
    # X_j = X_p + R_p (r_j - r_p) L_j / L0_j, parents first
    for k in range(1, n):
        j = order[k]
        p = parent[j]
        scale = ratio[bone_of_child[j]]
        for u in range(3):
            a[u] = offsets[j, u] * scale
        for u in range(3):
            X[j, u] = X[p, u] + (R[p, u, 0] * a[0] + R[p, u, 1] * a[1] + R[p, u, 2] * a[2])
    # M_j = [R_j S_j | X_j - R_j S_j r_j],  S_j = I + (s_j - 1) d0 d0^T
    for j in range(n):
        st = ratio[bone_of_primary[j]] - 1.0 if bone_of_primary[j] >= 0 else 0.0
        for u in range(3):
            for v in range(3):
                F[u, v] = (1.0 if u == v else 0.0) + st * (d0[j, u] * d0[j, v])
        _mm3(R[j], F, A)
        for u in range(3):
            for v in range(3):
                M[j, u, v] = A[u, v]
            M[j, u, 3] = X[j, u] - (A[u, 0] * rest[j, 0] + A[u, 1] * rest[j, 1] + A[u, 2] * rest[j, 2])
        M[j, 3, 3] = 1.0
    return R, X, M, known


solve_kernel = numba.njit(cache=True, nogil=True)(_solve) if HAVE_NUMBA else None
