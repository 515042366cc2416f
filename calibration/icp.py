"""Iterative Closest Point, point-to-point and point-to-plane (thesis §1.2.3 algorithm 1, §2.2.2 "Alignement fin").

Written on scipy's ``cKDTree`` rather than Open3D: the clouds here are a few
thousand voxel-averaged points, scipy is already a dependency, and Open3D
would add a ~400 MB wheel (with its own GUI stack) for one function.  Clouds
are (N, 3) metres in one common frame (the world, through the coarse poses);
the result is the correction ``T_target_source`` that moves the source cloud
onto the target.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from calibration.frames import make_pose, rodrigues_to_matrix, transform_points
from calibration.rigid import fit_rigid
from tracking.errors import CalibrationError

#: Neighbours used to estimate a normal.
NORMAL_NEIGHBOURS = 12
#: Stop when an iteration moves the pose less than this (metres / radians).
CONVERGED_STEP = 1e-6


@dataclass(frozen=True, eq=False)
class ICPResult:
    """pose : (4, 4) T_target_source; fitness : share of source points paired within the final distance;
    inlier_rmse : metres, over those pairs; iterations run; converged : bool."""

    pose: np.ndarray
    fitness: float
    inlier_rmse: float
    iterations: int
    converged: bool


def voxel_down(points: np.ndarray, voxel: float) -> np.ndarray:
    """(N, 3) points → (M, 3) centroids of the occupied cubes of side ``voxel`` (metres); NaNs dropped."""
    pts = np.asarray(points, dtype=np.float64)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0 or voxel <= 0:
        return pts
    keys = np.floor(pts / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse.ravel(), pts)
    return sums / counts[:, None]


def estimate_normals(points: np.ndarray, k: int = NORMAL_NEIGHBOURS) -> np.ndarray:
    """(N, 3) unit normals from the smallest principal axis of each point's k nearest neighbours (sign arbitrary)."""
    pts = np.asarray(points, dtype=np.float64)
    k = min(k, len(pts))
    _, idx = cKDTree(pts).query(pts, k=k)
    nb = pts[idx] - pts[idx].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vecs = np.linalg.eigh(cov)
    return vecs[:, :, 0]


def _point_to_plane_step(src: np.ndarray, dst: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Linearised point-to-plane update: min Σ ((R p + t − q)·n)² with R ≈ I + [ω]×  → (4, 4) increment."""
    # ((p × n)·ω + n·t) = (q − p)·n   (Low 2004, linear least squares)
    a = np.hstack([np.cross(src, normals), normals])
    b = ((dst - src) * normals).sum(axis=1)
    x, *_ = np.linalg.lstsq(a, b, rcond=None)
    return make_pose(rodrigues_to_matrix(x[:3]), x[3:])


def orient_normals(points: np.ndarray, normals: np.ndarray, viewpoint: np.ndarray) -> np.ndarray:
    """Flip (N, 3) normals to face ``viewpoint`` (3,) — the camera that saw the points."""
    flip = ((np.asarray(viewpoint) - points) * normals).sum(axis=1) < 0
    return np.where(flip[:, None], -normals, normals)


def icp(source: np.ndarray, target: np.ndarray, init: np.ndarray | None = None, max_distance: float = 0.03, iterations: int = 40,
        method: str = "point_to_plane", target_normals: np.ndarray | None = None, source_normals: np.ndarray | None = None,
        max_normal_angle_deg: float = 35.0, final_distance: float | None = None, what: str = "ICP") -> ICPResult:
    """Align ``source`` (N, 3) to ``target`` (M, 3), both metres in one frame, starting from ``init`` (4, 4).

    Pairs farther than the correspondence distance are ignored; it shrinks geometrically from
    ``max_distance`` to ``final_distance`` (default max_distance / 3) over the first half of the iterations.
    With oriented ``source_normals`` and ``target_normals`` (facing the cameras that saw them), pairs whose
    normals differ by more than ``max_normal_angle_deg`` are ignored too: a surface seen by only one camera
    then does not pull on a neighbouring surface seen by the other.  Raises CalibrationError naming
    ``what`` when the clouds do not overlap enough to pair 30 points.
    """
    if method not in ("point_to_plane", "point_to_point"):
        raise CalibrationError(f"{what}: unknown ICP method {method!r} (point_to_plane or point_to_point)")
    src = np.asarray(source, dtype=np.float64)
    dst = np.asarray(target, dtype=np.float64)
    if len(src) < 30 or len(dst) < 30:
        raise CalibrationError(f"{what}: clouds too small ({len(src)} and {len(dst)} points) — is the object in the shared volume?")
    tree = cKDTree(dst)
    normals = estimate_normals(dst) if method == "point_to_plane" and target_normals is None else target_normals
    pose = np.eye(4) if init is None else np.asarray(init, dtype=np.float64).copy()
    final = max_distance / 3.0 if final_distance is None else final_distance
    cos_max = np.cos(np.radians(max_normal_angle_deg))
    use_normals = source_normals is not None and normals is not None
    converged, it = False, 0
    for it in range(1, iterations + 1):
        frac = min(1.0, (it - 1) / max(1.0, iterations / 2 - 1))
        radius = max_distance * (final / max_distance) ** frac
        moved = transform_points(pose, src)
        dist, idx = tree.query(moved, distance_upper_bound=radius)
        ok = np.isfinite(dist)
        if use_normals:
            ok[ok] &= ((source_normals[ok] @ pose[:3, :3].T) * normals[idx[ok]]).sum(axis=1) > cos_max
        if ok.sum() < 30:
            raise CalibrationError(f"{what}: only {int(ok.sum())} points pair within {max_distance * 1000:.0f} mm — the coarse poses are too far off")
        if method == "point_to_plane":
            step = _point_to_plane_step(moved[ok], dst[idx[ok]], normals[idx[ok]])
        else:
            step = fit_rigid(moved[ok], dst[idx[ok]], what=what).pose
        pose = step @ pose
        if frac >= 1.0 and np.linalg.norm(step[:3, 3]) < CONVERGED_STEP and np.linalg.norm(step[:3, :3] - np.eye(3)) < CONVERGED_STEP:
            converged = True
            break
    dist, idx = tree.query(transform_points(pose, src), distance_upper_bound=final)
    ok = np.isfinite(dist)
    if use_normals:
        ok[ok] &= ((source_normals[ok] @ pose[:3, :3].T) * normals[idx[ok]]).sum(axis=1) > cos_max
    rmse = float(np.sqrt(np.mean(dist[ok] ** 2))) if ok.any() else float("nan")
    return ICPResult(pose, float(ok.mean()), rmse, it, converged)


def joint_point_to_plane(clouds: dict[str, tuple[np.ndarray, np.ndarray]], poses: dict[str, np.ndarray], fixed: str, distance: float,
                         iterations: int = 30, samples: int = 3000, max_normal_angle_deg: float = 35.0,
                         rng: np.random.Generator | None = None) -> dict[str, np.ndarray]:
    """Multi-view point-to-plane registration: every pose at once, ``fixed`` held still (``joint_registration``
    without depth offsets)."""
    return joint_registration(clouds, poses, fixed, distance, iterations, samples, max_normal_angle_deg, rng)[0]


def joint_registration(clouds: dict[str, tuple[np.ndarray, np.ndarray]], poses: dict[str, np.ndarray], fixed: str, distance: float,
                       iterations: int = 30, samples: int = 3000, max_normal_angle_deg: float = 35.0,
                       rng: np.random.Generator | None = None, offset_sigma: dict[str, float] | None = None,
                       residual_sigma: float = 0.003) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Multi-view point-to-plane registration: every pose at once, ``fixed`` held still, and optionally a depth-offset
    correction per free camera.

    clouds : name → (points (N, 3), oriented normals (N, 3)) in that camera's own frame, metres
    poses : name → (4, 4) T_world_camera start poses
    offset_sigma : name → prior σ (m) of a correction δ to that camera's depth offset (its intrinsics bound / 1.96);
        None: no offsets.  A point's range shrinks by δ along its ray û: p ← p − δ û.
    residual_sigma : σ (m) of a point-to-plane residual, to weigh the prior (δ/σ_δ)² against Σ (r/σ_r)²
    returns : (poses, δ per camera, metres; 0 for the fixed camera and without ``offset_sigma``)

    Each iteration pairs every camera's points with every other camera's surface and solves one
    linear system for all small world-frame increments δ_i = (ω_i, t_i), T_i ← exp(δ_i) T_i:
    n·(p − q) + ω_i·(p × n) + t_i·n − ω_j·(q × n) − t_j·n = 0   (Low 2004, extended to many views);
    with offsets, p = R_i (p_i − δ_i û_i) + t_i, so ∂r/∂δ_i = −n·R_i û_i (and +n·R_j û_j for the target's camera).
    Solving jointly avoids the slow creep of one-camera-at-a-time ICP against cameras that are still off.
    An offset moves points almost as a translation along the optical axis does; only the spread of the rays
    (and the other cameras' views of the same surfaces) tells them apart, hence the prior.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    names = list(clouds)
    free = [n for n in names if n != fixed]
    with_offsets = offset_sigma is not None
    width = 7 if with_offsets else 6
    col = {n: width * i for i, n in enumerate(free)}
    size = width * len(free)
    trees = {n: cKDTree(clouds[n][0]) for n in names}
    picks = {n: rng.choice(len(clouds[n][0]), min(samples, len(clouds[n][0])), replace=False) for n in names}
    rays = {n: clouds[n][0] / np.maximum(np.linalg.norm(clouds[n][0], axis=1, keepdims=True), 1e-9) for n in names}
    cos_max = np.cos(np.radians(max_normal_angle_deg))
    poses = {n: np.asarray(p, dtype=np.float64).copy() for n, p in poses.items()}
    offsets = {n: 0.0 for n in names}
    # prior weight (σ_r / σ_δ)² on each free camera's δ, in the unweighted residuals' units
    prior = {n: (residual_sigma / max(offset_sigma.get(n, 1e-6), 1e-6)) ** 2 for n in free} if with_offsets else {}

    def points(n: str, which: np.ndarray | None = None) -> np.ndarray:
        p, u = clouds[n][0], rays[n]
        if which is not None:
            p, u = p[which], u[which]
        return p - offsets[n] * u

    for _ in range(iterations):
        h = np.zeros((size, size))
        g = np.zeros(size)
        for i in names:
            pts, nrm = points(i, picks[i]), clouds[i][1][picks[i]]
            p_w = transform_points(poses[i], pts)
            n_w = nrm @ poses[i][:3, :3].T
            u_w = rays[i][picks[i]] @ poses[i][:3, :3].T
            for j in names:
                if j == i:
                    continue
                inv = np.linalg.inv(poses[j])
                tree_pts = points(j)
                dist, idx = trees[j].query(transform_points(inv, p_w), distance_upper_bound=distance)
                ok = np.isfinite(dist)
                if not ok.any():
                    continue
                q_w = transform_points(poses[j], tree_pts[idx[ok]])
                nq = clouds[j][1][idx[ok]] @ poses[j][:3, :3].T
                uq = rays[j][idx[ok]] @ poses[j][:3, :3].T
                ok2 = (n_w[ok] * nq).sum(axis=1) > cos_max
                p, q, n = p_w[ok][ok2], q_w[ok2], nq[ok2]
                if len(p) == 0:
                    continue
                rows = np.zeros((len(p), size))
                if i in col:
                    rows[:, col[i]:col[i] + 6] = np.hstack([np.cross(p, n), n])
                    if with_offsets:
                        rows[:, col[i] + 6] = -(u_w[ok][ok2] * n).sum(axis=1)
                if j in col:
                    rows[:, col[j]:col[j] + 6] -= np.hstack([np.cross(q, n), n])
                    if with_offsets:
                        rows[:, col[j] + 6] += (uq[ok2] * n).sum(axis=1)
                b = -((p - q) * n).sum(axis=1)
                h += rows.T @ rows
                g += rows.T @ b
        if not g.any():
            break
        for n in prior:
            # the prior's pull toward δ = 0: (√w δ)² added to the cost
            h[col[n] + 6, col[n] + 6] += prior[n]
            g[col[n] + 6] -= prior[n] * offsets[n]
        delta = np.linalg.lstsq(h, g, rcond=None)[0]
        for n in free:
            d = delta[col[n]:col[n] + 6]
            poses[n] = make_pose(rodrigues_to_matrix(d[:3]), d[3:]) @ poses[n]
            if with_offsets:
                offsets[n] += float(delta[col[n] + 6])
        if np.abs(delta).max() < CONVERGED_STEP:
            break
    return poses, offsets


def pair_metrics(source: np.ndarray, target: np.ndarray, distance: float) -> tuple[float, float]:
    """(fitness, inlier RMSE m): share of ``source`` points with a ``target`` point within ``distance``, and their RMS gap."""
    dist, _ = cKDTree(target).query(source, distance_upper_bound=distance)
    ok = np.isfinite(dist)
    return float(ok.mean()), float(np.sqrt(np.mean(dist[ok] ** 2))) if ok.any() else float("nan")
