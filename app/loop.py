"""The main loop: one frame of the application, timed stage by stage, paced to the headset refresh.

Each frame: drain the sensor inlets (non-blocking), feed and step the
real-time fusion, read the IMU orientation and compute the head pose, read the
robot's effector pose, update the scene (avatar bones, crate pose, eye
cameras), skin, draw both eyes and the operator view, feed the recorder and
the operator UI's model.  The loop knows nothing about windows: ``views`` is
any object with ``update_scene(state)``, ``skin()``, ``draw(state)`` (a glfw
window pair or an offscreen EGL context), so the same loop runs headless and
in tests.  Slow work (videos, report, calibration steps) goes to
other threads or after the session (``app.late.VideoSink``, ``app.offline``) and never runs inside a frame.

Times are seconds on the LSL clock; per-stage figures are CPU time of this
thread (``time.thread_time``) in milliseconds, frame figures wall time.
"""

from __future__ import annotations

import collections
import faulthandler
import itertools
import logging
import math
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from app.pacing import StallReport
from tracking.skeleton import JOINT_INDEX

if TYPE_CHECKING:
    from app.rig import Rig
    from app.ui.model import OperatorModel
    from tracking.fusion.realtime import FusedSkeleton
    from tracking.headset.headpose import HeadPose
    from tracking.skeleton import SkeletonFrame

log = logging.getLogger(__name__)

#: Frames the operator panel's timing figures cover (the last 10 s at 75 Hz).
PANEL_FRAMES = 750
#: A frame running longer than this is a stall: counted, summarised in the log (app.pacing.StallReport), and with
#: ``--debug-stalls`` logged with every thread's Python stack once per stall, s.
STALL_REPORT_S = 1.0

#: Stage names, in frame order (the benchmark and the operator panel show them in this order).
STAGES = ("ingest", "fusion", "head_pose", "robot", "scene", "skinning", "draw", "record", "ui")
#: The stage that follows each one (the frame's end after the last).
NEXT_STAGE = dict(zip(STAGES, (*STAGES[1:], "end of frame")))

HEAD = JOINT_INDEX["Head"]
#: Period of the per-sensor statistics shown by the operator window (not needed every frame), s.
STATS_EVERY_S = 0.1
#: The fusion steps when new sensor frames arrived, and at least this often without (so coasting and the
#: fused skeleton's clock advance at ≥ 30 Hz, the sensors' rate), s.
FUSION_MAX_GAP_S = 1.0 / 30.0
#: Sensor frames spanning more than this since the last fusion step (a slow frame) are fused with catch-up steps, s …
CATCH_UP_AFTER_S = 0.1
#: … at most this many per frame (a sensor period apart, or spread wider over a longer gap).
CATCH_UP_STEPS = 30
#: Sensor frames that resume this long after the last fusion step (no data came between) get a step without
#: observations just before them, so the filter does not refuse them as a clock jump (its limit: 1 s), s.
BRIDGE_AFTER_S = 0.5
#: The loop's first frame fuses only the sensor frames of this long before the newest one (the fusion's clock-jump limit), s.
FIRST_FUSED_S = 1.0
MS = 1e3


@dataclass
class FrameState:
    """What one frame computed (world frame, metres, LSL seconds).

    time : the frame's LSL time (the fusion steps to it); frames : the sensor frames polled this frame (Kinect space);
    fused : the newest fused skeleton (world); head : the eyes' pose for this frame's display time; head_rotation :
    (3, 3) R_world_head from the IMU (None while the headset is silent); effector_pose : (4, 4) T_world_effector (None
    before the robot's first pose); effector_stale : the pose is not updating; newest_capture : capture time of the
    newest sensor frame (NaN when none came); sensor_stats : per-stream statistics (10 times a second, else None).
    """

    time: float
    frames: list[SkeletonFrame] = field(default_factory=list)
    fused: FusedSkeleton | None = None
    head: HeadPose | None = None
    head_rotation: np.ndarray | None = None
    effector_pose: np.ndarray | None = None
    effector_stale: bool = True
    newest_capture: float = float("nan")
    sensor_stats: dict[str, Any] | None = None
    #: True when the fusion stepped this frame (``fused`` is then new; else it is the last step's skeleton).
    fused_new: bool = False
    #: Every fusion step of this frame, in time order (``fused`` is the last): more than one after a slow frame.
    fused_steps: list[FusedSkeleton] = field(default_factory=list)
    #: (25, 3) world m: the fused joints carried to this frame's display time (``RealtimeFusion.predict``), what the
    #: avatar shows; None when the fusion cannot predict (the avatar then shows ``fused`` as it is).
    display_pose: np.ndarray | None = None


class FrameStats:
    """Per-stage CPU time, frame wall time, missed frames and capture-to-display latency."""

    def __init__(self, budget_s: float, keep: int = 100_000) -> None:
        self.budget_s = budget_s
        self.stage_ms: dict[str, collections.deque] = {s: collections.deque(maxlen=keep) for s in STAGES}
        self.stage_wall_ms: dict[str, collections.deque] = {s: collections.deque(maxlen=keep) for s in STAGES}
        self.cpu_ms: collections.deque = collections.deque(maxlen=keep)
        self.wall_ms: collections.deque = collections.deque(maxlen=keep)
        self.latency_ms: collections.deque = collections.deque(maxlen=keep)
        self.frames = 0
        self.missed = 0
        #: Frames that ran longer than STALL_REPORT_S (summarised in the log; with --debug-stalls, their stacks).
        self.stalls = 0
        #: banner line (up to its first " (") → [frames it was shown, first frame, last frame] (numbered from 0)
        self.banner: dict[str, list[int]] = {}

    def note_banner(self, lines: list[str]) -> None:
        """Count the operator banner's lines of the frame just added (``rehabvr demo`` prints how long each was shown)."""
        frame = self.frames - 1
        for line in lines:
            seen = self.banner.setdefault(line.split(" (", 1)[0], [0, frame, frame])
            seen[0] += 1
            seen[2] = frame

    def add_frame(self, stages: dict[str, float], wall_s: float, cpu_s: float, stage_wall: dict[str, float] | None = None) -> None:
        for name, value in stages.items():
            self.stage_ms[name].append(value * MS)
        for name, value in (stage_wall or {}).items():
            self.stage_wall_ms[name].append(value * MS)
        self.cpu_ms.append(cpu_s * MS)
        self.wall_ms.append(wall_s * MS)
        self.frames += 1

    def summary(self, last: int | None = None) -> dict[str, Any]:
        """Medians, means and 95th percentiles in ms, the share of frames within budget, missed frames.

        last : only the newest ``last`` frames (the operator panel's figures: a summary of the whole
            history every half second would cost milliseconds inside a frame); None: every frame kept.
        """
        def recent(values) -> np.ndarray:
            if last is None or len(values) <= last:
                return np.asarray(values, dtype=np.float64)
            return np.fromiter(itertools.islice(reversed(values), last), dtype=np.float64, count=last)

        def stat(values) -> dict[str, float]:
            arr = recent(values)
            if arr.size == 0:
                return {"median": float("nan"), "mean": float("nan"), "p95": float("nan")}
            return {"median": float(np.median(arr)), "mean": float(np.mean(arr)), "p95": float(np.percentile(arr, 95))}

        wall = recent(self.wall_ms)
        return {
            "frames": self.frames,
            "missed": self.missed,
            "stalls": self.stalls,
            "within_budget": float(np.mean(wall <= self.budget_s * MS)) if wall.size else float("nan"),
            "stages": {s: stat(v) for s, v in self.stage_ms.items()},
            "stages_wall": {s: stat(v) for s, v in self.stage_wall_ms.items()},
            "cpu": stat(self.cpu_ms),
            "wall": stat(self.wall_ms),
            "latency": stat(self.latency_ms),
            "banner": {line: list(seen) for line, seen in self.banner.items()},
        }


class StallWatch:
    """A thread that notices a frame running longer than ``after_s``; each stall is reported once.

    The loop marks each frame's start and end (``begin``/``end``) and which stage it is in (``stage``).  A stall
    counts in the frame statistics when it is noticed; when it ends, its length and stage go to ``report``
    (``app.pacing.StallReport``: one summary line now and then).  With ``debug`` the Python stack of every thread is
    logged while the frame is still stalled, so the log shows where it waits (a driver call, a lock, the GIL held by
    another thread) — the ``--debug-stalls`` option.
    """

    def __init__(self, stats: FrameStats, after_s: float = STALL_REPORT_S, debug: bool = False,
                 report: StallReport | None = None) -> None:
        self.stats, self.after_s, self.debug = stats, after_s, debug
        self.report = report or StallReport(after_s)
        #: the stage the loop is in (set by the loop), read when a stall is noticed
        self.stage = ""
        self._start: float | None = None
        self._reported = False
        self._stalled_in = ""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="frame-stall-watch", daemon=True)
        self._thread.start()

    def begin(self) -> None:
        self._start, self._reported = time.perf_counter(), False

    def end(self) -> None:
        start, self._start = self._start, None
        if start is not None and self._reported:
            self.report.stall(time.perf_counter() - start, self._stalled_in)

    def _watch(self) -> None:
        while not self._stop.wait(min(0.25, self.after_s / 2)):
            start = self._start
            if start is None or self._reported or time.perf_counter() - start < self.after_s:
                continue
            self._reported = True
            self._stalled_in = self.stage
            self.stats.stalls += 1
            if not self.debug:
                continue
            with tempfile.TemporaryFile("w+") as out:   # faulthandler writes to a file descriptor, without the GIL's help
                faulthandler.dump_traceback(out, all_threads=True)
                out.seek(0)
                stacks = out.read()
            log.warning("frame stalled for more than %.1f s in %s; every thread's stack:\n%s", self.after_s, self.stage or "?", stacks)

    def close(self) -> None:
        self._stop.set()


class MainLoop:
    """Run frames over a ``rig`` (devices and fusion), ``views`` (rendering, may be None) and a UI ``model``.

    rig : app.rig.Rig — ingest, fusion, headset, head_pose, robot, clock
    views : object with update_scene(state), skin(), draw(state) → present time (LSL s), or None
    model : app.ui.model.OperatorModel — receives each frame's state; owns the recorder
    hz : frame rate the loop is paced to (the headset refresh)
    debug_stalls : log every thread's stack while a frame is stalled (else stalls are summarised)
    """

    def __init__(self, rig: Rig, views: Any, model: OperatorModel, hz: float = 75.0, debug_stalls: bool = False) -> None:
        self.rig, self.views, self.model = rig, views, model
        self.hz = float(hz)
        self.period = 1.0 / self.hz
        self.stats = FrameStats(self.period)
        self._stage_errors: dict[str, str] = {}
        self._stats_time = -np.inf
        self._fusion_time = -np.inf
        self._fused: FusedSkeleton | None = None
        #: Fusion steps run so far (each one recorded once; ≥ 30 Hz, see FUSION_MAX_GAP_S).
        self.fusion_steps = 0
        #: A frame longer than this is a stall (StallWatch), s; with ``debug_stalls`` every thread's stack is logged.
        self.stall_report_s = STALL_REPORT_S
        self.debug_stalls = debug_stalls
        #: stalls summarised across runs of the loop (one line at most every 10 s); ``flush`` it when the session ends
        self.stall_report = StallReport(STALL_REPORT_S)
        self.state: FrameState | None = None
        self._watch: StallWatch | None = None

    # -- one frame -------------------------------------------------------------------------------
    def _guard(self, stage: str, fn: Callable[[], Any], default: Any = None) -> Any:
        """Run a device stage; a failure becomes a degraded state named after the stage, never a dead loop."""
        try:
            result = fn()
        except Exception as exc:  # a device or driver failing must not stop the session
            message = f"{stage}: {type(exc).__name__}: {exc}"
            if self._stage_errors.get(stage) != message:
                log.exception("%s failed; the loop keeps running", stage)
            self._stage_errors[stage] = message
            return default
        self._stage_errors.pop(stage, None)
        return result

    def _head_joint(self, t: float, fused: Any) -> np.ndarray:
        """The fused Head joint (3,) world m for display time ``t``: the fusion's line to display time plus the headset
        accelerometer's share when it can help, each new line's jump blended in (``HeadPoseEstimator.display_head``),
        else the fusion's prediction (``head_at``), else the last step's Head; NaN when there is none or the head is
        coasting (the blend then starts afresh)."""
        estimator = getattr(self.rig.head_pose, "estimator", None)
        if fused is None or bool(fused.coasting[HEAD]):
            if hasattr(estimator, "blend"):
                estimator.blend.reset()
            return fused.positions[HEAD] if fused is not None else np.full(3, np.nan)
        head_line = getattr(self.rig.fusion, "head_line", None)
        if head_line is not None and hasattr(estimator, "display_head"):
            try:   # the cameras' line plus the headset accelerometer's share since its instant, jumps blended in
                head = estimator.display_head(t, head_line())
                if head is not None and np.isfinite(head).all():
                    return np.asarray(head, dtype=np.float64)
            except Exception:  # the line alone is the fallback
                pass
        head_at = getattr(self.rig.fusion, "head_at", None)
        if head_at is not None:
            try:
                head, _sigma = head_at(t)
                if np.isfinite(head).all():
                    return np.asarray(head, dtype=np.float64)
            except Exception:  # the plain fused Head is as good a fallback
                pass
        return fused.positions[HEAD]

    def _fuse(self, state: FrameState, now: float) -> None:
        """File this frame's sensor frames and step the fusion; ``state.fused_steps`` gets every step, in order.

        Step policy: a step per frame that brought sensor data, else one every FUSION_MAX_GAP_S; between steps the
        scene keeps the last skeleton and the head joint is extrapolated to the display time (head_at).  After a slow
        frame (a software renderer at 1920 × 1080, a stall, a first run compiling its caches) the frames that arrived
        span more than a few sensor periods: the real-time filter is made for steps about a sensor frame apart (its
        correspondence compares each body with the last estimate carried forward by its velocity, and a step 0.6 s
        after the last one lost the head in 23 of 34 frames of a simulated slow loop), and a frame stamped more than
        its clock-jump limit (1 s) after the last step is refused as a clock jump.  So the frames are filed in time
        order with catch-up steps at their capture times — at most CATCH_UP_STEPS of them, spread over the gap — before
        the frame's own step at ``now``; when the sensors themselves were silent for more than BRIDGE_AFTER_S, one step
        without observations first brings the filter's clock to their frames.
        """
        rig, frames = self.rig, state.frames
        if frames:
            state.newest_capture = max(f.time for f in frames)
        last = self._fusion_time
        if frames and not math.isfinite(last):
            # the first frame: frames older than FIRST_FUSED_S before the newest came while the session was starting
            # (what SessionRunner.start drops, arriving while it dropped it; with gaps where the nodes froze): only the
            # newest second is fused — the recording still gets every frame — or each frame filed after such a gap
            # would be refused as a clock jump
            frames = [f for f in frames if f.time >= state.newest_capture - FIRST_FUSED_S]
        if frames and math.isfinite(last) and state.newest_capture - last > CATCH_UP_AFTER_S:
            frames = sorted(frames, key=lambda f: f.time)
            spacing = max(FUSION_MAX_GAP_S, (state.newest_capture - last) / CATCH_UP_STEPS)
            pending = -math.inf   # capture time of the newest frame filed since the last step
            for frame in frames:   # (a catch-up step is never at or after ``now``: time only moves forward)
                bridge = frame.time - FUSION_MAX_GAP_S
                if pending <= self._fusion_time and frame.time - self._fusion_time > BRIDGE_AFTER_S and self._fusion_time < bridge < now:
                    # the sensors sent nothing for a while (nodes frozen, a network gap): a step without observations
                    # just before their frames, so the fusion's clock is near them again
                    self._fusion_step(state, bridge)
                if frame.time > self._fusion_time + spacing and self._fusion_time < pending < now:
                    self._fusion_step(state, pending)
                self._guard("fusion", lambda f=frame: rig.fusion.update(f))
                pending = max(pending, frame.time)
        else:
            for frame in frames:
                self._guard("fusion", lambda f=frame: rig.fusion.update(f))
        if frames or now - self._fusion_time >= FUSION_MAX_GAP_S or self._fused is None:
            self._fusion_step(state, now)
        state.fused = self._fused

    def _fusion_step(self, state: FrameState, t: float) -> None:
        fused = self._guard("fusion", lambda: self.rig.fusion.step(t))
        if fused is not None:
            self._fused, self._fusion_time, state.fused_new = fused, t, True
            state.fused_steps.append(fused)
            self.fusion_steps += 1

    @property
    def stage_errors(self) -> dict[str, str]:
        """Stage → the last error of a stage that is currently failing."""
        return dict(self._stage_errors)

    def step(self) -> FrameState:
        """Compute and draw one frame; returns its state."""
        rig, model = self.rig, self.model
        stages: dict[str, float] = {}
        walls: dict[str, float] = {}
        wall0, cpu0 = time.perf_counter(), time.thread_time()
        mark, wall_mark = cpu0, wall0

        watch = self._watch

        def lap(name: str) -> None:
            nonlocal mark, wall_mark
            now_cpu, now_wall = time.thread_time(), time.perf_counter()
            stages[name], walls[name] = now_cpu - mark, now_wall - wall_mark
            mark, wall_mark = now_cpu, now_wall
            if watch is not None:   # the stage that runs next: where a stall noticed now is
                watch.stage = NEXT_STAGE[name]

        if watch is not None:
            watch.stage = STAGES[0]

        now = rig.clock()
        state = FrameState(now)
        state.frames = self._guard("ingest", rig.ingest.poll, [])
        if state.frames and max(f.time for f in state.frames) - now > BRIDGE_AFTER_S:
            # the poll itself stalled (a cold first run compiling, a frozen machine) and brought frames captured after
            # the frame began: the frame's time is after them, or its fusion step would be before them and the filter
            # refuse them as a clock jump
            now = state.time = rig.clock()
        if now - self._stats_time >= STATS_EVERY_S:  # the sensor panel's figures, as of this frame's pull
            state.sensor_stats = self._guard("ingest", rig.ingest.stats, None)
            self._stats_time = now
        lap("ingest")

        self._fuse(state, now)
        lap("fusion")

        # The frame is shown at the next display refresh: the head pose is predicted to then (thesis §2.4.1).
        display_time = now + self.period
        state.head_rotation = self._guard("headset", lambda: rig.headset.orientation(display_time))
        # the head-pose smoothing lags by its window's mean age: the fused head is predicted that much further
        smoothing = getattr(getattr(rig.head_pose, "estimator", None), "position_lag_s", 0.0)
        head_joint = self._head_joint(display_time + (smoothing if isinstance(smoothing, float) else 0.0), state.fused)
        predict = getattr(rig.fusion, "predict", None)
        if state.fused is not None and predict is not None:
            state.display_pose = self._guard("fusion", lambda: predict(display_time))
        rotation = state.head_rotation if state.head_rotation is not None else model.last_head_rotation
        state.head = self._guard("head_pose", lambda: rig.head_pose.update(display_time, head_joint, rotation))
        lap("head_pose")

        def robot_pose() -> tuple[np.ndarray, bool]:
            rig.robot.poll(now)
            return rig.robot.effector_pose_world()

        pose = self._guard("robot", robot_pose, (None, True))
        state.effector_pose, state.effector_stale = pose
        lap("robot")

        if self.views is not None:
            self.views.update_scene(state, model)
            lap("scene")
            self.views.skin()
            lap("skinning")
            present = self.views.draw(state, model)
            lap("draw")
            if present is not None and np.isfinite(state.newest_capture):
                self.stats.latency_ms.append((present - state.newest_capture) * MS)
        else:
            for name in ("scene", "skinning", "draw"):
                stages[name] = walls[name] = 0.0

        model.record_frame(state)
        lap("record")
        model.update_from_frame(state, rig, self)
        lap("ui")

        self.stats.add_frame(stages, time.perf_counter() - wall0, time.thread_time() - cpu0, walls)
        self.stats.note_banner(list(getattr(model, "banner", ())))
        self.state = state
        return state

    def prime(self) -> float:
        """Draw two frames before the session starts, without touching a device, then forget them.

        The first frame of a new GL context compiles every shader (llvmpipe JIT-compiles them, which takes seconds on a
        busy machine): done here, before the recording starts, that stall happens outside the session.  No device is
        read: the robot's first heartbeat is the loop's first frame (a robot that got a heartbeat and then none while
        the windows opened would go to its safe state), and sensor frames buffered meanwhile are not live any more.
        Drawn: the scene as it is, then with everything in view (a standing subject, the skeleton overlay, the crate).
        Returns the wall time, s.
        """
        t0 = time.perf_counter()
        if self.views is not None:
            blank = FrameState(self.rig.clock())
            for state in (blank, self._everything_in_view(blank)):
                try:
                    self.views.update_scene(state, self.model)
                    self.views.skin()
                    self.views.draw(state, self.model)
                except Exception as exc:  # priming is an optimisation: a failure here shows up in the first real frame instead
                    log.warning("priming the views failed: %s", exc)
                    break
        self.stats = FrameStats(self.period)
        self.fusion_steps = 0
        return time.perf_counter() - t0

    @staticmethod
    def _everything_in_view(state: FrameState) -> FrameState:
        """A copy of ``state`` with a standing subject fused at the origin and the crate in front of them."""
        from tracking.fusion.realtime import FusedSkeleton
        from tracking.sim.motion import make_motion
        from tracking.skeleton import N_JOINTS

        pose = make_motion("fixed_pose", duration=1.0, rate=30.0).positions[0]
        fused = FusedSkeleton(state.time, pose, np.full(N_JOINTS, 0.01), np.zeros(N_JOINTS, bool), np.ones(N_JOINTS))
        crate = np.eye(4)
        crate[:3, 3] = pose[HEAD] * (1.0, 1.0, 0.0) + (0.4, 0.0, 0.8)
        return FrameState(state.time, [], fused, state.head, state.head_rotation, crate, False)

    # -- pacing ----------------------------------------------------------------------------------
    def run(self, duration: float | None = None, should_stop: Callable[[], bool] | None = None,
            on_frame: Callable[[FrameState], None] | None = None) -> FrameStats:
        """Run frames paced to ``hz`` until ``duration`` seconds passed, ``should_stop()`` or the model quits.

        A frame that finishes after its display slot counts as missed; the
        next frame is aligned to the next slot (no catch-up burst).
        """
        start = time.perf_counter()
        deadline = start + self.period
        self.stall_report.after_s = self.stall_report_s
        watch = self._watch = StallWatch(self.stats, self.stall_report_s, self.debug_stalls, self.stall_report)
        try:
            self._run(start, deadline, watch, duration, should_stop, on_frame)
        finally:
            watch.close()
            self._watch = None
        return self.stats

    def _run(self, start: float, deadline: float, watch: StallWatch, duration: float | None,
             should_stop: Callable[[], bool] | None, on_frame: Callable[[FrameState], None] | None) -> None:
        while True:
            if duration is not None and time.perf_counter() - start >= duration:
                break
            if (should_stop is not None and should_stop()) or self.model.quit_requested:
                break
            watch.stats = self.stats
            watch.begin()
            state = self.step()
            watch.end()
            if on_frame is not None:
                on_frame(state)
            now = time.perf_counter()
            if now > deadline:
                self.stats.missed += 1
                deadline += self.period * (1 + int((now - deadline) / self.period))
            else:
                time.sleep(max(0.0, deadline - now))
                deadline += self.period
