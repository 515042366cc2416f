"""Cable-robot frame in the world from the effector's retro-reflective markers (thesis §2.2.3).

Repeated at every robot start-up (its frame is where the effector started).
Every IR frame of every camera is searched for marker blobs; the blobs become
rays through the calibrated cameras, rays of different cameras that meet give
3-D candidates, and the candidates are matched to the marker drawing (the
effector-frame marker positions carried by the effector pose the robot
reports) by rigid registration (``calibration.markerset``).  So the markers are
told apart by the 3-D layout, not by their order in an image: any
non-symmetric layout works.  ``T_world_robot`` is the Kabsch fit robot → world
of the matched markers; its 95 % error bounds come from Monte Carlo over the
blob noise (estimated from the reprojection residuals) and over the cameras'
stored pose covariances, with a lens error drawn with each pose when the
extrinsics step stored how the pose answers it (the markers' rays go through
the lens that found the balls, so the two errors cancel in part).  World metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calibration.camera import CameraCalibration
from calibration.frames import transform_points
from calibration.backproject import undistort_normalized
from calibration.markers import MarkerBlob, background_mask, detect_in_frames, nearest_point
from calibration.markerset import LayoutMatch, match_candidates, triangulate_candidates
from calibration.rigid import RigidFit, fit_rigid
from calibration.uncertainty import LENS_RESPONSE, RAY_COVARIANCE, error_bounds, perturb, pose_covariance, sample_pose
from tracking.errors import CalibrationError

#: Monte Carlo draws for the error bounds.
SAMPLES = 300
#: Lower bound of the blob-centre noise used for the error bounds, pixels.
MIN_PIXEL_SIGMA = 0.05


@dataclass(frozen=True)
class RobotView:
    """What one camera captured: marker-free IR frames (may be empty), IR frames with markers, optionally a depth image."""

    camera: str
    background_ir: tuple[np.ndarray, ...]
    ir: tuple[np.ndarray, ...]
    depth: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class RobotResult:
    """T_world_robot and how it was found.

    fit : RigidFit robot → world over the matched markers (pose (4, 4), residuals m)
    markers_world : (M, 3) world positions of the drawing's markers, metres (NaN for a marker not found)
    used : camera → list of (marker label, (u, v)) blobs that went into the fit
    ignored : camera → number of its blobs that matched no marker (glints, lamps, other cameras' emitters)
    pixel_sigma : blob-centre noise from the reprojection residuals (each camera's mean shift taken out), pixels
    bound_m, bound_deg : 95 % error bounds of T_world_robot (position of its origin, rotation)
    """

    fit: RigidFit
    markers_world: np.ndarray
    used: dict[str, list[tuple[str, tuple[float, float]]]]
    ignored: dict[str, int]
    pixel_sigma: float
    bound_m: float
    bound_deg: float
    missing: tuple[str, ...] = ()
    emitters: tuple[str, ...] = ()
    runner_up_rms: float = float("inf")
    reprojection_px: dict[str, float] = field(default_factory=dict)

    @property
    def T_world_robot(self) -> np.ndarray:
        return self.fit.pose

    @property
    def cameras_used(self) -> tuple[str, ...]:
        return tuple(n for n, u in self.used.items() if u)


def _reprojection(cameras: dict[str, CameraCalibration], world: np.ndarray, match: LayoutMatch, obs: list[dict[str, int]],
                  blobs: dict[str, list[MarkerBlob]]) -> dict[str, np.ndarray]:
    """Pixel residuals (n, 2) per camera of the fitted marker positions against the blobs used."""
    out: dict[str, list] = {}
    for m, o in zip(match.assignment, obs):
        for name, k in o.items():
            uv = cameras[name].project(world[m][None])[0]
            out.setdefault(name, []).append(uv - np.asarray(blobs[name][k].centre))
    return {n: np.array(r) for n, r in out.items()}


def _blob_sigma(residuals: dict[str, np.ndarray]) -> float:
    """Blob-centre noise (pixels) from the reprojection residuals, each camera's mean residual taken out.

    A camera's own pose error shifts all of its blobs together (the markers sit within a few centimetres of each
    other, metres away), and the pose covariances already carry it into the bounds; counted again as blob noise it
    would be drawn afresh for every blob.  dof: 2 per blob − 2 per camera with two blobs or more − 6 for the fit;
    a camera with one blob says nothing about the noise.
    """
    spread, dof = 0.0, -6
    for r in residuals.values():
        if len(r) < 2:
            continue
        spread += float(((r - r.mean(axis=0)) ** 2).sum())
        dof += 2 * len(r) - 2
    return max(MIN_PIXEL_SIGMA, float(np.sqrt(spread / dof))) if dof > 0 else MIN_PIXEL_SIGMA


def calibrate_robot(cameras: list[CameraCalibration], views: list[RobotView], markers_robot: np.ndarray, threshold: int,
                    open_kernel: int, dilate: int, marker_radius: float, size_ratio: tuple[float, float], max_gap: float,
                    tolerance: float, rng: np.random.Generator | None = None) -> RobotResult:
    """Find the drawing's markers in 3-D from every camera's IR frames, then fit robot → world.

    markers_robot : (M ≥ 3, 3) marker positions in the robot frame, metres, in the drawing's order (any layout)
    max_gap : two rays farther apart than this do not meet, metres
    tolerance : a matched marker may sit this far from the fitted drawing, metres
    rng : draws the Monte Carlo samples of the error bounds (default seed 0)
    Raises CalibrationError when fewer than three markers are seen by two or more cameras.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    by_name = {c.name: c for c in cameras}
    blobs: dict[str, list[MarkerBlob]] = {}
    for view in views:
        cam = by_name.get(view.camera)
        if cam is None:
            raise CalibrationError(f"robot: camera {view.camera!r} of the capture is not in the calibration (run `rehabvr calibrate extrinsics` first)")
        if not view.ir:
            raise CalibrationError(f"robot: camera {cam.name!r} has no IR frame with the markers ('ir') in the capture")
        mask = background_mask(list(view.background_ir), threshold, open_kernel, dilate) if view.background_ir else None
        blobs[cam.name] = detect_in_frames(cam, list(view.ir), mask, threshold, marker_radius, size_ratio, view.depth)
    seen = {n: len(b) for n, b in blobs.items()}
    if sum(1 for v in seen.values() if v) < 2:
        raise CalibrationError("robot: fewer than two cameras see any marker-like blob (" +
                               ", ".join(f"{n}: {k}" for n, k in seen.items()) + ")")
    cand = triangulate_candidates(cameras, blobs, max_gap)
    m = np.asarray(markers_robot, dtype=np.float64)
    try:
        match, chosen = match_candidates(m, cand, tolerance, "robot markers")
    except CalibrationError as exc:
        detail = ", ".join(f"{n} {k} blob(s)" for n, k in seen.items())
        raise CalibrationError(f"{exc} [{detail}; {len(cand.candidates)} point(s) seen by two or more cameras, "
                               f"{len(cand.alternatives)} other(s) sharing their blobs]") from None
    world = np.full((len(m), 3), np.nan)
    obs = []
    for mi, ci in match.assignment.items():
        world[mi] = chosen[ci].point
        obs.append(chosen[ci].observations)
    used: dict[str, list] = {n: [] for n in blobs}
    for mi, o in zip(match.assignment, obs):
        for name, k in o.items():
            used[name].append((f"M{mi + 1}", blobs[name][k].centre))
    ignored = {n: len(blobs[n]) - len(used[n]) for n in blobs}
    residuals = _reprojection(by_name, transform_points(match.fit.pose, m), match, obs, blobs)
    sigma = _blob_sigma(residuals)
    idx = list(match.assignment)
    # Normalised image coordinates of every ray used, once: a pixel of noise is 1/f of them (distortion's slope ignored).
    normalised = [{n: undistort_normalized(by_name[n], blobs[n][k].centre)[0] for n, k in o.items()} for o in obs]
    focal = {n: float(np.sqrt(by_name[n].matrix[0, 0] * by_name[n].matrix[1, 1])) for n in blobs}
    # The markers' rays go through the same lenses that found the balls, and a pose partly makes up for its lens error:
    # with the extrinsics step's split (the pose's response J to its own lens error, the rest ε), every draw takes a
    # lens error d, casts the rays through that lens and moves the pose by J d + ε; without it, the whole covariance.
    split = {n: (pose_covariance(by_name[n], RAY_COVARIANCE), pose_covariance(by_name[n], LENS_RESPONSE)) for n in blobs}
    lens_std = {n: np.asarray(by_name[n].extra.get("intrinsics_std", [0.0] * 4), dtype=np.float64).reshape(-1)[:4] for n in blobs}
    k_of = {n: by_name[n].matrix for n in blobs}
    samples = []
    for _ in range(SAMPLES):
        poses, lens = {}, {}
        for n in blobs:
            rest, response = split[n]
            if rest is None or response is None:
                poses[n], lens[n] = sample_pose(by_name[n].T_world_camera, pose_covariance(by_name[n]), rng), np.zeros(4)
                continue
            lens[n] = rng.normal(size=4) * lens_std[n]
            poses[n] = perturb(by_name[n].T_world_camera, response @ lens[n] + rng.multivariate_normal(np.zeros(6), rest))
        pts = []
        for o in normalised:
            names = list(o)
            xy = np.array([o[n] for n in names]) + rng.normal(scale=sigma, size=(len(names), 2)) / np.array([[focal[n]] for n in names])
            # the same pixel through a lens off by d: x' = (fx x − δcx) / (fx + δfx), likewise y
            xy = np.array([[(k_of[n][0, 0] * x - lens[n][2]) / (k_of[n][0, 0] + lens[n][0]),
                            (k_of[n][1, 1] * y - lens[n][3]) / (k_of[n][1, 1] + lens[n][1])] for n, (x, y) in zip(names, xy)])
            d = np.array([poses[n][:3, :3] @ [x, y, 1.0] for n, (x, y) in zip(names, xy)])
            pts.append(nearest_point(np.array([poses[n][:3, 3] for n in names]), d / np.linalg.norm(d, axis=1, keepdims=True)))
        try:
            samples.append(fit_rigid(m[idx], np.array(pts), what="robot T_world_robot").pose)
        except CalibrationError:
            continue
    bound_m, bound_deg = error_bounds(match.fit.pose, samples)
    return RobotResult(match.fit, world, used, ignored, sigma, bound_m, bound_deg, tuple(f"M{i + 1}" for i in match.missing),
                       cand.emitters, match.runner_up_rms, {n: float(np.sqrt(np.mean(r**2))) for n, r in residuals.items()})


def markers_in_robot_frame(markers_effector: np.ndarray, t_robot_effector: np.ndarray) -> np.ndarray:
    """(M, 3) marker positions in the robot frame from their effector-frame design positions and the effector pose."""
    return transform_points(np.asarray(t_robot_effector, dtype=np.float64), np.asarray(markers_effector, dtype=np.float64))
