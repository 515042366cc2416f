"""The main loop and the operator model over fake devices: stages timed, faults become banners, controls change state."""

from __future__ import annotations

import numpy as np
import pyxdf
import pytest

from app.loop import STAGES, MainLoop
from app.session import SessionFolder
from app.ui.model import OperatorModel
from tests.app.fakes import fake_rig
from tracking.sources.recorder import SessionRecorder
from tracking.sources.settings import RecordingSettings


@pytest.fixture
def session(tmp_path):
    rig = fake_rig()
    folder = SessionFolder.create(tmp_path, "t01")
    model = OperatorModel(folder, rig, lambda p: SessionRecorder(p, RecordingSettings(flush_interval=0.1)), ("fixed_pose", "lifting"),
                          exercise="lifting")
    return rig, folder, model, MainLoop(rig, None, model, hz=75.0)


def test_every_stage_is_timed_and_fusion_tracks_the_subject(session):
    rig, _, model, loop = session
    rig.clock.step = 0.11  # sensor statistics refresh at 10 Hz: every frame here
    for _ in range(20):
        state = loop.step()
    summary = loop.stats.summary()
    assert summary["frames"] == 20
    assert set(summary["stages"]) == set(STAGES)
    assert all(np.isfinite(summary["stages"][s]["median"]) for s in ("ingest", "fusion", "head_pose", "robot"))
    head = state.fused.positions[3]
    assert np.isfinite(head).all() and 1.4 < head[2] < 1.9  # the fused Head joint of a standing subject
    # the head pose follows the fused Head joint, extrapolated to the display time by the fusion's head_at
    assert state.head is not None and np.allclose(state.head.position, head, atol=0.01)
    assert set(model.sensors) == {c.name for c in rig.calibration.cameras}
    assert all(r.connected and r.tracked_joints == 25 for r in model.sensors.values())
    assert len(model.plot_time) == 20 and np.isfinite(model.plots["knee_left"][-1])


def test_faults_become_banner_lines_and_the_loop_keeps_running(session):
    rig, _, model, loop = session
    rig.clock.step = 0.11  # sensor statistics refresh at 10 Hz: every frame here
    for _ in range(5):
        loop.step()
    assert not any("sensor lost" in b or "headset" in b or "robot" in b for b in model.banner)
    rig.ingest.dead.add("kinect_2")
    rig.headset.plugged = False
    rig.robot.running = False
    loop.step()
    text = " | ".join(model.banner)
    assert "sensor lost: kinect_2" in text and "headset unplugged" in text and "robot stale" in text
    assert model.sensors["kinect_2"].degraded
    # a device that raises is a named degraded stage, not a dead loop
    rig.robot.poll = lambda t: (_ for _ in ()).throw(OSError("socket gone"))
    loop.step()
    assert "robot" in loop.stage_errors and any("robot failing" in b for b in model.banner)
    rig.ingest.dead.clear()
    rig.headset.plugged = True
    rig.robot.running = True
    del rig.robot.poll
    loop.step()
    assert model.banner == []


def test_start_stop_recording_writes_a_readable_xdf_with_markers(session):
    rig, folder, model, loop = session
    path = model.start_recording("t01")
    for _ in range(10):
        loop.step()
    model.add_marker("lift 1")
    assert model.stop_recording() == path
    second = model.start_recording()
    model.stop_recording()
    assert path.name == "session.xdf" and second.name == "session-2.xdf"  # nothing overwritten
    streams, _ = pyxdf.load_xdf(str(path))
    names = {s["info"]["name"][0]: s for s in streams}
    markers = [m[0] for m in names["rehabvr-markers"]["time_series"]]
    assert any(m.startswith("recording start subject=t01") for m in markers) and "lift 1" in markers
    assert len(names["rehabvr-fused"]["time_stamps"]) == 10
    assert any(len(s["time_stamps"]) >= 10 for n, s in names.items() if n.startswith("kinect"))


def test_haptics_and_exercise_controls_reach_the_robot_and_the_recording(session):
    rig, _, model, loop = session
    model.set_haptics(mass=7.5, friction=3.0)
    assert rig.robot.haptics == {"mass": 7.5, "friction": 3.0}
    model.select_exercise("fixed_pose")
    assert model.exercise == "fixed_pose" and "Stand still" in model.instructions
    with pytest.raises(ValueError):
        model.select_exercise("juggling")
    with pytest.raises(Exception, match="pseudonymous"):
        model.start_recording("Jean Dupont")  # a personal name with a space is refused
    model.close()
    assert rig.robot.safe and not model.recording


def test_calibration_steps_report_quality(session):
    rig, folder, model, loop = session
    for _ in range(40):
        loop.step()
    bones = model.run_calibration_step("bones")
    assert bones.ok and bones.values["bones"] == 24 and (folder.path / "bones.toml").exists()
    check = model.run_calibration_step("check")
    assert check.ok and all(v < 60 for v in check.values.values())
    yaw = model.run_calibration_step("headset_yaw")
    assert "θ0" in yaw.summary
    robot = model.run_calibration_step("robot_markers")
    assert "hands_to_effector_mm" in robot.values
    assert set(model.calibration_results) == {"bones", "check", "headset_yaw", "robot_markers"}


def test_missed_frames_are_counted_when_a_frame_overruns(session):
    rig, _, model, loop = session

    class SlowViews:
        def update_scene(self, state, model):
            pass

        def skin(self):
            pass

        def draw(self, state, model):
            import time

            time.sleep(0.03)  # longer than the 13.3 ms display slot
            return None

    loop.views = SlowViews()
    loop.run(duration=0.2)
    assert loop.stats.missed >= 3 and loop.stats.summary()["within_budget"] < 0.5
