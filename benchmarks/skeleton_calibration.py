"""Skeleton-based sensor monitoring and re-calibration (#18): detection of a bumped sensor, false alarms, re-calibration.

Held-out conditions only are reported.  Sets (printed at the start):
- **tuning set**: lab (sensor bias draw) 611, subjects/seeds 211–230 — the only takes looked at while choosing the
  detector's thresholds and the fit's settings (``--tuning`` runs it instead of the evaluation set);
- **evaluation set**: labs 511 and 512 (part 3 also lab 513), subjects/seeds 311 onwards, never used to choose anything.
Every take is the "lab" scenario of ``benchmarks/fusion_accuracy.py`` (occlusion, mirroring, leg swaps, outliers,
dropouts, every systematic error of the simulator on, each sensor's calibration slightly off) or, where said,
"crowded" (a second person crossing the room).

Parts:
1. **False alarms**: every exercise, 60 s each, lab and crowded, correctly calibrated: alarms raised (target 0).
2. **Detection**: a random sensor bumped at 30 s of a 55 s take (the monitor learns its baseline over the first 20 s),
   in a random direction, by 3 cm / 2° (target: alarm
   within 5 s) and by 1.5 cm / 1° (within 20 s); the delay per take, and whether the right sensor was named.
3. **Re-calibration** of the bumped sensor from 20 s of walking or lifting after the bump (``calibrate skeleton``'s
   step, using the 30 s before the bump as the baseline): error of the move it finds (optical centre mm, degrees;
   target ≤ 10 mm / 0.5°), and against the sensor's true new pose, beside the error its calibration had before the
   bump; the error it makes where the subject is (the RMS displacement of the sensor's view of the subject, mm); whether the step's reported 95 % bound covered that error and whether the step
   accepted the result; the fused error of the 20 s after the bump with the old, the re-calibrated and the true pose
   (target: re-calibrated within 5 % of the true).
4. **First calibration of every sensor** (``calibrate skeleton --all``'s step, ``tracking.fusion.skeletonall.run_all``) from
   60 s of walking, lab scenario, no calibration used: each sensor's world pose against the truth placed in the
   step's world convention (floor Z = 0, the reference sensor's heading +X, origin below it; the reference turns from
   take to take), target ≤ 3 cm / 1.5° for every sensor; whether the step's reported 95 % bound covered the error
   and whether it accepted the result.  The tuning takes (lab 611, seeds 331–334) chose the pull's removal, the ankle
   height and the stance speed of the floor fit and the bound's systematic term; the evaluation takes (labs 511–513, seeds 431–434) chose
   nothing.  ``--all-duration`` changes the walk's length.

    .venv/bin/python benchmarks/skeleton_calibration.py [--quick] [--tuning] [--labs L ...] [--cache DIR] [--parts 1 2 3 4]
        [--all-duration S]

Simulated takes are cached (``--cache``, default a folder under /tmp) so the parts can be re-run.
"""

from __future__ import annotations

import argparse
import hashlib
import pickle
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibration.rigid import pose_difference  # noqa: E402
from tracking.sim.motion import EXERCISES  # noqa: E402

TUNING = {"labs": (611,), "seed0": 211}
#: part 3 also runs a third held-out lab (its coverage over 8 takes was too coarse a figure)
EVALUATION = {"labs": (511, 512), "seed0": 311, "recal_labs": (513,)}
BIG = (0.03, 2.0)
SMALL = (0.015, 1.0)
BUMP_AT = 30.0


@dataclass(frozen=True)
class Case:
    exercise: str
    seed: int
    lab: int
    duration: float
    crowded: bool = False
    bump_sensor: str = ""
    bump_at: float = 0.0
    bump_translation: tuple = (0.0, 0.0, 0.0)
    bump_rotation: tuple = (0.0, 0.0, 0.0)

    def key(self) -> str:
        return hashlib.sha1(repr(self).encode()).hexdigest()[:16]

    def label(self) -> str:
        b = f" bump {self.bump_sensor}@{self.bump_at:.0f}s" if self.bump_sensor else ""
        return f"{self.exercise:<15} {'crowded' if self.crowded else 'lab':<8} seed {self.seed} lab {self.lab}{b}"


def random_bump(rng: np.random.Generator, size: tuple[float, float]) -> tuple[tuple, tuple]:
    """A translation of size[0] m and a rotation of size[1] deg, each in a uniformly random direction."""
    t = rng.normal(size=3)
    r = rng.normal(size=3)
    return tuple(size[0] * t / np.linalg.norm(t)), tuple(size[1] * r / np.linalg.norm(r))


def simulate(case: Case):
    """(session as the system sees it, true calibration after the bump or None)."""
    from tracking.sim.bump import Bump, bump_session
    from tracking.sim.effects import SensorEffects
    from tracking.sim.session import simulate_session

    session = simulate_session(case.exercise, duration=case.duration, seed=case.seed, effects=SensorEffects(crossing=case.crowded),
                               calibration_error=True, subject=case.seed, bias_seed=case.lab)
    if not case.bump_sensor:
        return session, None
    session, moved = bump_session(session, Bump(case.bump_sensor, case.bump_at, case.bump_translation, case.bump_rotation))
    return session, moved


def observations(case: Case, cache: Path):
    """(SensorObservations with the calibration the system uses, session, moved camera) — cached."""
    path = cache / f"{case.key()}.pkl"
    if path.exists():
        with path.open("rb") as f:
            return pickle.load(f)
    from tracking.fusion.skeletonobs import sensor_observations
    from tracking.io.track import MocapRecording

    session, moved = simulate(case)
    obs = sensor_observations(MocapRecording(None, session.tracks), session.calibration_used)
    out = (obs, session, moved)
    with path.open("wb") as f:
        pickle.dump(out, f)
    return out


def run_monitor(obs, settings=None):
    """Feed the grid to a DriftMonitor as the live app would; [(time since start, alarm)]."""
    from tracking.fusion.drift import DriftMonitor, DriftSettings

    monitor = DriftMonitor(obs.names, settings or DriftSettings(), positions=obs.positions)
    t0 = obs.times[0]
    raised = []
    for i, t in enumerate(obs.times):
        for alarm in monitor.add(t, obs.observations[:, i], obs.quality[:, i]):
            raised.append((t - t0, alarm))
    return raised, monitor


def part_false_alarms(sets, cache: Path, duration: float, exercises) -> list[str]:
    misses = []
    print("\n1. false alarms, correctly calibrated takes (target: none)")
    total, alarms = 0.0, 0
    cpu = time.process_time()
    for lab in sets["labs"]:
        for crowded in (False, True):
            for i, ex in enumerate(exercises):
                case = Case(ex, sets["seed0"] + i + (100 if crowded else 0), lab, duration, crowded)
                obs, _, _ = observations(case, cache)
                raised, _ = run_monitor(obs)
                total += obs.times[-1] - obs.times[0]
                alarms += len(raised)
                for t, a in raised:
                    print(f"   FALSE ALARM {case.label()}: {a.sensor} at {t:.1f} s ({a.shift_m * 100:.1f} cm, {a.turn_deg:.2f}°)")
    print(f"   {alarms} false alarm(s) in {total / 60:.1f} min of takes ({'PASS' if alarms == 0 else 'FAIL'}); "
          f"monitor CPU {(time.process_time() - cpu) / max(total, 1e-9) * 1000:.0f} ms per second of take (simulation excluded)")
    if alarms:
        misses.append(f"false alarms: {alarms} in {total / 60:.1f} min")
    return misses


def part_detection(sets, cache: Path, exercises) -> list[str]:
    misses = []
    print("\n2. detection of a bumped sensor (alarm delay after the bump)")
    names = ("kinect_1", "kinect_2", "kinect_3", "kinect_4")
    for size, limit in ((BIG, 5.0), (SMALL, 20.0)):
        delays, wrong = [], 0
        for lab in sets["labs"]:
            rng = np.random.default_rng(lab * 7 + int(size[0] * 1000))
            for i, ex in enumerate(exercises):
                sensor = names[int(rng.integers(4))]
                t, r = random_bump(rng, size)
                case = Case(ex, sets["seed0"] + 40 + i, lab, BUMP_AT + 25.0, False, sensor, BUMP_AT, t, r)
                obs, _, _ = observations(case, cache)
                raised, _ = run_monitor(obs)
                hits = [(tt, a) for tt, a in raised if a.sensor == sensor and tt >= BUMP_AT]
                others = [(tt, a) for tt, a in raised if a.sensor != sensor]
                wrong += len(others)
                delay = hits[0][0] - BUMP_AT if hits else np.inf
                delays.append(delay)
                print(f"   {size[0] * 100:.1f} cm / {size[1]:.1f}°  {case.label()}: "
                      + (f"alarm after {delay:.1f} s" if hits else "NOT DETECTED") + (f"; {len(others)} alarm(s) on other sensors" if others else ""))
        d = np.array(delays)
        ok = np.isfinite(d) & (d <= limit)
        print(f"   {size[0] * 100:.1f} cm / {size[1]:.1f}°: detected within {limit:.0f} s in {ok.sum()} of {len(d)} takes "
              f"(delay median {np.median(d[np.isfinite(d)]) if np.isfinite(d).any() else float('nan'):.1f} s, worst "
              f"{d.max():.1f} s); alarms on unbumped sensors: {wrong}")
        if not ok.all() or wrong:
            misses.append(f"detection {size[0] * 100:.1f} cm/{size[1]:.1f}°: {ok.sum()}/{len(d)} within {limit:.0f} s, {wrong} wrong-sensor alarms")
    return misses


def part_recalibration(sets, cache: Path, fused: bool = True, baseline_s: float = BUMP_AT, window_s: float = 20.0) -> list[str]:
    """Re-calibrate the bumped sensor with the step ``calibrate skeleton`` and the operator window run
    (``app.skeletoncal.skeleton_step``: the 30 s before the bump as the baseline, the view bias fitted on it removed from
    both windows, the step's bound and refusal rules); its pose error, whether its reported 95 % bound covered that
    error, and the fused error of the 20 s after the bump with the old, the re-calibrated and the true pose.

    Two pose errors are printed.  The step re-estimates the *move* relative to the calibration the sensor had (the
    others' consensus is in the frame of their own, slightly wrong, calibrations, and the baseline cancels the sensor's
    lasting disagreement, its calibration error included): its target is the pre-bump calibration carried along by the
    true bump.  The error against the sensor's true pose adds the sphere calibration's own error of that sensor (the
    simulated lab's calibrations are off by 0.5° / 1 cm σ per sensor), printed beside it.

    baseline_s, window_s : the seconds before the bump (the bump's time) and after it that the step is given (defaults:
    the issue's 20 s after a bump at 30 s); other values simulate takes of their own."""
    from app.skeletoncal import skeleton_step
    from calibration.skeleton import with_sensor_pose

    misses = []
    labs = tuple(sets["labs"]) + tuple(sets.get("recal_labs", ()))
    print(f"\n3. re-calibration of the bumped sensor from {window_s:.0f} s after the bump (baseline: the {baseline_s:.0f} s before), labs "
          f"{', '.join(map(str, labs))}")
    rows = []
    for lab in labs:
        rng = np.random.default_rng(lab * 13)
        for i, ex in enumerate(("walking", "lifting", "walking", "lifting")):
            sensor = ("kinect_1", "kinect_2", "kinect_3", "kinect_4")[int(rng.integers(4))]
            t, r = random_bump(rng, BIG)
            case = Case(ex, sets["seed0"] + 80 + i, lab, baseline_s + window_s + 1.0, False, sensor, baseline_s, t, r)
            obs, session, moved = observations(case, cache)
            used = session.calibration_used.camera(sensor).T_world_camera
            true_old = session.calibration.camera(sensor).T_world_camera
            before, after = obs.window(0.0, baseline_s - 0.5), obs.window(baseline_s + 0.5, window_s)
            report = skeleton_step(session.calibration_used, obs.names, (after.times, after.observations, after.quality), sensor,
                                   (before.times, before.observations, before.quality))
            rel = report.calibration.camera(sensor).T_world_camera
            # the step's target: the calibration it had, carried along by the true bump (T_new T_old⁻¹ · T_used)
            target = moved.T_world_camera @ np.linalg.inv(true_old) @ used
            dm, ddeg = pose_difference(rel, target)
            tm, tdeg = pose_difference(rel, moved.T_world_camera)
            pm, pdeg = pose_difference(used, true_old)
            bound_m, bound_deg = report.values["bound_m"], report.values["bound_deg"]
            subject = _view_error(rel, target, after.observations[obs.index(sensor)])
            covered = dm <= bound_m and ddeg <= bound_deg
            if fused:
                f = {name: _fused_error_after(session, with_sensor_pose(session.calibration_used, sensor, pose), baseline_s, window_s)
                     for name, pose in (("old", used), ("recal", rel), ("true", moved.T_world_camera))}
            else:
                f = {"old": np.nan, "recal": np.nan, "true": np.nan}
            rows.append((dm, ddeg, subject, bound_m, bound_deg, covered, report.passed, f["old"], f["recal"], f["true"], tm, tdeg, pm, pdeg))
            print(f"   {case.label()}: move {dm * 1000:.1f} mm / {ddeg:.2f}° (at the subject {subject * 1000:.1f} mm); reported "
                  f"±{bound_m * 1000:.1f} mm / ±{bound_deg:.2f}° ({'covers' if covered else 'does NOT cover'} it); true pose "
                  f"{tm * 1000:.1f} mm / {tdeg:.2f}° (its calibration before the bump was off {pm * 1000:.1f} mm / {pdeg:.2f}°)"
                  + (f"; fused error after the bump {f['old']:.2f} cm old, {f['recal']:.2f} re-calibrated, {f['true']:.2f} true pose"
                     if fused else "")
                  + ("  accepted" if report.passed else "  REFUSED: " + (report.values["problems"] or ("",))[0]))
    a = np.array(rows, dtype=float)
    ok = (a[:, 0] <= 0.010) & (a[:, 1] <= 0.5)
    ok_true = (a[:, 10] <= 0.010) & (a[:, 11] <= 0.5)
    accepted = a[:, 6] > 0
    print(f"   move error: optical centre {a[:, 0].min() * 1000:.1f}–{a[:, 0].max() * 1000:.1f} mm, rotation {a[:, 1].min():.2f}–"
          f"{a[:, 1].max():.2f}°, at the subject {a[:, 2].min() * 1000:.1f}–{a[:, 2].max() * 1000:.1f} mm; within 10 mm / 0.5° in "
          f"{ok.sum()} of {len(a)} takes (walking {ok[0::2].sum()} of {len(a) // 2}, lifting {ok[1::2].sum()} of {len(a) // 2})")
    print(f"   against the true pose: {a[:, 10].min() * 1000:.1f}–{a[:, 10].max() * 1000:.1f} mm, {a[:, 11].min():.2f}–{a[:, 11].max():.2f}°, "
          f"within 10 mm / 0.5° in {ok_true.sum()} of {len(a)} (the sensors' calibration before the bump: {a[:, 12].min() * 1000:.1f}–"
          f"{a[:, 12].max() * 1000:.1f} mm, {a[:, 13].min():.2f}–{a[:, 13].max():.2f}°)")
    print(f"   reported 95 % bounds cover the move error in {int(a[:, 5].sum())} of {len(a)} takes; the step accepts {int(accepted.sum())} "
          f"of {len(a)} (accepted and off by more than 10 mm / 0.5°: {int((accepted & ~ok).sum())})")
    if not ok.all():
        misses.append(f"re-calibration: {ok.sum()}/{len(a)} moves within 10 mm / 0.5° (optical centre up to {a[:, 0].max() * 1000:.0f} mm, "
                      f"{a[:, 1].max():.2f}°); true pose {ok_true.sum()}/{len(a)}")
    if a[:, 5].mean() < 0.9:
        misses.append(f"bound covers {int(a[:, 5].sum())}/{len(a)} (target 90 %)")
    if fused:
        ratio = a[:, 8] / a[:, 9]
        print(f"   fused error after the bump, re-calibrated / true pose: {ratio.min():.3f}–{ratio.max():.3f} (target ≤ 1.05, "
              f"{int((ratio <= 1.05).sum())} of {len(a)}); old / true pose: {(a[:, 7] / a[:, 9]).min():.3f}–{(a[:, 7] / a[:, 9]).max():.3f}")
        if (ratio > 1.05).any():
            misses.append(f"fused error after re-calibration up to {ratio.max():.2f} x that with the true pose (target 1.05)")
    if (accepted & ~ok).any():
        misses.append(f"{int((accepted & ~ok).sum())} re-calibration(s) accepted beyond 10 mm / 0.5°")
    return misses


#: Part 4: target of every sensor's world pose (m, deg), the walk's length (s) and the takes per lab.
ALL_TARGET = (0.03, 1.5)
ALL_DURATION = 60.0


def part_all_sensors(sets, takes: int, duration: float = ALL_DURATION) -> list[str]:
    """A first calibration of every sensor from 60 s of walking (``tracking.fusion.skeletonall.run_all`` on the sensors' own
    skeletons, as ``calibrate skeleton --all`` runs it), against the truth in the step's world convention."""
    from app.skeletoncal import all_sensor_views
    from calibration.files import Calibration
    from tracking.fusion.skeletonall import convention_world, run_all

    misses = []
    labs = tuple(sets["labs"]) + tuple(sets.get("recal_labs", ()))
    names = ("kinect_1", "kinect_2", "kinect_3", "kinect_4")
    print(f"\n4. first calibration of every sensor from {duration:.0f} s of walking (calibrate skeleton --all), labs "
          f"{', '.join(map(str, labs))}; target every sensor within {ALL_TARGET[0] * 100:.0f} cm / {ALL_TARGET[1]:.1f}°")
    rows = []
    cpu = time.process_time()
    for lab in labs:
        for i in range(takes):
            case = Case("walking", sets["seed0"] + 120 + i, lab, duration)
            session, _ = simulate(case)
            reference = names[i % len(names)]
            views, calib = all_sensor_views(session.tracks, Calibration())
            report = run_all(calib, views, reference)
            conv = convention_world(session.calibration.camera(reference).T_world_camera)
            errs = []
            for cam in report.calibration.cameras:
                m, deg = pose_difference(cam.T_world_camera, conv @ session.calibration.camera(cam.name).T_world_camera)
                errs.append((cam.name, m, deg, report.values["bound_m"][cam.name], report.values["bound_deg"][cam.name]))
            worst_m, worst_deg = max(e[1] for e in errs), max(e[2] for e in errs)
            # the reference's height error is the floor's (its X, Y are the convention's origin): what the ankle height sets
            height = (report.calibration.camera(reference).T_world_camera[2, 3]
                      - (conv @ session.calibration.camera(reference).T_world_camera)[2, 3])
            ok = worst_m <= ALL_TARGET[0] and worst_deg <= ALL_TARGET[1]
            covered = sum(e[1] <= e[3] and e[2] <= e[4] for e in errs)
            rows.append((worst_m, worst_deg, ok, covered, len(errs), report.passed, height))
            print(f"   {case.label()} reference {reference}: " + "; ".join(
                f"{n} {m * 1000:.0f} mm / {d:.2f}° (±{bm * 1000:.0f} / ±{bd:.2f})" for n, m, d, bm, bd in errs)
                + f" — worst {worst_m * 1000:.0f} mm / {worst_deg:.2f}° {'PASS' if ok else 'MISS'}; floor height {height * 1000:+.0f} mm; "
                + ("accepted" if report.passed else "REFUSED: " + (report.values["problems"] or ("a bound above its limit",))[0]))
    a = np.array(rows, dtype=float)
    ok = a[:, 2] > 0
    print(f"   every sensor within {ALL_TARGET[0] * 100:.0f} cm / {ALL_TARGET[1]:.1f}° in {int(ok.sum())} of {len(a)} takes; worst sensor "
          f"per take {a[:, 0].min() * 1000:.0f}–{a[:, 0].max() * 1000:.0f} mm, {a[:, 1].min():.2f}–{a[:, 1].max():.2f}°; reported 95 % "
          f"bounds cover {int(a[:, 3].sum())} of {int(a[:, 4].sum())} sensor poses; the step accepts {int(a[:, 5].sum())} of {len(a)} "
          f"(accepted and beyond the target: {int(((a[:, 5] > 0) & ~ok).sum())}); floor height error {a[:, 6].min() * 1000:+.0f}.."
          f"{a[:, 6].max() * 1000:+.0f} mm (median {np.median(a[:, 6]) * 1000:+.0f}); fit CPU {(time.process_time() - cpu) / len(a):.1f} s a take "
          "(simulation included)")
    if not ok.all():
        misses.append(f"--all: {int(ok.sum())}/{len(a)} takes with every sensor within {ALL_TARGET[0] * 100:.0f} cm / {ALL_TARGET[1]:.1f}° "
                      f"(worst {a[:, 0].max() * 1000:.0f} mm, {a[:, 1].max():.2f}°)")
    return misses


def _fused_error_after(session, calibration, bump_at: float = BUMP_AT, window_s: float = 20.0) -> float:
    """Mean joint error (cm) of the offline fusion of the whole take with ``calibration``, over the ``window_s`` after the bump."""
    from tracking.fusion.offline import fuse_recording
    from tracking.io.track import MocapRecording

    traj = fuse_recording(MocapRecording(None, session.tracks), calibration, rng=np.random.default_rng(0))
    keep = (traj.times >= session.start_time + bump_at + 0.5) & (traj.times <= session.start_time + bump_at + window_s + 0.5)
    truth = session.truth.at(traj.times[keep] - session.start_time)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return 100 * float(np.nanmean(np.linalg.norm(traj.positions[keep] - truth, axis=-1)))


def _view_error(estimate: np.ndarray, truth: np.ndarray, own: np.ndarray) -> float:
    """RMS displacement of the sensor's view of the subject caused by the pose error, m."""
    pts = own[np.isfinite(own).all(axis=-1)]
    if not len(pts):
        return float("nan")
    # the same camera-frame point placed with the estimated and with the true pose
    cam = (np.linalg.inv(estimate) @ np.column_stack([pts, np.ones(len(pts))]).T).T
    moved = (truth @ cam.T).T[:, :3]
    return float(np.sqrt(np.mean(np.sum((moved - pts) ** 2, axis=1))))


def main() -> int:
    warnings.simplefilter("ignore")
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer exercises and shorter takes")
    parser.add_argument("--tuning", action="store_true", help="run the tuning set instead of the evaluation set")
    parser.add_argument("--cache", default="/tmp/rehabvr-skeleton-bench", help="folder for the cached simulated takes")
    parser.add_argument("--parts", nargs="+", type=int, default=[1, 2, 3, 4])
    parser.add_argument("--all-duration", type=float, default=ALL_DURATION, help="part 4: length of the walk, s (default 60)")
    parser.add_argument("--recal-window", type=float, default=20.0, help="part 3: seconds after the bump the step is given "
                                                                         "(default 20, the issue's)")
    parser.add_argument("--recal-baseline", type=float, default=BUMP_AT, help="part 3: seconds before the bump, the baseline "
                                                                             "(default 30); the bump's time")
    parser.add_argument("--no-fused", action="store_true", help="part 3 without the fused error (three whole-take fusions a take)")
    parser.add_argument("--labs", nargs="+", type=int, help="the set's labs instead of its own (e.g. --tuning --labs 611 612 613, "
                                                           "the three tuning labs the monitor's settings were chosen on)")
    args = parser.parse_args()
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    sets = TUNING if args.tuning else EVALUATION
    if args.labs:
        if any((lab >= 600) != bool(args.tuning) for lab in args.labs):
            parser.error("tuning labs are 6xx (with --tuning), held-out labs 5xx (without it)")
        sets = {**sets, "labs": tuple(args.labs), "recal_labs": ()}
    exercises = ("walking", "lifting", "squat") if args.quick else EXERCISES
    print(f"{'tuning' if args.tuning else 'evaluation (held out)'} set: labs {', '.join(map(str, sets['labs']))}, "
          f"subjects/seeds from {sets['seed0']}; tuning set: lab {TUNING['labs'][0]}, seeds from {TUNING['seed0']}")
    start = time.perf_counter()
    misses: list[str] = []
    if 1 in args.parts:
        misses += part_false_alarms(sets, cache, 30.0 if args.quick else 60.0, exercises)
    if 2 in args.parts:
        misses += part_detection(sets, cache, exercises)
    if 3 in args.parts:
        misses += part_recalibration(sets, cache, fused=not args.no_fused, baseline_s=args.recal_baseline, window_s=args.recal_window)
    if 4 in args.parts:
        misses += part_all_sensors(sets, 4, args.all_duration)
    print(f"\nmisses: {'; '.join(misses) if misses else 'none'}  ({time.perf_counter() - start:.0f} s wall)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
