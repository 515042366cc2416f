"""The operator's calibration steps: capture in, quality report and updated Calibration out.

Each ``run_*`` takes a ``CaptureSource`` (a capture folder or live sensors),
the current ``Calibration`` and the ``[calibration]`` settings, and returns a
``StepReport``: the checks with their values (mm, px, degrees), thresholds
and pass/fail, and the updated Calibration.  Nothing is written here; the CLI
saves the Calibration only when every check passes.  Errors name the step and
the camera.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from calibration.camera import CameraCalibration
from calibration.captures import CaptureSource
from calibration.extrinsics import coarse_extrinsics, locate_sphere, sphere_residuals
from calibration.files import Calibration, RobotCalibration
from calibration.frames import check_pose
from calibration.headset import quaternions_to_matrices
from calibration.intrinsics import PlateGeometry, calibrate_intrinsics
from calibration.livesteps import headset_step
from calibration.refine import object_cloud, refine_extrinsics, shared_volume, static_scene
from calibration.report import Check, StepReport
from calibration.reference import align_reference, sphere_from_markers
from calibration.robot import RobotView, calibrate_robot, markers_in_robot_frame
from calibration.settings import CalibrationSettings
from tracking.errors import CalibrationError

MM = 1000.0

#: What each step's capture folder must hold (capture.toml keys; per-camera frame kinds are lists of image paths).
CAPTURE_CONTENTS: dict[str, str] = {
    "intrinsics": """  per camera: views = depth images of the holed plate (20 or more, 0.8-1.8 m, tilted, filling the corners;
    a plate partly out of the image or partly hidden still counts: the holes found are used).""",
    "extrinsics": """  per camera: positions = one depth image per sphere position, the same positions in every camera, in order
    (1 = origin, 2 = +X, 3 = +Y side, 4+ anywhere, one on another stand height);
    optional: background = depth image of the empty scene; box_min / box_max = [x, y, z] camera-frame crop box, m.
  optional step keys: sphere_radius, sphere_centre_height (else [calibration]).""",
    "refine": """  per camera: poses = depth images of a non-symmetric object at 3-4 poses (the same poses in every camera);
    optional: background = depth image of the empty scene.
  the calibration must already hold extrinsics (run `calibrate extrinsics` first).""",
    "robot": """  per camera: ir = one or more IR frames with the effector's markers visible;
    optional: background_ir = IR frames with the markers covered; depth = a depth image (marker sizes).
  step keys: T_robot_effector = the effector pose the robot reports (4x4, default identity);
    optional marker_positions = the marker drawing, effector frame, m (else [calibration] marker_positions).""",
    "headset": """  no images.  step keys: quaternions = [[w, x, y, z], ...] samples of R_earth_head (about 1 s, headset level
    along world +X); optional true_heading (rad, default 0 = +X), head_to_eye ([x, y, z] m, head frame).""",
    "reference": """  per camera: positions = depth images of the reference ball at 4+ positions; optional background, box_min / box_max.
  step keys: markers = one list of [x, y, z] reference-system marker positions per position (m); ball_radius (m);
    optional marker_sphere_radius (m).""",
}


def _array(value, what: str) -> np.ndarray:
    """A manifest value as a float array, or a CalibrationError naming it."""
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"{what} must be numbers, got {value!r:.60}") from None


def _scalar(value, what: str) -> float:
    a = _array(value, what)
    if a.size != 1 or not np.isfinite(a).all():
        raise CalibrationError(f"{what} must be one finite number, got {value!r:.60}")
    return float(a.reshape(-1)[0])


def _stamp() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def _with_metadata(calib: Calibration, key: str, value: dict) -> Calibration:
    meta = dict(calib.metadata)
    meta[key] = {"date": _stamp(), **value}
    return replace(calib, metadata=meta)


def _cameras_of(calib: Calibration, names: list[str], step: str) -> list[CameraCalibration]:
    if not names:
        raise CalibrationError(f"{step}: the capture lists no camera")
    out = []
    for n in names:
        try:
            out.append(calib.camera(n))
        except CalibrationError:
            raise CalibrationError(f"{step}: camera {n!r} has no intrinsics in the calibration yet (run `rehabvr calibrate intrinsics` first)") from None
    return out


def _one(source: CaptureSource, camera: str, kind: str, step: str, required: bool = True) -> np.ndarray | None:
    frames = source.frames(camera, kind)
    if not frames:
        if required:
            raise CalibrationError(f"{step}: camera {camera!r} has no {kind!r} frame in the capture")
        return None
    return frames[0]


def run_intrinsics(source: CaptureSource, calib: Calibration, settings: CalibrationSettings) -> StepReport:
    """Zhang calibration + depth offset of every camera in the capture."""
    plate = PlateGeometry(settings.plate_cols, settings.plate_rows, settings.plate_spacing, settings.plate_hole_radius, settings.plate_thickness)
    checks, notes, meta, done = [], [], {}, []
    for name in source.cameras():
        views = source.frames(name, "views")
        if not views:
            raise CalibrationError(f"intrinsics: camera {name!r} has no plate views in the capture")
        h, w = views[0].shape
        try:
            current = calib.camera(name)
            if tuple(current.size) != (w, h):
                current = replace(current, size=(w, h))
        except CalibrationError:
            f0 = 0.71 * w  # any start: Zhang's method initialises from the plate homographies
            current = CameraCalibration(name, (w, h), np.array([[f0, 0, w / 2], [0, f0, h / 2], [0, 0, 1.0]]), np.zeros(5), np.zeros(3), np.zeros(3))
        res = calibrate_intrinsics(current, views, plate, settings.intrinsics_min_views, settings.intrinsics_view_max_px,
                                   settings.plate_min_holes, rng=np.random.default_rng(settings.seed))
        # The σ of fx, fy, cx, cy and of the depth offset travel with the camera: extrinsics carries them into its bounds.
        extra = {**res.camera.extra, "intrinsics_std": np.nan_to_num(res.parameter_std).tolist(),
                 "depth_offset_std": float(np.nan_to_num(res.offset_std_m))}
        calib = calib.with_camera(replace(res.camera, extra=extra))
        k = res.camera.matrix
        checks += [Check(f"{name} reprojection RMS", res.rms_px, "px", settings.intrinsics_max_rms_px),
                   Check(f"{name} worst view", float(res.per_view_px.max()), "px", settings.intrinsics_view_max_px),
                   Check(f"{name} fx", float(k[0, 0]), "px", uncertainty=float(k[0, 0] * res.focal_bound_pct / 100)),
                   Check(f"{name} fy", float(k[1, 1]), "px", uncertainty=float(k[1, 1] * res.focal_bound_pct / 100)),
                   Check(f"{name} focal error bound (95 %)", res.focal_bound_pct, "%", settings.intrinsics_max_focal_error_pct),
                   Check(f"{name} principal point error bound (95 %)", res.principal_bound_px, "px", settings.intrinsics_max_principal_error_px),
                   Check(f"{name} corner ray error bound (95 %)", res.corner_bound_px, "px", settings.intrinsics_max_corner_error_px),
                   Check(f"{name} image corners with holes", float(res.corners_covered), "of 4"),
                   Check(f"{name} depth offset", res.camera.depth_offset * MM, "mm", uncertainty=res.offset_bound_m * MM),
                   Check(f"{name} depth offset error bound (95 %)", res.offset_bound_m * MM, "mm", settings.depth_offset_max_error_mm),
                   Check(f"{name} depth offset spread", res.depth_offset_std_mm, "mm", settings.depth_offset_max_std_mm)]
        partial = int((res.holes < plate.cols * plate.rows).sum())
        notes += [f"{name}: {len(res.used)} views used ({partial} with part of the plate), {len(res.rejected)} rejected"]
        notes += [f"{name} view {i + 1}: {why}" for i, why in res.rejected.items()]
        if res.holes_dropped:
            notes.append(f"{name}: {sum(res.holes_dropped.values())} hole(s) off their view's fit dropped, the view kept ("
                         + ", ".join(f"view {i + 1}: {n}" for i, n in sorted(res.holes_dropped.items())) + ")")
        if not res.joint_fit:
            notes.append(f"{name}: the plate's measured depth disagrees with its holes (sunlight or reflections on the plate?): "
                         "the lens is Zhang's from the holes alone, the depth offset from the views")
        if res.corners_covered < 4:
            notes.append(f"{name}: {4 - res.corners_covered} image corner(s) never held a hole — the lens model is extrapolated there; "
                         "capture views with the plate in the corners")
        meta[name] = {"rms_px": res.rms_px, "per_view_px": res.per_view_px, "std_intrinsics": res.std_intrinsics,
                      "views_used": len(res.used), "views_rejected": len(res.rejected), "depth_offset_std_mm": res.depth_offset_std_mm,
                      "holes_per_view": res.holes, "focal_bound_pct": res.focal_bound_pct, "principal_bound_px": res.principal_bound_px,
                      "corner_bound_px": res.corner_bound_px, "depth_offset_bound_mm": res.offset_bound_m * MM}
        done.append(name)
    return StepReport("intrinsics", tuple(checks), _with_metadata(calib, "intrinsics", meta), tuple(notes),
                      outcome=f"{len(done)} camera(s) calibrated: {', '.join(done)}")


def _box(source: CaptureSource, camera: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Optional per-camera crop box (``box_min``/``box_max``, camera-frame metres) from the capture manifest."""
    get = getattr(source, "camera_value", None)
    lo, hi = (get(camera, "box_min"), get(camera, "box_max")) if get is not None else (None, None)
    if lo is None or hi is None:
        return None
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    if lo.shape != (3,) or hi.shape != (3,) or (hi <= lo).any():
        raise CalibrationError(f"camera {camera!r}: box_min/box_max must be two [x, y, z] corners in metres with box_min < box_max")
    return lo, hi


@dataclass(frozen=True, eq=False)
class SphereCentres:
    """Ball centres of every camera: centres (N, 3) and covariances (N, 3, 3) per camera (NaN rows: position dropped),
    free-fit radii (N,), why each dropped position was dropped, and the positions kept despite a disturbed fit
    (camera, position) → how far their free radius was off, metres."""

    centres: dict[str, np.ndarray]
    covariances: dict[str, np.ndarray]
    free_radii: dict[str, np.ndarray]
    dropped: dict[tuple[str, int], str]
    disturbed: dict[tuple[str, int], float] = field(default_factory=dict)

    @property
    def count(self) -> int:
        return len(next(iter(self.centres.values())))


def _sphere_centres(source: CaptureSource, cameras: list[CameraCalibration], settings: CalibrationSettings, step: str,
                    kind: str = "positions", radius: float | None = None, rescue: int = 0) -> SphereCentres:
    """Ball centre of every position in every camera, OpenCV camera metres.

    A position where a camera does not find the ball, or finds it hidden, is dropped for that camera with its
    reason; errors that are not about one image (no images, different counts) name the camera.  A camera left with
    fewer than ``rescue`` positions takes back those whose only fault was a disturbed fit (free radius off by more
    than ``sphere_max_radius_error_mm``), with their range uncertain by that much (``find_sphere``'s ``disturbed_ok``).
    """
    rng = np.random.default_rng(settings.seed)
    centres, covs, radii, dropped, disturbed, counts = {}, {}, {}, {}, {}, set()

    def locate(cam, img, i, bg, box, disturbed_ok=False):
        return locate_sphere(cam, img, rng, radius or settings.sphere_radius, settings.sphere_inlier_band, bg, settings.background_margin,
                             box, settings.sphere_min_points, settings.sphere_max_occlusion, what=f"{step}: camera {cam.name!r} position {i + 1}",
                             max_radius_error=settings.sphere_max_radius_error_mm / MM, confidence=settings.ransac_confidence,
                             max_iterations=settings.ransac_max_iterations, disturbed_ok=disturbed_ok)

    for cam in cameras:
        frames = source.frames(cam.name, kind)
        if not frames:
            raise CalibrationError(f"{step}: camera {cam.name!r} has no sphere images ({kind!r}) in the capture")
        counts.add(len(frames))
        bg = _one(source, cam.name, "background", step, required=False)
        box = _box(source, cam.name)
        c = np.full((len(frames), 3), np.nan)
        cv = np.tile(np.eye(3), (len(frames), 1, 1))
        r = np.full(len(frames), np.nan)
        for i, img in enumerate(frames):
            if img.shape != (cam.size[1], cam.size[0]):
                raise CalibrationError(f"{step}: camera {cam.name!r} position {i + 1}: the image is {img.shape[1]}x{img.shape[0]}, "
                                       f"its calibration says {cam.size[0]}x{cam.size[1]}")
            try:
                fit = locate(cam, img, i, bg, box)
            except CalibrationError as exc:
                dropped[(cam.name, i)] = str(exc).split(": ", 2)[-1]
                continue
            c[i], cv[i], r[i] = fit.centre, fit.covariance, fit.free_radius
        if np.isfinite(c).all(axis=1).sum() < rescue:
            for i in [i for (k, i), why in list(dropped.items()) if k == cam.name and "disturbed fit" in why]:
                try:
                    fit = locate(cam, frames[i], i, bg, box, disturbed_ok=True)
                except CalibrationError:
                    continue
                c[i], cv[i], r[i] = fit.centre, fit.covariance, fit.free_radius
                del dropped[(cam.name, i)]
                if fit.disturbed > 0:
                    disturbed[(cam.name, i)] = fit.disturbed
        centres[cam.name], covs[cam.name], radii[cam.name] = c, cv, r
    if len(counts) > 1:
        raise CalibrationError(f"{step}: cameras have different numbers of sphere positions ({sorted(counts)})")
    return SphereCentres(centres, covs, radii, dropped, disturbed)


def _dropped_notes(found: SphereCentres) -> list[str]:
    return ([f"{name} position {i + 1} dropped: {why}" for (name, i), why in found.dropped.items()]
            + [f"{name} position {i + 1} used despite a disturbed fit (free radius {off * MM:.1f} mm off): {name} had too few "
               f"other positions; its range there counts as uncertain by {off * MM:.1f} mm" for (name, i), off in found.disturbed.items()])


def run_extrinsics(source: CaptureSource, calib: Calibration, settings: CalibrationSettings) -> StepReport:
    """Coarse extrinsics from the sphere positions."""
    cams = _cameras_of(calib, source.cameras(), "extrinsics")
    height = _scalar(source.value("sphere_centre_height", settings.sphere_centre_height), "extrinsics: sphere_centre_height")
    radius = _scalar(source.value("sphere_radius", settings.sphere_radius), "extrinsics: sphere_radius")
    found = _sphere_centres(source, cams, settings, "extrinsics", radius=radius, rescue=3)
    n = found.count
    if n < 3:
        raise CalibrationError(f"extrinsics: {n} sphere position(s) captured, need at least 3 (origin, +X, +Y)")
    for cam in cams:
        seen = int(np.isfinite(found.centres[cam.name]).all(axis=1).sum())
        if seen < 3:
            why = "; ".join(f"position {i + 1}: {w}" for (k, i), w in found.dropped.items() if k == cam.name)
            raise CalibrationError(f"extrinsics: camera {cam.name!r} found the ball at only {seen} of {n} positions, need 3 ({why})")
    res = coarse_extrinsics(found.centres, height, found.covariances, cams, np.random.default_rng(settings.seed))
    checks, meta = [], {}
    for cam in cams:
        placed = res.camera(cam)
        calib = calib.with_camera(placed)
        # Sanity figures for the operator: the camera's height and how far its optical axis dips below horizontal.
        axis = placed.T_world_camera[:3, 2]
        checks += [Check(f"{cam.name} height above the floor", float(placed.position[2]), "m"),
                   Check(f"{cam.name} downward tilt", float(np.degrees(np.arcsin(np.clip(-axis[2], -1, 1)))), "deg")]
        r, loo = res.residuals[cam.name] * MM, res.loo[cam.name] * MM
        checks.append(Check(f"{cam.name} sphere residual (max)", float(np.nanmax(r)), "mm", settings.extrinsics_max_residual_mm))
        if np.isfinite(loo).any():
            checks.append(Check(f"{cam.name} leave-one-out (max)", float(np.nanmax(loo)), "mm", settings.extrinsics_max_loo_mm))
        bound_m, bound_deg = res.bounds[cam.name]
        checks += [Check(f"{cam.name} position error bound (95 %)", bound_m * MM, "mm", settings.extrinsics_max_position_error_mm),
                   Check(f"{cam.name} rotation error bound (95 %)", bound_deg, "deg", settings.extrinsics_max_rotation_error_deg)]
        free = found.free_radii[cam.name]
        checks.append(Check(f"{cam.name} free-fit radius error", float(np.nanmax(np.abs(free - radius))) * MM, "mm"))
        meta[cam.name] = {"residuals_mm": np.nan_to_num(r, nan=-1.0), "loo_mm": np.nan_to_num(loo, nan=-1.0),
                          "sphere_centres": np.nan_to_num(found.centres[cam.name], nan=0.0), "seen": np.isfinite(found.centres[cam.name]).all(axis=1),
                          "free_radius_mm": np.nan_to_num(free * MM, nan=-1.0), "position_bound_mm": bound_m * MM, "rotation_bound_deg": bound_deg}
    notes = [f"{n} sphere positions; world origin on the floor {height:.3f} m below position 1"] + _dropped_notes(found)
    if res.extra_sigma > 0.0:
        notes.append(f"the residuals are larger than the sphere fits predict: the error bounds add {res.extra_sigma * MM:.1f} mm "
                     "(per axis) of centre error to every ball")
    if n == 3:
        notes.append("only 3 positions: no leave-one-out check; a 4th position is recommended")
    used = sum(int(np.isfinite(found.centres[c.name]).all(axis=1).sum()) for c in cams)
    return StepReport("extrinsics", tuple(checks), _with_metadata(calib, "extrinsics", {"world_positions": res.world_positions, "cameras": meta}),
                      tuple(notes), outcome=f"{len(cams)} cameras placed from {used} of {n * len(cams)} ball sightings",
                      values={c.name: {"position_bound_mm": res.bounds[c.name][0] * MM, "rotation_bound_deg": res.bounds[c.name][1]} for c in cams})


def _coarse_sphere_data(calib: Calibration) -> tuple[dict[str, np.ndarray] | None, np.ndarray | None]:
    """The extrinsics step's camera-frame centres (NaN rows where a camera did not see a position) and world centres."""
    ext = calib.metadata.get("extrinsics", {})
    if "world_positions" not in ext:
        return None, None
    out = {}
    for k, v in ext.get("cameras", {}).items():
        if "sphere_centres" in v:
            c = np.asarray(v["sphere_centres"], dtype=np.float64)
            seen = np.asarray(v.get("seen", np.ones(len(c), dtype=bool)), dtype=bool)
            out[k] = np.where(seen[:, None], c, np.nan)
    return out, np.asarray(ext["world_positions"])


def _offset_sigmas(cams: list[CameraCalibration]) -> dict[str, float]:
    """Prior σ (m) of every camera's depth offset for refine: intrinsics' σ (at least 1 mm), 5 mm without one."""
    out = {}
    for c in cams:
        std = float(c.extra.get("depth_offset_std", 0.0) or 0.0)
        out[c.name] = max(std, 0.001) if std > 0 else 0.005
    return out


def run_refine(source: CaptureSource, calib: Calibration, settings: CalibrationSettings, reference: str | None = None) -> StepReport:
    """ICP refinement of every camera against the reference camera.

    Cameras without extrinsics are an error naming them.  A camera whose refinement is refused (too little of the
    object seen, ICP inlier RMSE above ``icp_max_rmse_mm``, sphere residuals made worse) keeps its coarse pose; the
    outcome says how many were updated and why the others were refused, and a refine that updates no camera writes
    nothing.  A refined camera keeps the 95 % pose bounds of the coarse step (refine is only accepted where it agrees
    with the sphere data the bounds come from).
    """
    cams = _cameras_of(calib, source.cameras(), "refine")
    _require_extrinsics(calib, cams, "refine")
    reference = reference or cams[0].name
    volume = shared_volume(cams, settings.icp_crop_half_xy, settings.icp_crop_z_max)
    clouds, derived = {}, []
    for cam in cams:
        poses = source.frames(cam.name, "poses")
        if not poses:
            raise CalibrationError(f"refine: camera {cam.name!r} has no object images ('poses') in the capture")
        background = _one(source, cam.name, "background", "refine", False)
        if background is None and len(poses) >= 3:
            background = static_scene(poses)
            derived.append(cam.name)
        clouds[cam.name] = object_cloud(cam, poses, volume, settings.icp_voxel, background, settings.background_margin)
    centres, world = _coarse_sphere_data(calib)
    res = refine_extrinsics(cams, clouds, reference, settings.icp_max_distance, settings.icp_iterations, settings.icp_method, centres, world,
                            settings.icp_max_sphere_worsening_mm / MM, np.random.default_rng(settings.seed),
                            max_rmse=settings.icp_max_rmse_mm / MM, offset_sigma=_offset_sigmas(cams))
    checks, notes, meta = [], [f"reference camera {reference}; {settings.icp_method}"], {}
    if centres is None:
        notes.append("no sphere data from `calibrate extrinsics` in the calibration: the sphere-residual guard is off")
    if derived:
        notes.append(f"no background frame for {', '.join(derived)}: the static scene was taken from the object images "
                     "(what stays put while the object moves)")
    ext = calib.metadata.get("extrinsics", {}).get("cameras", {})
    for name, rep in res.reports.items():
        if rep.icp is not None:
            # A refused camera's RMSE is reported, not failed: the camera keeps its coarse pose and the step says so.
            checks += [Check(f"{name} ICP inlier RMSE", rep.icp.inlier_rmse * MM, "mm", settings.icp_max_rmse_mm if rep.accepted else None),
                       Check(f"{name} ICP fitness", rep.icp.fitness * 100, "%")]
        checks += [Check(f"{name} change from coarse", rep.change_m * MM, "mm"), Check(f"{name} rotation change", rep.change_deg, "deg")]
        if np.isfinite(rep.sphere_rms_before):
            checks += [Check(f"{name} sphere RMS coarse", rep.sphere_rms_before * MM, "mm"),
                       Check(f"{name} sphere RMS refined", rep.sphere_rms_after * MM, "mm")]
        bounds = ext.get(name, {})
        if "position_bound_mm" in bounds:
            checks += [Check(f"{name} position error bound (95 %, coarse)", float(bounds["position_bound_mm"]), "mm"),
                       Check(f"{name} rotation error bound (95 %, coarse)", float(bounds["rotation_bound_deg"]), "deg")]
        if not rep.accepted:
            notes.append(f"{name}: refinement refused — {rep.reason}; coarse pose kept")
        elif rep.offset_note:
            notes.append(f"{name}: {rep.offset_note}")
        if rep.offset_change_m:
            checks.append(Check(f"{name} depth offset change", rep.offset_change_m * MM, "mm"))
        meta[name] = {"fitness": rep.icp.fitness if rep.icp is not None else 0.0,
                      "inlier_rmse_mm": rep.icp.inlier_rmse * MM if rep.icp is not None else -1.0, "change_mm": rep.change_m * MM,
                      "change_deg": rep.change_deg, "accepted": rep.accepted, "depth_offset_change_mm": rep.offset_change_m * MM}
    updated = [n for n, r in res.reports.items() if r.accepted]
    refused = {n: r.reason for n, r in res.reports.items() if not r.accepted}
    outcome = f"{len(updated)} of {len(cams)} cameras updated ({reference} is the reference and keeps its pose)"
    if refused:
        outcome += f", {len(refused)} refused because " + "; ".join(f"{n}: {why}" for n, why in refused.items())
    offsets = {n: r.offset_change_m for n, r in res.reports.items() if r.accepted and r.offset_change_m}
    if offsets:
        outcome += "; depth offset corrected for " + ", ".join(f"{n} ({d * MM:+.1f} mm)" for n, d in offsets.items())
    values = {"updated": updated, "refused": refused, "reference": reference, "depth_offset_changes": offsets}
    if not updated:
        return StepReport("refine", tuple(checks), calib, tuple(notes), writes=False, values=values,
                          outcome=f"no camera updated — {outcome}; the coarse poses stay")
    for cam in res.cameras:
        calib = calib.with_camera(cam)
    return StepReport("refine", tuple(checks), _with_metadata(calib, "refine", {"reference": reference, "cameras": meta}), tuple(notes),
                      outcome=outcome, values=values)


def _require_extrinsics(calib: Calibration, cams: list[CameraCalibration], step: str) -> None:
    """CalibrationError naming every camera that has no extrinsics yet (never placed by `calibrate extrinsics`)."""
    placed = set(calib.metadata.get("extrinsics", {}).get("cameras", {}))
    missing = [c.name for c in cams if c.name not in placed and not (np.any(c.rotation) or np.any(c.translation))]
    if missing:
        raise CalibrationError(f"{step}: {', '.join(missing)} {'has' if len(missing) == 1 else 'have'} no extrinsics yet "
                               "(run `rehabvr calibrate extrinsics` first)")


def run_robot(source: CaptureSource, calib: Calibration, settings: CalibrationSettings) -> StepReport:
    """T_world_robot from the effector's markers, identified by their 3-D layout."""
    cams = _cameras_of(calib, source.cameras(), "robot")
    t_re = _array(source.value("T_robot_effector", np.eye(4)), "robot: T_robot_effector")
    if t_re.shape != (4, 4):
        raise CalibrationError("robot: T_robot_effector in the capture must be a 4x4 matrix")
    check_pose(t_re, "robot: T_robot_effector")
    drawing = _array(source.value("marker_positions", settings.marker_positions), "robot: marker_positions")
    if drawing.ndim != 2 or drawing.shape[1] != 3 or len(drawing) < 3:
        raise CalibrationError("robot: marker_positions must list at least three [x, y, z] effector-frame positions in metres")
    _require_extrinsics(calib, cams, "robot")
    markers = markers_in_robot_frame(drawing, t_re)
    views = [RobotView(c.name, tuple(source.frames(c.name, "background_ir")), tuple(source.frames(c.name, "ir")),
                       _one(source, c.name, "depth", "robot", required=False)) for c in cams]
    res = calibrate_robot(cams, views, markers, settings.ir_threshold, settings.ir_open_kernel, settings.ir_mask_dilate, settings.marker_radius,
                          (settings.marker_size_ratio_min, settings.marker_size_ratio_max), settings.triangulation_max_gap_mm / MM,
                          settings.marker_match_tolerance_mm / MM, np.random.default_rng(settings.seed))
    checks = [Check("marker fit RMS", res.fit.rms * MM, "mm", settings.robot_max_residual_mm),
              Check("marker fit worst", res.fit.max_residual * MM, "mm"),
              Check("T_world_robot position error bound (95 %)", res.bound_m * MM, "mm", settings.robot_max_position_error_mm),
              Check("T_world_robot rotation error bound (95 %)", res.bound_deg, "deg", settings.robot_max_rotation_error_deg),
              Check("blob noise (from reprojection)", res.pixel_sigma, "px"),
              Check("markers matched", float(len(drawing) - len(res.missing)), ""),
              Check("cameras used", float(len(res.cameras_used)), "")]
    notes = []
    for name, used in res.used.items():
        blobs = ", ".join(f"{label} ({u:.1f}, {v:.1f})" for label, (u, v) in sorted(used)) or "none"
        extra = f"; {res.ignored[name]} other blob(s) ignored" if res.ignored.get(name) else ""
        notes.append(f"{name}: used {blobs}{extra}")
    if res.missing:
        notes.append(f"not found: {', '.join(res.missing)} (seen by fewer than two cameras); fitted on the other markers")
    if res.emitters:
        notes.append(f"left out: the IR emitter(s) of {', '.join(res.emitters)} seen by the other cameras")
    residuals = {"rms_mm": res.fit.rms * MM, "max_mm": res.fit.max_residual * MM, "markers_world": np.nan_to_num(res.markers_world, nan=0.0),
                 "position_bound_mm": res.bound_m * MM, "rotation_bound_deg": res.bound_deg,
                 "cameras": list(res.cameras_used), "date": _stamp()}
    calib = replace(calib, robot=RobotCalibration(res.T_world_robot, residuals))
    return StepReport("robot", tuple(checks), calib, tuple(notes),
                      outcome=f"T_world_robot from {len(drawing) - len(res.missing)} markers seen by {len(res.cameras_used)} cameras",
                      values={"position_bound_mm": res.bound_m * MM, "rotation_bound_deg": res.bound_deg, "rms_mm": res.fit.rms * MM})


def run_headset(source: CaptureSource, calib: Calibration, settings: CalibrationSettings, head_to_eye: tuple | None = None) -> StepReport:
    """θ0 from orientation samples taken with the headset along world +X; optional measured head-to-eye offset.

    The capture's ``quaternions`` go to ``calibration.livesteps.headset_step``, the function the operator window runs on
    the samples it collects."""
    quats = source.value("quaternions")
    if quats is None or len(quats) == 0:
        raise CalibrationError("headset: the capture has no orientation samples (quaternions)")
    q = _array(quats, "headset: quaternions")
    if q.ndim != 2 or q.shape[1] != 4:
        raise CalibrationError("headset: quaternions must be a list of [w, x, y, z] samples")
    eye = head_to_eye if head_to_eye is not None else source.value("head_to_eye", calib.headset.head_to_eye)
    return headset_step(quaternions_to_matrices(q), calib, settings, _scalar(source.value("true_heading", 0.0), "headset: true_heading"), eye)


def _world_centres(source: CaptureSource, cams: list[CameraCalibration], settings: CalibrationSettings, step: str,
                   radius: float | None = None) -> tuple[np.ndarray, dict[str, np.ndarray], SphereCentres]:
    found = _sphere_centres(source, cams, settings, step, radius=radius)
    mean, spread = sphere_residuals(cams, found.centres)
    return mean, spread, found


def run_reference(source: CaptureSource, calib: Calibration, settings: CalibrationSettings) -> StepReport:
    """T_world_reference from the ball seen by the depth cameras and by the reference system's markers."""
    cams = _cameras_of(calib, source.cameras(), "reference")
    radius = _scalar(source.value("ball_radius", settings.sphere_radius), "reference: ball_radius")
    world, spread, found = _world_centres(source, cams, settings, "reference", radius)
    if not np.isfinite(world).all():
        lost = [str(i + 1) for i in range(len(world)) if not np.isfinite(world[i]).all()]
        raise CalibrationError(f"reference: no camera found the ball at position {', '.join(lost)} ({'; '.join(_dropped_notes(found))})")
    markers = source.value("markers")
    if markers is None or len(markers) != len(world):
        raise CalibrationError(f"reference: the capture has {0 if markers is None else len(markers)} marker sets for {len(world)} ball positions")
    marker_radius = source.value("marker_sphere_radius")
    marker_radius = None if marker_radius is None else _scalar(marker_radius, "reference: marker_sphere_radius")
    ref = np.array([sphere_from_markers(_array(m, f"reference: markers of position {i + 1}"), marker_radius, what=f"reference: position {i + 1}")
                    for i, m in enumerate(markers)])
    fit, loo = align_reference(world, ref)
    checks = [Check("alignment RMS", fit.rms * MM, "mm", settings.reference_max_residual_mm), Check("alignment worst", fit.max_residual * MM, "mm"),
              Check("camera spread of ball centres (max)", float(max(np.nanmax(v) for v in spread.values())) * MM, "mm")]
    if np.isfinite(loo).any():
        checks.append(Check("leave-one-out (max)", float(np.nanmax(loo)) * MM, "mm"))
    calib = _with_metadata(calib, "reference", {"T_world_reference": fit.pose, "rms_mm": fit.rms * MM, "positions": len(world)})
    return StepReport("reference", tuple(checks), calib, ("T_world_reference stored in [metadata.reference]", *_dropped_notes(found)),
                      outcome=f"T_world_reference from {len(world)} ball positions")


def run_check(source: CaptureSource, calib: Calibration, settings: CalibrationSettings) -> StepReport:
    """Re-measure sphere-centre agreement between cameras with the current calibration (writes nothing)."""
    cams = _cameras_of(calib, source.cameras(), "check")
    _require_extrinsics(calib, cams, "check")
    _, spread, found = _world_centres(source, cams, settings, "check")
    checks = [Check(f"{name} distance to the cameras' mean (max)", float(np.nanmax(d)) * MM, "mm", settings.extrinsics_max_residual_mm)
              for name, d in spread.items() if np.isfinite(d).any()]
    return StepReport("check", tuple(checks), calib, tuple(_dropped_notes(found)), writes=False, outcome="every camera checked against the cameras' mean")
