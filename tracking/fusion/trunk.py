"""Rigid trunk model: pelvis and spine joints estimated together (steadies the back angle).

The back angle (SpineBase→SpineMid against the floor, thesis §3.5) rests on two
joints only 15–20 cm apart, so a slow per-joint error of 1 cm tilts it by
several degrees, and a temporal filter cannot remove an error that drifts over
seconds.  The trunk — pelvis and spine from SpineBase to the shoulders — is
nearly rigid in most exercises, so its eight joints are fitted together: a
template shape (learnt from the fused skeleton itself by generalised
Procrustes) is placed on each fused pose by a least-squares rigid fit (Kabsch),
and the fitted trunk joints replace the fused ones, blended by ``weight``.  The
longer baseline (hips to shoulders, ~50 cm) and eight independent joints make
the trunk's orientation several times steadier than the SpineBase→SpineMid
segment alone.  Positions are world metres, (..., 25, 3).
"""

from __future__ import annotations

import math
from collections.abc import Generator
from dataclasses import dataclass

import numpy as np

from tracking.fusion.kernels import HAVE_NUMBA, numba
from tracking.skeleton import JOINT_INDEX

J = JOINT_INDEX
#: Joints of the rigid trunk.
TRUNK = np.array([J[n] for n in ("SpineBase", "SpineMid", "SpineShoulder", "Neck", "HipLeft", "HipRight",
                                 "ShoulderLeft", "ShoulderRight")])
#: Fewer finite trunk joints than this in a pose: the pose is left as fused.
MIN_JOINTS = 5
#: Procrustes iterations when learning the template.
ITERATIONS = 3
#: Poses per stage of the real-time refit: one batched Kabsch over this many poses costs ~0.2 ms here.
REFIT_CHUNK = 64
#: Trunk joints whose lean-dependent least squares run per stage of the real-time refit (~40 us each).
LSTSQ_PER_STAGE = 4
#: Beyond the leans a model was fitted on, its share fades to nothing over this much more lean, radians (5° and 10°
#: gave the same back angles on the tuning takes; a bow the model never saw passes as fused).
LEAN_FADE = math.radians(10.0)


def kabsch(source: np.ndarray, target: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid (R, t) minimising Σ w_i |R s_i + t − x_i|², batched (Kabsch 1976; no reflection).

    source : (M, 3) template;  target : (N, M, 3) poses;  weights : (N, M) ≥ 0 (0 = missing)
    returns : R (N, 3, 3), t (N, 3)
    """
    w = weights / np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)
    x = np.nan_to_num(target)
    cs = np.einsum("nm,mi->ni", w, source)
    cx = np.einsum("nm,nmi->ni", w, x)
    h = np.einsum("nm,nmi,nmj->nij", w, source[None] - cs[:, None], x - cx[:, None])   # H = Σ w s̃ x̃ᵀ
    u, _, vt = np.linalg.svd(h)
    d = _det_sign(np.einsum("nij,njk->nik", u, vt))
    fix = np.ones((len(h), 3))
    fix[:, 2] = d
    r = np.einsum("nji,nj,nkj->nik", vt, fix, u)                                        # R = V diag(1, 1, d) Uᵀ
    t = cx - np.einsum("nij,nj->ni", r, cs)
    return r, t


def _det_sign(m: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations or reflections → (N,) sign of det (±1), by the cofactor expansion along the first row.
    The same signs as np.sign(np.linalg.det(m)) for these orthogonal matrices (|det| = 1), at a fifth of the cost."""
    a, b, c = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    det = a * (m[:, 1, 1] * m[:, 2, 2] - m[:, 1, 2] * m[:, 2, 1]) - b * (m[:, 1, 0] * m[:, 2, 2] - m[:, 1, 2] * m[:, 2, 0]) \
        + c * (m[:, 1, 0] * m[:, 2, 1] - m[:, 1, 1] * m[:, 2, 0])
    return np.sign(det)


def kabsch_shapes(sources: np.ndarray, target: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``kabsch`` with one source shape per pose: sources (N, M, 3), target (N, M, 3), weights (N, M)."""
    w = weights / np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)
    x = np.nan_to_num(target)
    cs = np.einsum("nm,nmi->ni", w, sources)
    cx = np.einsum("nm,nmi->ni", w, x)
    h = np.einsum("nm,nmi,nmj->nij", w, sources - cs[:, None], x - cx[:, None])
    u, _, vt = np.linalg.svd(h)
    d = _det_sign(np.einsum("nij,njk->nik", u, vt))
    fix = np.ones((len(h), 3))
    fix[:, 2] = d
    r = np.einsum("nji,nj,nkj->nik", vt, fix, u)
    t = cx - np.einsum("nij,nj->ni", r, cs)
    return r, t


def _weights(trunk: np.ndarray, sigma: np.ndarray | None) -> np.ndarray:
    ok = np.isfinite(trunk).all(axis=-1)
    if sigma is None:
        return ok.astype(float)
    s = np.where(np.isfinite(sigma) & (sigma > 0), sigma, np.inf)
    return np.where(ok, 1.0 / np.maximum(s, 0.005) ** 2, 0.0)


def trunk_template(positions: np.ndarray, sigma: np.ndarray | None = None, initial: np.ndarray | None = None,
                   iterations: int = ITERATIONS) -> np.ndarray | None:
    """Template trunk shape from fused poses by generalised Procrustes: (T, 25, 3) world m → (8, 3) m, or None.

    sigma : (T, 25) m fused spread (weights 1/σ²), optional.  Poses with fewer than MIN_JOINTS trunk joints are left out.
    initial : (8, 3) starting template (e.g. the previous fit, so one iteration suffices), optional
    """
    return run_stages(_template_stages(positions, sigma, initial, iterations, None))


def run_stages(stages: Generator) -> object:
    """Drive a staged computation (a generator that yields between stages) to its end; returns its result."""
    while True:
        try:
            next(stages)
        except StopIteration as done:
            return done.value


def _kabsch_stages(source: np.ndarray, target: np.ndarray, weights: np.ndarray, chunk: int | None) -> Generator:
    """``kabsch`` over the poses ``chunk`` at a time (all at once for None), yielding between chunks; returns (R, t).
    Each pose's fit is its own arithmetic, so the chunked result is the whole batch's bit for bit (tested)."""
    size = len(target) if chunk is None else chunk
    rs, ts = [], []
    for start in range(0, len(target), max(size, 1)):
        if start:
            yield
        r, t = kabsch(source, target[start:start + size], weights[start:start + size])
        rs.append(r)
        ts.append(t)
    return (rs[0], ts[0]) if len(rs) == 1 else (np.concatenate(rs), np.concatenate(ts))


def _template_stages(positions: np.ndarray, sigma: np.ndarray | None, initial: np.ndarray | None, iterations: int,
                     chunk: int | None) -> Generator:
    """``trunk_template`` as stages (see ``_kabsch_stages``); returns the (8, 3) template or None."""
    trunk = np.asarray(positions, dtype=np.float64)[:, TRUNK]
    w = _weights(trunk, None if sigma is None else np.asarray(sigma)[:, TRUNK])
    good = (w > 0).sum(axis=1) >= MIN_JOINTS
    good &= (w[:, :2] > 0).all(axis=1)                  # SpineBase and SpineMid both present
    if good.sum() < 3:
        return None
    trunk, w = trunk[good], w[good]
    full = (w > 0).all(axis=1)
    first = trunk[np.flatnonzero(full)[0]] if full.any() else np.nan_to_num(trunk[0])
    template = (initial if initial is not None else first) - (initial if initial is not None else first).mean(axis=0)
    for _ in range(iterations):
        r, t = yield from _kabsch_stages(template, trunk, w, chunk)
        # each pose brought back into the template frame: Rᵀ (x − t)
        back = np.einsum("nji,nmj->nmi", r, trunk - t[:, None])
        template = np.nansum(back * w[..., None], axis=0) / np.maximum(w.sum(axis=0)[:, None], 1e-12)
        template -= template.mean(axis=0)
    return template


def _inclination(r: np.ndarray, template: np.ndarray) -> np.ndarray:
    """(N,) lean of the fitted trunk from vertical, radians: angle of R·(SpineBase→SpineShoulder of the template) to +Z."""
    up = template[2] - template[0]
    up = up / np.linalg.norm(up)
    axis = np.einsum("nij,j->ni", r, up)
    return np.arccos(np.clip(axis[:, 2], -1.0, 1.0))


@dataclass(frozen=True, eq=False)
class TrunkModel:
    """Trunk shape as a function of its lean: s(θ) = mean + θ · slope, (8, 3) m in the trunk frame, θ radians.

    The slope lets the lumbar segment curve as the subject bends forward (a rigid template cannot); both are
    fitted by least squares from the fused poses themselves, whose per-joint errors average out over a take.
    ``lean_range`` (radians) is the span of leans the model was fitted on: θ is held inside it, and beyond it the
    model's share fades out over LEAN_FADE, since a slope learnt over the first few degrees of a bend and carried
    to 40° deforms the trunk by decimetres (a real-time model learnt while the subject stood, then applied to a
    bow, turned a 50° back angle into −17°; tuning lab 401, rotation take).
    """

    mean: np.ndarray
    slope: np.ndarray
    lean_range: tuple[float, float] = (0.0, math.pi)

    def lean(self, theta: np.ndarray) -> np.ndarray:
        """θ held inside ``lean_range`` (radians)."""
        return np.clip(theta, *self.lean_range)

    def trust(self, theta: np.ndarray) -> np.ndarray:
        """The model's share at lean θ (radians), as a factor of the weight: 1 inside ``lean_range``, falling to 0 over
        LEAN_FADE beyond it (``_apply_one_compiled`` writes the same out in loops)."""
        return np.maximum(0.0, 1.0 - np.abs(theta - self.lean(theta)) / LEAN_FADE)

    def shape(self, theta: np.ndarray) -> np.ndarray:
        """(N,) radians → (N, 8, 3) template shapes."""
        return self.mean[None] + self.lean(np.asarray(theta))[:, None, None] * self.slope[None]

    def apply_one(self, pose: np.ndarray, weight: float = 1.0) -> np.ndarray:
        """``apply_trunk_model`` for one (25, 3) pose without the batch machinery (the real-time path, same result).
        With numba, one compiled call (``_apply_one_compiled``, the same steps; equal to float rounding)."""
        if HAVE_NUMBA:
            out = np.array(pose, dtype=np.float64)
            lo, hi = self.lean_range
            return out if _apply_one_compiled(self.mean, self.slope, float(lo), float(hi), LEAN_FADE, out, float(weight), TRUNK, MIN_JOINTS) else pose
        return self.apply_one_numpy(pose, weight)

    def apply_one_numpy(self, pose: np.ndarray, weight: float = 1.0) -> np.ndarray:
        """``apply_one`` with numpy (without numba, and the reference the compiled version is tested against)."""
        x = pose[TRUNK]
        ok = np.isfinite(x).all(axis=1)
        if ok.sum() < MIN_JOINTS:
            return pose
        w = ok / ok.sum()
        x0 = np.where(ok[:, None], x, 0.0)
        r, _ = _kabsch_one(self.mean, x0, w)
        up = self.mean[2] - self.mean[0]
        raw = float(np.arccos(np.clip((r @ up)[2] / np.linalg.norm(up), -1.0, 1.0)))
        theta = float(self.lean(raw))
        weight = weight * float(self.trust(raw))
        shape = self.mean + theta * self.slope
        r, t = _kabsch_one(shape, x0, w)
        fitted = shape @ r.T + t
        out = pose.copy()
        out[TRUNK] = np.where(ok[:, None], (1.0 - weight) * x0 + weight * fitted, fitted)
        return out


def _kabsch_one(source: np.ndarray, target: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``kabsch`` for one pose: source, target (M, 3), weights (M,) summing to 1 → R (3, 3), t (3,)."""
    cs, cx = w @ source, w @ target
    h = (source - cs).T @ ((target - cx) * w[:, None])
    u, _, vt = np.linalg.svd(h)
    r = vt.T @ u.T
    # det(V Uᵀ) is ±1; its sign from the 3×3 cofactor expansion (np.linalg.det costs as much as the SVD here)
    (a, b, c), (e, f, g), (k, m, n) = r.tolist()
    if a * (f * n - g * m) - b * (e * n - g * k) + c * (e * m - f * k) < 0.0:
        r = (vt.T * np.array([1.0, 1.0, -1.0])) @ u.T                                 # R = V diag(1, 1, −1) Uᵀ
    return r, cx - r @ cs


def _rotation_horn(h, r):
    """The proper rotation R maximising tr(R H) — Kabsch's V diag(1, 1, det) Uᵀ for H = U S Vᵀ — by Horn's unit
    quaternion (J. Opt. Soc. Am. A 4, 1987): the eigenvector of the largest eigenvalue of the symmetric 4 × 4 matrix
    built from H, found by cyclic Jacobi rotations.  Hand-written because LAPACK's SVD, called once per real-time
    step, costs tens of microseconds of cold code in the app's loop; equal to it to rounding (tested).  Fills r (3, 3)."""
    sxx, sxy, sxz, syx, syy, syz, szx, szy, szz = h[0, 0], h[0, 1], h[0, 2], h[1, 0], h[1, 1], h[1, 2], h[2, 0], h[2, 1], h[2, 2]
    n = np.array([[sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
                  [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
                  [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
                  [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz]])
    v = np.eye(4)
    for _ in range(30):                                   # cyclic Jacobi sweeps (converges in ~5)
        off = 0.0
        for p in range(3):
            for q in range(p + 1, 4):
                off += n[p, q] * n[p, q]
        if off < 1e-300:
            break
        for p in range(3):
            for q in range(p + 1, 4):
                if n[p, q] == 0.0:
                    continue
                theta = (n[q, q] - n[p, p]) / (2.0 * n[p, q])
                tt = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(tt * tt + 1.0)
                sn = tt * c
                for k in range(4):                        # N ← Jᵀ N J, V ← V J
                    nkp, nkq = n[k, p], n[k, q]
                    n[k, p], n[k, q] = c * nkp - sn * nkq, sn * nkp + c * nkq
                for k in range(4):
                    npk, nqk = n[p, k], n[q, k]
                    n[p, k], n[q, k] = c * npk - sn * nqk, sn * npk + c * nqk
                for k in range(4):
                    vkp, vkq = v[k, p], v[k, q]
                    v[k, p], v[k, q] = c * vkp - sn * vkq, sn * vkp + c * vkq
    best = 0
    for k in range(1, 4):
        if n[k, k] > n[best, best]:
            best = k
    q0, qx, qy, qz = v[0, best], v[1, best], v[2, best], v[3, best]
    norm = math.sqrt(q0 * q0 + qx * qx + qy * qy + qz * qz)
    q0, qx, qy, qz = q0 / norm, qx / norm, qy / norm, qz / norm
    r[0, 0], r[0, 1], r[0, 2] = 1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - q0 * qz), 2.0 * (qx * qz + q0 * qy)
    r[1, 0], r[1, 1], r[1, 2] = 2.0 * (qx * qy + q0 * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - q0 * qx)
    r[2, 0], r[2, 1], r[2, 2] = 2.0 * (qx * qz - q0 * qy), 2.0 * (qy * qz + q0 * qx), 1.0 - 2.0 * (qx * qx + qy * qy)


def _kabsch_one_loops(source, target, w, r, t):
    """``_kabsch_one`` written as loops for numba (sums in loop order, the rotation by ``_rotation_horn``): fills r (3, 3), t (3,)."""
    m = source.shape[0]
    cs, cx = np.zeros(3), np.zeros(3)
    for i in range(m):
        for c in range(3):
            cs[c] += w[i] * source[i, c]
            cx[c] += w[i] * target[i, c]
    h = np.zeros((3, 3))
    for i in range(m):
        for a in range(3):
            for b in range(3):
                h[a, b] += (source[i, a] - cs[a]) * ((target[i, b] - cx[b]) * w[i])
    _rotation_horn(h, r)
    for a in range(3):
        t[a] = cx[a] - (r[a, 0] * cs[0] + r[a, 1] * cs[1] + r[a, 2] * cs[2])


def _apply_one_compiled(mean, slope, lean_lo, lean_hi, lean_fade, pose, weight, trunk, min_joints):
    """``TrunkModel.apply_one`` on ``pose`` (25, 3) in place, as loops for numba (the lean held in [lean_lo, lean_hi]);
    False (pose untouched) when fewer than ``min_joints`` trunk joints are finite."""
    m = trunk.shape[0]
    ok = np.zeros(m, dtype=np.bool_)
    count = 0
    for i in range(m):
        j = trunk[i]
        ok[i] = math.isfinite(pose[j, 0]) and math.isfinite(pose[j, 1]) and math.isfinite(pose[j, 2])
        count += ok[i]
    if count < min_joints:
        return False
    w, x0 = np.zeros(m), np.zeros((m, 3))
    for i in range(m):
        w[i] = ok[i] / count
        if ok[i]:
            x0[i] = pose[trunk[i]]
    r, t = np.zeros((3, 3)), np.zeros(3)
    _kabsch_one_loops(mean, x0, w, r, t)
    up = mean[2] - mean[0]
    norm = math.sqrt(up[0] * up[0] + up[1] * up[1] + up[2] * up[2])
    cos = (r[2, 0] * up[0] + r[2, 1] * up[1] + r[2, 2] * up[2]) / norm
    raw = math.acos(min(max(cos, -1.0), 1.0))
    theta = min(max(raw, lean_lo), lean_hi)
    weight = weight * max(0.0, 1.0 - abs(raw - theta) / lean_fade)
    shape = mean + theta * slope
    _kabsch_one_loops(shape, x0, w, r, t)
    for i in range(m):
        j = trunk[i]
        for c in range(3):
            fitted = r[c, 0] * shape[i, 0] + r[c, 1] * shape[i, 1] + r[c, 2] * shape[i, 2] + t[c]
            pose[j, c] = (1.0 - weight) * x0[i, c] + weight * fitted if ok[i] else fitted
    return True


if HAVE_NUMBA:
    _rotation_horn = numba.njit(cache=True, error_model="numpy")(_rotation_horn)
    _kabsch_one_loops = numba.njit(cache=True, error_model="numpy")(_kabsch_one_loops)
    _apply_one_compiled = numba.njit(cache=True, error_model="numpy")(_apply_one_compiled)


def warm_up() -> None:
    """Load (or compile) the real-time apply once with the real call's types (before the first step)."""
    if HAVE_NUMBA:
        template = np.eye(len(TRUNK), 3)
        _apply_one_compiled(template, np.zeros_like(template), 0.0, math.pi, LEAN_FADE, np.zeros((25, 3)), 1.0, TRUNK, MIN_JOINTS)


def fit_trunk_model(positions: np.ndarray, sigma: np.ndarray | None = None, previous: TrunkModel | None = None) -> TrunkModel | None:
    """Rigid template by generalised Procrustes, then its lean-dependent part by least squares: (T, 25, 3) → TrunkModel.

    previous : an earlier fit to start from (one Procrustes iteration instead of ITERATIONS)
    """
    return run_stages(fit_trunk_model_stages(positions, sigma, previous))


def fit_trunk_model_stages(positions: np.ndarray, sigma: np.ndarray | None = None, previous: TrunkModel | None = None,
                           chunk: int | None = None) -> Generator:
    """``fit_trunk_model`` as a generator that yields between stages (Kabsch over ``chunk`` poses, one joint's least
    squares, ...) and returns the TrunkModel or None; with ``chunk = None`` each Kabsch takes every pose at once.
    The result does not depend on ``chunk`` (bit for bit): the real-time refit runs one stage per step."""
    template = yield from _template_stages(positions, sigma, None if previous is None else previous.mean,
                                           1 if previous is not None else ITERATIONS, chunk)
    if template is None:
        return None
    trunk = np.asarray(positions, dtype=np.float64)[:, TRUNK]
    w = _weights(trunk, None if sigma is None else np.asarray(sigma)[:, TRUNK])
    good = ((w > 0).sum(axis=1) >= MIN_JOINTS) & (w[:, :2] > 0).all(axis=1)
    trunk, w = trunk[good], w[good]
    r, t = yield from _kabsch_stages(template, trunk, w, chunk)
    theta = _inclination(r, template)
    local = np.einsum("nji,nmj->nmi", r, trunk - t[:, None])             # Rᵀ (x − t), (N, 8, 3)
    if np.ptp(theta) < np.radians(5.0):
        # (a rigid template is not held to its leans: on the tuning squats that worsened the back angle 2.3 → 2.7°)
        return TrunkModel(template, np.zeros_like(template))
    mean, slope = np.zeros_like(template), np.zeros_like(template)
    for m in range(len(TRUNK)):
        if m % LSTSQ_PER_STAGE == 0:
            yield
        ok = w[:, m] > 0
        a = np.column_stack([np.ones(ok.sum()), theta[ok]]) * np.sqrt(w[ok, m])[:, None]
        beta = np.linalg.lstsq(a, local[ok, m] * np.sqrt(w[ok, m])[:, None], rcond=None)[0]
        mean[m], slope[m] = beta
    return TrunkModel(mean, slope, (float(theta.min()), float(theta.max())))


def apply_trunk_model(positions: np.ndarray, template: np.ndarray, weight: float = 1.0,
                      sigma: np.ndarray | None = None) -> np.ndarray:
    """Fused poses (..., 25, 3) world m → the same with the trunk joints moved toward the rigid fit of ``template``.

    p_j ← (1 − weight) p_j + weight (R s_j + t) for the eight trunk joints (missing ones are filled by the fit);
    poses with fewer than MIN_JOINTS trunk joints are returned unchanged.
    """
    p = np.asarray(positions, dtype=np.float64)
    flat = p.reshape(-1, p.shape[-2], 3).copy()
    trunk = flat[:, TRUNK]
    sig = None if sigma is None else np.asarray(sigma, dtype=np.float64).reshape(-1, p.shape[-2])[:, TRUNK]
    w = _weights(trunk, sig)
    ok = (w > 0).sum(axis=1) >= MIN_JOINTS
    if ok.any():
        if isinstance(template, TrunkModel):
            # rigid fit of the upright shape gives the lean; the shape at that lean is then fitted again
            r, _ = kabsch(template.mean, trunk[ok], w[ok])
            raw = _inclination(r, template.mean)
            shapes = template.shape(raw)
            share = weight * template.trust(raw)[:, None, None]
            r, t = kabsch_shapes(shapes, trunk[ok], w[ok])
        else:
            shapes = np.broadcast_to(template, (int(ok.sum()),) + template.shape)
            share = weight
            r, t = kabsch(template, trunk[ok], w[ok])
        fitted = np.einsum("nij,nmj->nmi", r, shapes) + t[:, None]
        old = trunk[ok]
        blended = np.where(np.isfinite(old), (1.0 - share) * np.nan_to_num(old) + share * fitted, fitted)
        rows = np.flatnonzero(ok)
        flat[rows[:, None], TRUNK[None, :]] = blended
    return flat.reshape(p.shape)


class OnlineTrunk:
    """The trunk model in real time: learnt from the recent fused poses, refitted now and then, applied to each pose.

    window_s : poses kept for the fit, s;  every_s : refit period, s;  sample_s : one pose kept per this period, s
    min_poses : poses needed before the first fit (until then poses pass unchanged; 10 = 1 s: until the first fit
        the back angle is as fused, ~8° off on the tuning takes, so an early fit refitted every ``every_s`` beats a
        late one — the tuning takes' real-time back error summed 41.0° with 30 poses, 34.5° with 10, 33.9° with 5)
    chunk : poses per Kabsch stage of the refit (None: the whole refit inside one ``apply``)

    A refit (~2–3 ms over a 30 s window) would cost one display frame all of it, so it runs in stages, one per
    ``apply`` (``fit_trunk_model_stages``: a batched Kabsch over ``chunk`` poses, one joint's least squares, ...),
    on a snapshot of the poses taken when it is due; the new model replaces the old one when its last stage is done
    (about twenty steps, well under ``every_s``).  Staged on the loop thread rather than on a worker: the fit is
    numpy on small arrays, which holds the GIL nearly throughout, so a thread would take the same CPU from the loop
    in unpredictable slices; staged, each step's share is bounded and the result is deterministic.
    """

    def __init__(self, window_s: float = 30.0, every_s: float = 2.0, sample_s: float = 0.1, min_poses: int = 10,
                 chunk: int | None = REFIT_CHUNK):
        self.window_s, self.every_s, self.sample_s, self.min_poses, self.chunk = window_s, every_s, sample_s, min_poses, chunk
        self.model: TrunkModel | None = None
        self._times: list[float] = []
        self._poses: list[np.ndarray] = []
        self._last_fit = -np.inf
        self._refit: Generator | None = None

    def apply(self, t: float, pose: np.ndarray, weight: float = 1.0) -> np.ndarray:
        """(25, 3) world m fused pose at time t (s) → the same with the trunk model applied (once one is learnt)."""
        # (the trunk's finite joints counted in plain Python: 24 values, cheaper than four numpy calls every step)
        finite = sum(1 for x, y, z in pose[TRUNK].tolist() if math.isfinite(x) and math.isfinite(y) and math.isfinite(z))
        if finite >= MIN_JOINTS and (not self._times or t - self._times[-1] >= self.sample_s):
            self._times.append(t)
            self._poses.append(pose.copy())
            while self._times and t - self._times[0] > self.window_s:
                self._times.pop(0)
                self._poses.pop(0)
        if self._refit is None and len(self._poses) >= self.min_poses and t - self._last_fit >= self.every_s:
            # (the first fit, over ``min_poses`` poses, runs whole: until then the trunk passes unmodelled)
            self._refit = fit_trunk_model_stages(np.array(self._poses), previous=self.model,
                                                 chunk=self.chunk if self.model is not None else None)
            self._last_fit = t
        if self._refit is not None:
            self._advance()
        if self.model is None:
            return pose
        return self.model.apply_one(pose, weight)

    def _advance(self) -> None:
        """Run the refit's next stage; swap the new model in when the refit is complete."""
        try:
            next(self._refit)
            if self.chunk is not None and self.model is not None:
                return
            fitted = run_stages(self._refit)
        except StopIteration as done:
            fitted = done.value
        self.model = fitted if fitted is not None else self.model
        self._refit = None
