"""Fine extrinsics: ICP of every camera against a reference camera (thesis §2.2.2 "Alignement fin", eq. 2.1–2.2).

Each camera's depth images of a non-symmetric object at several poses are
back-projected, stripped of the empty-scene background, carried to the world
by the coarse pose and cropped to the central volume all cameras share; the
poses' clouds are accumulated.  ICP then moves each camera's cloud onto the
reference camera's, and the correction is composed with the coarse pose
(``T_world_cam ← ΔT · T_world_cam``), so the reference keeps its world pose
and errors do not chain from camera to camera.  A refinement that makes the
sphere-centre residuals of the coarse step worse is refused: ICP happily
slides symmetric shapes onto each other (the thesis's figure 2.7).
World metres throughout.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from calibration.backproject import depth_to_metres, depth_to_points_image
from calibration.camera import CameraCalibration
from calibration.frames import invert_pose, matrix_to_rodrigues, transform_points
from calibration.icp import ICPResult, estimate_normals, icp, joint_point_to_plane, joint_registration, orient_normals, pair_metrics, voxel_down
from calibration.rigid import pose_difference
from calibration.uncertainty import LENS_RESPONSE, RAY_COVARIANCE, with_covariance
from tracking.errors import CalibrationError

#: Points this close to the floor are dropped from the ICP clouds (the floor is a plane: it slides), metres.
FLOOR_MARGIN = 0.03
#: A depth step larger than this between neighbouring pixels marks an edge (flying pixels), metres.
EDGE_JUMP = 0.02
#: Rounds of "every camera against all the others" ICP (stops earlier once no camera moves).
ROUNDS = 12
#: A round that moves no camera more than this is the last, metres at 2 m (≈ 0.015°).
ROUND_SETTLED = 0.0005
#: ICP iterations of the polishing rounds.
POLISH_ITERATIONS = 8
#: Prior σ of a depth offset when intrinsics gave none, metres.
DEFAULT_OFFSET_SIGMA = 0.005
#: The depth-offset solution is taken for a camera only when it lowers the sphere RMS by more than this, metres.
OFFSET_GAIN = 0.0002
#: Source points per ICP call (random subset; targets keep every point).
SOURCE_POINTS = 6000


@dataclass(frozen=True)
class SharedVolume:
    """World box kept for ICP: |x − cx|, |y − cy| ≤ half_xy and floor_margin < z ≤ z_max, metres."""

    centre_xy: tuple[float, float]
    half_xy: float
    z_max: float
    floor_margin: float = FLOOR_MARGIN

    def crop(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points)
        keep = (np.abs(p[:, 0] - self.centre_xy[0]) <= self.half_xy) & (np.abs(p[:, 1] - self.centre_xy[1]) <= self.half_xy)
        keep &= (p[:, 2] > self.floor_margin) & (p[:, 2] <= self.z_max)
        return p[keep]


def shared_volume(cameras: list[CameraCalibration], half_xy: float, z_max: float) -> SharedVolume:
    """The central volume: centred under the mean of the camera positions."""
    centre = np.mean([c.position for c in cameras], axis=0)
    return SharedVolume((float(centre[0]), float(centre[1])), half_xy, z_max)


def edge_pixels(depth_m: np.ndarray, jump: float = EDGE_JUMP) -> np.ndarray:
    """(H, W) bool: pixels whose depth differs from a 4-neighbour by more than ``jump`` — where flying pixels live."""
    z = np.nan_to_num(depth_m, nan=0.0)
    edge = np.zeros(z.shape, dtype=bool)
    dv, du = np.abs(np.diff(z, axis=0)) > jump, np.abs(np.diff(z, axis=1)) > jump
    edge[1:] |= dv
    edge[:-1] |= dv
    edge[:, 1:] |= du
    edge[:, :-1] |= du
    return edge


def object_cloud(camera: CameraCalibration, depth_images: list[np.ndarray], volume: SharedVolume, voxel: float,
                 background: np.ndarray | None = None, margin: float = 0.05) -> np.ndarray:
    """(M, 3) world cloud of the object over every pose, cropped to ``volume`` and voxel-averaged (coarse pose).

    Depth-edge pixels (flying pixels) and pixels within ``margin`` of the empty-scene background are dropped.
    """
    clouds = []
    zb = depth_to_metres(background) if background is not None else None
    for img in depth_images:
        pts = depth_to_points_image(camera, img)
        keep = np.isfinite(pts).all(axis=2) & ~edge_pixels(depth_to_metres(img))
        if zb is not None:
            keep &= ~(np.isfinite(zb) & (depth_to_metres(img) > zb - margin))
        clouds.append(volume.crop(camera.camera_to_world(pts[keep])))
    return voxel_down(np.vstack(clouds), voxel) if clouds else np.zeros((0, 3))


def static_scene(depth_images: list[np.ndarray]) -> np.ndarray:
    """(H, W) float metres: the farthest valid depth of each pixel over images of an object moved between them (NaN
    where no image has depth) — the scene without the object wherever one pose left the pixel uncovered, so it serves
    as the background when none was captured."""
    stack = np.stack([depth_to_metres(img) for img in depth_images])
    with np.errstate(invalid="ignore"):
        far = np.where(np.isfinite(stack), stack, -np.inf).max(axis=0)
    return np.where(np.isfinite(far), far, np.nan)


@dataclass(frozen=True, eq=False)
class CameraRefinement:
    """ICP outcome for one camera: the fit (None when it was not run), the pose change and the sphere check, metres/degrees;
    ``accepted`` False with the ``reason`` when the camera keeps its coarse pose."""

    name: str
    icp: ICPResult | None
    change_m: float
    change_deg: float
    sphere_rms_before: float
    sphere_rms_after: float
    accepted: bool
    reason: str = ""
    #: Correction added to the camera's depth offset (m; 0 when the offset term was not kept) and why it was or was not.
    offset_change_m: float = 0.0
    offset_note: str = ""


@dataclass(frozen=True, eq=False)
class Refinement:
    """The refined cameras (refused ones keep their coarse pose) and a per-camera report."""

    cameras: tuple[CameraCalibration, ...]
    reference: str
    reports: dict[str, CameraRefinement] = field(default_factory=dict)


def _sphere_rms(pose: np.ndarray, centres: np.ndarray | None, world: np.ndarray | None, offset_change: float = 0.0) -> float:
    """RMS distance (m) of a camera's ball centres through ``pose`` to the world positions, over the positions it saw
    (NaN rows: a position dropped for that camera); NaN without sphere data.  ``offset_change`` δ (m) is a correction
    of the camera's depth offset: every range it measured shrinks by δ, so the ball's centre moves by −δ along its ray."""
    if centres is None or world is None:
        return float("nan")
    if offset_change:
        centres = centres - offset_change * centres / np.maximum(np.linalg.norm(centres, axis=1, keepdims=True), 1e-9)
    d = np.sum((transform_points(pose, np.nan_to_num(centres)) - world) ** 2, axis=1)[np.isfinite(centres).all(axis=1)]
    return float(np.sqrt(np.mean(d))) if len(d) else float("nan")


def refine_extrinsics(cameras: list[CameraCalibration], clouds: dict[str, np.ndarray], reference: str, max_distance: float,
                      iterations: int, method: str, sphere_centres: dict[str, np.ndarray] | None = None,
                      world_positions: np.ndarray | None = None, max_worsening: float = 0.003,
                      rng: np.random.Generator | None = None, max_rmse: float | None = None, min_points: int = 30,
                      offset_sigma: dict[str, float] | None = None) -> Refinement:
    """ICP every camera's world cloud onto the reference's.

    A camera is refused — it keeps its coarse pose, with the reason in its report — when it sees fewer than
    ``min_points`` of the object in the shared volume, when its ICP inlier RMSE stays above ``max_rmse`` (metres;
    None: no limit), or when the refinement would worsen its sphere residuals (below).

    clouds : name → (M, 3) world cloud through the coarse pose, metres
    sphere_centres : name → (N, 3) camera-frame centres of the coarse step; world_positions (N, 3) world
    max_worsening : a refinement raising the camera's sphere RMS by more than this (metres) is refused
    rng : draws the source subsets (seeded; default seed 0)
    offset_sigma : name → prior σ (m) of each camera's depth offset (from intrinsics); with it and the joint
        point-to-plane polish, a second solve also corrects every non-reference camera's depth offset, and a camera
        takes that solution only where its sphere residuals — data ICP never saw — come out lower than with the
        poses-only solve (an uncorrected offset biases the coarse pose along the camera's rays; a free offset that
        only trades with the pose along the optical axis does not lower them and is not kept).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    names = [c.name for c in cameras]
    if reference not in names:
        raise CalibrationError(f"refine: reference camera {reference!r} is not calibrated (known: {', '.join(names)})")
    if len(clouds.get(reference, ())) < min_points:
        raise CalibrationError(f"refine: the reference camera {reference!r} sees too little of the object in the shared volume")
    # Cameras that see too little of the object are left out of the ICP and refused.
    unseen = {c.name: len(clouds.get(c.name, ())) for c in cameras if len(clouds.get(c.name, ())) < min_points}
    if len(cameras) - len(unseen) < 2:
        few = ", ".join(f"{k} ({v} points)" for k, v in unseen.items())
        raise CalibrationError(f"refine: no camera but the reference sees enough of the object in the shared volume: {few}")
    every = cameras
    cameras = [c for c in cameras if c.name not in unseen]
    names = [c.name for c in cameras]
    coarse = {c.name: c.T_world_camera for c in every}
    current = dict(coarse)
    local = {}
    for c in cameras:
        cloud = clouds[c.name]
        normals = orient_normals(cloud, estimate_normals(cloud), c.position)
        # Keep each cloud in its own camera frame so a pose change moves its points and normals.
        t_cw = invert_pose(coarse[c.name])
        local[c.name] = (transform_points(t_cw, cloud), normals @ t_cw[:3, :3].T)
    fits: dict[str, ICPResult] = {}
    offset_kept: dict[str, tuple[float, str]] = {}
    # Every non-reference camera is pulled onto the union of all the others (reference included, fixed):
    # opposite cameras share little surface, the union always overlaps; the reference anchors the world.
    for round_ in range(ROUNDS if len(cameras) > 2 else 1):
        # Round 1 runs the full shrinking-distance schedule; later rounds polish at the final distance.
        dist, iters = (max_distance, iterations) if round_ == 0 else (max_distance / 3.0, min(iterations, POLISH_ITERATIONS))
        moved = 0.0
        for c in cameras:
            if c.name == reference:
                continue
            others = [k for k in names if k != c.name]
            tgt = np.vstack([transform_points(current[k], local[k][0]) for k in others])
            tgt_n = np.vstack([local[k][1] @ current[k][:3, :3].T for k in others])
            src, src_n = local[c.name]
            if len(src) > SOURCE_POINTS:
                pick = rng.choice(len(src), SOURCE_POINTS, replace=False)
                src, src_n = src[pick], src_n[pick]
            fit = icp(src, tgt, current[c.name], dist, iters, method, target_normals=tgt_n, source_normals=src_n,
                      final_distance=max_distance / 3.0, what=f"refine of camera {c.name!r}")
            dm, ddeg = pose_difference(current[c.name], fit.pose)
            moved = max(moved, dm, np.radians(ddeg) * 2.0)
            current[c.name] = fit.pose
            fits[c.name] = fit
        if moved < ROUND_SETTLED or (method == "point_to_plane" and round_ == 0):
            break
    if method == "point_to_plane" and len(cameras) > 2:
        # Polish every camera at once (the reference fixed) instead of one at a time.
        start = dict(current)
        current = joint_point_to_plane(local, start, reference, max_distance / 3.0, iterations, rng=rng)
        if offset_sigma is not None and sphere_centres is not None and world_positions is not None:
            sigma_r = float(np.median([fits[c.name].inlier_rmse for c in cameras if c.name in fits])) if fits else 0.003
            with_off, deltas = joint_registration(local, start, reference, max_distance / 3.0, iterations, rng=np.random.default_rng(1),
                                                  offset_sigma={k: offset_sigma.get(k, DEFAULT_OFFSET_SIGMA) for k in names},
                                                  residual_sigma=max(sigma_r, 1e-3))
            for c in cameras:
                if c.name == reference:
                    continue
                centres = sphere_centres.get(c.name)
                plain = _sphere_rms(current[c.name], centres, world_positions)
                offset = _sphere_rms(with_off[c.name], centres, world_positions, deltas[c.name])
                d_mm = deltas[c.name] * 1000
                if np.isfinite(offset) and offset < plain - OFFSET_GAIN:
                    current[c.name] = with_off[c.name]
                    offset_kept[c.name] = (deltas[c.name], f"depth offset corrected by {d_mm:+.1f} mm (sphere residual "
                                                           f"{plain * 1000:.1f} → {offset * 1000:.1f} mm with it)")
                else:
                    offset_kept[c.name] = (0.0, f"depth offset kept (a {d_mm:+.1f} mm correction would not lower its sphere "
                                                f"residual: {plain * 1000:.1f} → {offset * 1000:.1f} mm)")
        for c in cameras:
            if c.name == reference:
                continue
            src = transform_points(current[c.name], local[c.name][0])
            tgt = np.vstack([transform_points(current[k], local[k][0]) for k in names if k != c.name])
            fitness, rmse = pair_metrics(src, tgt, max_distance / 3.0)
            fits[c.name] = replace(fits[c.name], pose=current[c.name], fitness=fitness, inlier_rmse=rmse)
    out, reports = [], {}
    for cam in every:
        if cam.name == reference:
            out.append(cam)
            continue
        if cam.name in unseen:
            out.append(cam)
            reports[cam.name] = CameraRefinement(cam.name, None, 0.0, 0.0, float("nan"), float("nan"), False,
                                                 f"it sees too little of the object in the shared volume ({unseen[cam.name]} points, "
                                                 f"need {min_points})")
            continue
        before, after = coarse[cam.name], current[cam.name]
        dm, ddeg = pose_difference(before, after)
        centres = None if sphere_centres is None else sphere_centres.get(cam.name)
        delta, offset_note = offset_kept.get(cam.name, (0.0, ""))
        rms_b, rms_a = _sphere_rms(before, centres, world_positions), _sphere_rms(after, centres, world_positions, delta)
        accepted, reason = True, ""
        if max_rmse is not None and fits[cam.name].inlier_rmse > max_rmse:
            accepted = False
            reason = (f"its ICP inlier RMSE {fits[cam.name].inlier_rmse * 1000:.1f} mm is above {max_rmse * 1000:.1f} mm "
                      "(the clouds do not fit: too little overlap, or a wrong coarse pose)")
        elif np.isfinite(rms_b) and rms_a > rms_b + max_worsening:
            accepted = False
            reason = f"sphere residual would grow from {rms_b * 1000:.1f} to {rms_a * 1000:.1f} mm (ICP slid along a symmetric shape?)"
        if accepted:
            t_cw = invert_pose(after)
            cam = replace(cam, rotation=matrix_to_rodrigues(t_cw[:3, :3]), translation=t_cw[:3, 3], depth_offset=cam.depth_offset + delta)
            # The coarse split of the pose covariance (how the sphere pose answered its lens error) says nothing of a pose
            # that ICP moved: the camera keeps only the coarse covariance as a whole.
            cam = with_covariance(with_covariance(cam, None, RAY_COVARIANCE), None, LENS_RESPONSE)
        else:
            delta, offset_note = 0.0, ""
        out.append(cam)
        reports[cam.name] = CameraRefinement(cam.name, fits[cam.name], dm, ddeg, rms_b, rms_a, accepted, reason, delta, offset_note)
    return Refinement(tuple(out), reference, reports)
