"""``rehabvr calibrate``: the calibration steps, run from capture folders (or live sensors).

    rehabvr calibrate synth --output DIR            # synthetic captures + truth.toml
    rehabvr calibrate intrinsics DIR/intrinsics     # K, distortion, depth_offset per camera
    rehabvr calibrate extrinsics DIR/extrinsics     # coarse poses from the sphere
    rehabvr calibrate refine DIR/refine             # ICP against the reference camera
    rehabvr calibrate robot DIR/robot               # T_world_robot from the effector markers
    rehabvr calibrate headset DIR/headset           # yaw offset θ0 (+ head-to-eye offset)
    rehabvr calibrate reference DIR/reference       # marker system → world, for validation
    rehabvr calibrate check DIR/extrinsics          # re-measure sphere residuals

Every step prints a quality table with PASS/FAIL against the ``[calibration]``
thresholds and updates calibration.toml only when every check passes (other
tables are kept).  ``--compare truth.toml`` prints the error against a known truth.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from app.config import load_config
from calibration.captures import FolderCapture, open_live_sensors
from calibration.files import Calibration, load_calibration, save_calibration
from calibration.rigid import pose_difference
from calibration.steps import StepReport, run_check, run_extrinsics, run_headset, run_intrinsics, run_reference, run_refine, run_robot
from tracking.errors import CalibrationError

STEP_HELP = {
    "intrinsics": "depth intrinsics and depth offset from holed-plate views",
    "extrinsics": "coarse camera poses from the sphere at 3+ positions (defines the world frame)",
    "refine": "ICP refinement of the camera poses against a reference camera",
    "robot": "cable-robot frame (T_world_robot) from the effector's three IR markers",
    "headset": "headset yaw offset θ0 with the headset held along world +X",
    "reference": "rigid transform from a reference marker system to the world",
    "check": "re-measure the sphere-centre agreement of the current calibration (writes nothing)",
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="calibrate the cameras, robot and headset (thesis §2.2)",
                       description="Run one calibration step from a capture folder; see docs/calibration.md for the full walkthrough.")
    steps = p.add_subparsers(dest="step", metavar="STEP", required=True)
    for name, text in STEP_HELP.items():
        s = steps.add_parser(name, help=text, description=text)
        s.add_argument("capture", nargs="?", help="capture folder (with capture.toml)")
        s.add_argument("--live", action="store_true", help="capture from the live sensors instead of a folder")
        s.add_argument("--calibration", metavar="FILE", help="calibration.toml to read and update (default: [calibration] file)")
        s.add_argument("--config", metavar="FILE", help="rehabvr.toml with the [calibration] thresholds")
        s.add_argument("--compare", metavar="TRUTH", help="also print the error against a known calibration (e.g. synth's truth.toml)")
        s.add_argument("--dry-run", action="store_true", help="report only; never write the calibration")
        if name == "refine":
            s.add_argument("--reference", metavar="CAMERA", help="reference camera (default: the first)")
        if name == "headset":
            s.add_argument("--head-to-eye", nargs=3, type=float, metavar=("X", "Y", "Z"), help="measured head-joint → eyes offset, metres (head frame)")
        s.set_defaults(func=run)
    s = steps.add_parser("synth", help="write synthetic capture folders for every step plus truth.toml",
                         description="Render a complete set of synthetic Kinect v2 captures with known truth (see docs/calibration.md).")
    s.add_argument("--output", required=True, metavar="DIR", help="folder to create")
    s.add_argument("--seed", type=int, default=0, help="random seed")
    s.add_argument("--cameras", type=int, default=4, help="number of Kinects")
    s.add_argument("--views", type=int, default=20, help="plate views per camera")
    s.add_argument("--positions", type=int, default=4, help="sphere positions")
    s.add_argument("--config", metavar="FILE", help="rehabvr.toml whose [calibration] geometry to use")
    s.set_defaults(func=run_synth)


def _settings(args: argparse.Namespace):
    return load_config(args.config).calibration


def run_synth(args: argparse.Namespace) -> int:
    from rich.console import Console

    from calibration.synth_captures import write_synthetic_captures

    console = Console()
    with console.status("rendering synthetic captures…") as status:
        truth = write_synthetic_captures(args.output, _settings(args), args.seed, args.cameras, args.views, args.positions,
                                         progress=lambda m: status.update(m))
    print(f"wrote synthetic captures to {args.output}/ (intrinsics, extrinsics, refine, robot, headset, reference) and {truth}")
    return 0


def _load_or_empty(path: Path, step: str) -> Calibration:
    if path.exists():
        return load_calibration(path, require_cameras=False)
    if step != "intrinsics":
        raise CalibrationError(f"{path} does not exist: start with `rehabvr calibrate intrinsics`")
    return Calibration()


def print_report(report: StepReport) -> None:
    """The quality table of one step."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=f"calibrate {report.step}")
    for col in ("check", "value", "limit", "result"):
        table.add_column(col, justify="right" if col in ("value", "limit") else "left")
    for c in report.checks:
        result = {None: "", True: "[green]PASS[/]", False: "[red]FAIL[/]"}[c.passed]
        limit = "" if c.limit is None else f"≤ {c.limit:.3g} {c.unit}"
        table.add_row(escape(c.label), f"{c.value:.3f} {c.unit}".rstrip(), limit, result)
    console = Console()
    console.print(table)
    for note in report.notes:
        console.print(f"  {escape(note)}")


def _compare(report: StepReport, truth_path: str) -> None:
    truth = load_calibration(truth_path)
    calib = report.calibration
    if report.step in ("intrinsics", "extrinsics", "refine", "check"):
        for cam in calib.cameras:
            try:
                t = truth.camera(cam.name)
            except CalibrationError:
                continue
            if report.step == "intrinsics":
                f_err = abs(cam.matrix[0, 0] / t.matrix[0, 0] - 1) * 100
                pp = float(np.hypot(*(cam.matrix[:2, 2] - t.matrix[:2, 2])))
                print(f"  vs truth {cam.name}: focal {f_err:.3f} %, principal point {pp:.2f} px, depth offset "
                      f"{abs(cam.depth_offset - t.depth_offset) * 1000:.2f} mm")
            else:
                dm, ddeg = pose_difference(cam.T_world_camera, t.T_world_camera)
                print(f"  vs truth {cam.name}: position {dm * 1000:.2f} mm, rotation {ddeg:.3f}°")
    elif report.step == "robot":
        dm, ddeg = pose_difference(calib.robot.T_world_robot, truth.robot.T_world_robot)
        print(f"  vs truth T_world_robot: {dm * 1000:.2f} mm, {ddeg:.3f}°")
    elif report.step == "headset":
        print(f"  vs truth yaw offset: {np.degrees(abs(calib.headset.yaw_offset - truth.headset.yaw_offset)):.3f}°")
    elif report.step == "reference":
        est = np.asarray(calib.metadata["reference"]["T_world_reference"])
        dm, ddeg = pose_difference(est, np.asarray(truth.metadata["truth"]["T_world_reference"]))
        print(f"  vs truth T_world_reference: {dm * 1000:.2f} mm, {ddeg:.3f}°")


RUNNERS = {"intrinsics": run_intrinsics, "extrinsics": run_extrinsics, "refine": run_refine, "robot": run_robot,
           "headset": run_headset, "reference": run_reference, "check": run_check}


def run(args: argparse.Namespace) -> int:
    settings = _settings(args)
    path = Path(args.calibration or settings.file)
    calib = _load_or_empty(path, args.step)
    if args.live:
        open_live_sensors([c.name for c in calib.cameras])  # raises DeviceError explaining what is missing
    if not args.capture:
        raise CalibrationError(f"calibrate {args.step}: give a capture folder (or --live)")
    source = FolderCapture(args.capture, "extrinsics" if args.step == "check" else args.step)
    extra = {}
    if args.step == "refine":
        extra["reference"] = args.reference
    if args.step == "headset" and args.head_to_eye:
        extra["head_to_eye"] = tuple(args.head_to_eye)
    report = RUNNERS[args.step](source, calib, settings, **extra)
    print_report(report)
    if args.compare:
        _compare(report, args.compare)
    if not report.writes:
        return 0 if report.passed else 1
    if not report.passed:
        print(f"calibrate {args.step}: FAILED — {path} left unchanged")
        return 1
    if args.dry_run:
        print(f"calibrate {args.step}: passed (dry run, {path} not written)")
        return 0
    save_calibration(report.calibration, path)
    print(f"calibrate {args.step}: passed — {path} updated")
    return 0
