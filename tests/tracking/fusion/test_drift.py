"""Live drift monitor: a moved sensor is found and named, a still one is not, the operator's dismissal and a
re-calibration reset it; and the whole path from a simulated bumped session to `rehabvr calibrate skeleton`."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.skeleton import move_as_pose
from tests.calibration.test_skeleton import POSE, RATE, _walk
from calibration.frames import transform_points
from calibration.rigid import pose_difference
from tracking.fusion.drift import DriftMonitor, DriftSettings

NAMES = ("kinect_1", "kinect_2", "kinect_3", "kinect_4")


def _feed(monitor, truth, rng, bump_at=None, delta=None, sensor=1, noise=0.01):
    """Stream a synthetic take (T, 25, 3) through the monitor; returns [(time, alarm)]."""
    raised = []
    for i, x in enumerate(truth):
        t = i / RATE
        obs = x[None].repeat(4, axis=0) + rng.normal(0, noise, (4, 25, 3))
        if bump_at is not None and t >= bump_at:
            obs[sensor] = transform_points(np.linalg.inv(delta), obs[sensor])
        raised += [(t, a) for a in monitor.add(t, obs, np.ones((4, 25)))]
    return raised


def test_a_bumped_sensor_is_named_within_seconds_and_down_weighted(rng):
    monitor = DriftMonitor(NAMES)
    delta = move_as_pose(np.array([0.0, 0.0, 2.0, 0.02, -0.02, -0.01]), POSE[:3, 3])   # 3 cm, 2° of yaw
    raised = _feed(monitor, _walk(rng, 45.0, 0.8), rng, bump_at=30.0, delta=delta)
    assert [a.sensor for _, a in raised] == ["kinect_2"], raised
    t, alarm = raised[0]
    assert 30.0 < t <= 35.0 and alarm.shift_m > 0.03 and "kinect_2 seems to have moved" in alarm.message
    assert monitor.weight("kinect_2") == DriftSettings().down_weight and monitor.weight("kinect_1") == 1.0
    monitor.dismiss("kinect_2")
    assert monitor.alarms == [] and monitor.weight("kinect_2") == 1.0
    monitor.recalibrated("kinect_2")
    assert monitor.baseline("kinect_2") is None and monitor.baseline("kinect_1") is not None


def test_still_sensors_raise_no_alarm(rng):
    monitor = DriftMonitor(NAMES)
    assert _feed(monitor, _walk(rng, 60.0, 0.8), rng, noise=0.02) == []
    est = monitor.estimate("kinect_3")
    assert est is not None and est.shift_m < 0.02 and est.shift_sigma > 0


def test_a_given_baseline_is_used_at_once(rng):
    monitor = DriftMonitor(NAMES, baselines={n: np.eye(4) for n in NAMES})
    delta = move_as_pose(np.array([0.0, 0.0, 0.0, 0.05, 0.0, 0.0]), POSE[:3, 3])     # moved before the session: 5 cm
    raised = _feed(monitor, _walk(rng, 12.0, 0.8), rng, bump_at=0.0, delta=delta)
    assert [a.sensor for _, a in raised] == ["kinect_2"]


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="4 sensors"):
        DriftMonitor(NAMES).add(0.0, np.zeros((3, 25, 3)), np.zeros((3, 25)))


@pytest.mark.slow
def test_simulated_bump_then_calibrate_skeleton(tmp_path, capsys):
    """`rehabvr simulate --bump` → `rehabvr calibrate skeleton`: the moved sensor's pose comes back nearer the truth than
    the stale calibration, and a still subject is refused with the movement to ask for."""
    from app.cli import main
    from calibration.files import load_calibration
    from calibration.rigid import pose_difference

    walk, still = tmp_path / "walk", tmp_path / "still"
    assert main(["simulate", "--exercise", "walking", "--duration", "42", "--seed", "7", "--bump", "kinect_3@20:2,-2,-1:0,0,2",
                 "--output", str(walk)]) == 0
    rc = main(["calibrate", "skeleton", str(walk / "session.xdf"), "--calibration", str(walk / "calibration.toml"),
               "--output", str(walk / "refined.toml"), "--sensor", "kinect_3", "--start", "21", "--baseline-start", "0",
               "--baseline-duration", "19"])
    out = " ".join(capsys.readouterr().out.split())
    assert "kinect_3 moved: optical centre" in out and "relative to a baseline window" in out
    true = load_calibration(walk / "calibration_bumped.toml").camera("kinect_3").T_world_camera
    stale = pose_difference(load_calibration(walk / "calibration.toml").camera("kinect_3").T_world_camera, true)
    if rc == 0:
        refined = pose_difference(load_calibration(walk / "refined.toml").camera("kinect_3").T_world_camera, true)
        assert refined[0] < stale[0] and refined[1] < stale[1]
    else:
        assert "REFUSED" in out and not (walk / "refined.toml").exists()
    assert main(["simulate", "--exercise", "fixed_pose", "--duration", "25", "--seed", "8", "--output", str(still)]) == 0
    assert main(["calibrate", "skeleton", str(still / "session.xdf"), "--calibration", str(still / "calibration.toml"),
                 "--output", str(still / "refined.toml"), "--sensor", "kinect_1"]) == 1
    out = " ".join(capsys.readouterr().out.split())   # the console wraps long notes
    assert "walk across the room" in out and "REFUSED" in out and not (still / "refined.toml").exists()


@pytest.mark.slow
def test_realtime_fusion_feeds_the_monitor_and_trusts_a_bumped_sensor_less():
    """RealtimeFusion stepped through a simulated take whose kinect_2 is knocked at 28 s (after the monitor's 20 s
    baseline): the live monitor (fed by the fusion's own observations) names kinect_2 and its qualities drop."""
    from tracking.fusion.drift import LiveDrift
    from tracking.fusion.realtime import RealtimeFusion
    from tracking.fusion.settings import FusionSettings
    from tracking.sim.bump import Bump, bump_session
    from tracking.sim.session import session_frames, simulate_session

    session, _ = bump_session(simulate_session("lifting", duration=40.0, seed=17),
                              Bump("kinect_2", 28.0, (0.02, -0.02, -0.01), (0.0, 0.0, 2.0)))
    fusion = RealtimeFusion(session.calibration_used, FusionSettings(particles=128), np.random.default_rng(0))
    fusion.drift = LiveDrift([c.name for c in session.calibration_used.cameras], thread=False)
    seen = []
    items = list(session_frames(session))
    i = 0
    for t in np.arange(items[0][0], items[-1][0], 1 / 75):   # the app's loop: 75 Hz, a step when frames arrived
        new = False
        while i < len(items) and items[i][0] + 0.005 <= t:
            fusion.update(items[i][2])
            i, new = i + 1, True
        if new:
            fusion.step(float(t))
        seen += [(t - session.start_time, a.sensor) for a in fusion.drift.take_new_alarms()]
    assert seen and seen[0][1] == "kinect_2" and 28.0 < seen[0][0] < 38.0, seen
    assert {s for _, s in seen} == {"kinect_2"}
    assert fusion.drift.weights(["kinect_2", "kinect_1"]).tolist() == [fusion.drift.monitor.settings.down_weight, 1.0]


def _facing_take(rng, headings_deg: np.ndarray, sensors: np.ndarray, pull_depth: np.ndarray, pull_cos2: float, noise=0.005):
    """(K, T, 25, 3) four sensors' views of a body that faces ``headings_deg`` (one per instant), each joint pulled toward
    the sensor along its line of sight by depth_k + pull_cos2 · cos 2φ (φ: facing vs the direction to the sensor)."""
    from tracking.skeleton import JOINT_INDEX as J

    local = np.column_stack([rng.uniform(-0.12, 0.12, 25), rng.uniform(-0.25, 0.25, 25), np.linspace(0.05, 1.7, 25)])
    local[J["HipLeft"]], local[J["HipRight"]], local[J["SpineBase"]] = (0.0, 0.1, 0.9), (0.0, -0.1, 0.9), (0.0, 0.0, 0.95)
    psi = np.radians(headings_deg)
    rot = np.stack([np.stack([np.cos(psi), -np.sin(psi), 0 * psi], -1), np.stack([np.sin(psi), np.cos(psi), 0 * psi], -1),
                    np.stack([0 * psi, 0 * psi, 1 + 0 * psi], -1)], axis=1)              # (T, 3, 3) yaw; local +x faces
    centre = np.column_stack([0.6 * np.cos(psi / 3), 0.6 * np.sin(psi / 2), 0 * psi])   # wanders over the floor
    truth = np.einsum("tij,kj->tki", rot, local) + centre[:, None]
    facing = rot[:, :2, 0]
    out = []
    for eye, depth in zip(sensors, pull_depth):
        u = eye - truth
        u /= np.linalg.norm(u, axis=-1, keepdims=True)
        to = eye[:2] - truth[:, J["SpineBase"], :2]
        cos = np.sum(facing * to, axis=1) / np.linalg.norm(to, axis=1)
        pull = depth + pull_cos2 * (2 * cos ** 2 - 1)                                  # cos 2φ = 2 cos² φ − 1
        out.append(truth + pull[:, None, None] * u + rng.normal(0, noise, truth.shape))
    return np.array(out), np.ones((len(sensors), len(truth), 25))


def test_view_bias_fitted_on_the_baseline_is_removed_before_the_skeleton_fit(rng):
    """A still sensor whose view of the body depends on the subject's heading: baseline turning every way, the window
    facing one way.  Without the bias removed the step finds a move that did not happen; with it, it does not."""
    from calibration.frames import make_pose
    from calibration.skeleton import fit_sensor_pose, relative_pose
    from tracking.fusion.drift import without_view_bias

    sensors = np.array([[3.0, 0.0, 1.5], [0.0, 3.0, 1.5], [-3.0, 0.0, 1.5], [0.0, -3.0, 1.5]])
    depth = np.array([0.01, -0.01, 0.02, 0.0])
    n = int(20 * RATE)
    before = _facing_take(rng, np.linspace(0, 720, n), sensors, depth, 0.04)
    after = _facing_take(rng, 20 + 15 * np.sin(np.linspace(0, 12, n)), sensors, depth, 0.04)
    times = np.arange(n) / RATE
    pose = make_pose(np.eye(3), sensors[1])

    def move(b, a):
        fb = fit_sensor_pose(pose, b[0], b[1], times, 1, min_horizontal_spread=0.0)
        fa = fit_sensor_pose(pose, a[0], a[1], times, 1, min_horizontal_spread=0.0)
        return pose_difference(relative_pose(pose, fa.correction, fb.correction), pose)

    raw = move(before, after)
    (_, b_obs, b_q), (_, a_obs, a_q) = without_view_bias(NAMES, sensors, (times, *before), (times, *after))
    fixed = move((b_obs, b_q), (a_obs, a_q))
    assert raw[0] > 0.01, raw                      # the heading change alone looks like a centimetre-size move
    assert fixed[0] < raw[0] / 3 and fixed[0] < 0.006 and fixed[1] < 0.15, (raw, fixed)
    np.testing.assert_array_equal(b_q, before[1])  # qualities untouched


def test_the_monitor_removes_the_view_bias_fitted_on_its_first_seconds(rng):
    """No sensor moves.  Each sees the body pulled toward it by an amount that depends on the body's heading; the
    baseline turns every way, the rest faces one way.  Without the sensors' positions the heading change looks like
    moves; given them, the monitor fits the view bias on its first 20 s, removes it, and stays quiet."""
    sensors = np.array([[3.0, 0.0, 1.5], [0.0, 3.0, 1.5], [-3.0, 0.0, 1.5], [0.0, -3.0, 1.5]])
    depth = np.array([0.01, -0.01, 0.02, 0.0])
    n = int(20 * RATE)
    before = _facing_take(rng, np.linspace(0, 720, n), sensors, depth, 0.04, noise=0.01)
    after = _facing_take(rng, 20 + 15 * np.sin(np.linspace(0, 24, 2 * n)), sensors, depth, 0.04, noise=0.01)
    obs, q = np.concatenate([before[0], after[0]], axis=1), np.concatenate([before[1], after[1]], axis=1)

    def alarms(monitor):
        return [a.sensor for i in range(obs.shape[1]) for a in monitor.add(i / RATE, obs[:, i], q[:, i])]

    assert alarms(DriftMonitor(NAMES)), "the heading change alone should look like a move without the bias removed"
    monitor = DriftMonitor(NAMES, positions=sensors)
    assert alarms(monitor) == []
    assert monitor.view_bias is not None and all(monitor.estimate(n).shift_m < 0.01 for n in NAMES)


def test_a_disagreement_that_wandered_over_the_baseline_needs_a_larger_change(rng):
    """kinect_3's view wanders by ±3.5 cm (20 s period) from the start, no sensor moves: its σ holds the wander, so it
    raises no alarm, while the others stay sharp; a real knock of kinect_2 later is still named."""
    truth = _walk(rng, 70.0, 0.8)
    wander = 0.035 * np.sin(2 * np.pi * np.arange(len(truth)) / RATE / 20.0)
    monitor = DriftMonitor(NAMES)
    delta = move_as_pose(np.array([0.0, 0.0, 2.0, 0.02, -0.02, -0.01]), POSE[:3, 3])
    raised = []
    for i, x in enumerate(truth):
        t = i / RATE
        obs = x[None].repeat(4, axis=0) + rng.normal(0, 0.01, (4, 25, 3))
        obs[2, :, 0] += wander[i]
        if t >= 55.0:
            obs[1] = transform_points(np.linalg.inv(delta), obs[1])
        if t == 50.0:
            sigmas = {n: monitor.estimate(n).shift_sigma for n in NAMES}
        raised += [(t, a.sensor) for a in monitor.add(t, obs, np.ones((4, 25)))]
    assert sigmas["kinect_3"] > 0.01 and max(sigmas[n] for n in NAMES if n != "kinect_3") < 0.005, sigmas
    assert [s for _, s in raised] == ["kinect_2"] and raised[0][0] > 55.0, raised


def test_leaving_the_bumped_sensor_out_does_not_make_the_others_look_moved(rng):
    """Each sensor disagrees with the others by its own constant offset (as the view pull does), so once the bumped
    sensor is left out of the consensus, the other sensors' agreement with the remaining two moves by centimetres
    although they did not move: only the bumped sensor is named."""
    offsets = np.array([[0.05, 0.0, 0.0], [0.0, 0.05, 0.0], [-0.05, 0.0, 0.01], [0.0, -0.05, -0.01]])
    monitor = DriftMonitor(NAMES)
    delta = move_as_pose(np.array([0.0, 0.0, 2.0, 0.03, -0.02, -0.01]), POSE[:3, 3])   # ~4 cm, 2° of yaw
    truth = _walk(rng, 55.0, 0.8)
    raised = []
    for i, x in enumerate(truth):
        t = i / RATE
        obs = x[None] + offsets[:, None] + rng.normal(0, 0.01, (4, 25, 3))
        if t >= 30.0:
            obs[1] = transform_points(np.linalg.inv(delta), obs[1])
        raised += [(t, a) for a in monitor.add(t, obs, np.ones((4, 25)))]
    assert [a.sensor for _, a in raised] == ["kinect_2"], [(round(t, 1), a.sensor) for t, a in raised]
    # the others are still estimated (shown), against the two sensors left
    assert all(monitor.estimate(n) is not None for n in NAMES)


def test_a_knock_of_a_few_centimetres_is_named_by_the_fast_detector_within_5_s(rng):
    """A knock that moves the subject 3.5 cm in the sensor's view: the slow detector's 8 s window straddles it for
    seconds (its shift grows with the share of the window after the knock), so only the fast one names it within 5 s;
    with the old 4.5 cm fast threshold it was named after 7 s or more."""
    delta = move_as_pose(np.array([0.0, 0.0, 0.0, 0.025, -0.025, 0.0]), POSE[:3, 3])   # 3.5 cm, no turn
    truth = _walk(rng, 45.0, 0.8)
    seed = int(rng.integers(1 << 30))
    first = {}
    for fast in (DriftSettings().fast_shift_m, 0.045):
        raised = _feed(DriftMonitor(NAMES, DriftSettings(fast_shift_m=fast)), truth, np.random.default_rng(seed),
                       bump_at=30.0, delta=delta)
        assert [a.sensor for _, a in raised] == ["kinect_2"], raised
        first[fast] = raised[0][0] - 30.0
    assert first[DriftSettings().fast_shift_m] <= 5.0 < first[0.045], first


def test_a_sensor_seen_in_bursts_still_gets_fast_estimates(rng):
    """A sensor whose joints pass for 0.4 s of every second (as while marching): fixed 0.5 s blocks of a 2 s window hold
    samples in two blocks only, too few for the jackknife; blocks of equal sample counts give the estimate, and a
    3.5 cm knock is named within 5 s."""
    from tracking.fusion.drift import _window_fit

    truth = _walk(rng, 45.0, 0.8)
    times = np.arange(len(truth)) / RATE
    seen = (times % 1.0) < 0.4
    own = truth[:60] + rng.normal(0, 0.01, (60, 25, 3))
    cons = truth[:60] + rng.normal(0, 0.005, (60, 25, 3))
    weight = np.where(seen[:60, None], 1.0, 0.0) * np.ones((60, 25))
    assert _window_fit(own, cons, weight, times[:60], 0.5, 50) is None
    got = _window_fit(own, cons, weight, times[:60], 0.5, 50, by_count=True)
    assert got is not None and len(got[2]) == 4
    delta = move_as_pose(np.array([0.0, 0.0, 0.0, 0.025, -0.025, 0.0]), POSE[:3, 3])   # 3.5 cm
    monitor = DriftMonitor(NAMES)
    raised = []
    for i, x in enumerate(truth):
        obs = x[None].repeat(4, axis=0) + rng.normal(0, 0.01, (4, 25, 3))
        q = np.ones((4, 25))
        q[1] = 1.0 if seen[i] else 0.0
        if times[i] >= 30.0:
            obs[1] = transform_points(np.linalg.inv(delta), obs[1])
        raised += [(times[i], a) for a in monitor.add(times[i], obs, q)]
    assert [a.sensor for _, a in raised] == ["kinect_2"] and raised[0][0] - 30.0 <= 5.0, raised
