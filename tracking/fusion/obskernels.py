"""The real-time observation path in two compiled calls: body distances, then correspondence and quality.

``RealtimeFusion._observations`` judges each sensor's new skeleton against the reference every step
(thesis §2.3.1 "Correspondance" and "Mesure de qualité"): the body nearest the reference, the mirror test,
the leg-swap test, the sensors' consensus reference and the three quality criteria with their anti-jitter
smoothing.  On one to four skeletons of 25 joints each numpy call costs more in dispatch than in arithmetic
(about sixty calls per step), so the same arithmetic is written here as numba loops: numba is the library
made for compiling such loops.  Every operation is the one numpy performs, in the same order — distances
as ((dx² + dy²) + dz²), medians by the same sorted-index rule as ``correspondence.nanmedian``, sums of more
than seven values in numpy's pairwise order — so the results are the numpy path's bit for bit (tested
against ``correspondence``, ``quality`` and ``realtime.consensus_reference``).  Positions are world
coordinates, metres.  Without numba the caller keeps the numpy functions.

The offline resampling's cubic spline (``not_a_knot_spline``) is here too: scipy's ``CubicSpline`` gives the
same curve, but importing ``scipy.interpolate`` (which pulls scipy.special, scipy.optimize and scipy.linalg)
costs ~0.75 s CPU of every ``rehabvr fuse``'s start-up, more than the splines themselves; tested against
``CubicSpline`` (``test_obskernels``).
"""

from __future__ import annotations

import math

import numpy as np

from tracking.fusion.correspondence import _LATERAL, _LEG_CROSS, _LEGS, LEG_SWAP
from tracking.fusion.kernels import HAVE_NUMBA, numba
from tracking.skeleton import INFERRED, MIRROR, TRACKED

N_PARAMS = 14
#: Slots of the ``params`` vector (``observation_params``).
(P_MIRROR_MARGIN, P_LEG_CHECK, P_LEG_MARGIN, P_DEPTH_NEAR, P_DEPTH_FAR, P_DEPTH_FALLOFF, P_SKELETON_FULL, P_SKELETON_FALLOFF,
 P_INFERRED_WEIGHT, P_REFERENCE_BAND, P_REFERENCE_FALLOFF, P_MIRRORED_WEIGHT, P_QUALITY_RISE, P_CONSENSUS_MIN) = range(N_PARAMS)

_MIRROR = np.asarray(MIRROR, dtype=np.int64)
_LAT = np.asarray(_LATERAL, dtype=np.int64)
_LEG = np.asarray(_LEGS, dtype=np.int64)
_CROSS = np.asarray(_LEG_CROSS, dtype=np.int64)
_SWAP = np.asarray(LEG_SWAP, dtype=np.int64)
_TRACKED, _INFERRED = float(TRACKED), float(INFERRED)


def observation_params(settings, consensus_min: int) -> np.ndarray:
    """(N_PARAMS,) float64 — the ``[fusion]`` settings the observation kernel reads, in its slot order."""
    p = np.zeros(N_PARAMS)
    p[P_MIRROR_MARGIN], p[P_LEG_CHECK], p[P_LEG_MARGIN] = settings.mirror_margin, float(settings.leg_swap_check), settings.leg_swap_margin
    p[P_DEPTH_NEAR], p[P_DEPTH_FAR], p[P_DEPTH_FALLOFF] = settings.depth_band[0], settings.depth_band[1], max(settings.depth_falloff, 1e-12)
    p[P_SKELETON_FULL], p[P_SKELETON_FALLOFF] = settings.skeleton_full_fraction, max(settings.skeleton_falloff, 1e-12)
    p[P_INFERRED_WEIGHT], p[P_REFERENCE_BAND] = settings.inferred_weight, settings.reference_band
    p[P_REFERENCE_FALLOFF] = max(settings.reference_falloff, 1e-12)
    p[P_MIRRORED_WEIGHT], p[P_QUALITY_RISE], p[P_CONSENSUS_MIN] = settings.mirrored_weight, settings.quality_rise, consensus_min
    return p


def _pairwise_sum(a, n):
    """Σ a[:n] in numpy's order (``pairwise_sum`` for n ≤ 128: sequential below 8, else eight running sums)."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[i]
        return res
    r0, r1, r2, r3, r4, r5, r6, r7 = a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]
    i = 8
    while i < n - (n % 8):
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[i]
        i += 1
    return res


def _median(v, n):
    """``correspondence.nanmedian`` of v[:n] (v is sorted in place, NaNs last): NaN when none is finite."""
    for i in range(1, n):   # insertion sort, NaN after everything (as np.sort)
        x = v[i]
        j = i - 1
        while j >= 0 and (v[j] > x or (math.isnan(v[j]) and not math.isnan(x))):
            v[j + 1] = v[j]
            j -= 1
        v[j + 1] = x
    m = 0
    for i in range(n):
        if math.isfinite(v[i]):
            m += 1
    if m == 0:
        return np.nan
    lo = v[max((m - 1) // 2, 0)]
    hi = v[max(m // 2, 0)]
    return 0.5 * (lo + hi)


def _band(x, low, high, falloff):
    """``quality.band_parabola`` of one value (falloff already floored at 1e-12)."""
    if not math.isfinite(x):
        return 0.0
    outside = max(low - x, 0.0) + max(x - high, 0.0)
    t = outside / falloff
    return max(1.0 - t * t, 0.0)


def _distance(p, a, r, b):
    """|p[a] − r[b]| as numpy computes sqrt(((d*d).sum(-1)))."""
    dx, dy, dz = p[a, 0] - r[b, 0], p[a, 1] - r[b, 1], p[a, 2] - r[b, 2]
    return math.sqrt((dx * dx + dy * dy) + dz * dz)


def body_distances(cands, reference, out):
    """``correspondence.body_distance`` of every candidate: cands (N, 25, 3), reference (25, 3) → out (N,) m (inf: no overlap)."""
    n_j = cands.shape[1]
    buf = np.zeros(n_j)
    for k in range(cands.shape[0]):
        best = np.nan
        for lab in range(2):
            for j in range(n_j):
                buf[j] = _distance(cands[k], j if lab == 0 else _MIRROR[j], reference, j)
            m = _median(buf, n_j)
            best = m if math.isnan(best) else (best if math.isnan(m) else min(best, m))   # np.fmin
        out[k] = np.inf if math.isnan(best) else best


def observe(pos, st, reference, slack, sensor_pos, previous, params, quality, mirrored, judge):
    """Mirror test, leg-swap test, consensus reference, quality and anti-jitter of K chosen skeletons, in place.

    pos (K, 25, 3) world m, st (K, 25) float: relabelled in place (mirror, then legs);  reference (25, 3);
    slack (25,) m widening of the reference band (0 at start-up);  sensor_pos (K, 3) world m;  previous (K, 25)
    smoothed qualities;  params (N_PARAMS,) from ``observation_params``.
    Outputs: quality (K, 25) smoothed quality;  mirrored (K,) bool;  judge (25, 3) the reference the joints were judged against.
    """
    n_k, n_j = pos.shape[0], pos.shape[1]
    n_lat, n_leg = _LAT.shape[0], _LEG.shape[0]
    direct, flipped = np.zeros(n_lat), np.zeros(n_lat)
    tmp_p, tmp_s = np.zeros((n_j, 3)), np.zeros(n_j)
    for k in range(n_k):
        p = pos[k]
        # mirror test: mean lateral-joint distance, as labelled and mirrored (correspondence.is_mirrored)
        count = 0
        for i in range(n_lat):
            j = _LAT[i]
            d0, d1 = _distance(p, j, reference, j), _distance(p, _MIRROR[j], reference, j)
            ok = math.isfinite(d0) and math.isfinite(d1)
            direct[i] = d0 if ok else 0.0
            flipped[i] = d1 if ok else 0.0
            count += ok
        if count > 0:
            md, mm = _pairwise_sum(direct, n_lat) / count, _pairwise_sum(flipped, n_lat) / count + params[P_MIRROR_MARGIN]
            flip = (np.inf if math.isnan(mm) else mm) < (np.inf if math.isnan(md) else md)
        else:
            flip = False
        mirrored[k] = flip
        if flip:
            for j in range(n_j):
                tmp_p[j, 0], tmp_p[j, 1], tmp_p[j, 2], tmp_s[j] = p[_MIRROR[j], 0], p[_MIRROR[j], 1], p[_MIRROR[j], 2], st[k, _MIRROR[j]]
            p[:, :] = tmp_p
            st[k, :] = tmp_s
        if params[P_LEG_CHECK] != 0.0:
            # leg-swap test on the mirror-corrected skeleton (correspondence.legs_swapped)
            count = 0
            for i in range(n_leg):
                d0 = _distance(p, _LEG[i], reference, _LEG[i])
                d1 = _distance(p, _LEG[_CROSS[i]], reference, _LEG[i])
                ok = math.isfinite(d0) and math.isfinite(d1)
                direct[i] = d0 if ok else 0.0
                flipped[i] = d1 if ok else 0.0
                count += ok
            if count > 0 and _pairwise_sum(flipped, n_leg) + params[P_LEG_MARGIN] * count < _pairwise_sum(direct, n_leg):
                for j in range(n_j):
                    tmp_p[j, 0], tmp_p[j, 1], tmp_p[j, 2], tmp_s[j] = p[_SWAP[j], 0], p[_SWAP[j], 1], p[_SWAP[j], 2], st[k, _SWAP[j]]
                p[:, :] = tmp_p
                st[k, :] = tmp_s
    # consensus reference: the tracked sensors' median where enough of them track the joint (realtime.consensus_reference)
    vals = np.zeros(max(n_k, n_j))
    use_consensus = n_k >= params[P_CONSENSUS_MIN]
    consensus = np.zeros(n_j, dtype=np.bool_)
    for j in range(n_j):
        judge[j, 0], judge[j, 1], judge[j, 2] = reference[j, 0], reference[j, 1], reference[j, 2]
        if not use_consensus:
            continue
        tracked = 0
        for k in range(n_k):
            if math.isfinite(pos[k, j, 0]) and math.isfinite(pos[k, j, 1]) and math.isfinite(pos[k, j, 2]) and st[k, j] >= _TRACKED:
                tracked += 1
        if tracked < params[P_CONSENSUS_MIN]:
            continue
        med = np.zeros(3)
        for c in range(3):
            for k in range(n_k):
                ok = math.isfinite(pos[k, j, 0]) and math.isfinite(pos[k, j, 1]) and math.isfinite(pos[k, j, 2]) and st[k, j] >= _TRACKED
                vals[k] = pos[k, j, c] if ok else np.nan
            med[c] = _median(vals, n_k)
        if math.isfinite(med[0]) and math.isfinite(med[1]) and math.isfinite(med[2]):
            judge[j, 0], judge[j, 1], judge[j, 2] = med[0], med[1], med[2]
            consensus[j] = True
    # quality: image × skeleton × joint (quality.observation_quality), mirrored weight, anti-jitter
    for k in range(n_k):
        p = pos[k]
        dist2 = 0.0
        for c in range(3):
            for j in range(n_j):
                vals[j] = p[j, c] if math.isfinite(p[j, c]) else np.nan
            d = _median(vals, n_j) - sensor_pos[k, c]
            dist2 = d * d if c == 0 else dist2 + d * d
        q_image = _band(math.sqrt(dist2), params[P_DEPTH_NEAR], params[P_DEPTH_FAR], params[P_DEPTH_FALLOFF])
        n_tracked = 0
        for j in range(n_j):
            n_tracked += st[k, j] >= _TRACKED
        q_skeleton = _band(n_tracked / n_j, params[P_SKELETON_FULL], np.inf, params[P_SKELETON_FALLOFF])
        scale = q_image * q_skeleton
        weight = params[P_MIRRORED_WEIGHT] if mirrored[k] else 1.0
        for j in range(n_j):
            s = st[k, j]
            q = 1.0 if s >= _TRACKED else (params[P_INFERRED_WEIGHT] if s >= _INFERRED else 0.0)
            d = _distance(p, j, judge, j)
            if math.isfinite(d):
                q = q * _band(d, 0.0, params[P_REFERENCE_BAND] + (0.0 if consensus[j] else slack[j]), params[P_REFERENCE_FALLOFF])
            if not (math.isfinite(p[j, 0]) and math.isfinite(p[j, 1]) and math.isfinite(p[j, 2])):
                q = 0.0
            raw = scale * q * weight
            prev = previous[k, j]
            quality[k, j] = raw if raw < prev else prev + params[P_QUALITY_RISE] * (raw - prev)


def observe_all(cands, cand_states, owner, reference, max_distance, sigma, sensor_pos, previous, params,
                pick, others, pos_out, st_out, quality, mirrored, mean_quality):
    """Body choice, then ``observe`` of the chosen skeletons, in one call (the usual step, with a reference).

    cands (N, 25, 3) world m, cand_states (N, 25): every new body of every sensor;  owner (N,) int: its sensor, 0..S−1;
    reference (25, 3);  max_distance m;  sigma (25,) m fused spread (reference slack 3σ, 1 m where not finite);
    sensor_pos (S, 3), previous (S, 25) per sensor;  params as ``observe``.
    Outputs per sensor s: pick[s] the chosen row (the first of the nearest, −1 when none is within ``max_distance``),
    others[s] the sensor's other bodies;  and for the K chosen skeletons, in sensor order, pos_out[:K], st_out[:K]
    (relabelled), quality[:K], mirrored[:K], mean_quality[:K] (mean over the joints).  Returns K.
    """
    n, n_s, n_j = cands.shape[0], sensor_pos.shape[0], cands.shape[1]
    dist = np.zeros(n)
    body_distances(cands, reference, dist)
    k = 0
    spos, prev = np.zeros((n_s, 3)), np.zeros((n_s, n_j))
    for s in range(n_s):
        best, rows = -1, 0
        for i in range(n):
            if owner[i] == s:
                rows += 1
                if best < 0 or dist[i] < dist[best]:
                    best = i
        ok = best >= 0 and math.isfinite(dist[best]) and dist[best] <= max_distance
        others[s] = rows - (1 if ok else 0)
        pick[s] = best if ok else -1
        if ok:
            pos_out[k] = cands[best]
            st_out[k] = cand_states[best]
            spos[k] = sensor_pos[s]
            prev[k] = previous[s]
            k += 1
    if k == 0:
        return 0
    slack = np.zeros(n_j)
    for j in range(n_j):
        slack[j] = 3.0 * (sigma[j] if math.isfinite(sigma[j]) else 1.0)
    observe(pos_out[:k], st_out[:k], reference, slack, spos[:k], prev[:k], params, quality[:k], mirrored[:k], np.zeros((n_j, 3)))
    for i in range(k):
        mean_quality[i] = _pairwise_sum(quality[i], n_j) / n_j
    return k


def anti_jitter_series(raw, rise, out):
    """``quality.anti_jitter_series`` from zero: (T, M) raw qualities → out (T, M), the same arithmetic (a quality
    drops at once and rises by ``rise`` of the gap per sample), one compiled pass instead of a numpy call per sample."""
    n_t, n_m = raw.shape
    for m in range(n_m):
        prev = 0.0
        for t in range(n_t):
            cur = raw[t, m]
            prev = cur if cur < prev else prev + rise * (cur - prev)
            out[t, m] = prev


def not_a_knot_spline(x: np.ndarray, y: np.ndarray, xq: np.ndarray, out: np.ndarray) -> None:
    """The not-a-knot cubic spline through (x, y) at ``xq``, written into ``out`` — scipy's ``CubicSpline(x, y,
    axis=0)(xq)``, the same equations (written by hand only to avoid importing scipy.interpolate; see the module).

    x : (N,) strictly increasing, N ≥ 4;  y : (N, M) float64 columns;  xq : (Q,);  out : (Q, M).  Outside [x0, x_N−1]
    the end pieces extrapolate, as CubicSpline does.
    """
    n, n_m = y.shape
    dx = np.zeros(n - 1)
    slope = np.zeros((n - 1, n_m))
    for i in range(n - 1):
        dx[i] = x[i + 1] - x[i]
        for k in range(n_m):
            slope[i, k] = (y[i + 1, k] - y[i, k]) / dx[i]
    # the slopes s at the knots: tridiagonal system (de Boor, "A Practical Guide to Splines", ch. IV), rows
    #   dx_i s_{i-1} + 2 (dx_{i-1} + dx_i) s_i + dx_{i-1} s_{i+1} = 3 (dx_i m_{i-1} + dx_{i-1} m_i)   (m: chord slopes)
    # and the not-a-knot ends (third derivative continuous at x_1 and x_{N-2}) as its first and last rows
    sub, diag, sup = np.zeros(n), np.zeros(n), np.zeros(n)
    rhs = np.zeros((n, n_m))
    d = x[2] - x[0]
    diag[0], sup[0] = dx[1], d
    for k in range(n_m):
        rhs[0, k] = ((dx[0] + 2.0 * d) * dx[1] * slope[0, k] + dx[0] * dx[0] * slope[1, k]) / d
    for i in range(1, n - 1):
        sub[i], diag[i], sup[i] = dx[i], 2.0 * (dx[i - 1] + dx[i]), dx[i - 1]
        for k in range(n_m):
            rhs[i, k] = 3.0 * (dx[i] * slope[i - 1, k] + dx[i - 1] * slope[i, k])
    d = x[n - 1] - x[n - 3]
    sub[n - 1], diag[n - 1] = d, dx[n - 3]
    for k in range(n_m):
        rhs[n - 1, k] = (dx[n - 2] * dx[n - 2] * slope[n - 3, k] + (2.0 * d + dx[n - 2]) * dx[n - 3] * slope[n - 2, k]) / d
    # Thomas elimination (no pivoting: after the first row every pivot is ≥ dx_0 + dx_1 > 0)
    for i in range(1, n):
        w = sub[i] / diag[i - 1]
        diag[i] -= w * sup[i - 1]
        for k in range(n_m):
            rhs[i, k] -= w * rhs[i - 1, k]
    s = rhs
    for k in range(n_m):
        s[n - 1, k] = rhs[n - 1, k] / diag[n - 1]
    for i in range(n - 2, -1, -1):
        for k in range(n_m):
            s[i, k] = (rhs[i, k] - sup[i] * s[i + 1, k]) / diag[i]
    # each piece as a cubic in (xq − x_i): y_i + s_i u + c2 u² + c3 u³, the Hermite form through both knots' values and slopes
    for q in range(len(xq)):
        i = min(max(np.searchsorted(x, xq[q], side="right") - 1, 0), n - 2)
        u, h = xq[q] - x[i], dx[i]
        for k in range(n_m):
            t = (s[i, k] + s[i + 1, k] - 2.0 * slope[i, k]) / h
            c3 = t / h
            c2 = (slope[i, k] - s[i, k]) / h - t
            out[q, k] = ((c3 * u + c2) * u + s[i, k]) * u + y[i, k]


def resample_joints(times: np.ndarray, positions: np.ndarray, quality: np.ndarray, usable: np.ndarray, grid: np.ndarray,
                    max_gap: float, out_p: np.ndarray, out_q: np.ndarray) -> None:
    """``offline.spline_resample``'s per-joint loop in one call: each joint's usable samples' positions and quality
    splined (``not_a_knot_spline``; linear below four samples) onto the grid times that are not in a gap.

    times (N,) s increasing;  positions (N, 25, 3) world m;  quality (N, 25);  usable (N, 25) bool;  grid (T,) s
    out_p (T, 25, 3) NaN-filled and out_q (T, 25) zero-filled by the caller, written where a joint is resampled.
    """
    n_j = positions.shape[1]
    for j in range(n_j):
        rows = np.flatnonzero(usable[:, j])
        m = rows.size
        if m < 2:
            continue
        t = times[rows]
        at = np.zeros(grid.size, dtype=np.int64)
        n_at = 0
        for g in range(grid.size):
            nxt = np.searchsorted(t, grid[g], side="left")
            inside = (0 < nxt < m) or grid[g] == t[0]
            k = min(max(nxt, 1), m - 1)
            exact = nxt < m and t[nxt] == grid[g]
            if (inside and t[k] - t[k - 1] <= max_gap) or exact:
                at[n_at] = g
                n_at += 1
        if n_at == 0:
            continue
        xq = grid[at[:n_at]]
        columns = np.zeros((m, 4))
        for r in range(m):
            for c in range(3):
                columns[r, c] = positions[rows[r], j, c]
            columns[r, 3] = quality[rows[r], j]
        values = np.zeros((n_at, 4))
        if m >= 4:
            not_a_knot_spline(t, columns, xq, values)
        else:
            for c in range(4):
                values[:, c] = np.interp(xq, t, columns[:, c])
        for q in range(n_at):
            g = at[q]
            for c in range(3):
                out_p[g, j, c] = values[q, c]
            out_q[g, j] = min(max(values[q, 3], 0.0), 1.0)


if HAVE_NUMBA:
    not_a_knot_spline = numba.njit(cache=True, error_model="numpy")(not_a_knot_spline)
    resample_joints = numba.njit(cache=True, error_model="numpy")(resample_joints)
    anti_jitter_series = numba.njit(cache=True, error_model="numpy")(anti_jitter_series)
    _pairwise_sum = numba.njit(cache=True, error_model="numpy")(_pairwise_sum)
    _median = numba.njit(cache=True, error_model="numpy")(_median)
    _band = numba.njit(cache=True, error_model="numpy")(_band)
    _distance = numba.njit(cache=True, error_model="numpy")(_distance)
    body_distances = numba.njit(cache=True, error_model="numpy")(body_distances)
    observe = numba.njit(cache=True, error_model="numpy")(observe)
    observe_all = numba.njit(cache=True, error_model="numpy")(observe_all)


def warm_up() -> None:
    """Load (or compile) the kernels once with the real call's types, so the first real-time step does not pay it."""
    if not HAVE_NUMBA:
        return
    n = len(MIRROR)
    body_distances(np.zeros((1, n, 3)), np.zeros((n, 3)), np.zeros(1))
    observe(np.zeros((1, n, 3)), np.zeros((1, n)), np.zeros((n, 3)), np.zeros(n), np.zeros((1, 3)), np.zeros((1, n)),
            np.ones(N_PARAMS), np.zeros((1, n)), np.zeros(1, dtype=bool), np.zeros((n, 3)))
    observe_all(np.zeros((1, n, 3)), np.zeros((1, n)), np.zeros(1, dtype=np.int64), np.zeros((n, 3)), 0.5, np.zeros(n), np.zeros((1, 3)),
                np.zeros((1, n)), np.ones(N_PARAMS), np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64), np.zeros((1, n, 3)),
                np.zeros((1, n)), np.zeros((1, n)), np.zeros(1, dtype=bool), np.zeros(1))
