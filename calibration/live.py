"""Live calibration captures: prompt the operator before each shot, check each shot at once, write the capture folder.

``record_capture`` drives one or more live depth sensors (anything following
``calibration.captures.DepthSensor``: the shipped backends of
``tracking.sources.backends`` on a sensor PC, wired in by ``rehabvr calibrate
capture``) through a step's plan — plate views, sphere positions, object poses,
IR frames — and writes exactly the folder ``rehabvr calibrate STEP DIR`` reads
(``CaptureWriter``).  After every shot each camera's frame is checked the way
the step will use it (is the plate's grid there? is a ball of the right size
there? are marker-sized IR blobs there?), and a bad shot is retaken on the spot,
before the operator has moved on.  The checks are quick screens, not the step:
a shot that passes can still be refused by the step, with its own reason.

Frames are in each camera's own image (uint16 depth in mm, uint16 IR); the
nominal intrinsics used by the checks are those of the calibration file when
it has the camera, else a Kinect v2's typical ones.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from calibration.camera import CameraCalibration
from calibration.captures import CaptureWriter, DepthSensor
from calibration.settings import CalibrationSettings
from tracking.errors import CalibrationError

#: Steps a depth sensor can capture (headset and reference need the headset and a marker system instead).
LIVE_STEPS = ("intrinsics", "extrinsics", "refine", "robot")
#: Smallest share of valid depth pixels for a background or pose frame to be usable.
MIN_VALID_FRACTION = 0.3


@dataclass(frozen=True)
class Shot:
    """One kind of frame of a step's plan: how many, what the operator does before each, IR or depth."""

    kind: str
    count: int
    instruction: str
    ir: bool = False


def plan_for(step: str, counts: dict[str, int] | None = None, background: bool = True) -> list[Shot]:
    """The shots of ``step`` (counts may override the defaults, e.g. ``{"views": 12}``)."""
    counts = counts or {}

    def n(kind: str, default: int) -> int:
        value = int(counts.get(kind, default))
        if value < 1:
            raise CalibrationError(f"calibrate capture {step}: {kind} count must be at least 1, got {value}")
        return value

    if step == "intrinsics":
        return [Shot("views", n("views", 20), "hold the holed plate still, 0.8–2 m away, at a new place and tilt in the image")]
    if step == "extrinsics":
        shots = [Shot("background", 1, "clear the capture volume (no ball, nobody in view)")] if background else []
        return shots + [Shot("positions", n("positions", 4), "put the ball on its stand at the next marked floor position")]
    if step == "refine":
        return [Shot("background", 1, "clear the capture volume (no object, nobody in view)"),
                Shot("poses", n("poses", 6), "place the asymmetric object at a new position and orientation")]
    if step == "robot":
        return [Shot("background_ir", n("background_ir", 3), "take the effector (and its markers) out of view", ir=True),
                Shot("ir", n("ir", 3), "bring the effector with its markers into view and hold it still", ir=True),
                Shot("depth", 1, "keep the effector still")]
    raise CalibrationError(f"calibrate capture: step {step!r} cannot be captured from depth sensors "
                           f"(capturable: {', '.join(LIVE_STEPS)}; headset and reference come from their own devices)")


@dataclass(frozen=True)
class ShotCheck:
    """The verdict on one camera's frame: usable or not, and a sentence for the operator."""

    ok: bool
    message: str


def nominal_camera(name: str, size: tuple[int, int]) -> CameraCalibration:
    """Typical intrinsics for a depth image of ``size`` (Kinect v2 field of view 70.6° × 60°), for the shot checks."""
    width, height = size
    fx = width / 2 / np.tan(np.radians(70.6 / 2))
    fy = height / 2 / np.tan(np.radians(60.0 / 2))
    matrix = np.array([[fx, 0.0, width / 2], [0.0, fy, height / 2], [0.0, 0.0, 1.0]])
    return CameraCalibration(name, (width, height), matrix, np.zeros(5), np.zeros(3), np.zeros(3))


def _valid_fraction(depth: np.ndarray) -> float:
    return float((np.asarray(depth) > 0).mean())


def check_shot(step: str, kind: str, camera: CameraCalibration, image: np.ndarray, settings: CalibrationSettings,
               background: np.ndarray | None = None) -> ShotCheck:
    """Would ``step`` find what it needs in this one frame?  (A quick screen: see the module docstring.)"""
    image = np.asarray(image)
    if image.ndim != 2 or image.dtype != np.uint16:
        return ShotCheck(False, f"frame is {image.dtype} {image.shape}, expected a uint16 depth or IR image")
    if kind in ("background", "depth", "poses"):
        frac = _valid_fraction(image)
        ok = frac >= MIN_VALID_FRACTION
        return ShotCheck(ok, f"{frac:.0%} of pixels have depth" + ("" if ok else " — too few (sunlight? lens covered?)"))
    if kind == "views":
        from calibration.intrinsics import PlateGeometry, detect_plate

        plate = PlateGeometry(settings.plate_cols, settings.plate_rows, settings.plate_spacing, settings.plate_hole_radius,
                              settings.plate_thickness)
        found = detect_plate(image, plate, settings.plate_min_holes)
        holes = settings.plate_cols * settings.plate_rows
        if found is None:
            return ShotCheck(False, f"the plate's {settings.plate_cols}×{settings.plate_rows} grid is not found — bring the whole plate into view, face on")
        return ShotCheck(True, f"plate found ({len(found.centres)} of {holes} holes)")
    if kind == "positions":
        from calibration.extrinsics import locate_sphere

        try:
            fit = locate_sphere(camera, image, np.random.default_rng(settings.seed), settings.sphere_radius, settings.sphere_inlier_band,
                                background=background, min_points=settings.sphere_min_points, confidence=settings.ransac_confidence,
                                max_iterations=settings.ransac_max_iterations)
        except CalibrationError as exc:
            return ShotCheck(False, f"no ball found ({exc})")
        return ShotCheck(True, f"ball found {np.linalg.norm(fit.centre):.2f} m away ({fit.inliers} surface points)")
    if kind in ("ir", "background_ir"):
        from calibration.markers import detect_markers

        blobs = detect_markers(camera, image, None, settings.ir_threshold, settings.marker_radius)
        if kind == "background_ir":
            return ShotCheck(True, f"{len(blobs)} bright marker-sized spot(s) without the effector (masked out later)")
        need = len(np.asarray(settings.marker_positions))
        ok = len(blobs) >= min(need, 2)
        return ShotCheck(ok, f"{len(blobs)} marker-sized blob(s) seen" + ("" if ok else f" — the effector's {need} markers should show"))
    raise CalibrationError(f"calibrate capture {step}: unknown frame kind {kind!r}")


#: Frame kinds whose i-th frames of every camera show the same scene (so every camera must have as many).
SHARED_KINDS = ("positions", "poses", "ir")


def merge_captures(folder: str | os.PathLike, parts: list[str | os.PathLike]) -> Path:
    """One capture folder from captures of the same step made on several sensor PCs (one camera or more each).

    Each sensor PC records its own cameras with ``rehabvr calibrate capture``; the sphere positions (or object
    poses) must have been shot in the same order everywhere.  The merged ``capture.toml`` lists every camera;
    images are copied.  CalibrationError when the steps, the step-level values or the shared shot counts disagree,
    or a camera appears twice.
    """
    import shutil

    import tomli_w

    from calibration.captures import MANIFEST, FolderCapture, plain_value

    if len(parts) < 1:
        raise CalibrationError("calibrate merge: give at least one capture folder")
    captures = [FolderCapture(p) for p in parts]
    step = captures[0].step
    out = Path(folder)
    if out.exists() and any(out.iterdir()):
        raise CalibrationError(f"calibrate merge: {out} exists and is not empty")
    values: dict[str, Any] = {}
    kept: list[str] = []
    tables: list[dict] = []
    counts: dict[str, int] = {}
    for cap, part in zip(captures, parts):
        if cap.step != step:
            raise CalibrationError(f"calibrate merge: {part} holds a {cap.step!r} capture, {parts[0]} a {step!r} one")
        doc = cap.manifest
        kept += list(doc.pop("kept_despite_checks", []))
        for key, value in doc.items():
            if key in ("cameras", "step", "format"):
                continue
            if key in values and plain_value(values[key]) != plain_value(value):
                raise CalibrationError(f"calibrate merge: {part} has {key} = {value!r}, another capture {values[key]!r}")
            values[key] = value
        for name in cap.cameras():
            if any(t["name"] == name for t in tables):
                raise CalibrationError(f"calibrate merge: camera {name!r} is in two of the captures")
            table = cap.camera_table(name)
            for kind in SHARED_KINDS:
                n = len(table.get(kind, []) or [])
                if n and counts.setdefault(kind, n) != n:
                    raise CalibrationError(f"calibrate merge: camera {name!r} has {n} {kind} frames, another camera {counts[kind]} "
                                           "(every sensor PC must shoot the same positions, in the same order)")
            for files in list(table.values()):
                if isinstance(files, list) and files and all(isinstance(f, str) for f in files):
                    for f in files:
                        (out / f).parent.mkdir(parents=True, exist_ok=True)
                        shutil.copy2(cap.root / f, out / f)
            tables.append(table)
    if kept:
        values["kept_despite_checks"] = kept
    out.mkdir(parents=True, exist_ok=True)
    doc = {"step": step, "format": 1, **{k: plain_value(v) for k, v in values.items()}, "cameras": tables}
    (out / MANIFEST).write_text(tomli_w.dumps(doc), encoding="utf-8")
    return out / MANIFEST


Prompt = Callable[[str], str]


def record_capture(step: str, sensors: list[DepthSensor], folder: str | os.PathLike, settings: CalibrationSettings,
                   cameras: dict[str, CameraCalibration] | None = None, prompt: Prompt = input,
                   say: Callable[[str], None] = print, counts: dict[str, int] | None = None, max_attempts: int = 3,
                   values: dict[str, Any] | None = None, background: bool = True) -> Path:
    """Capture ``step`` from live ``sensors`` into ``folder`` (its ``capture.toml`` path is returned).

    prompt : asks the operator (before each shot: Enter to take it; after a failed check: retake or keep)
    say : prints a line for the operator
    cameras : intrinsics for the checks by sensor name (default: ``nominal_camera``)
    max_attempts : tries per shot before the capture stops with CalibrationError (a bad shot is never kept silently;
        answering "k" keeps it anyway, noted in the manifest)
    values : step-level values for the manifest (e.g. ``T_robot_effector``); the step's geometry from ``settings``
        is added (plate, sphere)
    """
    if not sensors:
        raise CalibrationError(f"calibrate capture {step}: no sensor to capture from")
    shots = plan_for(step, counts, background)
    writer = CaptureWriter(folder, step)
    cameras = dict(cameras or {})
    kept_bad: list[str] = []
    backgrounds: dict[str, np.ndarray] = {}
    for shot in shots:
        for i in range(shot.count):
            label = f"{shot.kind} {i + 1} of {shot.count}"
            for attempt in range(1, max_attempts + 1):
                prompt(f"[{step}] {label}: {shot.instruction}, then press Enter ")
                frames = {s.name: (s.grab_ir() if shot.ir else s.grab_depth()) for s in sensors}
                verdicts = {}
                for name, image in frames.items():
                    cam = cameras.get(name) or nominal_camera(name, (image.shape[1], image.shape[0]))
                    cameras[name] = cam
                    verdicts[name] = check_shot(step, shot.kind, cam, image, settings, backgrounds.get(name))
                    say(f"  {name}: {'ok' if verdicts[name].ok else 'BAD'} — {verdicts[name].message}")
                bad = [n for n, v in verdicts.items() if not v.ok]
                if not bad:
                    break
                answer = prompt(f"  {', '.join(bad)}: retake this shot (Enter) or keep it anyway (k)? ").strip().lower()
                if answer == "k":
                    kept_bad += [f"{n} {label}: {verdicts[n].message}" for n in bad]
                    break
                if attempt == max_attempts:
                    raise CalibrationError(f"calibrate capture {step}: {label} failed {max_attempts} times "
                                           f"({'; '.join(f'{n}: {verdicts[n].message}' for n in bad)}); nothing more written")
            for name, image in frames.items():
                stem = "background" if shot.kind == "background" else None
                writer.add(name, shot.kind, image, stem=stem)
                if shot.kind == "background":
                    backgrounds[name] = image
    geometry: dict[str, Any] = {}
    if step == "intrinsics":
        geometry["plate"] = {"cols": settings.plate_cols, "rows": settings.plate_rows, "spacing": settings.plate_spacing}
    if step == "extrinsics":
        geometry.update(sphere_radius=settings.sphere_radius, sphere_centre_height=settings.sphere_centre_height)
    if kept_bad:
        geometry["kept_despite_checks"] = kept_bad
    return writer.close(**geometry, **(values or {}))
