"""The operator UI's state and actions, as a plain object (no ImGui here).

The ImGui panels (``app.ui.panels``) only read this model and call its
methods, so tests drive every control programmatically: ``start_recording``
writes an XDF file, ``set_haptics`` reaches the robot, ``run_calibration_step``
stores the step's ``calibration.report.StepReport`` (``app.calibsteps`` runs the
calibration and tracking packages' own steps on live data), and the banner
lists every degraded state.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.loop import PANEL_FRAMES
from app.session import check_subject
from calibration.report import StepReport
from scene.overlay import SENSOR_COLORS as _SCENE_SENSOR_COLORS
from tracking.skeleton import JOINT_INDEX, N_JOINTS
from tracking.sources.recorder import quaternion_wxyz

log = logging.getLogger(__name__)

#: The thesis's ten exercises (§3.3.1) with the instruction the operator reads to the patient.
INSTRUCTIONS: dict[str, str] = {
    "fixed_pose": "Stand still in the centre, legs straight, back straight, arms along the body.",
    "walking": "Walk slowly in a circle around the centre of the room.",
    "marching": "March on the spot: lift hip and knee alternately, swing the arms.",
    "flexion": "Bend the back to reach an object about 75 cm high, and hold the position for 20 s.",
    "lifting": "Pick the crate up from the 75 cm table, bending back and knees slightly, and place it on the 1.30 m shelf in front.",
    "lifting_floor": "Pick the crate up from the floor, with a large back flexion, and place it on the 1.30 m shelf in front.",
    "rotation_right": "Pick the crate up from the 75 cm table on your right (bend and twist), then place it on the 1.30 m shelf in front.",
    "rotation_left": "Pick the crate up from the 75 cm table on your left (bend and twist), then place it on the 1.30 m shelf in front.",
    "squat": "Bend the legs, feet slightly turned out, back straight, and hold the pose.",
    "deep_squat": "Bend the legs much deeper than a squat (more than 150 %), back straight, and hold the pose.",
}

CALIBRATION_STEPS = ("bones", "headset", "robot_check", "check")
CALIBRATION_LABELS = {
    "bones": "Bone lengths from a still pose",
    "headset": "Headset yaw (hold the headset along world +X)",
    "robot_check": "Robot calibration check (crate held)",
    "check": "Calibration check",
}

#: One colour per sensor, in calibration order: the raw skeletons of the 3-D view use the same (RGB 0-1).
SENSOR_COLOURS = tuple(tuple(c[:3]) for c in _SCENE_SENSOR_COLORS)

#: Period of the frame-timing panel's refresh, s.
SUMMARY_EVERY_S = 0.5
#: The live angle plots take the fusion steps of this long at once (one vectorised angle pass per batch instead of
#: three angle calls per step; the plots lag by at most this), s.
PLOTS_EVERY_S = 0.1
#: IMU orientations kept for the headset step (its samples), s.
HEAD_SAMPLES_S = 2.0
#: The banner line's start while the robot reports its safe state (the panel offers Re-arm robot for it).
ROBOT_SAFE_STATE = "robot in its safe state"


@dataclass
class SensorRow:
    """One line of the sensor panel."""

    name: str
    connected: bool = False
    rate: float = 0.0
    latency_ms: float = float("nan")
    clock_offset_ms: float = float("nan")
    tracked_joints: int = 0
    quality: float = float("nan")
    mirror_events: int = 0
    degraded: tuple[str, ...] = ()
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)


def _get(obj: Any, name: str, default: Any = None) -> Any:
    if isinstance(obj, dict):
        return obj.get(name, default)
    return getattr(obj, name, default)


class OperatorModel:
    """Everything the operator window shows and every action it offers.

    session : app.session.SessionFolder — where recordings go
    rig : app.rig.Rig — devices (the robot receives haptic settings)
    recorder_factory : callable(path) → recorder with record_* / marker / close
    """

    def __init__(self, session: Any, rig: Any, recorder_factory: Any, exercises: tuple[str, ...],
                 exercise: str = "lifting", mass: float = 5.0, friction: float = 2.0,
                 plot_seconds: float = 20.0, show_raw: bool = False, head_stale_after: float = 0.5,
                 calibration_settings: Any = None) -> None:
        from calibration.settings import CalibrationSettings

        self.session, self.rig, self._recorder_factory = session, rig, recorder_factory
        #: the ``[calibration]`` settings the panel's steps use (thresholds), as the CLI's steps do
        self.calibration_settings = calibration_settings or CalibrationSettings()
        self.exercises = tuple(exercises)
        self.exercise = exercise if exercise in self.exercises else self.exercises[0]
        self.mass, self.friction = float(mass), float(friction)
        self.subject = "subject01"
        self.marker_text = "start exercise"
        self.show_raw = bool(show_raw)
        self.head_stale_after = head_stale_after
        self.recorder: Any = None
        self.recording_path: Path | None = None
        self.recordings: list[Path] = []
        self.markers: list[tuple[float, str]] = []
        self.sensors: dict[str, SensorRow] = {}
        self.banner: list[str] = []
        self.notices: list[str] = []
        self.calibration_results: dict[str, StepReport] = {}
        #: the live drift monitor's alarms, markers and the operator's answers to them (app/drift.py)
        from app.drift import DriftWatch

        self.drift = DriftWatch(rig, self.add_marker, self._save_refined_calibration)
        #: the operator's `calibrate skeleton --all` on a closed recording of the session (app/skeletoncal.py)
        from app.skeletoncal import WalkCalibration

        self.walk = WalkCalibration()
        self.quit_requested = False
        #: Start-up: send the haptic settings as soon as the robot's poses are fresh (it may start later).  A robot in its
        #: safe state is never reset without the operator: the banner asks for Re-arm robot.
        self.robot_start_pending = False
        self.last_head_rotation = np.eye(3)
        self.frame_summary: dict = {}
        self.raw_world: dict[str, np.ndarray] = {}
        self.plot_seconds = plot_seconds
        n = int(plot_seconds * 80) + 1
        self.plot_time: collections.deque = collections.deque(maxlen=n)
        self.plots: dict[str, collections.deque] = {k: collections.deque(maxlen=n) for k in ("knee_left", "knee_right", "back")}
        self._fused_history: collections.deque = collections.deque(maxlen=int(10 * 80))   # (t, (25, 3) m, (25,) coasting)
        self._head_samples: collections.deque = collections.deque(maxlen=int(HEAD_SAMPLES_S * 120))   # (t, R_earth_head)
        self._plot_pending: list[tuple[float, np.ndarray]] = []   # (time, positions (25, 3)) not plotted yet
        self._plots_time = -math.inf
        self._lock = threading.Lock()
        self._last_head_time = -math.inf
        self._now = 0.0
        self._summary_time = -math.inf
        self._latest_states: dict[str, np.ndarray] = {}
        #: Streams on the network that feed no sensor (no calibrated match, a sensor already taken, or a refused
        #: header): recorded when the ingest records raw streams, never fused; one sentence each, from the 10 Hz stats.
        self.unmatched_streams: list[str] = []
        self._to_world: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    # -- recording ------------------------------------------------------------------------------
    @property
    def recording(self) -> bool:
        return self.recorder is not None

    def start_recording(self, subject: str | None = None) -> Path:
        """Open a new XDF file in the session folder (never overwriting one) and mark its start."""
        if self.recorder is not None:
            return self.recording_path  # type: ignore[return-value]
        if subject is not None:
            self.subject = check_subject(subject)
        else:
            check_subject(self.subject)
        path = self.session.new_file("recording")
        self.recorder = self._recorder_factory(path)
        attach = getattr(self.rig.ingest, "attach_recorder", None)
        if attach is not None:
            attach(self.recorder)  # every sensor stream recorded raw, LabRecorder-style, with its clock offsets
        self.recording_path = path
        self.recordings.append(path)
        self.add_marker(f"recording start subject={self.subject} exercise={self.exercise}")
        log.info("recording to %s", path)
        return path

    def stop_recording(self) -> Path | None:
        """Mark the end and close the file (it stays complete and readable)."""
        if self.recorder is None:
            return None
        self.add_marker("recording stop")
        recorder, self.recorder = self.recorder, None
        attach = getattr(self.rig.ingest, "attach_recorder", None)
        if attach is not None:
            attach(None)
        recorder.close()
        log.info("recording closed: %s", self.recording_path)
        return self.recording_path

    def add_marker(self, text: str | None = None) -> None:
        """An operator marker (exercise start/stop, calibration step…) in the recording."""
        text = (text if text is not None else self.marker_text).strip() or "marker"
        self.markers.append((self._now, text))
        if self.recorder is not None:
            self.recorder.marker(self._now, text)

    def record_frame(self, state: Any) -> None:
        """Feed the recorder with one frame's sensor frames, fused skeleton, headset and robot."""
        rec = self.recorder
        if rec is None:
            return
        for frame in state.frames:
            rec.record_sensor(frame)
        for fused in _steps(state):   # each fusion step once (several after a slow frame: its catch-up steps)
            rec.record_fused(fused)
        if state.head_rotation is not None:
            position = state.head.position if state.head is not None else None
            rec.record_headset(state.time, quaternion_wxyz(state.head_rotation), position)
        if state.effector_pose is not None:
            rec.record_robot(state.time, state.effector_pose, None, bool(state.effector_stale))

    # -- exercise and haptics --------------------------------------------------------------------
    def select_exercise(self, name: str) -> None:
        if name not in self.exercises:
            raise ValueError(f"unknown exercise {name!r}")
        if name != self.exercise:
            self.exercise = name
            self.add_marker(f"exercise {name}")

    @property
    def instructions(self) -> str:
        return INSTRUCTIONS.get(self.exercise, "")

    def set_haptics(self, mass: float | None = None, friction: float | None = None) -> bool:
        """Send the crate's simulated weight (kg) and friction (N·s/m) to the robot."""
        if mass is not None:
            self.mass = max(0.0, float(mass))
        if friction is not None:
            self.friction = max(0.0, float(friction))
        try:
            self.rig.robot.send_haptics(self.mass, self.friction)
        except Exception as exc:  # the robot may be gone; the banner shows it
            self.notices.append(f"haptic settings not sent: {exc}")
            return False
        self.robot_start_pending = False
        self.notices = [n for n in self.notices if not n.startswith("haptic settings not sent")]
        self.add_marker(f"haptics mass={self.mass:.2f}kg friction={self.friction:.2f}Ns/m")
        return True

    def rearm_robot(self) -> bool:
        """Operator action after a lost robot link or with the robot in its safe state: the documented RESET and the
        haptic settings again (only while fresh poses arrive)."""
        rearm = getattr(self.rig.robot, "rearm", None)
        ok = bool(rearm()) if rearm is not None else False
        if ok:
            self.add_marker("robot re-armed")
            self.set_haptics()
        else:
            self.notices.append("robot not re-armed: no fresh pose from the robot")
        return ok

    def request_quit(self) -> None:
        self.quit_requested = True

    # -- calibration steps ----------------------------------------------------------------------
    def fused_window(self, seconds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The last ``seconds`` of fused steps: times (T,), positions (T, 25, 3) world m, coasting (T, 25) bool."""
        with self._lock:
            hist = list(self._fused_history)
        if not hist:
            return np.zeros(0), np.zeros((0, N_JOINTS, 3)), np.zeros((0, N_JOINTS), dtype=bool)
        t_end = hist[-1][0]
        sel = [h for h in hist if h[0] >= t_end - seconds]
        return np.array([h[0] for h in sel]), np.stack([h[1] for h in sel]), np.stack([h[2] for h in sel])

    def head_samples(self, seconds: float) -> np.ndarray:
        """The IMU orientations R_earth_head of the last ``seconds`` (N, 3, 3), one per operator frame (the headset step)."""
        with self._lock:
            hist = list(self._head_samples)
        if not hist:
            return np.zeros((0, 3, 3))
        return np.stack([r for t, r in hist if t >= hist[-1][0] - seconds])

    def run_calibration_step(self, step: str) -> StepReport:
        """Run one calibration step on live data; its report (checks, outcome) is kept and returned."""
        from app import calibsteps

        report = calibsteps.run_step(step, self)
        self.calibration_results[step] = report
        self.add_marker(f"calibration {step} {'ok' if report.passed else 'failed'}: {report.summary}")
        return report

    # -- a moved sensor ---------------------------------------------------------------------------
    def dismiss_drift(self, sensor: str) -> None:
        """Operator: the sensor did not move (its present view becomes the monitor's baseline)."""
        self.drift.dismiss(sensor)

    def recalibrate_from_skeleton(self, sensor: str) -> StepReport:
        """Operator: re-estimate the moved sensor's pose from the patient's skeleton (the CLI's `calibrate skeleton` step)."""
        from tracking.errors import RehabvrError

        try:
            report = self.drift.recalibrate(sensor, self._now)
        except RehabvrError as exc:
            report = StepReport.refused("skeleton", str(exc))
        if report.passed:
            self._to_world.pop(sensor, None)   # the raw skeleton is drawn with the corrected pose from now on
        self.calibration_results["skeleton"] = report
        return report

    # -- every sensor from a walk (`calibrate skeleton --all`) ------------------------------------
    def calibrate_all_from_walk(self) -> StepReport | None:
        """Operator: place every sensor from the session's last closed recording (the patient walking around the room
        for a minute), relative to the first sensor and the floor, as `rehabvr calibrate skeleton --all` does.  It runs
        in the background: its report arrives in ``calibration_results["skeleton_all"]`` a few seconds later; a refusal
        to start is returned at once."""
        closed = [p for p in self.recordings if self.recorder is None or p != self.recording_path]
        if not closed:
            report = StepReport.refused(self.walk.STEP, "no closed recording in this session yet: record the patient walking "
                                                        "around the whole room for a minute (Start, then Stop recording)")
            self.calibration_results["skeleton_all"] = report
            return report
        self.calibration_results.pop("skeleton_all", None)
        self.walk.start(closed[-1], self.rig.calibration, self.rig.calibration.cameras[0].name)
        return None

    def answer_walk_calibration(self, accept: bool) -> None:
        """Operator: apply the passed calibration of every sensor (written to the session folder) or leave it."""
        if not accept:
            self.walk.refuse()
            self.add_marker("calibration skeleton --all refused by the operator")
            return
        from tracking.errors import RehabvrError

        try:
            text = self.walk.accept(self.rig, self.session.new_file("calibration_walk.toml"))
        except RehabvrError as exc:
            self.notices.append(str(exc))
            self.add_marker(f"calibration skeleton --all {exc}")
            return
        self._to_world.clear()   # the raw skeletons are drawn with the new poses from now on
        self.notices.append(text)
        self.add_marker(f"calibration skeleton --all accepted: {text}")

    def _save_refined_calibration(self, calibration: Any) -> None:
        from calibration.files import save_calibration

        save_calibration(calibration, self.session.new_file("calibration_refined.toml"))

    # -- per frame ------------------------------------------------------------------------------
    def update_from_frame(self, state: Any, rig: Any, loop: Any) -> None:
        """Refresh the sensor rows, the angle plots and the banner from one frame."""
        self._now = state.time
        if state.head_rotation is not None:
            self.last_head_rotation = state.head_rotation
            earth = rig.headset.earth_orientation()   # the headset step's samples: the IMU's own frame, before θ0
            if earth is not None:
                with self._lock:
                    self._head_samples.append((state.time, np.array(earth, dtype=np.float64)))
        steps = _steps(state)   # only new fusion steps add to the plots
        fused = steps[-1] if steps else None
        if fused is not None and np.isfinite(fused.positions[JOINT_INDEX["Head"]]).all() and not bool(fused.coasting[JOINT_INDEX["Head"]]):
            self._last_head_time = state.time
        for step in steps:
            if np.isfinite(step.positions).any():
                t = state.time if step is fused else float(getattr(step, "time", state.time))
                positions = step.positions.copy()
                with self._lock:
                    self._fused_history.append((t, positions, np.asarray(step.coasting, dtype=bool).copy()))
                self._plot_pending.append((t, positions))
        if self._plot_pending and state.time - self._plots_time >= PLOTS_EVERY_S:
            self._update_plots(state.time)
        if not self.raw_world:  # calibration order, so the 3-D view gives each sensor the colour of its panel row
            for cam in rig.calibration.cameras:
                self.raw_world[cam.name] = np.full((N_JOINTS, 3), np.nan)
        latest = {f.sensor: f for f in state.frames}  # only each sensor's newest frame is shown
        for frame in latest.values():
            self._latest_states[frame.sensor] = frame.states
            if frame.frame != "kinect":
                self.raw_world[frame.sensor] = frame.positions
                continue
            to_world = self._camera_to_world(rig, frame.sensor)
            if to_world is not None:
                A, b = to_world
                self.raw_world[frame.sensor] = frame.positions @ A.T + b
        self._update_sensors(rig, state)
        if self.robot_start_pending and state.effector_pose is not None and not state.effector_stale:
            self.set_haptics()
        if state.time - self._summary_time >= SUMMARY_EVERY_S:  # the statistics are cheap but not free: twice a second
            self.frame_summary = loop.stats.summary(last=PANEL_FRAMES)   # the recent frames: cheap enough inside a frame
            self._summary_time = state.time
        self.drift.poll(state.time)
        walk = self.walk.poll()
        if walk is not None:
            self.calibration_results["skeleton_all"] = walk
            self.add_marker(f"calibration skeleton --all {'ok' if walk.passed else 'failed'}: {walk.summary}")
        for sensor in self.drift.due(state.time):   # the demo's scripted operator (rehabvr demo --bump)
            self.recalibrate_from_skeleton(sensor)
        self.banner = self._degraded(state, rig, loop)

    def _update_plots(self, now: float) -> None:
        """Add the pending fusion steps to the plots: times, then each angle series, all of them at once."""
        from tracking.analysis.angles import back_angle, knee_flexion

        pending, self._plot_pending, self._plots_time = self._plot_pending, [], now
        poses = np.stack([p for _, p in pending])   # (K, 25, 3) world m
        self.plot_time.extend(t for t, _ in pending)
        # knee flexion (0° = straight) and back angle above the floor (90° = upright), thesis §3.5
        self.plots["knee_left"].extend(knee_flexion(poses, "Left").tolist())
        self.plots["knee_right"].extend(knee_flexion(poses, "Right").tolist())
        self.plots["back"].extend(back_angle(poses).tolist())

    def _camera_to_world(self, rig: Any, sensor: str) -> tuple[np.ndarray, np.ndarray] | None:
        """(A (3, 3), b (3,)) with world = A · p_kinect + b for a sensor, from its calibration (computed once).

        ``kinect_to_world`` is a rigid map, so it is read off the images of the origin and the three unit vectors.
        """
        if sensor not in self._to_world:
            try:
                cam = rig.calibration.camera(sensor)
            except Exception:
                return None
            image = np.asarray(cam.kinect_to_world(np.vstack([np.zeros(3), np.eye(3)])), dtype=np.float64)
            self._to_world[sensor] = ((image[1:] - image[0]).T.copy(), image[0].copy())
        return self._to_world[sensor]

    def _update_sensors(self, rig: Any, state: Any) -> None:
        if state.sensor_stats is None:  # statistics come ten times a second (app.loop.STATS_EVERY_S)
            return
        stats = state.sensor_stats
        sensors = {cam.name for cam in rig.calibration.cameras}
        self.unmatched_streams = [f"{key}: {(_get(st, 'reasons', ()) or (_get(st, 'state', 'unknown'),))[0]}"
                                  for key, st in stats.items() if key not in sensors and _get(st, "state", "") in ("unknown", "refused")]
        diag = {}
        try:
            diag = rig.fusion.diagnostics() or {}
        except Exception:  # diagnostics are informative only
            diag = {}
        for i, cam in enumerate(rig.calibration.cameras):
            row = self.sensors.setdefault(cam.name, SensorRow(cam.name, colour=SENSOR_COLOURS[i % len(SENSOR_COLOURS)]))
            st = stats.get(cam.name)
            d = diag.get(cam.name, {}) if isinstance(diag, dict) else {}
            state = _get(st, "state", "lost") if st is not None else "lost"
            row.connected = state in ("ok", "degraded")
            row.rate = float(_get(st, "rate_hz", 0.0) or 0.0) if st is not None else 0.0
            row.latency_ms = float(_get(st, "latency_ms", float("nan"))) if st is not None else float("nan")
            row.clock_offset_ms = float(_get(st, "clock_offset_ms", float("nan"))) if st is not None else float("nan")
            if not row.connected:
                row.tracked_joints = 0
            elif cam.name in self._latest_states:
                row.tracked_joints = int((self._latest_states[cam.name] >= 1.0).sum())
            q = _get(d, "quality", None)
            row.quality = float(np.nanmean(q)) if q is not None and np.size(q) else row.quality
            row.mirror_events = int(_get(d, "mirror_events", row.mirror_events) or 0)
            reasons = list(_get(st, "reasons", ()) or ()) if st is not None else ["no stream found"]
            if state == "lost" and not reasons:
                reasons.append("no data")
            extra = _get(d, "degraded", None)
            if extra:
                reasons.extend([extra] if isinstance(extra, str) else list(extra))
            row.degraded = tuple(reasons)

    def _degraded(self, state: Any, rig: Any, loop: Any) -> list[str]:
        out = []
        lost = [r.name for r in self.sensors.values() if not r.connected]
        if lost:
            out.append(f"sensor lost: {', '.join(lost)}")
        if state.head_rotation is None:
            out.append(f"headset unplugged or silent ({rig.headset.status})")
        if state.time - self._last_head_time > self.head_stale_after:
            out.append("head position not tracked (fused Head joint missing)")
        if state.effector_pose is None or state.effector_stale:
            out.append("robot stale: effector pose not updating")
        fault = getattr(rig.robot, "fault", None)
        if fault:   # e.g. the heartbeat stopped while the loop hung, or the last session's go-safe
            out.append(f"{ROBOT_SAFE_STATE} ({fault.replace('_', ' ')}): check the patient and the robot, then press Re-arm robot")
        problems = getattr(rig.robot, "problems", None)
        if problems is not None:
            out.extend(problems())
        out.extend(self.drift.banner())
        for stage, message in loop.stage_errors.items():
            out.append(f"{stage} failing: {message}")
        if self.unmatched_streams:   # as of the last 10 Hz statistics (asking the ingest every frame costs a stats pass)
            names = ", ".join(line.split(": ", 1)[0] for line in self.unmatched_streams)
            out.append(f"unmatched streams recorded, not fused: {names}")
        return out

    def close(self) -> None:
        """End of session: close the recording and send the robot to its safe state."""
        self.stop_recording()
        self.walk.close()
        try:
            self.rig.robot.go_safe()
        except Exception as exc:  # the robot may already be gone
            log.warning("robot go-safe failed: %s", exc)



def _steps(state: Any) -> list:
    """The fusion steps of one frame, in order: ``state.fused_steps`` (app.loop), else the new ``fused`` alone."""
    steps = getattr(state, "fused_steps", None)
    if steps:
        return list(steps)
    return [state.fused] if state.fused is not None and getattr(state, "fused_new", True) else []
