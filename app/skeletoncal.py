"""``rehabvr calibrate skeleton``: re-estimate a moved sensor's pose from the patient's skeleton in a recording.

Reads the recording with the calibration under test, lines every sensor's view
of the subject up on one grid (``tracking.fusion.skeletonobs``), and runs the
shared skeleton step (``skeleton_step``: the view bias fitted on the baseline
removed, then ``calibration.skeleton.run_skeleton``).  Which sensor and
which windows, unless given:
- the sensor: the one the live drift monitor named in a ``drift:`` marker of the
  recording, else the one whose disagreement with the others is largest;
- the fit window: from the marker (plus 1 s) to the end, else the whole recording;
- the baseline window (the sensor's disagreement while its calibration was
  right): the 30 s before the marker, when there is one.

With ``--all`` it makes a first calibration of every sensor instead, for a lab
without a sphere (``tracking.fusion.skeletonall``): each stream's skeleton is
taken in its own camera frame (no calibration needed; ``--calibration``, when
given, only lends its intrinsics and stream identities), every sensor is
placed relative to ``--reference-sensor`` and the floor.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import numpy as np

#: The recording marker the drift monitor writes: "drift: <sensor> moved <lead> s before this marker (…)".
DRIFT_MARKER = re.compile(r"^drift: (?P<sensor>\S+) moved(?: (?P<lead>[0-9.]+) s before this marker)?")
#: Seconds of the recording before a drift marker used as the baseline.
BASELINE_S = 30.0


def register(steps: argparse._SubParsersAction, func) -> None:
    s = steps.add_parser("skeleton", help="re-estimate a moved sensor's pose from the patient's skeleton in a recording",
                         description="Fit the sensor's pose to the other sensors' view of the subject (robust, with a block-"
                                     "jackknife uncertainty); refuses a window whose movement cannot constrain it and says what "
                                     "movement to ask for. With --all, place every sensor from a walk instead (no calibration "
                                     "needed). See docs/drift.md.")
    s.add_argument("recording", metavar="SESSION.xdf", help="the session's recording")
    s.add_argument("--calibration", metavar="FILE", help="calibration.toml the session used (with --all optional: its cameras' "
                                                         "intrinsics and stream identities are kept, their poses replaced)")
    s.add_argument("--output", required=True, metavar="FILE", help="calibration.toml to write (must differ from --calibration)")
    s.add_argument("--all", action="store_true", help="a first calibration of every sensor from a subject walking around the "
                                                      "room, relative to --reference-sensor and the floor (no sphere needed)")
    s.add_argument("--reference-sensor", metavar="NAME", help="with --all: the sensor whose heading is the world's +X (default: "
                                                              "the first stream)")
    s.add_argument("--sensor", metavar="NAME", help="the sensor to re-estimate (default: the drift marker's, else the most off)")
    s.add_argument("--start", type=float, metavar="S", help="fit window start, seconds after the recording's start")
    s.add_argument("--duration", type=float, metavar="S", help="fit window length, seconds")
    s.add_argument("--baseline-start", type=float, metavar="S", help="baseline window start (the calibration still right)")
    s.add_argument("--baseline-duration", type=float, metavar="S", help="baseline window length")
    s.add_argument("--no-baseline", action="store_true", help="fit the absolute disagreement even when a baseline is available")
    s.add_argument("--config", metavar="FILE", help="rehabvr.toml whose [fusion] settings to use")
    s.set_defaults(func=func)


def drift_markers(recording) -> list[tuple[float, str]]:
    """(time s the change began, sensor) of every drift marker in a recording, oldest first."""
    out = []
    for stream in recording.streams:
        if stream.type.lower() != "markers":
            continue
        for t, value in zip(stream.times, stream.values):
            text = str(value[0]) if isinstance(value, (list, tuple)) and value else str(value)
            m = DRIFT_MARKER.match(text)
            if m:   # the time the change began: the marker's, less the lead the monitor needed to be sure
                out.append((float(t) - float(m["lead"] or 0.0), m["sensor"]))
    return sorted(out)


def skeleton_step(calib, names: tuple[str, ...], window: tuple[np.ndarray, np.ndarray, np.ndarray], sensor: str,
                  baseline: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None, where: str = ""):
    """The skeleton step as the CLI, the operator window and the benchmark run it: with a baseline, the sensors' view
    bias is fitted on the baseline and removed from both windows first (``tracking.fusion.drift.without_view_bias``),
    then ``calibration.skeleton.run_skeleton``.  The bias model is no better known than its own effect: the difference
    the removal makes to the move is added to the jackknife's uncertainty (``systematic``), so the reported bound
    covers the part of the bias the model misses (its 95 % bound covered the move error in 21 of 24 tuning takes
    without it, 23 with it).

    window, baseline : (times (T,) s, observations (K, T, 25, 3) world m with ``calib``'s poses, quality (K, T, 25))
    """
    from calibration.skeleton import run_skeleton
    from tracking.fusion.drift import without_view_bias

    times, obs, q = window
    if baseline is None or not len(baseline[0]):
        return run_skeleton(calib, tuple(names), times, obs, q, sensor, None, where=where)
    raw = run_skeleton(calib, tuple(names), times, obs, q, sensor, baseline, where=where)
    positions = np.array([calib.camera(n).position for n in names])
    baseline, (times, obs, q) = without_view_bias(tuple(names), positions, baseline, window)
    where = f"{where}; view bias fitted on the baseline removed" if where else "view bias fitted on the baseline removed"
    first = run_skeleton(calib, tuple(names), times, obs, q, sensor, baseline, where=where)
    return run_skeleton(calib, tuple(names), times, obs, q, sensor, baseline, where=where,
                        systematic=first.values["move"] - raw.values["move"])


def prepare(args: argparse.Namespace):
    """(report, calibration path written) — everything but printing."""
    from app.config import load_config
    from calibration.files import load_calibration
    from calibration.skeleton import leave_one_out_consensus
    from tracking.errors import CalibrationError
    from tracking.fusion.skeletonobs import sensor_observations
    from tracking.io.xdf import read_mocap_xdf

    if args.calibration and Path(args.output).resolve() == Path(args.calibration).resolve():
        raise CalibrationError("calibrate skeleton: --output must be a new file, not the calibration the session used")
    if args.all:
        if args.sensor or args.baseline_start is not None or args.baseline_duration is not None or args.no_baseline:
            raise CalibrationError("calibrate skeleton --all places every sensor from one window: --sensor and the baseline "
                                   "options go without --all")
        return prepare_all(args)
    if args.reference_sensor:
        raise CalibrationError("calibrate skeleton: --reference-sensor goes with --all")
    if not args.calibration:
        raise CalibrationError("calibrate skeleton: give --calibration (the calibration the session used), or --all for a first "
                               "calibration of every sensor")
    calib = load_calibration(args.calibration)
    settings = load_config(args.config).fusion
    recording = read_mocap_xdf(args.recording, calibration=calib, strict=False)
    obs = sensor_observations(recording, calib, settings)
    t_first = obs.times[0]
    markers = [(t, s) for t, s in drift_markers(recording) if args.sensor is None or s == args.sensor]
    sensor = args.sensor or (markers[-1][1] if markers else None)
    if sensor is None:
        # the sensor disagreeing most with the others (median distance of its joints from their consensus)
        scores = {}
        for k, name in enumerate(obs.names):
            cons, _ = leave_one_out_consensus(obs.observations, obs.quality, k)
            d = np.linalg.norm(obs.observations[k] - cons, axis=-1)
            scores[name] = float(np.nanmedian(d)) if np.isfinite(d).any() else -1.0
        sensor = max(scores, key=scores.get)
    marker_t = markers[-1][0] - t_first if markers else None
    start = args.start if args.start is not None else (marker_t + 1.0 if marker_t is not None else None)
    window = obs.window(start, args.duration)
    baseline = None
    if not args.no_baseline:
        if args.baseline_start is not None or args.baseline_duration is not None:
            b = obs.window(args.baseline_start, args.baseline_duration)
            baseline = (b.times, b.observations, b.quality)
        elif marker_t is not None and marker_t > 10.0:
            b = obs.window(max(0.0, marker_t - BASELINE_S), min(BASELINE_S, marker_t) - 1.0)
            baseline = (b.times, b.observations, b.quality)
    where = f"{window.times[0] - t_first:.0f}–{window.times[-1] - t_first:.0f} s of {args.recording}"
    if markers:
        where += f" (drift marker for {sensor} at {marker_t:.0f} s)"
    return skeleton_step(calib, obs.names, (window.times, window.observations, window.quality), sensor, baseline, where)


#: Depth image size of the nominal intrinsics given to a sensor the calibration does not know (Kinect v2), px.
NOMINAL_SIZE = (512, 424)


def _stream_name(track, tracks) -> str:
    """The sensor a stream is: its calibrated camera, else its stream name when no other stream shares it, else its
    hostname or source id (the public LSL-KinectV2 client names every stream alike)."""
    if track.sensor:
        return track.sensor
    if sum(1 for t in tracks if t.name == track.name) == 1:
        return track.name
    return track.hostname or track.source_id or track.key


def all_sensor_views(tracks, template):
    """(``SkeletonViews`` of every stream's subject in its own camera frame, a ``Calibration`` with one camera per sensor).

    template : a ``Calibration`` whose cameras lend intrinsics and stream identity; a sensor it lacks gets nominal
    Kinect v2 intrinsics (``calibration.live.nominal_camera``) and its stream's identity.  Several streams of one sensor
    (a node restarted mid-recording) are joined in time order.
    """
    from dataclasses import replace

    from calibration.files import Calibration
    from calibration.live import nominal_camera
    from tracking.fusion.skeletonall import skeleton_views, subject_body
    from tracking.errors import CalibrationError
    from tracking.fusion.align import points_to_world

    groups: dict[str, list] = {}
    for track in tracks:
        groups.setdefault(_stream_name(track, tracks), []).append(track)
    if not groups:
        raise CalibrationError("calibrate skeleton --all: the recording holds no skeleton stream")
    known = {c.name: c for c in template.cameras}
    cameras, times, points, states = [], [], [], []
    for name, parts in groups.items():
        first = parts[0]
        cam = known.get(name) or replace(nominal_camera(name, NOMINAL_SIZE), source_id=first.source_id or None,
                                         hostname=first.hostname or None)
        cameras.append(cam)
        at_origin = replace(cam, rotation=np.zeros(3), translation=np.zeros(3))   # camera frame = "world": no pose needed
        t_all, p_all, s_all = [], [], []
        for part in parts:
            pos, st = subject_body(part.positions, part.states, part.body_ids)
            with np.errstate(invalid="ignore"):
                p_all.append(points_to_world(pos, "depth" if part.space == "depth" else "kinect", at_origin))
            t_all.append(np.asarray(part.times, dtype=np.float64))
            s_all.append(st)
        t = np.concatenate(t_all)
        order = np.argsort(t, kind="stable")
        keep = order[np.concatenate([[True], np.diff(t[order]) > 0])] if len(t) else order
        times.append(t[keep])
        points.append(np.concatenate(p_all)[keep])
        states.append(np.concatenate(s_all)[keep])
    views = skeleton_views(tuple(groups), times, points, states)
    return views, Calibration(cameras=tuple(cameras), metadata=dict(template.metadata))


def prepare_all(args: argparse.Namespace):
    """The report of ``calibrate skeleton --all``."""
    from calibration.files import Calibration, load_calibration

    template = load_calibration(args.calibration) if args.calibration else Calibration()
    return all_step(args.recording, template, args.reference_sensor, args.start, args.duration)


def all_step(recording, template, reference: str | None = None, start: float | None = None, duration: float | None = None):
    """``calibrate skeleton --all`` on one recording, as the CLI and the operator window run it: the ``StepReport`` of
    ``tracking.fusion.skeletonall.run_all``.

    recording : path of the XDF file;  template : a ``Calibration`` lending intrinsics and stream identities (its poses
    are not used; an empty one is fine);  reference : the sensor whose heading is +X (default: the first stream);
    start, duration : the window, s after the recording's first sample (default: all of it)
    """
    from dataclasses import replace

    from tracking.errors import CalibrationError
    from tracking.fusion.skeletonall import run_all
    from tracking.io.xdf import read_mocap_xdf

    rec = read_mocap_xdf(recording, calibration=template if template.cameras else None, strict=False)
    views, calib = all_sensor_views(rec.tracks, template)
    window = views
    if start is not None or duration is not None:
        t0 = views.times[0] + (start or 0.0)
        t1 = np.inf if duration is None else t0 + duration
        keep = (views.times >= t0) & (views.times <= t1)
        window = replace(views, times=views.times[keep], points=views.points[:, keep], ankles=views.ankles[:, keep])
        if keep.sum() < 2:
            raise CalibrationError(f"calibrate skeleton --all: no samples between {start or 0:.0f} s and the window's end")
    where = f"{window.times[0] - views.times[0]:.0f}–{window.times[-1] - views.times[0]:.0f} s of {recording}" if len(window.times) else ""
    return run_all(calib, window, reference or views.names[0], where=where)


def run(args: argparse.Namespace, print_report, say=None) -> int:
    """The command: the step's table (``print_report``), then one line (``say``, default standard output) saying what was
    written."""
    import sys

    from calibration.files import save_calibration

    say = say or (lambda text: sys.stdout.write(text + "\n"))

    report = prepare(args)
    print_report(report)
    if not report.passed:
        say(f"calibrate skeleton: REFUSED — {report.error + '; ' if report.error else ''}{args.output} not written")
        return 1
    save_calibration(report.calibration, args.output)
    say(f"calibrate skeleton: passed — {report.outcome}; wrote {args.output}")
    return 0


class WalkCalibration:
    """The operator window's ``calibrate skeleton --all``: the CLI's step (``all_step``) on a closed recording of the
    session, run on a worker thread (a minute's walk takes seconds to fit, and the display loop must not wait for it),
    its table kept, and applied only when it passed *and* the operator accepts it: every camera's pose changes, and with
    it the world, so the robot's calibration and the headset yaw must then be taken again.

    ``start`` → ``poll`` each frame (the report, once) → ``accept(rig, path)`` or ``refuse()`` while ``pending``.
    """

    STEP = "skeleton --all"

    def __init__(self) -> None:
        self._pool = None
        self._future = None
        #: the recording being (or last) fitted
        self.recording: Path | None = None
        #: a passed report waiting for the operator's answer (None: nothing to answer)
        self.pending = None

    @property
    def running(self) -> bool:
        return self._future is not None

    def start(self, recording: str | Path, template, reference: str | None = None) -> None:
        """Fit every sensor from ``recording`` (the XDF of the walk) in the background; ``template`` as ``all_step``'s."""
        from concurrent.futures import ThreadPoolExecutor

        if self.running:
            return
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="skeleton-all")
        self.recording, self.pending = Path(recording), None
        self._future = self._pool.submit(all_step, self.recording, template, reference)

    def poll(self):
        """The finished step's ``StepReport``, returned once (a recording it cannot use is a refused report); None while
        it runs or when nothing was started."""
        from calibration.report import StepReport
        from tracking.errors import RehabvrError

        if self._future is None or not self._future.done():
            return None
        future, self._future = self._future, None
        try:
            report = future.result()
        except (RehabvrError, OSError, ValueError) as exc:   # an unreadable or unsuitable recording: one sentence
            report = StepReport.refused(self.STEP, f"{self.recording.name}: {exc}")
        self.pending = report if report.passed else None
        return report

    def accept(self, rig, path: Path) -> str:
        """Apply the pending calibration: the fusion takes every camera's new pose, ``rig.calibration`` too (its robot and
        headset entries are kept but belong to the old world), the drift monitor starts anew on the new poses
        (``app.drift.attach``), and the calibration is written to ``path``.  Returns the sentence for the marker.
        CalibrationError, and nothing applied, when the walk did not place every sensor the session fuses."""
        from dataclasses import replace

        from app.drift import attach
        from calibration.files import save_calibration
        from tracking.errors import CalibrationError

        report, self.pending = self.pending, None
        if report is None:
            raise CalibrationError("no passed calibration of every sensor to accept")
        new = {c.name: c for c in report.calibration.cameras}
        missing = [c.name for c in rig.calibration.cameras if c.name not in new]
        if missing:   # a sensor left in the old world would disagree with the others by the change of world
            raise CalibrationError(f"not applied: the walk did not place {', '.join(missing)} (its stream is not in "
                                   f"{self.recording.name}); record a walk with every sensor streaming")
        for cam in rig.calibration.cameras:   # a stream the session does not fuse is only in the written file
            rig.fusion.replace_camera(new[cam.name])
        rig.calibration = replace(rig.calibration, cameras=tuple(new.get(c.name, c) for c in rig.calibration.cameras))
        old = getattr(rig.fusion, "drift", None)
        if old is not None:
            old.close()
            attach(rig)   # its view bias and baselines were learnt in the old world
        save_calibration(report.calibration, path)
        return f"{report.outcome}; wrote {path.name}: redo the robot calibration and the headset yaw (the world changed)"

    def refuse(self) -> None:
        """The operator does not want the pending calibration: nothing is applied or written."""
        self.pending = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
