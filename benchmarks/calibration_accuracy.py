"""Calibration accuracy of the realistic chain on captures from two generators, and whether the 95 % bounds tell the truth.

The chain is what an operator runs, step by step, on capture folders (the same
``calibration.steps`` functions the CLI calls, nothing forced): estimated
intrinsics → coarse extrinsics from the ball (no background frame: the ball is
found in the clutter) → refine (no background) → robot.  Every figure is
compared with the lab's ``truth.toml``.

Labs (each written once under ``--work``, reused when already there):

- ``synth``: the project's generator (``calibration.synth_captures``, written
  together with the steps);
- ``tof-nominal``, ``tof-hard``: the independent ray-cast ToF/IR generator
  (``calibration.tofsim``), its nominal and hard scenes, with the scene's own
  rehabvr.toml (marker drawing).

Targets (issue 16): every camera ≤ 5 mm / 0.25° after the chain, robot ≤ 2 mm /
0.2°, focal ≤ 0.3 %, principal point ≤ 1.5 px, depth offset ≤ 2 mm — printed
PASS/MISS per row, the worst camera of each lab.

``--coverage`` then pools every (camera, step, quantity) of every lab run and
prints, per quantity, how often the step's reported 95 % bound covers the true
error (goal ≥ 90 %) and how often a PASS of the step's own threshold hid a true
error above that threshold (goal: never).

    nice -n 5 .venv/bin/python benchmarks/calibration_accuracy.py --labs synth,tof-nominal,tof-hard --seeds 13 [--coverage]

A lab takes minutes of CPU to write (the tof generator most); the steps take
about a minute per lab.  Seeds used to tune the steps' settings during
development: 0-3 (tests, the previous session), 11 and 12 (this session: view rejection, the joint-fit guard, sphere_max_radius_error_mm) — quote others (13 was held out).
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.config import load_config  # noqa: E402
from calibration.captures import FolderCapture  # noqa: E402
from calibration.files import Calibration, load_calibration, save_calibration  # noqa: E402
from calibration.intrinsics import corner_ray_error_px  # noqa: E402
from calibration.rigid import pose_difference  # noqa: E402
from calibration.steps import run_extrinsics, run_intrinsics, run_refine, run_robot  # noqa: E402
from tracking.errors import CalibrationError  # noqa: E402

LABS = ("synth", "tof-nominal", "tof-hard")
#: (row, target, unit) of the chain table.
TARGETS = {"focal": (0.3, "%"), "principal point": (1.5, "px"), "depth offset": (2.0, "mm"), "corner rays": (None, "px"),
           "coarse camera position": (None, "mm"), "coarse camera rotation": (None, "deg"),
           "camera position": (5.0, "mm"), "camera rotation": (0.25, "deg"),
           "robot position": (2.0, "mm"), "robot rotation": (0.2, "deg")}


@dataclass
class Case:
    """One reported 95 % bound against its true error: step, quantity, camera, bound, error, the step's threshold on
    that bound (None: none) and whether that check passed."""

    lab: str
    step: str
    quantity: str
    camera: str
    bound: float
    error: float
    threshold: float | None


class NoBackground:
    """A capture folder read without its empty-scene frames (the documented format makes them optional)."""

    def __init__(self, source: FolderCapture):
        self._s = source
        self.step = source.step

    def cameras(self):
        return self._s.cameras()

    def frames(self, camera, kind):
        return [] if kind == "background" else self._s.frames(camera, kind)

    def value(self, key, default=None):
        return self._s.value(key, default)

    def camera_value(self, camera, key, default=None):
        get = getattr(self._s, "camera_value", None)
        return default if get is None else get(camera, key)


def write_lab(kind: str, seed: int, folder: Path) -> None:
    """Write a lab's captures under ``folder`` unless its truth.toml is already there."""
    if (folder / "truth.toml").is_file():
        return
    from calibration.settings import CalibrationSettings

    t0 = time.perf_counter()
    if kind == "synth":
        from calibration.synth_captures import write_synthetic_captures

        write_synthetic_captures(folder, CalibrationSettings(), seed)
    else:
        from calibration.tofsim import write_tof_captures

        write_tof_captures(folder, CalibrationSettings(), seed, scene=kind.split("-", 1)[1])
    print(f"  wrote {folder} in {time.perf_counter() - t0:.0f} s", flush=True)


def _bound(report, label: str) -> float:
    for c in report.checks:
        if c.label == label:
            return float(c.value)
    return float("nan")


def run_chain(kind: str, seed: int, folder: Path, rows: list, cases: list[Case]) -> None:
    """The four steps on one lab; appends (lab, row, value) to ``rows`` and bound/error cases to ``cases``."""
    lab = f"{kind} s{seed}"
    config = folder / "rehabvr.toml"
    settings = load_config(config if config.is_file() else None).calibration
    truth = load_calibration(folder / "truth.toml")
    calib = Calibration()

    def step(name, runner, **kw):
        source = FolderCapture(folder / name, name)
        if name in ("extrinsics", "refine"):
            source = NoBackground(source)
        rep = runner(source, calib, settings, **kw)
        fails = "; ".join(f"{c.label} {c.value:.3g} {c.unit}" for c in rep.failures)
        print(f"  {name}: {'passed' if rep.passed else 'FAILED (' + fails + ')'} — {rep.outcome}", flush=True)
        for n in rep.notes:
            if "refused" in n or "dropped" in n or "not found" in n:
                print(f"    {n}")
        return rep

    try:
        rep = step("intrinsics", run_intrinsics)
    except CalibrationError as exc:
        print(f"  intrinsics: ERROR {exc}")
        return
    calib = rep.calibration
    worst = {"focal": 0.0, "principal point": 0.0, "depth offset": 0.0, "corner rays": 0.0}
    for cam in calib.cameras:
        t = truth.camera(cam.name)
        meta = calib.metadata["intrinsics"][cam.name]
        focal = 100 * max(abs(cam.matrix[0, 0] / t.matrix[0, 0] - 1), abs(cam.matrix[1, 1] / t.matrix[1, 1] - 1))
        pp = float(np.hypot(*(cam.matrix[:2, 2] - t.matrix[:2, 2])))
        off = abs(cam.depth_offset - t.depth_offset) * 1000
        corner = corner_ray_error_px(cam, t)
        for q, err, key, thr in (("focal", focal, "focal_bound_pct", settings.intrinsics_max_focal_error_pct),
                                 ("principal point", pp, "principal_bound_px", settings.intrinsics_max_principal_error_px),
                                 ("depth offset", off, "depth_offset_bound_mm", settings.depth_offset_max_error_mm),
                                 ("corner rays", corner, "corner_bound_px", settings.intrinsics_max_corner_error_px)):
            worst[q] = max(worst[q], err)
            cases.append(Case(lab, "intrinsics", q, cam.name, float(meta[key]), err, thr))
    rows += [(lab, q, v) for q, v in worst.items()]

    for name, runner, pos, rot in (("extrinsics", run_extrinsics, "coarse camera position", "coarse camera rotation"),
                                   ("refine", run_refine, "camera position", "camera rotation")):
        try:
            rep = step(name, runner)
        except CalibrationError as exc:
            print(f"  {name}: ERROR {exc}")
            return
        if rep.writes:
            calib = rep.calibration
        ext = calib.metadata.get("extrinsics", {}).get("cameras", {})
        errs = []
        for cam in calib.cameras:
            dm, ddeg = pose_difference(cam.T_world_camera, truth.camera(cam.name).T_world_camera)
            errs.append((dm * 1000, ddeg))
            b = ext.get(cam.name, {})
            cases.append(Case(lab, name, "camera position", cam.name, float(b.get("position_bound_mm", np.nan)), dm * 1000,
                              settings.extrinsics_max_position_error_mm))
            cases.append(Case(lab, name, "camera rotation", cam.name, float(b.get("rotation_bound_deg", np.nan)), ddeg,
                              settings.extrinsics_max_rotation_error_deg))
        rows += [(lab, pos, max(e[0] for e in errs)), (lab, rot, max(e[1] for e in errs))]
    # kept for diagnosis (the robot step alone on the chain's cameras); rewritten by every run
    save_calibration(calib, folder / "chain-calibration.toml")
    try:
        rep = step("robot", run_robot)
    except CalibrationError as exc:
        print(f"  robot: ERROR {exc}")
        return
    dm, ddeg = pose_difference(rep.calibration.robot.T_world_robot, truth.robot.T_world_robot)
    rows += [(lab, "robot position", dm * 1000), (lab, "robot rotation", ddeg)]
    cases.append(Case(lab, "robot", "robot position", "-", _bound(rep, "T_world_robot position error bound (95 %)"), dm * 1000,
                      settings.robot_max_position_error_mm))
    cases.append(Case(lab, "robot", "robot rotation", "-", _bound(rep, "T_world_robot rotation error bound (95 %)"), ddeg,
                      settings.robot_max_rotation_error_deg))


def print_table(rows: list, labs: list[str]) -> int:
    print("\nrealistic chain (estimated intrinsics → ball without background → refine → robot), worst camera per lab")
    print(f"  {'figure':<24s}" + "".join(f"{lab:>16s}" for lab in labs) + "   target")
    misses = 0
    for q, (target, unit) in TARGETS.items():
        cells = []
        for lab in labs:
            v = [r[2] for r in rows if r[0] == lab and r[1] == q]
            if not v:
                # the step did not run (an earlier step stopped the chain): a target not met
                misses += target is not None
                cells.append(f"{'—':>11s}{' MISS' if target is not None else '':<5s}")
                continue
            verdict = "" if target is None else (" PASS" if v[0] <= target else " MISS")
            misses += verdict == " MISS"
            cells.append(f"{v[0]:>11.3f}{verdict:<5s}")
        limit = "" if target is None else f"≤ {target:g} {unit}"
        print(f"  {q + ' (' + unit + ')':<24s}" + "".join(cells) + f"   {limit}")
    return misses


def print_coverage(cases: list[Case]) -> None:
    print("\n95 % bounds against the true error (every camera of every lab run; goal: covered ≥ 90 %, no PASS hiding an "
          "error above the threshold)")
    print(f"  {'step / quantity':<36s}{'cases':>6s}{'covered':>9s}{'median error/bound':>20s}{'PASS hiding':>13s}  threshold")
    keys = list(dict.fromkeys((c.step, c.quantity) for c in cases))
    for step, q in keys:
        cs = [c for c in cases if (c.step, c.quantity) == (step, q) and np.isfinite(c.bound)]
        if not cs:
            print(f"  {step + ' ' + q:<36s}{'0':>6s}   (no bound reported)")
            continue
        covered = np.mean([c.error <= c.bound for c in cs]) * 100
        ratio = np.median([c.error / c.bound for c in cs if c.bound > 0]) if any(c.bound > 0 for c in cs) else np.nan
        hiding = [c for c in cs if c.threshold is not None and c.bound <= c.threshold and c.error > c.threshold]
        thr = "—" if cs[0].threshold is None else f"{cs[0].threshold:g}"
        print(f"  {step + ' ' + q:<36s}{len(cs):>6d}{covered:>8.0f}%{ratio:>20.2f}{len(hiding):>13d}  {thr}")
        for c in hiding:
            print(f"      {c.lab} {c.camera}: bound {c.bound:.3g} passed, true error {c.error:.3g}")
    missed = [c for c in cases if np.isfinite(c.bound) and c.error > c.bound]
    for c in missed:
        print(f"    not covered: {c.lab} {c.step} {c.quantity} {c.camera}: bound {c.bound:.3g}, true error {c.error:.3g}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--labs", default=",".join(LABS), help=f"comma-separated, of {', '.join(LABS)} (default: all)")
    parser.add_argument("--seeds", default="13", help="comma-separated lab seeds (default 13; 0-3, 11 and 12 were used for tuning)")
    parser.add_argument("--work", default="/tmp/rehabvr-calibration-bench", help="where the labs are written and kept")
    parser.add_argument("--coverage", action="store_true", help="also print the bound-coverage table over every lab run")
    args = parser.parse_args()
    labs = [s.strip() for s in args.labs.split(",") if s.strip()]
    bad = [k for k in labs if k not in LABS]
    if bad:
        parser.error(f"unknown lab {bad[0]!r}")
    seeds = [int(s) for s in args.seeds.split(",")]
    t0, c0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF)
    rows: list = []
    cases: list[Case] = []
    for seed in seeds:
        for kind in labs:
            folder = Path(args.work) / f"{kind}-s{seed}"
            print(f"{kind} seed {seed} ({folder})", flush=True)
            try:
                write_lab(kind, seed, folder)
            except RuntimeError as exc:
                # the generator found no layout for this seed: every row of the lab is a miss
                print(f"  lab not written: {exc}", flush=True)
                continue
            run_chain(kind, seed, folder, rows, cases)
    misses = print_table(rows, [f"{kind} s{seed}" for seed in seeds for kind in labs])
    if args.coverage:
        print_coverage(cases)
    c1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu = c1.ru_utime + c1.ru_stime - c0.ru_utime - c0.ru_stime
    print(f"\n{misses} target(s) missed; wall {time.perf_counter() - t0:.0f} s, CPU {cpu:.0f} s (shared machine: wall is not a speed figure)")
    return 1 if misses else 0


if __name__ == "__main__":
    raise SystemExit(main())
