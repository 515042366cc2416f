"""Fusion accuracy on held-out simulated takes (issue #17 targets, thesis §3.5).

Every figure printed comes from **held-out** conditions: subjects, noise seeds,
sensor bias draws ("labs") and calibration-error draws that were never used to
choose a parameter or to fit a model.  The sets are declared below and printed:

- **fitting set**, per lab: five calibration takes (other exercises, other
  subjects) fused offline and paired with their truth, as a clinic would with a
  marker-based reference: the joint model is fitted on them, the sensors'
  capture-to-stamp latencies are measured against them (``viewbias.estimate_lag``),
  and their view-bias fits (from the sensors alone) are averaged into the lab's
  view-bias product;
- **tuning set**: its own lab, subjects and seeds, the only takes looked at while
  choosing parameters (``--tuning`` prints it instead of the evaluation set);
- **evaluation set** (held out): two labs (sensor draws), five exercises, two
  scenarios — "lab" (occlusion, mirroring, leg swaps, outliers, dropouts,
  calibration error, every systematic error on and drawn anew) and "crowded"
  (the same with a second person crossing the room) — each take with its own
  subject and seed.

Per take: real time as the application runs it (``RealtimeFusion`` stepped by the
app's 75 Hz loop policy, frames arriving after their stamp plus a 2–12 ms
transport delay, every joint predicted to the step's time and the head predicted
to display time then smoothed as ``tracking.headset.headpose`` does), offline
(``fuse_recording``), each single sensor and a naive confidence-weighted average
of them (the sensors' frames interpolated at their own capture times, latency
removed — the kindest view of a single Kinect), raw and with the joint model.
Reported: mean joint error, share within 10 cm, leg (knee) and back angle
errors, the residual lag of each output against the truth, and PASS/FAIL per
target; then the held-out range of every target figure and every miss.

    .venv/bin/python benchmarks/fusion_accuracy.py [--quick] [--tuning] [--exercises walking ...] [--labs 501 502]
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import dataclass, replace

import numpy as np

from tracking.fusion.jointmodel import JointModel, fit_joint_model, segment_frames
from tracking.fusion.offline import fuse_recording
from tracking.fusion.realtime import RealtimeFusion
from tracking.fusion.settings import FusionSettings
from tracking.fusion.viewbias import CENTRE_JOINTS, ViewBias, average_view_bias, estimate_lag
from tracking.skeleton import JOINT_INDEX, N_JOINTS

WARMUP_S = 1.0
EVAL_RATE = 30.0
LOOP_HZ = 75.0
#: The app steps the fusion when frames arrived, else at least this often (app.loop.FUSION_MAX_GAP_S).
FUSION_MAX_GAP_S = 1.0 / 30.0
#: LSL transport delay of each frame (uniform), s: what the loop sees after a frame's stamp.
TRANSPORT_S = (0.002, 0.012)
#: A single sensor's frame is interpolated only between captures this close, s.
MAX_GAP_S = 0.1
#: A lag is measured only on joints that move: below this RMS speed of the truth (m/s) it is not reported.
MIN_LAG_SPEED = 0.1
J = JOINT_INDEX
HEAD = J["Head"]
LEGS = {"left": (J["HipLeft"], J["KneeLeft"], J["AnkleLeft"]), "right": (J["HipRight"], J["KneeRight"], J["AnkleRight"])}
#: Joints a marker-based reference reconstructs as joint centres (hands, hand tips, thumbs have none): the joint
#: model is fitted without them (they are still evaluated against the truth).
UNMEASURED = tuple(J[n + s] for n in ("Hand", "HandTip", "Thumb") for s in ("Left", "Right"))

# ---------------------------------------------------------------- the declared sets

#: Calibration takes of the fitting set (exercise, seed = subject): a still pose, a trunk flexion, a deep squat (hips
#: and knees through their range), a lift from the floor and a turn to the left.
CALIBRATION_TAKES = (("fixed_pose", 101), ("flexion", 102), ("deep_squat", 103), ("lifting_floor", 104), ("rotation_left", 105))
EXERCISES = ("walking", "marching", "lifting", "squat", "rotation_right")
SCENARIOS = ("lab", "crowded")
#: Sensor bias draws: the tuning lab and the held-out labs.
TUNING_LAB = 401
EVALUATION_LABS = (501, 502)
#: First seed (= subject) of each set; every take gets the next one, so no two takes share a subject or a seed.
TUNING_SEED0 = 201
EVALUATION_SEED0 = 301


@dataclass(frozen=True)
class Take:
    """One simulated take: exercise, scenario, subject = seed (noise, drops, calibration error), lab = bias draw."""

    exercise: str
    scenario: str
    seed: int
    lab: int

    def label(self) -> str:
        return f"{self.exercise:<15} {self.scenario:<8} subject/seed {self.seed} lab {self.lab}"


def takes(labs: tuple[int, ...], seed0: int, exercises: tuple[str, ...], scenarios: tuple[str, ...]) -> list[Take]:
    """Every (lab, scenario, exercise), each with its own subject and seed counted up from ``seed0``."""
    out, seed = [], seed0
    for lab in labs:
        for scenario in scenarios:
            for exercise in exercises:
                out.append(Take(exercise, scenario, seed, lab))
                seed += 1
    return out


#: Off in a take's timing probe: the systematic errors fixed in the body's frame or along the lines of sight, and
#: the slow per-joint wobble (an error that drifts over seconds correlates with a slow motion by chance).
SPATIAL_BIASES = ("joint_bias", "pose_bias", "view_bias", "subject_shape", "wobble")


def simulate(take: Take, duration: float, probe: bool = False):
    """The take; ``probe``: its timing probe — the same motion, noise, latencies and calibration error, without the
    spatial systematic errors and the wobble (an offset fixed in the body's frame looks like a lag while walking
    forward, a slow drift like one during a slow move, so an output's residual lag is measured on the probe)."""
    from tracking.sim.effects import SensorEffects
    from tracking.sim.session import simulate_session

    effects = replace(SensorEffects(crossing=take.scenario == "crowded"), **({k: False for k in SPATIAL_BIASES} if probe else {}))
    return simulate_session(take.exercise, duration=duration, seed=take.seed, effects=effects, calibration_error=True,
                            subject=take.seed, bias_seed=take.lab)


# ---------------------------------------------------------------- metrics

def leg_angle(p: np.ndarray, side: str) -> np.ndarray:
    """(T, 25, 3) → (T,) angle at the knee between knee→ankle and knee→hip, degrees."""
    hip, knee, ankle = (p[:, i] for i in LEGS[side])
    a, b = ankle - knee, hip - knee
    with np.errstate(invalid="ignore"):
        cos = (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def back_angle(p: np.ndarray) -> np.ndarray:
    """(T, 25, 3) → (T,) elevation of SpineBase→SpineMid above the floor plane, degrees."""
    v = p[:, J["SpineMid"]] - p[:, J["SpineBase"]]
    with np.errstate(invalid="ignore"):
        return np.degrees(np.arcsin(np.clip(v[:, 2] / np.linalg.norm(v, axis=-1), -1, 1)))


def truth_at(truth_motion, times: np.ndarray) -> np.ndarray:
    """The truth (T, 25, 3) at ``times`` (T,), or at each joint's own instant with ``times`` (T, 25)."""
    if times.ndim == 1:
        return truth_motion.at(times)
    return np.stack([truth_motion.at(times[:, j])[:, j] for j in range(times.shape[1])], axis=1)


def metrics(times: np.ndarray, est: np.ndarray, truth_motion, lag: bool = False) -> dict:
    """Errors of (T, 25, 3) estimates at ``times`` ((T,), or (T, 25) one instant per joint) against the truth: mean
    cm, % within 10 cm (missing = miss), leg and back angle mean absolute errors (degrees), and with ``lag`` the
    residual lag (ms, + = late)."""
    truth = truth_at(truth_motion, times)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)         # all-NaN columns (a joint never fused)
        err = np.linalg.norm(est - truth, axis=-1)
        legs = [np.nanmean(np.abs(leg_angle(est, s) - leg_angle(truth, s))) for s in LEGS]
        out = {"mean_cm": 100 * float(np.nanmean(err)), "within_10cm": 100 * float(np.mean(np.nan_to_num(err, nan=np.inf) < 0.10)),
               "leg_deg": float(np.mean(legs)), "back_deg": float(np.nanmean(np.abs(back_angle(est) - back_angle(truth))))}
    if lag:
        out["lag_ms"] = lag_ms(times, est, truth_motion)
    return out


#: Joints whose displayed steadiness is reported (``jitter_mm``): the knees and ankles.
STEADY_JOINTS = tuple(JOINT_INDEX[n + s] for n in ("Knee", "Ankle") for s in ("Left", "Right"))
#: A joint counts as still between two displayed frames when its true move is below this, m (1 mm at 75 Hz: 7.5 cm/s).
STILL_MOVE_M = 0.001


def jitter_mm(times: np.ndarray, est: np.ndarray, truth_motion) -> float:
    """Median move (mm) of the knees and ankles between consecutive displayed frames while the true joint is still
    (moves less than ``STILL_MOVE_M``): how much a still leg of the avatar trembles; NaN if no joint is ever still."""
    truth = truth_at(truth_motion, times)[:, list(STEADY_JOINTS)]
    shown = est[:, list(STEADY_JOINTS)]
    still = np.linalg.norm(np.diff(truth, axis=0), axis=-1) < STILL_MOVE_M
    moves = np.linalg.norm(np.diff(shown, axis=0), axis=-1)[still]
    moves = moves[np.isfinite(moves)]
    return 1e3 * float(np.median(moves)) if moves.size else float("nan")


def head_jitter_mm(times: np.ndarray, heads: np.ndarray, truth_motion) -> tuple[float, float]:
    """(median, 95th percentile) move, mm, of the displayed head's error between consecutive displayed frames: how much
    the headset's viewpoint swims beyond the head's own motion (NaNs without two finite frames in a row)."""
    ok = np.isfinite(heads).all(axis=1)
    err = heads[ok] - truth_motion.at(times[ok])[:, HEAD]
    consecutive = np.diff(np.flatnonzero(ok)) == 1
    moves = np.linalg.norm(np.diff(err, axis=0), axis=-1)[consecutive]
    if not moves.size:
        return float("nan"), float("nan")
    return 1e3 * float(np.median(moves)), 1e3 * float(np.percentile(moves, 95))


def leg_without_take_offsets(times: np.ndarray, est: np.ndarray, truth_motion) -> float:
    """Leg angle error (degrees) of (T, 25, 3) estimates once each leg joint's own mean offset over the take, in the
    truth's segment frame, is taken away: an oracle no system has (it needs the truth), printed as a diagnostic of
    where the leg error comes from.  What it leaves is the error that changes within the take (noise, lag,
    pose-dependent offsets); the difference from the plain figure is the subject's constant joint definition."""
    truth = truth_at(truth_motion, times)
    frames = segment_frames(truth)
    out = est.copy()
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for j in {j for side in LEGS.values() for j in side}:
            local = np.einsum("tab,ta->tb", frames[:, j], est[:, j] - truth[:, j])      # R_segmentᵀ (est − truth)
            out[:, j] = est[:, j] - np.einsum("tab,b->ta", frames[:, j], np.nanmean(local, axis=0))
        return float(np.mean([np.nanmean(np.abs(leg_angle(out, s) - leg_angle(truth, s))) for s in LEGS]))


def lag_ms(times: np.ndarray, est: np.ndarray, truth_motion, joints: tuple[int, ...] | None = None) -> float:
    """Residual lag of (T, 25, 3) estimates against the truth, ms (+ late); NaN when the joints barely move."""
    truth = truth_motion.at(times)
    sel = list(joints) if joints is not None else slice(None)
    speed = np.linalg.norm(np.diff(truth[:, sel], axis=0), axis=-1) / np.diff(times)[:, None]
    if not np.sqrt(np.nanmean(speed**2)) >= MIN_LAG_SPEED:
        return float("nan")
    return 1e3 * estimate_lag(times, est, truth_motion.times, truth_motion.positions, max_lag=0.2, step=0.002, joints=joints,
                              on="position")


# ---------------------------------------------------------------- estimators

def arrivals(session, rng: np.random.Generator) -> list[tuple[float, object]]:
    """(arrival time at the main PC, SkeletonFrame) of every frame, in arrival order: the frame's ready time (its
    stamp, ``session_frames``) plus a transport delay.  (The place for other clock and transport models.)"""
    from tracking.sim.session import session_frames

    items = [(ready + rng.uniform(*TRANSPORT_S), frame) for ready, _sensor, frame in session_frames(session)]
    items.sort(key=lambda x: x[0])
    return items


#: The simulated headset IMU of the replay: its accelerometer's constant bias (head frame, m/s²; the simulator's own
#: noise model has white noise only) and its reports' USB delay to the main PC, s.
IMU_ACCEL_BIAS = (0.05, -0.04, 0.03)
IMU_DELAY_S = 0.002
#: Where the simulated IMU sits relative to the eyes' centre (head frame: x right, y up, z back; m): the estimator
#: takes the IMU to be at the eyes (``head_to_eye``), a real DK2's board is not, so its lever correction is judged
#: with 2.5 cm of error in its lever arm rather than with the simulator's own.
IMU_FROM_EYES_M = (0.0, 0.015, -0.02)


def headset_reports(truth, seed: int) -> list[tuple[float, object]]:
    """(host time, decoded SensorReport) of a simulated DK2 worn by the take's subject, in time order: the IMU at the
    headset (IMU_FROM_EYES_M from ``HeadsetCalibration().head_to_eye`` in front of the Head joint, head orientation from
    the truth's joints;
    ``tracking.headset.sim``), at 1 kHz, one sample a report, with the simulator's noise and gyro bias plus
    IMU_ACCEL_BIAS, encoded as DK2 report bytes and decoded by the application's decoder."""
    from calibration.files import HeadsetCalibration
    from tracking.headset import packet as pk
    from tracking.headset.sim import HeadTrajectory, ImuNoise, head_rotation_from_joints, synthesize_imu
    from tracking.skeleton import Joint

    t, pos = truth.times, truth.positions
    rot = head_rotation_from_joints(pos[:, Joint.Head], pos[:, Joint.Neck], pos[:, Joint.ShoulderLeft], pos[:, Joint.ShoulderRight])
    offset = np.asarray(HeadsetCalibration().head_to_eye, dtype=np.float64) + np.asarray(IMU_FROM_EYES_M)
    traj = HeadTrajectory(t, pos[:, Joint.Head] + np.einsum("tij,j->ti", rot, offset), rot)
    count = int((t[-1] - t[0]) * pk.IMU_RATE_HZ) - 2
    raw_a, raw_g = synthesize_imu(traj, float(t[0]), count, ImuNoise(), np.random.default_rng(seed))
    raw_a = raw_a + np.round(np.asarray(IMU_ACCEL_BIAS) / pk.ACCEL_SCALE_M_S2).astype(np.int64)
    out = []
    for k in range(count):
        when = float(t[0]) + k / pk.IMU_RATE_HZ
        data = pk.encode_dk2_sensor_report(raw_a[k:k + 1], raw_g[k:k + 1], sample_count=k, timestamp_us=int(round(when * 1e6)) % pk.TIMESTAMP_MODULUS)
        out.append((when + IMU_DELAY_S, pk.decode_sensor_report(data)))
    return out


def run_realtime(session, settings: FusionSettings, particles: int, view: ViewBias | None, joint_model: JointModel | None,
                 seed: int, imu: bool = False) -> dict:
    """Real time as the app's loop runs it: at each 75 Hz tick ``update`` the frames that arrived, ``step`` when any
    arrived (else every FUSION_MAX_GAP_S); every joint predicted to the display time (tick + one frame: ``predict``,
    the avatar's pose), the head predicted to the display time and smoothed by the head-pose moving average.

    returns : ticks (N,), joints (N, 25, 3) predicted to the display times, held (N, 25, 3) the last step's output as it is
    (shown at the display time without the prediction),
    described (N, 25) the instant each joint of ``held`` describes (``RealtimeFusion.described``), display times (N,),
    heads (N, 3) at display, ms per step, stamps (S,) and recorded (S, 25, 3): each step's pose as a session recording
    keeps it, stamped with the instant it describes (``FusedSkeleton.describes``, ``SessionRecorder.record_fused``);
    with ``imu``, also heads_imu (N, 3): the same with the headset
    accelerometer's share added (``HeadPoseEstimator.display_head``, fed ``headset_reports`` as they arrive; the
    yaw offset θ0 set from the truth's first second, as the headset step would)
    """
    from tracking.headset.headpose import HeadPoseEstimator, MovingAverage3
    from tracking.headset.settings import HeadsetSettings

    fusion = RealtimeFusion(session.calibration_used, settings, np.random.default_rng(settings.seed), particles=particles,
                            view_bias=view, joint_model=joint_model)
    smoother = MovingAverage3(HeadsetSettings().position_window_s)
    items = arrivals(session, np.random.default_rng(seed))
    ticks = np.arange(session.start_time + 0.05, session.start_time + session.truth.duration, 1.0 / LOOP_HZ)
    joints = np.full((ticks.size, N_JOINTS, 3), np.nan)
    held = np.full((ticks.size, N_JOINTS, 3), np.nan)
    described = np.full((ticks.size, N_JOINTS), np.nan)
    heads = np.full((ticks.size, 3), np.nan)
    heads_imu = np.full((ticks.size, 3), np.nan)
    reports = headset_reports(session.truth, seed) if imu else []
    estimator, smoother_imu, r, yaw_set = HeadPoseEstimator(), MovingAverage3(HeadsetSettings().position_window_s), 0, False
    cameras = HeadPoseEstimator()      # fed no IMU report: the cameras' line alone, its jumps blended in as with the IMU
    i, last_step, spent, steps = 0, -np.inf, 0.0, 0
    stamps, recorded, last_stamp = [], [], -np.inf
    for n, t in enumerate(ticks):
        new = False
        while i < len(items) and items[i][0] <= t:
            fusion.update(items[i][1])
            i += 1
            new = True
        while r < len(reports) and reports[r][0] <= t:
            estimator.add_report(reports[r][1], reports[r][0])
            r += 1
        if imu and not yaw_set and t >= session.start_time + 1.0 and estimator.earth_rotation() is not None:
            estimator.set_yaw_offset(_yaw_offset(estimator.earth_rotation(), session.truth, float(t)))
            yaw_set = True
        if new or t - last_step >= FUSION_MAX_GAP_S:
            t0 = time.perf_counter()
            fused = fusion.step(float(t))
            spent += time.perf_counter() - t0
            steps += 1
            last_step = t
            last_stamp = max(fused.describes, last_stamp)      # as the recorder keeps its stamps in order
            if not stamps or last_stamp > stamps[-1]:         # (a stamp held back to the previous one: judged once)
                stamps.append(last_stamp)
                recorded.append(fused.positions)
        if fusion.last is None:
            continue
        display = t + 1.0 / LOOP_HZ
        joints[n] = fusion.predict(float(display))   # as app.loop: the avatar's pose at the frame's display time
        held[n] = fusion.last.positions
        described[n] = fusion.described
        coasting = bool(fused.coasting[HEAD])
        head = viewpoint_head(cameras, fusion, coasting, float(display + smoother.lag()))   # the smoothing's lag asked ahead
        if np.isfinite(head).all():
            smoother.add(float(display), head)
        value = smoother.value()
        if value is not None:
            heads[n] = value
        if yaw_set:
            aided = viewpoint_head(estimator, fusion, coasting, float(display + smoother_imu.lag()))
            if np.isfinite(aided).all():
                smoother_imu.add(float(display), aided)
            value = smoother_imu.value()
            if value is not None:
                heads_imu[n] = value
    return {"ticks": ticks, "joints": joints, "held": held, "described": described, "display": ticks + 1.0 / LOOP_HZ, "heads": heads,
            "heads_imu": heads_imu, "ms": 1e3 * spent / max(steps, 1), "stamps": np.array(stamps),
            "recorded": np.array(recorded).reshape(-1, N_JOINTS, 3)}


def viewpoint_head(source, fusion: RealtimeFusion, coasting: bool, ask: float) -> np.ndarray:
    """As app.loop's ``_head_joint``: the Head at ``ask`` along the cameras' line (+ the IMU's share when ``source``, a
    HeadPoseEstimator, has one) with its jumps blended in, else the fusion's ``head_at``; NaN (and the blend reset)
    while the head coasts."""
    if coasting:
        source.blend.reset()
        return np.full(3, np.nan)
    head = source.display_head(ask, fusion.head_line())
    return fusion.head_at(ask)[0] if head is None else head


def _yaw_offset(R_earth_head: np.ndarray, truth, t: float) -> float:
    """θ0 with R_world_head = Rz(−θ0) R_earth_head, from the truth's head orientation at time ``t`` (what the
    headset step measures, thesis §2.2.4)."""
    from tracking.headset.sim import head_rotation_from_joints
    from tracking.skeleton import Joint

    p = truth.at(np.array([t]))[0]
    R_world = head_rotation_from_joints(p[None, Joint.Head], p[None, Joint.Neck], p[None, Joint.ShoulderLeft], p[None, Joint.ShoulderRight])[0]
    M = R_world @ R_earth_head.T          # = Rz(−θ0)
    return float(-np.arctan2(M[1, 0], M[0, 0]))


class _Recording:
    def __init__(self, tracks):
        self.tracks = tracks
        self.path = "<simulated>"


def run_offline(session, settings: FusionSettings, particles: int, view: ViewBias | None, joint_model: JointModel | None):
    """Offline fusion of the take: the FusedTrajectory and the wall time, s."""
    t0 = time.perf_counter()
    traj = fuse_recording(_Recording(session.tracks), session.calibration_used, settings, rate=EVAL_RATE, particles=particles,
                          rng=np.random.default_rng(settings.seed), view_bias=view, joint_model=joint_model)
    return traj, time.perf_counter() - t0


def on_grid(traj, grid: np.ndarray) -> np.ndarray:
    """A FusedTrajectory (its grid shifted by the latencies removed) linearly interpolated at ``grid``: (T, 25, 3)."""
    flat = traj.positions.reshape(len(traj.times), -1)
    out = np.stack([np.interp(grid, traj.times, flat[:, c], left=np.nan, right=np.nan) for c in range(flat.shape[1])], axis=1)
    return out.reshape(len(grid), N_JOINTS, 3)


def single_sensors(session, view: ViewBias | None, grid: np.ndarray) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Each sensor's joints in world at ``grid``, interpolated between its frames at their capture times (stamp minus
    the calibrated latency; gaps > MAX_GAP_S left missing), as the Kinect reports them (mirrored or not):
    names, positions (K, T, 25, 3), states (K, T, 25)."""
    names, pos, st = [], [], []
    for tr in session.tracks:
        cam = session.calibration_used.camera(tr.sensor)
        times = tr.times - (view.latency_of(tr.sensor) if view is not None else 0.0)
        present = tr.body_ids[:, 0] >= 0
        with np.errstate(invalid="ignore"):
            world = cam.kinect_to_world(tr.positions[:, 0])
        world[~present] = np.nan
        states = np.where(present[:, None], tr.states[:, 0], 0.0)
        world[states <= 0] = np.nan
        k = np.clip(np.searchsorted(times, grid), 1, len(times) - 1)
        t0, t1 = times[k - 1], times[k]
        a = np.clip((grid - t0) / np.maximum(t1 - t0, 1e-9), 0.0, 1.0)[:, None, None]
        p = (1 - a) * world[k - 1] + a * world[k]
        p[(t1 - t0 > MAX_GAP_S) | (grid < times[0]) | (grid > times[-1])] = np.nan
        names.append(tr.sensor)
        pos.append(p)
        st.append(np.minimum(states[k - 1], states[k]))
    return names, np.stack(pos), np.stack(st)


def naive_average(pos: np.ndarray, states: np.ndarray) -> np.ndarray:
    """Confidence-weighted average of the sensors: (K, T, 25, 3), (K, T, 25) → (T, 25, 3) (no mirror handling, no filter)."""
    w = np.where(np.isfinite(pos).all(-1), states, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.einsum("ktj,ktjc->tjc", w, np.nan_to_num(pos)) / w.sum(0)[..., None]


# ---------------------------------------------------------------- the lab's calibration products

def fit_lab(lab: int, settings: FusionSettings, particles: int, duration: float) -> tuple[JointModel, ViewBias, dict]:
    """The clinic's once-per-lab procedure on the fitting set of ``lab``: each calibration take's sensors' latencies
    against the reference, its view bias from the sensors alone; the take fused offline with them and paired with its
    truth (joint centres only) for the joint model.  Returns (joint model, view-bias product, description)."""
    from tracking.sim.effects import SensorEffects
    from tracking.sim.session import simulate_session

    fused, truth, groups, products, lags = [], [], [], [], []
    for k, (exercise, seed) in enumerate(CALIBRATION_TAKES):
        session = simulate_session(exercise, duration=duration, seed=seed, effects=SensorEffects(crossing=False),
                                   calibration_error=True, subject=seed, bias_seed=lab)
        latency = {}
        for tr in session.tracks:
            cam = session.calibration_used.camera(tr.sensor)
            with np.errstate(invalid="ignore"):
                world = cam.kinect_to_world(tr.positions[:, 0])
            world[tr.states[:, 0] < 1.0] = np.nan          # tracked joints only
            # on the trunk and head (a mirror leaves them in place): how late the sensor's stamps are against the reference
            latency[tr.sensor] = estimate_lag(tr.times, world, session.truth.times, session.truth.positions, joints=CENTRE_JOINTS)
        lags.append(latency)
        zero = ViewBias.zero(tuple(latency)).with_latency(latency)
        traj, _ = run_offline(session, replace(settings, joint_model="", view_bias=""), particles, zero, None)
        products.append(traj.view_bias)
        grid = traj.times[(traj.times >= traj.times[0] + WARMUP_S) & (traj.times <= session.truth.times[-1] - 0.1)]
        rows = np.searchsorted(traj.times, grid)
        fused.append(traj.positions[rows])
        reference = session.truth.at(grid)
        reference[:, list(UNMEASURED)] = np.nan
        truth.append(reference)
        groups.append(np.full(len(grid), k))
    takes_text = ", ".join(f"{e} subject/seed {s}" for e, s in CALIBRATION_TAKES)
    model = fit_joint_model(np.concatenate(fused), np.concatenate(truth), metadata={"fitted_from": takes_text, "lab": lab},
                            groups=np.concatenate(groups))
    names = products[0].sensors
    latency = {n: float(np.nanmedian([lg[n] for lg in lags])) for n in names}
    view = average_view_bias(products, {"lab": lab, "fitted_from": takes_text}).with_latency(latency)
    return model, view, {"takes": takes_text, "latency_ms": {n: round(1e3 * v, 1) for n, v in latency.items()},
                         "not_reproducible": model.metadata.get("not_reproducible", [])}


# ---------------------------------------------------------------- one take

#: "real time": the avatar's pose at its display time (a sensor latency and a frame after the frames it comes from,
#: carried there by the display prediction); "real time, recorded": the same fusion's steps as a session recording
#: keeps them, each at the instant it describes (what an analysis of the recorded real-time skeleton sees).
METHODS_FUSED = ("real time", "real time, recorded", "offline")


def head_at_display(rt: dict, truth, since: float, shift: np.ndarray | None = None, key: str = "heads") -> tuple[np.ndarray, np.ndarray]:
    """(display times (N,), head poses (N, 25, 3) with only the Head set) of a real-time run after ``since``;
    ``shift`` (N_ticks, 3) moves the heads (a joint model's correction); key "heads_imu": with the headset IMU."""
    keep = (rt["ticks"] >= since) & (rt["display"] <= truth.times[-1])
    heads = rt[key] + (0.0 if shift is None else shift)
    keep &= np.isfinite(heads).all(axis=1)
    pose = np.full((int(keep.sum()), N_JOINTS, 3), np.nan)
    pose[:, HEAD] = heads[keep]
    return rt["display"][keep], pose


def evaluate(take: Take, duration: float, settings: FusionSettings, rt_particles: int, off_particles: int, model: JointModel,
             view: ViewBias) -> dict:
    """Every method's metrics on one take, raw (no joint model) and with the joint model: {block: {method: metrics}},
    and the residual lags measured on the take's timing probe ("lag")."""
    session = simulate(take, duration)
    truth = session.truth
    t0 = session.start_time
    since = t0 + WARMUP_S
    grid = np.arange(since, t0 + truth.duration - 0.1, 1.0 / EVAL_RATE)
    out: dict = {"raw": {}, "jm": {}, "extra": {}, "lag": {}}
    # the joint model corrects the output only (the filter stays in the Kinect's joints), so one run of each fusion
    # serves both blocks: the model is applied to its outputs
    rt = run_realtime(session, settings, rt_particles, view, None, take.seed, imu=True)
    traj, wall = run_offline(session, settings, off_particles, view, None)
    offline = on_grid(traj, grid)
    keep = (rt["ticks"] >= since) & (rt["display"] <= truth.times[-1])
    # each tick's pose is shown at its display time (tick + one frame): both real-time outputs are judged then
    shown, joints, held = rt["display"][keep], rt["joints"][keep], rt["held"][keep]
    inside = (rt["stamps"] >= since) & (rt["stamps"] <= truth.times[-1])
    stamps, recorded = rt["stamps"][inside], rt["recorded"][inside]
    for block, jm in (("raw", None), ("jm", model)):
        fix = (lambda p: p) if jm is None else jm.apply
        out[block]["real time"] = metrics(shown, fix(joints), truth)
        out[block]["real time, not predicted"] = metrics(shown, fix(held), truth)
        out[block]["real time, recorded"] = metrics(stamps, fix(recorded), truth)
        out[block]["offline"] = metrics(grid, fix(offline), truth)
        # diagnostic, not a target: each step's output against the truth at the instant it describes (no display lag)
        when = rt["described"][keep]
        inside = np.isfinite(when).all(axis=1) & (when.max(axis=1, initial=-np.inf) <= truth.times[-1])
        out["extra"][f"{block} real time at its instant"] = metrics(when[inside], fix(held[inside]), truth)
        out["extra"][f"{block} leg without the take's offsets"] = {
            "real time": leg_without_take_offsets(shown, fix(joints), truth),
            "offline": leg_without_take_offsets(grid, fix(offline), truth)}
        shift = None if jm is None else (jm.apply(rt["joints"]) - rt["joints"])[:, HEAD]     # the model's shift of the head
        out["extra"][f"{block} head"] = {}
        for key, name in (("heads", "head_cm"), ("heads_imu", "head_imu_cm")):
            disp, pose = head_at_display(rt, truth, since, shift, key=key)
            err = np.linalg.norm(pose[:, HEAD] - truth.at(disp)[:, HEAD], axis=-1)
            out["extra"][f"{block} head"][name] = 100 * float(np.mean(err)) if err.size else float("nan")
    out["extra"]["step_ms"], out["extra"]["offline_xrt"] = rt["ms"], truth.duration / wall
    out["extra"]["jitter_mm"] = jitter_mm(shown, joints, truth)
    for key, name in (("heads", "head_jitter_mm"), ("heads_imu", "head_imu_jitter_mm")):
        # every displayed frame, NaN ones included: a frame without a head breaks the run of consecutive frames
        out["extra"][name] = head_jitter_mm(shown, rt[key][keep], truth)
    names, pos, st = single_sensors(session, view, grid)
    for k, name in enumerate(names):
        out["raw"][f"single {name}"] = metrics(grid, pos[k], truth)
        out["jm"][f"single {name}"] = metrics(grid, model.apply(pos[k]), truth)
    naive = naive_average(pos, st)
    out["raw"]["naive average"] = metrics(grid, naive, truth)
    out["jm"]["naive average"] = metrics(grid, model.apply(naive), truth)
    # what the view-bias removal and the latency calibration add: the same take offline without them
    plain, _ = run_offline(session, replace(settings, view_bias_self=False), off_particles, None, None)
    out["extra"]["offline raw, no view bias, no latency"] = metrics(grid, on_grid(plain, grid), truth)
    # residual lags, on the timing probe (the lab's latencies; no pull to remove there)
    probe = simulate(take, duration, probe=True)
    timing = ViewBias.zero(view.sensors).with_latency({n: view.latency_of(n) for n in view.sensors})
    rt_p = run_realtime(probe, settings, rt_particles, timing, None, take.seed, imu=True)
    k = (rt_p["ticks"] >= since) & (rt_p["display"] <= probe.truth.times[-1])
    disp, pose = head_at_display(rt_p, probe.truth, since)
    disp_i, pose_i = head_at_display(rt_p, probe.truth, since, key="heads_imu")
    off_p, _ = run_offline(probe, settings, off_particles, timing, None)
    off_plain, _ = run_offline(probe, settings, off_particles, None, None)
    out["lag"] = {"offline": lag_ms(grid, on_grid(off_p, grid), probe.truth),
                  "offline, latency not removed": lag_ms(grid, on_grid(off_plain, grid), probe.truth),
                  "real-time head at display": lag_ms(disp_i, pose_i, probe.truth, (HEAD,)),
                  "real-time head at display, cameras only": lag_ms(disp, pose, probe.truth, (HEAD,)),
                  "real time, every joint predicted": lag_ms(rt_p["display"][k], rt_p["joints"][k], probe.truth),
                  "real time, not predicted": lag_ms(rt_p["display"][k], rt_p["held"][k], probe.truth),
                  "real time, recorded": lag_ms(rt_p["stamps"][rt_p["stamps"] >= since], rt_p["recorded"][rt_p["stamps"] >= since],
                                                probe.truth)}
    return out


# ---------------------------------------------------------------- targets and report

def target_checks(result: dict) -> list[tuple[str, str, float, float, bool]]:
    """(block, target, value, limit, passed) of every issue #17 target for one take."""
    out = []
    for block in ("raw", "jm"):
        rows = result[block]
        best = min(v["mean_cm"] for k, v in rows.items() if k.startswith("single"))
        naive = rows["naive average"]["mean_cm"]
        for method in METHODS_FUSED:
            m = rows[method]
            if block == "raw":
                out.append((block, f"{method} / best single", m["mean_cm"] / best, 0.6, m["mean_cm"] <= 0.6 * best))
                out.append((block, f"{method} / naive", m["mean_cm"] / naive, 0.35, m["mean_cm"] <= 0.35 * naive))
            else:
                out.append((block, f"{method} / best single", m["mean_cm"] / best, 0.45, m["mean_cm"] <= 0.45 * best))
            out.append((block, f"{method} within 10 cm %", m["within_10cm"], 99.0, m["within_10cm"] >= 99.0))
            out.append((block, f"{method} leg deg", m["leg_deg"], 4.0, m["leg_deg"] <= 4.0))
            out.append((block, f"{method} back deg", m["back_deg"], 2.5, m["back_deg"] <= 2.5))
    # a lag is checked where the probe's joints move enough to measure one (NaN: too still; counted in the summary)
    for name, label, limit in (("offline", "offline lag ms", 10.0), ("real-time head at display", "real-time head lag at display ms", 15.0)):
        lag = result["lag"][name]
        if np.isfinite(lag):
            out.append(("lag", label, lag, limit, abs(lag) <= limit))
    return out


def print_take(take: Take, result: dict) -> None:
    print(f"\n== {take.label()}  (real-time step {result['extra']['step_ms']:.2f} ms mean; offline "
          f"{result['extra']['offline_xrt']:.1f}x real time; avatar's still knees and ankles move "
          f"{result['extra']['jitter_mm']:.1f} mm per displayed frame, median; the headset's viewpoint beyond the head's "
          f"motion: {result['extra']['head_imu_jitter_mm'][0]:.1f} mm median, {result['extra']['head_imu_jitter_mm'][1]:.1f} mm "
          f"95th percentile per frame with the IMU, {result['extra']['head_jitter_mm'][0]:.1f} / "
          f"{result['extra']['head_jitter_mm'][1]:.1f} mm cameras only)")
    for block, title in (("raw", "raw (no reference system)"), ("jm", "joint model (fitted on the lab's calibration takes)")):
        rows = result[block]
        head = result['extra'][block + ' head']
        print(f"  {title}; real-time head at display {head['head_imu_cm']:.2f} cm with the headset IMU, {head['head_cm']:.2f} cm cameras only")
        print(f"  {'method':<26} {'mean cm':>8} {'<10 cm %':>9} {'leg °':>7} {'back °':>7}")
        for method, m in rows.items():
            print(f"  {method:<26} {m['mean_cm']:8.2f} {m['within_10cm']:9.1f} {m['leg_deg']:7.2f} {m['back_deg']:7.2f}")
    m = result["extra"]["offline raw, no view bias, no latency"]
    print(f"  offline raw without the view-bias removal and the latency calibration: {m['mean_cm']:.2f} cm, "
          f"{m['within_10cm']:.1f} % < 10 cm, leg {m['leg_deg']:.2f}°, back {m['back_deg']:.2f}°")
    for block in ("raw", "jm"):
        m = result["extra"][f"{block} real time at its instant"]
        print(f"  {block} real time at the instant each estimate describes (no display lag; not a target): {m['mean_cm']:.2f} cm, "
              f"leg {m['leg_deg']:.2f}°, back {m['back_deg']:.2f}°")
    for block in ("raw", "jm"):
        m = result["extra"][f"{block} leg without the take's offsets"]
        print(f"  {block} leg error with each leg joint's own mean offset over the take removed (an oracle; diagnostic): "
              f"real time {m['real time']:.2f}°, offline {m['offline']:.2f}°")
    print("  residual lag on the timing probe, ms: " + "; ".join(f"{k} {v:+.1f}" for k, v in result["lag"].items()))
    checks = target_checks(result)
    failed = [f"{b}: {name} {value:.3g} (limit {limit:g})" for b, name, value, limit, ok in checks if not ok]
    print(f"  targets: {sum(c[4] for c in checks)}/{len(checks)} pass" + ("; MISSES: " + "; ".join(failed) if failed else ""))


def print_summary(results: list[tuple[Take, dict]], heading: str) -> None:
    """The range of every target figure over the takes, misses first, then the gains of the view-bias removal."""
    print(f"\n######## {heading}: {len(results)} takes")
    table: dict[tuple[str, str], list[tuple[float, bool, Take]]] = {}
    limits = {}
    for take, res in results:
        for block, name, value, limit, ok in target_checks(res):
            table.setdefault((block, name), []).append((value, ok, take))
            limits[(block, name)] = limit
    total = sum(len(v) for v in table.values())
    passed = sum(ok for v in table.values() for _, ok, _ in v)
    print(f"  {passed}/{total} target checks pass")
    print(f"  {'block':<5} {'target':<34} {'limit':>6} {'min':>8} {'median':>8} {'max':>8} {'pass':>7}")
    for (block, name), vals in sorted(table.items(), key=lambda kv: sum(ok for _, ok, _ in kv[1]) - len(kv[1])):
        v = np.array([x[0] for x in vals])
        print(f"  {block:<5} {name:<34} {limits[(block, name)]:6g} {v.min():8.3f} {np.median(v):8.3f} {v.max():8.3f} "
              f"{sum(x[1] for x in vals):3d}/{len(vals):<3d}")
    misses = [(block, name, value, take) for (block, name), vals in table.items() for value, ok, take in vals if not ok]
    print(f"  every miss ({len(misses)}):")
    for block, name, value, take in misses:
        print(f"    {block:<4} {name:<34} {value:8.3f}  {take.label()}")
    for block in ("raw", "jm"):
        for method in METHODS_FUSED + ("real time, not predicted",):
            v = np.array([r[block][method]["mean_cm"] for _, r in results])
            print(f"  {block:<4} {method:<26} mean joint error {v.min():.2f}–{v.max():.2f} cm (median {np.median(v):.2f})")
    for name in results[0][1]["lag"]:
        v = np.array([r["lag"][name] for _, r in results])
        print(f"  lag  {name:<34} {np.nanmin(v):+.1f} to {np.nanmax(v):+.1f} ms (median {np.nanmedian(v):+.1f}; "
              f"{int(np.isnan(v).sum())} takes too still to measure)")
    for block in ("raw", "jm"):
        rows = [r["extra"][f"{block} real time at its instant"] for _, r in results]
        print(f"  {block:<4} real time at its instant (no display lag; diagnostic) " + ", ".join(
            f"{key} {min(m[key] for m in rows):.2f}–{max(m[key] for m in rows):.2f} (median {np.median([m[key] for m in rows]):.2f})"
            for key in ("mean_cm", "leg_deg", "back_deg")))
    v = np.array([r["extra"]["jitter_mm"] for _, r in results])
    print(f"  real time: the avatar's still knees and ankles move {np.nanmin(v):.1f}–{np.nanmax(v):.1f} mm per displayed frame "
          f"(median over takes {np.nanmedian(v):.1f}; diagnostic, not a target)")
    for name, label in (("head_imu_jitter_mm", "with the IMU"), ("head_jitter_mm", "cameras only")):
        med = np.array([r["extra"][name][0] for _, r in results])
        p95 = np.array([r["extra"][name][1] for _, r in results])
        print(f"  real time: the headset's viewpoint moves beyond the head's own motion {label}: median {np.nanmin(med):.1f}–"
              f"{np.nanmax(med):.1f} mm per frame, 95th percentile {np.nanmin(p95):.1f}–{np.nanmax(p95):.1f} mm (diagnostic)")
    for block in ("raw", "jm"):
        for method in ("real time", "offline"):
            v = np.array([r["extra"][f"{block} leg without the take's offsets"][method] for _, r in results])
            print(f"  {block:<4} {method:<10} leg without the take's own mean joint offsets (oracle; diagnostic) "
                  f"{v.min():.2f}–{v.max():.2f}° (median {np.median(v):.2f})")
    plain = np.array([r["extra"]["offline raw, no view bias, no latency"]["mean_cm"] for _, r in results])
    with_vb = np.array([r["raw"]["offline"]["mean_cm"] for _, r in results])
    print(f"  offline raw: view-bias removal + latency calibration {np.median(plain):.2f} → {np.median(with_vb):.2f} cm median "
          f"(every take better: {bool((with_vb < plain).all())}; per take {', '.join(f'{a:.2f}→{b:.2f}' for a, b in zip(plain, with_vb))})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="14 s takes, one lab, walking and lifting, fewer particles offline")
    parser.add_argument("--tuning", action="store_true", help="run the tuning set instead of the held-out evaluation set")
    parser.add_argument("--exercises", nargs="+", default=None, help=f"default: {' '.join(EXERCISES)}")
    parser.add_argument("--scenarios", nargs="+", default=None, choices=SCENARIOS)
    parser.add_argument("--labs", type=int, nargs="+", default=None, help="evaluation labs (bias draws), default: "
                        + " ".join(map(str, EVALUATION_LABS)))
    parser.add_argument("--first-seed", type=int, default=EVALUATION_SEED0,
                        help=f"first subject/seed of the evaluation takes (default {EVALUATION_SEED0}; another held-out draw of "
                             f"subjects with other --labs: seeds above {EVALUATION_SEED0} + 19, never fitted or tuned on)")
    parser.add_argument("--duration", type=float, default=None, help="take length, s (default 20, quick 14; the first 6.6 s "
                                                                         "are the foot-raise cue)")
    parser.add_argument("--clock", choices=("lsl", "client"), default="lsl",
                        help="client: instead, the same takes recorded with LSL-KinectV2 client stamps against proper LSL "
                             "stamps, through LabRecorder-style files, with and without the lab's latency calibration "
                             "(benchmarks/_client_timing.py, issue 15; --quick: 512 particles, seed 21)")
    args = parser.parse_args(argv)
    if args.clock == "client":
        from _client_timing import main as client_timing

        return client_timing(([] if args.exercises is None else ["--exercises", *args.exercises])
                             + ([] if args.duration is None else ["--duration", str(args.duration)])
                             + (["--particles", "512", "--seeds", "21"] if args.quick else []))
    exercises = tuple(args.exercises or (("walking", "lifting") if args.quick else EXERCISES))
    scenarios = tuple(args.scenarios or SCENARIOS)
    duration = args.duration or (14.0 if args.quick else 20.0)
    settings = FusionSettings()
    off_particles = 1024 if args.quick else settings.offline_particles
    if args.tuning:
        labs, seed0, heading = (TUNING_LAB,), TUNING_SEED0, "TUNING SET (used to choose parameters; not an accuracy claim)"
    else:
        labs = tuple(args.labs or (EVALUATION_LABS[:1] if args.quick else EVALUATION_LABS))
        if args.first_seed < EVALUATION_SEED0:
            parser.error(f"--first-seed below {EVALUATION_SEED0} would reach the fitting or tuning subjects")
        seed0, heading = args.first_seed, "HELD-OUT EVALUATION SET"
    plan = takes(labs, seed0, exercises, scenarios)
    print(f"fitting set (per lab): {', '.join(f'{e} subject/seed {s}' for e, s in CALIBRATION_TAKES)}, scenario lab, {duration:.0f} s each")
    print(f"{heading.lower()}: " + "; ".join(t.label().replace("  ", " ") for t in plan))
    print(f"tuning set (not run here unless --tuning): lab {TUNING_LAB}, subjects/seeds from {TUNING_SEED0}; "
          f"held-out: labs {', '.join(map(str, EVALUATION_LABS))}, subjects/seeds from {EVALUATION_SEED0}")
    results = []
    for lab in labs:
        t0 = time.perf_counter()
        model, view, info = fit_lab(lab, settings, off_particles, duration)
        print(f"\nlab {lab}: joint model and view-bias product fitted on its calibration takes ({time.perf_counter() - t0:.0f} s): "
              f"latencies {info['latency_ms']} ms; joint model leaves uncorrected {', '.join(info['not_reproducible']) or 'nothing'}")
        for take in (t for t in plan if t.lab == lab):
            res = evaluate(take, duration, settings, settings.particles, off_particles, model, view)
            print_take(take, res)
            results.append((take, res))
    print_summary(results, heading)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
