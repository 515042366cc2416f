"""Display-time prediction of the real-time fusion (tracking.fusion.prediction): the instant an estimate describes,
and the head carried to the display time on a motion whose answer is known."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tracking.fusion.prediction import DisplayPredictor, described_time
from tracking.skeleton import JOINT_INDEX

HEAD = JOINT_INDEX["Head"]


def test_described_time_first_observation_and_unobserved_joints():
    tau = described_time(np.full(3, np.nan), 0.01, np.array([1.0, 1.2]), np.array([[1.0, 0.0, 0.0], [1.0, 0.5, 0.0]]),
                         np.full(3, np.inf), 0.035)
    # joint 0: the mean of both captures; joint 1: only the second (no prior: the observation is the estimate);
    # joint 2: never observed, still unknown
    assert tau[0] == pytest.approx(1.1)
    assert tau[1] == pytest.approx(1.2)
    assert np.isnan(tau[2])
    again = described_time(tau, 0.02, np.zeros(0), np.zeros((0, 3)), np.full(3, 1e-4), 0.035)
    assert again[:2] == pytest.approx(tau[:2] + 0.02)


def test_described_time_steady_state_lags_by_the_drift_shortfall():
    """Steps of dt whose frames are always ``age`` old, a prior carried by κ dt: the estimate settles (1 − κ) dt (1 − g)/g
    behind the frames (the closed form of the recursion), the weights of the quality-weighted capture mean respected."""
    dt, age, kappa, sigma_obs, var = 1 / 75, 0.08, 0.7, 0.035, 2e-4
    q = np.array([[0.9], [0.3]])
    tau = np.array([np.nan])
    for n in range(400):
        t = n * dt
        captures = np.array([t - age - 0.01, t - age + 0.03])          # quality-weighted mean: t − age
        tau = described_time(tau, kappa * dt, captures, q, np.array([var]), sigma_obs)
    precision = q.sum() / sigma_obs**2
    g = precision / (precision + 1 / var)
    expected = 399 * dt - age - (1 - kappa) * dt * (1 - g) / g
    assert tau[0] == pytest.approx(expected, abs=1e-9)


def test_predictor_uses_each_joints_own_age():
    p = DisplayPredictor(window_s=0.2, joints=2)
    for n in range(20):
        t = n * 0.01
        # joint 0 describes t − 0.05, joint 1 t − 0.10; both move at 1 m/s along x
        p.add(t, np.array([t - 0.05, t - 0.10]), np.array([[t - 0.05, 0, 0], [t - 0.10, 0, 0]], dtype=float))
    out = p.predict(0.3)
    assert out[:, 0] == pytest.approx([0.3, 0.3], abs=1e-9)


@pytest.fixture(scope="module")
def steady_walk():
    """A standing subject carried across the room at a constant 0.3 m/s, seen by four simulated sensors that stamp
    their frames 30–90 ms after capture (noise and capture timing on; no body-shape or view errors)."""
    from tracking.sim.effects import SensorEffects
    from tracking.sim.motion import Motion, make_motion
    from tracking.sim.session import simulate_session
    from tracking.sim.systematic import draw_sensor

    still = make_motion("fixed_pose", duration=9.0, seed=1)
    velocity = np.array([0.3, 0.1, 0.0])
    moved = still.positions + (still.times[:, None, None] - 4.5) * velocity
    motion = Motion(still.times, moved, still.rate, "steady walk", still.height)
    fx = SensorEffects.only("latency", "noise", "timing", latency_s=0.06, latency_spread_s=0.02)
    session = simulate_session("fixed_pose", seed=5, effects=fx, motion=motion, bias_seed=11)
    latency = {c.name: draw_sensor(11, k, fx).latency for k, c in enumerate(session.calibration.cameras)}
    return session, latency, velocity


def _head_lag_at_display(session, latency, velocity, view) -> float:
    """Mean lag of the head at display time (tick + one 75 Hz frame) along the motion, s, after the first 2 s."""
    from tracking.fusion.realtime import RealtimeFusion
    from tracking.fusion.settings import FusionSettings
    from tracking.sim.session import session_frames

    fusion = RealtimeFusion(session.calibration, replace(FusionSettings(), particles=256), np.random.default_rng(0), view_bias=view)
    items = list(session_frames(session))
    i, shown, truth = 0, [], []
    for t in np.arange(0.05, session.truth.duration - 0.1, 1 / 75):
        while i < len(items) and items[i][0] <= t:
            fusion.update(items[i][2])
            i += 1
        fusion.step(float(t))
        if t > 2.0:
            shown.append(fusion.head_at(t + 1 / 75)[0])
            truth.append(session.truth.at(np.array([t + 1 / 75]))[0, HEAD])
    behind = (np.array(truth) - np.array(shown)) @ velocity / (velocity @ velocity)   # s the head is behind
    return float(np.mean(behind))


def test_head_at_display_has_no_lag_on_a_steady_motion(steady_walk):
    from tracking.fusion.viewbias import ViewBias

    session, latency, velocity = steady_walk
    assert max(latency.values()) - min(latency.values()) > 0.015       # sensors of different latencies
    product = ViewBias.zero(tuple(latency)).with_latency(latency)
    lag = _head_lag_at_display(session, latency, velocity, product)
    assert abs(lag) < 0.004, f"head at display {1e3 * lag:+.1f} ms behind the truth"
    # without the latency calibration the head is behind by about the sensors' latency (the test can tell)
    uncalibrated = _head_lag_at_display(session, latency, velocity, None)
    assert uncalibrated == pytest.approx(np.mean(list(latency.values())), abs=0.02)


def test_predict_carries_the_body_part_of_the_way_and_the_head_all_of_it(steady_walk):
    """``predict`` (the avatar's display-time pose): the Head as ``head_at``, every other joint ``prediction_gain`` of
    the way from the last step's estimate to its line's value; on a steady walk the line is ahead of the estimate."""
    from tracking.fusion.realtime import RealtimeFusion
    from tracking.fusion.settings import FusionSettings
    from tracking.fusion.viewbias import ViewBias
    from tracking.sim.session import session_frames

    session, latency, velocity = steady_walk
    product = ViewBias.zero(tuple(latency)).with_latency(latency)
    fusion = RealtimeFusion(session.calibration, replace(FusionSettings(), particles=256, prediction_gain=0.5),
                            np.random.default_rng(0), view_bias=product)
    items = list(session_frames(session))
    i = 0
    for t in np.arange(0.05, 5.0, 1 / 75):
        while i < len(items) and items[i][0] <= t:
            fusion.update(items[i][2])
            i += 1
        fusion.step(float(t))
    t_d = float(t) + 1 / 75
    line, held, got = fusion.predictor.predict(t_d), fusion.last.positions, fusion.predict(t_d)
    np.testing.assert_allclose(got[HEAD], fusion.head_at(t_d)[0], atol=1e-12)
    body = np.arange(25) != HEAD
    np.testing.assert_allclose(got[body], held[body] + 0.5 * (line[body] - held[body]), atol=1e-12)
    ahead = (line[body] - held[body]) @ velocity / (velocity @ velocity)          # s the line is ahead of the estimate
    assert np.median(ahead) > 0.03
    fusion.settings = replace(fusion.settings, prediction_gain=1.0)
    np.testing.assert_allclose(fusion.predict(t_d), line, atol=1e-12)


def test_the_fused_pose_describes_the_instant_it_says(steady_walk):
    """``FusedSkeleton.describes`` (what a recording stamps the pose with): on a steady walk the pose is where the body
    was then, within a few ms, while at its step time it is a sensor latency and a frame behind."""
    from tracking.fusion.realtime import RealtimeFusion
    from tracking.fusion.settings import FusionSettings
    from tracking.fusion.viewbias import ViewBias
    from tracking.sim.session import session_frames

    session, latency, velocity = steady_walk
    product = ViewBias.zero(tuple(latency)).with_latency(latency)
    fusion = RealtimeFusion(session.calibration, replace(FusionSettings(), particles=256), np.random.default_rng(0), view_bias=product)
    items = list(session_frames(session))
    i, at_stamp, at_step = 0, [], []
    body = np.arange(25) != HEAD
    for t in np.arange(0.05, session.truth.duration - 0.1, 1 / 75):
        while i < len(items) and items[i][0] <= t:
            fusion.update(items[i][2])
            i += 1
        fused = fusion.step(float(t))
        if t > 2.0:
            for out, when in ((at_stamp, fused.describes), (at_step, fused.time)):
                gap = session.truth.at(np.array([when]))[0] - fused.positions
                out.append(np.median(gap[body] @ velocity) / (velocity @ velocity))     # s the pose is behind
    assert abs(np.mean(at_stamp)) < 0.006, f"{1e3 * np.mean(at_stamp):+.1f} ms behind its stamp"
    assert np.mean(at_step) > np.mean(list(latency.values())), f"{1e3 * np.mean(at_step):+.1f} ms behind the step"
