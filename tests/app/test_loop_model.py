"""The main loop and the operator model over fake devices: stages timed, faults become banners, controls change state."""

from __future__ import annotations

import numpy as np
import pyxdf
import pytest

from app.loop import STAGES, MainLoop
from app.session import SessionFolder
from app.ui.model import OperatorModel
from tests.app.fakes import fake_rig
from tracking.fusion.bones import load_bones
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
    # the avatar's pose: the fusion's joints carried to the display time (one frame after the step)
    np.testing.assert_allclose(state.display_pose, rig.fusion.predict(state.time + loop.period), atol=1e-12)
    from app.views import _display_pose

    assert _display_pose(state) is not None and np.allclose(_display_pose(state), state.display_pose, equal_nan=True)
    state.display_pose = None                     # a fusion that cannot predict: the step's joints as they are
    assert _display_pose(state) is state.fused.positions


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
    assert bones.passed and bones.values["count"] == 24 and (folder.path / "bones.toml").exists()
    assert load_bones(folder.path / "bones.toml").lengths == pytest.approx(bones.values["bones"].lengths)   # the CLI's file format
    check = model.run_calibration_step("check")
    assert check.passed and len(check.checks) == 4 and all(v < 60 for v in check.values.values())
    yaw = model.run_calibration_step("headset")
    assert yaw.passed and "θ0" in yaw.summary and yaw.values["yaw_offset_deg"] == pytest.approx(0.0, abs=1e-9)
    robot = model.run_calibration_step("robot_check")
    assert "hands_to_effector_mm" in robot.values
    assert set(model.calibration_results) == {"bones", "check", "headset", "robot_check"}
    markers = [text for _, text in model.markers]
    assert "calibration bones ok: 24 bones from" in " ".join(markers)


def test_missed_frames_are_counted_when_a_frame_overruns(session):
    from tests.app.fakes import SlowViews

    rig, _, model, loop = session
    loop.views = SlowViews(0.03)  # longer than the 13.3 ms display slot
    loop.run(duration=0.2)
    assert loop.stats.missed >= 3 and loop.stats.summary()["within_budget"] < 0.5


def test_unmatched_streams_are_listed_apart_from_the_sensors(session):
    from types import SimpleNamespace

    rig, _, model, loop = session
    rig.clock.step = 0.11  # statistics every frame
    plain_stats = rig.ingest.stats

    def stats_with_a_stranger():
        out = plain_stats()
        out["stranger@pc9 (lab9-k1)"] = SimpleNamespace(state="unknown", sensor=None, rate_hz=30.0, latency_ms=5.0, clock_offset_ms=0.0,
                                                        reasons=("matches no calibrated sensor by source_id, hostname or name",))
        return out

    rig.ingest.stats = stats_with_a_stranger
    for _ in range(3):
        loop.step()
    assert set(model.sensors) == {c.name for c in rig.calibration.cameras}   # not a sensor row
    assert model.unmatched_streams == ["stranger@pc9 (lab9-k1): matches no calibrated sensor by source_id, hostname or name"]
    assert any(b == "unmatched streams recorded, not fused: stranger@pc9 (lab9-k1)" for b in model.banner)
    assert not any("sensor lost" in b for b in model.banner)
    rig.ingest.stats = plain_stats
    loop.step()
    assert model.unmatched_streams == [] and not any("unmatched" in b for b in model.banner)


def test_fusion_steps_only_with_new_data_or_every_thirtieth_of_a_second(session):
    rig, _, model, loop = session
    rig.clock.step = 0.004            # 250 frames a second of simulated time
    plain_poll = rig.ingest.poll
    polls = iter(range(10_000))
    rig.ingest.poll = lambda: plain_poll() if next(polls) % 5 == 0 else []
    model.start_recording("steps")
    fresh = [loop.step().fused_new for _ in range(60)]
    model.stop_recording()
    assert fresh[0] and 12 <= sum(fresh) <= 40 and sum(fresh) == loop.fusion_steps
    assert loop.state.fused is not None     # frames between steps keep showing the last skeleton


def test_quaternion_of_the_recorded_head_rotation_matches_scipy():
    from scipy.spatial.transform import Rotation

    from tracking.sources.recorder import quaternion_wxyz

    rots = Rotation.random(300, random_state=2)
    mats = np.concatenate([rots.as_matrix(), np.stack([np.diag(d) for d in ([1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1])])])
    for m in mats:
        x, y, z, w = Rotation.from_matrix(m).as_quat()
        ref = np.array([w, x, y, z]) * (1 if w >= 0 else -1)
        got = quaternion_wxyz(m)
        assert got[0] >= 0 and (np.allclose(got, ref, atol=1e-9) or (abs(w) < 1e-9 and np.allclose(got, -ref, atol=1e-9)))


def _stall_once(rig, seconds: float = 0.6) -> None:
    """The robot's poll blocks once, on the third frame (what must never happen in a session)."""
    import time

    plain_poll = rig.robot.poll
    calls = iter(range(1000))

    def poll(t):
        if next(calls) == 2:
            time.sleep(seconds)
        plain_poll(t)

    rig.robot.poll = poll


def test_a_stalled_frame_is_counted_and_summarised_in_one_line(session, caplog):
    import logging

    rig, _, model, loop = session
    _stall_once(rig)
    loop.stall_report_s = 0.3
    with caplog.at_level(logging.WARNING):
        loop.run(duration=1.2)
    assert loop.stats.stalls == 1 and loop.stats.summary()["stalls"] == 1
    lines = [r.getMessage() for r in caplog.records if "over 0.3 s" in r.getMessage()]
    assert len(lines) == 1 and "1 frame over 0.3 s" in lines[0] and "in robot" in lines[0]   # the stage it stalled in
    assert "\n" not in lines[0] and not any("stack" in r.getMessage() and "Thread" in r.getMessage() for r in caplog.records)


def test_with_debug_stalls_every_threads_stack_is_logged(session, caplog):
    import logging

    rig, _, model, loop = session
    _stall_once(rig)
    loop.stall_report_s = 0.3
    loop.debug_stalls = True
    with caplog.at_level(logging.WARNING, logger="app.loop"):
        loop.run(duration=1.2)
    assert loop.stats.stalls == 1
    text = "\n".join(r.getMessage() for r in caplog.records)
    assert "frame stalled" in text and "in poll" in text   # the blocked call is named in the stacks


def test_angle_plots_take_the_fusion_steps_in_batches_with_the_per_step_values(session):
    from app.ui.model import PLOTS_EVERY_S
    from tracking.analysis.angles import back_angle, knee_flexion

    rig, _, model, loop = session
    rig.clock.step = 1.0 / 75.0
    for _ in range(40):
        state = loop.step()
    history = list(model._fused_history)
    n = len(model.plot_time)
    assert 0 < n < len(history) and history[-1][0] - model.plot_time[-1] < PLOTS_EVERY_S + 1e-9   # plotted: a prefix, lagging < 0.1 s
    assert list(model.plot_time) == [t for t, _, _ in history[:n]]
    for k, (_, pose, _) in enumerate(history[:n]):   # the batched angles are the per-step ones, bit for bit
        assert model.plots["knee_left"][k] == float(knee_flexion(pose, "Left"))
        assert model.plots["knee_right"][k] == float(knee_flexion(pose, "Right"))
        assert model.plots["back"][k] == float(back_angle(pose))
    assert all(len(v) == n for v in model.plots.values()) and state.time - model._plots_time < PLOTS_EVERY_S
