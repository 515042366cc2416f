"""The drift monitor in the application: marker and banner on an alarm, the operator's dismissal, and the live
re-calibration from the skeleton (the CLI's step) applied to the fusion at once."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from app.drift import DriftWatch
from calibration.files import Calibration
from calibration.frames import transform_points
from calibration.rigid import pose_difference
from tests.calibration.test_skeleton import RATE, _walk
from tracking.fusion.drift import LiveDrift
from tracking.sim.bump import Bump, bumped_camera
from tracking.sim.layout import default_layout


class FusionStub:
    def __init__(self, live):
        self.drift = live
        self.replaced = []

    def replace_camera(self, cam):
        self.replaced.append(cam)


def test_alarm_marker_banner_dismiss_and_live_recalibration(rng):
    layout = default_layout()
    names = [c.name for c in layout.cameras]
    live = LiveDrift(names, thread=False)
    rig = SimpleNamespace(calibration=Calibration(layout.cameras), fusion=FusionStub(live))
    markers, saved = [], []
    watch = DriftWatch(rig, markers.append, saved.append)
    cam = layout.camera("kinect_3")
    moved = bumped_camera(cam, Bump("kinect_3", 30.0, (0.02, -0.02, -0.01), (0.0, 0.0, 2.0)))
    delta = moved.T_world_camera @ np.linalg.inv(cam.T_world_camera)
    truth = _walk(rng, 75.0, 0.9)
    for i, x in enumerate(truth):
        t = i / RATE
        obs = x[None].repeat(4, axis=0) + rng.normal(0, 0.01, (4, 25, 3))
        if t >= 30.0:   # kinect_3 knocked: with its old pose it reports the world moved by delta⁻¹
            obs[2] = transform_points(np.linalg.inv(delta), obs[2])
        live.observe(t, names, [t] * 4, obs, np.ones((4, 25)))
        watch.poll(t)
    assert [a.sensor for a in live.alarms] == ["kinect_3"]
    assert any(m.startswith("drift: kinect_3 moved") and "s before this marker" in m for m in markers)
    assert watch.banner() and "kinect_3 seems to have moved" in watch.banner()[0]
    report = watch.recalibrate("kinect_3", truth.shape[0] / RATE)
    assert report.passed, [(c.label, c.value) for c in report.checks]
    dm, ddeg = pose_difference(rig.calibration.camera("kinect_3").T_world_camera, moved.T_world_camera)
    assert dm < 0.02 and ddeg < 0.5
    assert rig.fusion.replaced and saved and live.alarms == [] and "calibration skeleton ok" in markers[-1]
    # a second alarm, dismissed by the operator
    live.monitor._state["kinect_1"].alarm = live.monitor._state["kinect_3"].alarm   # (any alarm object will do)
    watch.dismiss("kinect_1")
    assert watch.alarmed() == [] and markers[-1] == "drift alarm dismissed: kinect_1"


def test_recalibration_waits_for_enough_movement():
    import pytest

    from tracking.errors import CalibrationError

    layout = default_layout()
    live = LiveDrift([c.name for c in layout.cameras], thread=False)
    watch = DriftWatch(SimpleNamespace(calibration=Calibration(layout.cameras), fusion=FusionStub(live)), lambda m: None)
    with pytest.raises(CalibrationError, match="no drift alarm for kinect_2"):
        watch.recalibrate("kinect_2", 10.0)


def test_the_demo_tries_a_refused_recalibration_again_while_the_baseline_is_kept():
    from app.drift import MIN_AFTER_S, RETRY_S

    alarm = SimpleNamespace(sensor="kinect_2", since=100.0)
    live = SimpleNamespace(alarms=[alarm], history_s=90.0)
    watch = DriftWatch(SimpleNamespace(fusion=SimpleNamespace(drift=live)), lambda m: None)
    assert watch.due(150.0) == []                       # not the demo: the operator decides
    watch.auto_recalibrate = True
    assert watch.due(100.0 + MIN_AFTER_S) == []
    first = 100.0 + MIN_AFTER_S + 2.0
    assert watch.due(first) == ["kinect_2"]
    assert watch.due(first + 1.0) == []                 # refused (the alarm stands): not at once again
    assert watch.due(first + RETRY_S) == ["kinect_2"]
    assert watch.due(100.0 + 61.0) == []                # the 30 s before the alarm have left the 90 s kept
    live.alarms = []
    assert watch.due(first + 2 * RETRY_S) == []         # re-calibrated: nothing left to try
