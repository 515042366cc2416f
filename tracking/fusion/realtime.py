"""Real-time fusion: one particle-filter step per display tick from each sensor's latest frame
(thesis §2.3.3 "Fusion des poses en temps réel", §2.3.4).

``RealtimeFusion.update(frame)`` files each arriving sensor skeleton (Kinect,
camera or depth space) after aligning it to world and dropping bad input;
``step(t)`` runs one filter iteration for all 25 joints at once with the
frames that arrived since the previous step — no interpolation, no waiting —
and returns the fused skeleton in world coordinates (metres).  The reference
skeleton for correspondence and quality is the previous fused pose, predicted
to ``t``; at start-up it is one configured sensor's skeleton or the most
frontal one.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from calibration.files import Calibration
from tracking.fusion import kernels, obskernels, stepkernels
from tracking.fusion.align import SensorToWorld
from tracking.fusion.bones import BoneLengths
from tracking.fusion.correspondence import apply_mirror, body_distance, frontal_score, is_mirrored, legs_swapped, nanmedian, swap_legs
from tracking.fusion.filter import ParticleBank, combine_observations, log_likelihood
from tracking.fusion.inputs import RoomBounds, SkipLog, clean_joints
from tracking.fusion.jointmodel import JointModel, joint_model_from_settings
from tracking.fusion.motion import FIRST_STEP_S, MIN_STEP_S, MotionModel
from tracking.fusion.prediction import DisplayPredictor, described_time
from tracking.fusion.quality import anti_jitter, body_centre, combined_quality, observation_quality
from tracking.fusion.settings import FusionSettings
from tracking.fusion.trunk import OnlineTrunk
from tracking.fusion.viewbias import ViewBias, view_bias_from_settings
from tracking.skeleton import BONE_CHILDREN, BONE_PARENTS, BONES, JOINT_INDEX, MIRROR, N_JOINTS, PARENT, TRACKED, SkeletonFrame, bone_lengths

log = logging.getLogger(__name__)

#: Joints needed in the reference before the previous fused pose replaces the start-up reference.
MIN_REFERENCE_JOINTS = 8
#: Sensors that must track a joint before their median may stand in for the reference (quality of that joint).
CONSENSUS_MIN = 3
#: At start-up, bodies whose centre is within this horizontal distance of the room centre may be the subject, m.
STARTUP_RADIUS_M = 1.5
#: A sensor frame this close in time to the sensor's latest capture belongs to that capture (another body), s.
SAME_CAPTURE_S = 1e-6

HEAD, NECK = JOINT_INDEX["Head"], JOINT_INDEX["Neck"]
_HAS_PARENT = PARENT >= 0
_PARENT_OF = PARENT[_HAS_PARENT]


@dataclass(frozen=True, eq=False)
class FusedSkeleton:
    """The fused pose at one instant.

    time : s (LSL clock);  positions : (25, 3) world m (NaN until a joint is first observed)
    sigma : (25,) m — RMS spread of the joint's particles (inf before initialisation)
    coasting : (25,) bool — no usable observation for longer than ``coast_after``
    quality : (25,) in [0, 1] — 1 − Π_k (1 − q_k) over this step's observations
    described : (25,) the instant each joint's estimate describes, s (its frames' capture times through the filter,
        ``RealtimeFusion.described``; NaN before a joint is observed), or None
    """

    time: float
    positions: np.ndarray
    sigma: np.ndarray
    coasting: np.ndarray
    quality: np.ndarray
    described: np.ndarray | None = None

    @property
    def describes(self) -> float:
        """The instant the pose describes, s (LSL clock): the median over its joints of ``described``, about a
        sensor latency and a frame before ``time``; ``time`` when nothing is known.  LSL stamps a sample with the
        instant it measures, so a recording stamps the fused pose with this (``SessionRecorder.record_fused``)."""
        if self.described is None:
            return self.time
        known = self.described[np.isfinite(self.described)]
        return float(np.median(known)) if known.size else self.time

    @property
    def head(self) -> np.ndarray:
        """(3,) fused Head joint, world m."""
        return self.positions[HEAD]

    @property
    def neck(self) -> np.ndarray:
        """(3,) fused Neck joint, world m."""
        return self.positions[NECK]


@dataclass
class SensorDiagnostics:
    """What the fusion did with one sensor's frames (shown to the operator)."""

    frames: int = 0
    used: int = 0
    mirror_events: int = 0
    mirrored: bool = False
    body_id: int | None = None
    other_people: int = 0
    quality: float = 0.0
    last_time: float | None = None
    skipped: dict = field(default_factory=dict)


@dataclass
class _SensorState:
    quality: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    latest_time: float = -np.inf
    pending: dict = field(default_factory=dict)  # body_id → world SkeletonFrame of the latest capture
    frontal_sum: float = 0.0                      # start-up: summed frontal scores of the subject-like bodies
    frontal_count: int = 0
    diag: SensorDiagnostics = field(default_factory=SensorDiagnostics)


def consensus_reference(positions: np.ndarray, states: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The reference every sensor's joints are judged against: where at least ``CONSENSUS_MIN`` sensors
    track the joint, their median; elsewhere the predicted fused pose.  A joint that suddenly moves fast
    is seen moving by every sensor and must not be rejected for leaving the (lagging) prediction, while
    an outlier or a wrong limb is one sensor against the others.

    positions : (K, 25, 3) world m;  states : (K, 25);  reference : (25, 3)
    returns : (references (25, 3) — the same for every sensor, broadcast over K where it is used,
    consensus (25,) bool — joints judged against the sensors' median)
    """
    if positions.shape[0] < CONSENSUS_MIN:
        return reference, np.zeros(positions.shape[1], dtype=bool)
    tracked = np.isfinite(positions).all(axis=-1) & (states >= TRACKED)
    median = nanmedian(np.where(tracked[..., None], positions, np.nan), axis=0)
    usable = (np.count_nonzero(tracked, axis=0) >= CONSENSUS_MIN) & np.isfinite(median).all(axis=-1)
    return np.where(usable[..., None], median, reference), usable


class OnlineBones:
    """Running mean of the fused bone lengths over well-observed poses (used when there is no bones.toml)."""

    def __init__(self) -> None:
        self.sum = np.zeros(len(BONES))
        self.count = np.zeros(len(BONES))
        self._cached: tuple[int, np.ndarray] | None = None   # (min_count, per_joint) until the next add

    def add(self, positions: np.ndarray, good: np.ndarray) -> None:
        """positions (25, 3) world m;  good (25,) bool — joints observed this step and not coasting."""
        lengths = bone_lengths(positions)
        ok = good[BONE_PARENTS] & good[BONE_CHILDREN] & np.isfinite(lengths)
        self.sum += np.where(ok, lengths, 0.0)
        self.count += ok
        self._cached = None

    def changed(self) -> None:
        """The running sums ``sum`` / ``count`` were updated in place (by the compiled step): forget the cached lengths."""
        self._cached = None

    def per_joint(self, min_count: int) -> np.ndarray:
        """(25,) learnt length of the bone ending at each joint, NaN until ``min_count`` poses."""
        if self._cached is not None and self._cached[0] == min_count:
            return self._cached[1].copy()
        out = np.full(N_JOINTS, np.nan)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = self.sum / self.count
        ready = self.count >= min_count
        out[BONE_CHILDREN[ready]] = mean[ready]
        self._cached = (min_count, out)
        return out.copy()


_WARM = False


def warm_up_kernels() -> None:
    """Load (or, on a fresh install, compile) every compiled kernel of the real-time path, once per process: done when
    the first RealtimeFusion is built, so that the application's first frames do not pay it (~0.5 s from numba's cache)."""
    global _WARM
    if _WARM or not kernels.HAVE_NUMBA:
        return
    from tracking.fusion import inputs, trunk

    obskernels.warm_up()
    stepkernels.warm_up(N_JOINTS)
    trunk.warm_up()
    inputs.warm_up()
    _WARM = True


class RealtimeFusion:
    """Per-joint particle filters for all 25 joints, stepped at the display rate.

    calibration : the lab's cameras (a frame's ``sensor`` is a camera name)
    settings : ``[fusion]`` settings;  rng : the filter's random generator
    bones : calibrated bone lengths (optional; else learnt online when ``online_bones``)
    particles : particles per joint (default ``settings.particles``)
    joint_model : correction applied to the output poses (default: loaded from ``settings.joint_model``, empty = off);
    the filter itself and its correspondence reference stay in the Kinect joint definition
    motion : the joints' motion model (default ``MotionModel.realtime(settings)``)
    warm : load (or compile) every real-time kernel now, so that the application's first frames do not pay it; False
    leaves each to load on first use (the offline reference pass, which uses fewer of them)
    """

    def __init__(self, calibration: Calibration, settings: FusionSettings | None = None, rng: np.random.Generator | None = None,
                 bones: BoneLengths | None = None, particles: int | None = None, joint_model: JointModel | None = None,
                 motion: MotionModel | None = None, view_bias: ViewBias | None = None, warm: bool = True):
        self.settings = settings or FusionSettings()
        self.joint_model = joint_model if joint_model is not None else joint_model_from_settings(self.settings.joint_model)
        #: each sensor's pull along its line of sight, removed before fusing, and its latency (viewbias.py)
        self.view_bias = view_bias if view_bias is not None else view_bias_from_settings(self.settings.view_bias)
        self._described = np.full(N_JOINTS, np.nan)   # (25,) the instant each joint's estimate describes (prediction.py)
        self._captures = np.zeros(0)                   # (K,) capture times (stamp − latency) of the step's observations
        self.predictor = DisplayPredictor(self.settings.prediction_window)
        self._head_shift = np.zeros(3)
        # output-only models: the filter and its correspondence reference stay in the fused Kinect joints
        self.trunk = OnlineTrunk() if self.settings.trunk_model_realtime and self.settings.trunk_weight > 0 else None
        self.rng = rng if rng is not None else np.random.default_rng(self.settings.seed)
        self.cameras = {cam.name: cam for cam in calibration.cameras}
        self._camera_position = {cam.name: cam.position for cam in calibration.cameras}   # (3,) world m, computed once
        self._to_world = {cam.name: SensorToWorld(cam) for cam in calibration.cameras}
        self.bounds = RoomBounds.from_calibration(calibration, self.settings)
        positions = np.array([cam.position for cam in calibration.cameras]) if calibration.cameras else np.zeros((1, 3))
        self.room_centre = positions.mean(axis=0)
        self.bank = ParticleBank(N_JOINTS, particles or self.settings.particles, self.rng, self.settings)
        self.motion = motion if motion is not None else MotionModel.realtime(self.settings)
        self._obs_params = obskernels.observation_params(self.settings, CONSENSUS_MIN)
        st = self.settings
        #: The step's book-keeping runs compiled (stepkernels) for the Gaussian likelihood and systematic resampling.
        self._compiled = (kernels.HAVE_NUMBA and st.likelihood == "gaussian" and st.resampling == "systematic")
        self._motion_params = self.motion.kernel_params()
        self._parent_of = np.array(PARENT, dtype=np.int64)   # (a writable copy: numba types read-only arrays apart)
        self._bone_parents, self._bone_children = np.array(BONE_PARENTS, dtype=np.int64), np.array(BONE_CHILDREN, dtype=np.int64)
        self._no_lengths = np.full(N_JOINTS, np.nan)
        if warm:
            warm_up_kernels()
        self.skips = SkipLog()
        self.bones = bones
        self.online_bones = OnlineBones()
        self._sensors: dict[str, _SensorState] = {}
        self._estimate = np.full((N_JOINTS, 3), np.nan)
        self._sigma = np.full(N_JOINTS, np.inf)
        self._velocity = np.zeros((N_JOINTS, 3))
        self._last_observed = np.full(N_JOINTS, -np.inf)
        self._last_step: float | None = None
        self._reference_ready = False   # has_reference(), updated by each step
        self._newest_frame = -np.inf
        self._first_frame: float | None = None
        self.last: FusedSkeleton | None = None
        #: optional drift monitor (``drift.LiveDrift``): fed each step's observations, its weights scale the qualities
        self.drift = None
        self._step_states = np.zeros((0, N_JOINTS))   # tracking states of the last step's chosen skeletons (K, 25)
        if self.settings.reference == "sensor" and self.settings.reference_sensor not in self.cameras:
            log.warning("fusion: reference sensor %r is not in the calibration; using the frontal heuristic", self.settings.reference_sensor)

    # ------------------------------------------------------------------ input
    def _state(self, sensor: str) -> _SensorState:
        state = self._sensors.get(sensor)   # (not setdefault: that would build a new _SensorState for every frame)
        if state is None:
            state = self._sensors[sensor] = _SensorState()
        return state

    def update(self, frame: SkeletonFrame) -> bool:
        """File one sensor skeleton; returns False when it was skipped (the reason is counted)."""
        return self._file(frame, clean=True)

    def file_cleaned(self, frame: SkeletonFrame) -> bool:
        """``update`` for a world frame already through ``clean_joints`` (the offline reference pass: ``prepare_tracks``
        cleaned the whole recording), filed as it is."""
        return self._file(frame, clean=False)

    def _file(self, frame: SkeletonFrame, clean: bool) -> bool:
        """``update``; ``clean=False`` for world frames already through ``clean_joints`` (the offline reference pass)."""
        camera = self.cameras.get(frame.sensor)
        state = self._state(frame.sensor)
        state.diag.frames += 1
        t = float(frame.time)
        if camera is None:
            self.skips.skip(frame.sensor, "uncalibrated", detail=f"known cameras: {', '.join(self.cameras) or 'none'}")
            return False
        if not math.isfinite(t):
            self.skips.skip(frame.sensor, "non_finite_time")
            return False
        now = self._last_step if self._last_step is not None else self._newest_frame
        if math.isfinite(now) and abs(t - now) > self.settings.clock_jump:
            self.skips.skip(frame.sensor, "clock_jump", detail=f"frame at {t:.3f} s, fusion clock at {now:.3f} s")
            return False
        if t < state.latest_time - SAME_CAPTURE_S:
            self.skips.skip(frame.sensor, "out_of_order")
            return False
        same_capture = abs(t - state.latest_time) <= SAME_CAPTURE_S
        if same_capture and frame.body_id in state.pending:
            self.skips.skip(frame.sensor, "duplicate")
            return False
        if clean or frame.frame != "world":
            with np.errstate(invalid="ignore"):
                world = self._to_world[frame.sensor].points(frame.positions, frame.frame)
            pos, st = clean_joints(world, frame.states, self.bounds, self.skips, frame.sensor) if clean else (world, frame.states)
            filed = SkeletonFrame(t, frame.sensor, frame.body_id, pos, st, "world")
        else:   # a world frame already cleaned (the offline reference pass): filed as it is
            filed, pos, st = frame, frame.positions, frame.states
        if not same_capture:
            state.pending = {}
            state.latest_time = t
        state.pending[frame.body_id] = filed
        if not self._reference_ready:
            centre = body_centre(pos)
            if np.linalg.norm(centre[:2] - self.room_centre[:2]) < STARTUP_RADIUS_M:
                state.frontal_sum += frontal_score(pos, st, self._camera_position[frame.sensor])
                state.frontal_count += 1
        self._newest_frame = max(self._newest_frame, t)
        return True

    def has_reference(self) -> bool:
        """True once a step has initialised enough joints to serve as the reference (start-up is over)."""
        return self._reference_ready

    # ------------------------------------------------------------------ correspondence
    def _reference(self, t: float) -> np.ndarray | None:
        """(25, 3) previous fused pose predicted to ``t``, or None before enough joints are initialised."""
        if not self._reference_ready:
            return None
        return self._estimate + self._velocity * (t - self._last_step)

    def _waiting_for_sensors(self, t: float) -> bool:
        """Before the first reference: keep the pending frames until every sensor reported or ``startup_wait`` passed."""
        reporting = sum(1 for st in self._sensors.values() if st.pending)
        if reporting == 0:
            return True
        if self._first_frame is None:
            self._first_frame = t
        return reporting < len(self.cameras) and (t - self._first_frame) < self.settings.startup_wait

    def _startup_reference(self, candidates: dict[str, tuple[np.ndarray, np.ndarray]]) -> tuple[str, np.ndarray] | None:
        """Pick the start-up reference among each sensor's subject body: (sensor, (25, 3)) or None.

        "frontal": the sensor with the best frontal score averaged over the start-up frames; then the
        sensors split into two groups — those labelling left/right like it and those mirrored against it
        — and the group with the larger summed score decides the labelling (a consensus, not one frame).
        """
        if self.settings.reference == "sensor" and self.settings.reference_sensor in self.cameras:
            name = self.settings.reference_sensor
            return (name, candidates[name][0]) if name in candidates else None
        if not candidates:
            return None
        scores = {}
        for name, (pos, st) in candidates.items():
            state = self._sensors[name]
            scores[name] = state.frontal_sum / state.frontal_count if state.frontal_count else \
                frontal_score(pos, st, self.cameras[name].position)
        best = max(scores, key=scores.get)
        reference = candidates[best][0]
        same = sum(sc for name, sc in scores.items() if name == best or not is_mirrored(candidates[name][0], reference))
        flipped = sum(sc for name, sc in scores.items() if name != best and is_mirrored(candidates[name][0], reference))
        if flipped > same:
            reference = reference[MIRROR]
        return best, reference

    def _observations(self, t: float) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Correspond, mirror-correct and weigh each sensor's pending skeleton: (K, 25, 3), (K, 25), names.

        Vectorised over every body of every sensor: one body-distance call, one mirror test,
        one quality evaluation for the K sensors with a new frame.
        """
        if not any(state.pending for state in self._sensors.values()):   # no new frame since the last step
            return np.zeros((0, N_JOINTS, 3)), np.zeros((0, N_JOINTS)), []
        reference = self._reference(t)
        if reference is not None and obskernels.HAVE_NUMBA:
            return self._observations_compiled(reference)
        if reference is None and self._waiting_for_sensors(t):
            return np.zeros((0, N_JOINTS, 3)), np.zeros((0, N_JOINTS)), []
        owners, ids, frames = [], [], []
        for name, state in self._sensors.items():
            for body_id, fr in state.pending.items():
                owners.append(name)
                ids.append(body_id)
                frames.append(fr)
            state.pending = {}
        empty = (np.zeros((0, N_JOINTS, 3)), np.zeros((0, N_JOINTS)), [])
        if not frames:
            return empty
        cands = np.stack([f.positions for f in frames])
        cand_states = np.stack([f.states for f in frames])
        if reference is not None:   # (with numba, a step with a reference took _observations_compiled above)
            dist = body_distance(cands, reference)
        else:
            dist = np.linalg.norm(body_centre(cands)[:, :2] - self.room_centre[:2], axis=-1)
            dist = np.where(np.isfinite(dist), dist, np.inf)
        names: list[str] = []
        pick: list[int] = []
        rows_of: dict[str, list[int]] = {}
        for i, name in enumerate(owners):
            rows_of.setdefault(name, []).append(i)
        distances = dist.tolist()   # a few bodies: plain Python (min keeps the first of equal ones, as argmin)
        for name, rows in rows_of.items():
            best = min(rows, key=distances.__getitem__)
            ok = math.isfinite(distances[best]) and (reference is None or distances[best] <= self.settings.max_body_distance)
            self._sensors[name].diag.other_people += len(rows) - int(ok)
            if ok:
                names.append(name)
                pick.append(best)
        if not names:
            return empty
        pos, st = cands[pick], cand_states[pick]
        slack: np.ndarray | float = 0.0
        if reference is None:
            start = self._startup_reference({n: (pos[i], st[i]) for i, n in enumerate(names)})
            if start is None:
                return empty
            reference = start[1]
        else:
            slack = 3.0 * np.where(np.isfinite(self._sigma), self._sigma, 1.0)
        sensor_positions = np.array([self._camera_position[n] for n in names])
        previous = np.stack([self._sensors[n].quality for n in names])
        if obskernels.HAVE_NUMBA:   # the same arithmetic in one compiled call (obskernels), bit for bit
            pos, st = np.ascontiguousarray(pos, dtype=np.float64), np.ascontiguousarray(st, dtype=np.float64)
            quality, mirrored = np.zeros((len(names), N_JOINTS)), np.zeros(len(names), dtype=bool)
            slack = np.broadcast_to(slack, (N_JOINTS,)).astype(np.float64)
            # (the reference is copied: at start-up it may be a row of ``pos``, which the kernel relabels in place)
            obskernels.observe(pos, st, np.array(reference, dtype=np.float64), slack, sensor_positions, previous, self._obs_params,
                               quality, mirrored, np.zeros((N_JOINTS, 3)))
        else:
            quality, mirrored, pos, st = self._judge(pos, st, reference, slack, sensor_positions, previous)
        self._note_used(names, quality, mirrored.tolist(), quality.mean(axis=1).tolist(), [ids[p] for p in pick], [frames[p].time for p in pick])
        self._step_states = st
        return pos, quality, names

    def _note_used(self, names: list[str], quality: np.ndarray, mirror_flags: list, mean_quality: list, body_ids: list,
                   times: list) -> None:
        """Per-sensor state and diagnostics after a step used one frame of each of ``names``: (K, 25) qualities, mirror
        flags, mean qualities, the chosen bodies' ids and the frames' times, in the same order."""
        for i, name in enumerate(names):
            state = self._sensors[name]
            state.quality = quality[i]
            d = state.diag
            d.used += 1
            d.mirror_events += int(mirror_flags[i])
            d.mirrored, d.body_id, d.quality, d.last_time = bool(mirror_flags[i]), body_ids[i], mean_quality[i], times[i]

    def _observations_compiled(self, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """``_observations`` once there is a reference, with the body choice and the judging in one compiled call
        (``obskernels.observe_all``, the same arithmetic): (K, 25, 3), (K, 25), names."""
        sensors, owner, frames = [], [], []
        for name, state in self._sensors.items():
            if state.pending:
                for fr in state.pending.values():
                    owner.append(len(sensors))
                    frames.append(fr)
                sensors.append(name)
                state.pending = {}
        n_s = len(sensors)
        cands = np.stack([f.positions for f in frames])
        cand_states = np.stack([f.states for f in frames])
        pick, others = np.zeros(n_s, dtype=np.int64), np.zeros(n_s, dtype=np.int64)
        pos, st, quality = np.zeros((n_s, N_JOINTS, 3)), np.zeros((n_s, N_JOINTS)), np.zeros((n_s, N_JOINTS))
        mirrored, mean_quality = np.zeros(n_s, dtype=bool), np.zeros(n_s)
        k = obskernels.observe_all(np.ascontiguousarray(cands, dtype=np.float64), np.ascontiguousarray(cand_states, dtype=np.float64),
                                   np.array(owner, dtype=np.int64), reference, self.settings.max_body_distance, self._sigma,
                                   np.array([self._camera_position[n] for n in sensors]),
                                   np.stack([self._sensors[n].quality for n in sensors]), self._obs_params,
                                   pick, others, pos, st, quality, mirrored, mean_quality)
        names: list[str] = []
        rows = pick.tolist()
        for name, row, extra in zip(sensors, rows, others.tolist()):
            self._sensors[name].diag.other_people += extra
            if row >= 0:
                names.append(name)
        chosen = [frames[row] for row in rows if row >= 0]
        self._note_used(names, quality, mirrored[:k].tolist(), mean_quality[:k].tolist(), [f.body_id for f in chosen], [f.time for f in chosen])
        self._step_states = st[:k]
        return pos[:k], quality[:k], names

    def _judge(self, pos: np.ndarray, st: np.ndarray, reference: np.ndarray, slack: np.ndarray | float, sensor_positions: np.ndarray,
               previous: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Mirror and leg-swap tests, consensus reference, quality and anti-jitter of the K chosen skeletons with numpy
        (``obskernels.observe`` computes the same): (quality (K, 25), mirrored (K,), positions, states relabelled)."""
        mirrored = is_mirrored(pos, reference[None], self.settings.mirror_margin)
        pos, st = apply_mirror(pos, st, mirrored)
        if self.settings.leg_swap_check:
            pos, st = swap_legs(pos, st, legs_swapped(pos, reference[None], self.settings.leg_swap_margin))
        judge, consensus = consensus_reference(pos, st, reference)
        raw = observation_quality(pos, st, sensor_positions, judge, self.settings, np.where(consensus, 0.0, slack))
        raw *= np.where(mirrored, self.settings.mirrored_weight, 1.0)[:, None]
        return anti_jitter(previous, raw, self.settings.quality_rise), mirrored, pos, st

    # ------------------------------------------------------------------ filter step
    def bone_lengths_per_joint(self) -> np.ndarray:
        """(25,) bone length used for each joint's constraint (NaN = none yet), metres."""
        if self.bones is not None:
            return self.bones.per_joint()
        if self.settings.online_bones:
            return self.online_bones.per_joint(self.settings.online_bones_after)
        return np.full(N_JOINTS, np.nan)

    def step(self, t: float) -> FusedSkeleton:
        """Advance every joint filter to time ``t`` (s) with the frames filed since the last step."""
        s = self.settings
        dt = FIRST_STEP_S if self._last_step is None else max(t - self._last_step, MIN_STEP_S)
        obs, q, names = self._observations(t)
        if names:
            obs = self._unbias(obs, names)
            if self.drift is not None:   # a sensor believed moved is trusted less until re-calibrated (drift.py)
                # the monitor weighs joints by their tracking state, not by this step's judged quality: a moved sensor's
                # joints disagree with the reference, so the judged quality would hide the very disagreement it looks for
                self.drift.observe(t, names, [self._sensors[n].diag.last_time for n in names], obs,
                                   np.where(self._step_states >= TRACKED, 1.0, 0.0))
                q = q * self.drift.weights(names)[:, None]
        # the prior (prediction.described_time): per-axis variance, m² (the spread is a 3-D RMS), and how far in time
        # the drift carries it, κ Δt (none while coasting)
        # (with the adaptive noise the transition σ follows each joint's recent speed: the step's own σ, computed once)
        speed = np.linalg.norm(self._velocity, axis=1) if self.motion.settings.adaptive_noise else None
        sig = self.motion.sigma(dt, speed)
        prior_variance = self._sigma**2 / 3.0 + sig**2
        advance = np.where(self.motion.coasting(t, self._last_observed), 0.0, self.motion.velocity_drift * dt)
        if self._compiled:
            est, sigma, coasting, observed, quality, bones_added = self._advance_compiled(t, dt, obs, q)
        else:
            est, sigma, coasting, observed, quality, bones_added = self._advance(t, dt, obs, q, sig)
        if self.bones is None and s.online_bones and not bones_added:
            self.online_bones.add(est, observed & ~coasting)
        if names:
            used = np.where((q >= s.min_quality) & np.isfinite(obs).all(axis=-1), q, 0.0)
            self._described = described_time(self._described, advance, self._captures, used, prior_variance, s.observation_sigma)
        else:
            self._described = self._described + advance
        self._estimate, self._sigma, self._last_step = est, sigma, t
        # (the joints are placed only in a step: whether there is a reference is known until the next one)
        self._reference_ready = int(self.bank.initialised.sum()) >= MIN_REFERENCE_JOINTS
        out = est.copy()
        if self.trunk is not None:
            out = self.trunk.apply(t, out, s.trunk_weight)
        if self.joint_model is not None:
            out = self.joint_model.apply(out)
            shift = out[HEAD] - est[HEAD]
            self._head_shift = shift if np.isfinite(shift).all() else np.zeros(3)
        self.last = FusedSkeleton(t, out, sigma.copy(), coasting, quality, self._described.copy())
        if names and s.display_prediction:
            self.predictor.add(t, self._described, out)
        return self.last

    def _advance(self, t: float, dt: float, obs: np.ndarray, q: np.ndarray, sig: np.ndarray) -> tuple[np.ndarray, ...]:
        """The filter step with numpy, with the step's transition σ ``sig`` (25,) m (``MotionModel.sigma``): (estimate
        (25, 3), sigma (25,), coasting (25,), observed (25,), quality (25,), False — the online bone lengths not yet
        updated); updates the particles, the coasting clock and the velocities."""
        s = self.settings
        q = np.where(q >= s.min_quality, q, 0.0)
        if len(obs):
            mean, total = combine_observations(obs, q)
            if not self.bank.initialised.all():
                self.bank.initialise(total >= s.init_quality, mean, s.init_spread)
        else:
            mean, total = np.full((N_JOINTS, 3), np.nan), np.zeros(N_JOINTS)
        motion = self.motion
        prev = self._estimate.copy()
        drift = motion.drift(self._velocity, dt, motion.coasting(t, self._last_observed))
        parent = None
        lengths = self.bone_lengths_per_joint()
        if s.bone_constraint and np.isfinite(lengths).any():
            parent = np.full((N_JOINTS, 3), np.nan)
            parent[_HAS_PARENT] = (self._estimate + self._velocity * dt)[_PARENT_OF]
        if s.likelihood == "gaussian":
            observed = total > 0
            est, sigma = self.bank.fused_step(sig, drift, mean, total, s.observation_sigma, parent,
                                              lengths if parent is not None else None, motion.bone_sigma)
        else:
            self.bank.predict(sig, drift)
            loglik, observed = log_likelihood(self.bank.x, obs.reshape(-1, N_JOINTS, 3), q, parent, lengths, s)
            self.bank.weigh(loglik)
            est, sigma = self.bank.estimate(s.estimate)
            self.bank.resample()
        self._last_observed[observed & self.bank.initialised] = t
        coasting = motion.coasting(t, self._last_observed) | ~self.bank.initialised
        if self._last_step is not None:
            motion.update_velocity(self._velocity, est, prev, dt)
        motion.decay(self._velocity, coasting)
        quality = combined_quality(q) if len(q) else np.zeros(N_JOINTS)
        return est, sigma, coasting, observed, quality, False

    def _advance_compiled(self, t: float, dt: float, obs: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, ...]:
        """``_advance`` (Gaussian likelihood, systematic resampling) with its book-keeping in
        three compiled calls around the particle kernel (``stepkernels``), or, once every joint is initialised, all of it
        and the online bone lengths' update in one (the last value returned is then True); the same numbers, the same
        random draws."""
        s, bank = self.settings, self.bank
        if bank.initialised.all() and bank.threads == 1:   # the usual step: one compiled call (nothing to initialise)
            k = len(obs)
            online = self.bones is None and s.online_bones        # bone lengths learnt (and updated) inside the call
            bones = self.online_bones
            pool, offsets, uniforms = bank.kernel_draws()
            est, sigma, coasting, quality = np.zeros((N_JOINTS, 3)), np.zeros(N_JOINTS), np.zeros(N_JOINTS, dtype=bool), np.zeros(N_JOINTS)
            observed, any_resampled = stepkernels.steady_step(
                np.ascontiguousarray(obs, dtype=np.float64).reshape(k, N_JOINTS, 3), np.ascontiguousarray(q, dtype=np.float64).reshape(k, N_JOINTS),
                s.min_quality, self._estimate, self._velocity, self._last_observed, bank.initialised,
                self._no_lengths if online else np.ascontiguousarray(self.bone_lengths_per_joint(), dtype=np.float64), s.bone_constraint,
                self._parent_of, self.motion.v_max, self.motion.speed_floor, t, dt, self._last_step is not None, self._motion_params, s.observation_sigma, bank.x,
                bank.logw, pool, offsets, s.ess_threshold * bank.n_particles, uniforms, s.estimate == "max_weight",
                est, sigma, coasting, quality, online, bones.sum, bones.count, s.online_bones_after, self._bone_parents, self._bone_children)
            bank.kernel_stepped(any_resampled)
            if online:
                bones.changed()
            return est, sigma, coasting, observed, quality, online
        if len(obs):
            k = len(obs)
            mean, total, quality = np.zeros((N_JOINTS, 3)), np.zeros(N_JOINTS), np.zeros(N_JOINTS)
            stepkernels.combine(np.ascontiguousarray(obs, dtype=np.float64), np.ascontiguousarray(q, dtype=np.float64),
                                s.min_quality, np.zeros((k, N_JOINTS)), mean, total, quality)
            if not bank.initialised.all():
                bank.initialise(total >= s.init_quality, mean, s.init_spread)
        else:
            mean, total, quality = np.full((N_JOINTS, 3), np.nan), np.zeros(N_JOINTS), np.zeros(N_JOINTS)
        lengths = np.ascontiguousarray(self.bone_lengths_per_joint(), dtype=np.float64)
        use_parent = bool(s.bone_constraint and np.isfinite(lengths).any())
        sig, a, lng, b = np.zeros(N_JOINTS), np.zeros(N_JOINTS), np.zeros(N_JOINTS), np.zeros(N_JOINTS)
        drift, kmean, par = np.zeros((N_JOINTS, 3)), np.zeros((N_JOINTS, 3)), np.zeros((N_JOINTS, 3))
        live = np.zeros(N_JOINTS, dtype=bool)
        stepkernels.prepare(self._estimate, self._velocity, self._last_observed, bank.initialised, lengths, mean, total,
                            self._parent_of, self.motion.v_max, self.motion.speed_floor, t, dt, use_parent, self._motion_params, s.observation_sigma,
                            sig, drift, kmean, a, par, lng, b, live)
        k_est, k_spread, _ = bank.step_prepared(sig, drift, kmean, a, par, lng, b, live)
        est, sigma, coasting = np.zeros((N_JOINTS, 3)), np.zeros(N_JOINTS), np.zeros(N_JOINTS, dtype=bool)
        stepkernels.finish(k_est, k_spread, live, self._estimate, total, bank.initialised, t, dt, self._last_step is not None,
                           self._motion_params, self._last_observed, self._velocity, est, sigma, coasting)
        return est, sigma, coasting, total > 0, quality, False

    # ------------------------------------------------------------------ outputs
    def _unbias(self, obs: np.ndarray, names: list[str]) -> np.ndarray:
        """The step's observations (K, 25, 3) with each sensor's view bias removed, and their capture times (stamp −
        calibrated latency, ``_captures``)."""
        view = self.view_bias
        stamps = np.array([self._sensors[n].diag.last_time for n in names], dtype=np.float64)
        self._captures = stamps - (np.array([view.latency_of(n) for n in names]) if view is not None else 0.0)
        if view is None:
            return obs
        seen = np.isfinite(obs).all(axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(seen[..., None], obs, 0.0).sum(axis=0) / seen.sum(axis=0)[:, None]
        reference = np.where(np.isfinite(self._estimate), self._estimate, mean)
        return view.correct(names, obs, reference, np.array([self._camera_position[n] for n in names]))

    def replace_camera(self, camera) -> None:
        """Use a corrected calibration of one sensor from now on (e.g. re-estimated from the skeleton after a bump)."""
        if camera.name not in self.cameras:
            raise KeyError(f"fusion has no sensor {camera.name!r}")
        self.cameras[camera.name] = camera
        self._camera_position[camera.name] = camera.position
        self._to_world[camera.name] = SensorToWorld(camera)

    def head_at(self, t: float) -> tuple[np.ndarray, float]:
        """Head joint at display time ``t`` (cheap, for 75 Hz headset frames): ((3,) world m, σ m).

        With ``display_prediction``: carried from the instant its frames were captured along the line of its recent
        estimates (``prediction.DisplayPredictor``); else extrapolated from the last step with the filter's velocity.
        """
        if self._last_step is None:
            return np.full(3, np.nan), float("inf")
        if self.settings.display_prediction and np.isfinite(self.predictor.newest_time):
            return self.predictor.predict(t, HEAD), float(self._sigma[HEAD])
        return self._estimate[HEAD] + self._head_shift + self._velocity[HEAD] * (t - self._last_step), float(self._sigma[HEAD])

    def head_line(self) -> tuple[np.ndarray, np.ndarray, float, float] | None:
        """The Head's display-time line (``DisplayPredictor.anchor``: p_c, v, t_c, t_max), for a headset IMU to add
        what happened since t_c (``tracking.headset.inertial``); None without ``display_prediction`` or a step."""
        if self._last_step is None or not self.settings.display_prediction or not np.isfinite(self.predictor.newest_time):
            return None
        p, v, t_c, t_max = self.predictor.anchor(HEAD)
        return (p, v, t_c, t_max) if np.isfinite(p).all() and np.isfinite(t_c) else None

    def predict(self, t: float) -> np.ndarray:
        """(25, 3) the output pose at display time ``t`` (what the avatar shows; NaN before the first step): the Head
        as ``head_at``, every other joint carried from the last step's estimate ``prediction_gain`` of the way to its
        line's display-time value (the whole line overshoots where a limb turns back within the ~0.15 s it is
        extrapolated over; ``settings.prediction_gain``)."""
        if self.last is None:
            return np.full((N_JOINTS, 3), np.nan)
        if self.settings.display_prediction and np.isfinite(self.predictor.newest_time):
            line = self.predictor.predict(t)
            gain = self.settings.prediction_gain
            if gain == 1.0:
                return line
            held = self.last.positions
            out = np.where(np.isfinite(held), held + gain * (line - held), line)
            out[HEAD] = line[HEAD]
            return out
        return self.last.positions + self._velocity * (t - self._last_step)

    @property
    def described(self) -> np.ndarray:
        """(25,) the instant each joint of the last step's estimate describes, s (LSL clock; NaN before a joint is
        observed): its frames' capture times blended through the filter (``prediction.described_time``)."""
        return self._described.copy()

    @property
    def velocity(self) -> np.ndarray:
        """(25, 3) smoothed joint velocities of the last step, world m/s (a copy)."""
        return self._velocity.copy()

    def diagnostics(self) -> dict[str, SensorDiagnostics]:
        """Per sensor: frames seen and used, mirror events, chosen body, mean quality, skipped input by reason."""
        skipped = self.skips.by_sensor()
        out = {}
        for name, state in self._sensors.items():
            state.diag.skipped = skipped.get(name, {})
            out[name] = state.diag
        return out
