"""`calibrate skeleton --all` from the operator window (#18): the CLI's step on the session's last closed recording, run
in the background, its table in the calibration panel's results, then applied (fusion, rig, drift monitor, a file in
the session folder) only when the operator accepts it; refused with one sentence before any recording, and for a
recording it cannot read."""

from __future__ import annotations

import shutil
from concurrent.futures import wait
from dataclasses import replace

import numpy as np
import pytest

from app.drift import attach
from app.loop import MainLoop
from app.session import SessionFolder
from app.skeletoncal import all_step
from app.ui.model import OperatorModel
from calibration.files import load_calibration
from tests.app.fakes import fake_rig

#: The simulator's effects left out, as in tests/tracking/fusion/test_skeleton_all.py: the view-dependent biases and the
#: latencies are the benchmark's business; mirroring, leg swaps, occlusion, noise, drops and outliers stay.
WITHOUT = ("latency", "subject_shape", "joint_bias", "pose_bias", "view_bias", "view_noise", "wobble", "bottom_edge", "crossing")
#: Longest wait for the background fit of a 45 s walk (its CPU time is a few seconds; a loaded CI machine is slower), s.
FIT_TIMEOUT_S = 600.0


@pytest.fixture(scope="module")
def walk_xdf(tmp_path_factory):
    """A simulated 45 s walk around the room, as `rehabvr simulate` writes it (the true poses in calibration.toml)."""
    from app.cli import main

    take = tmp_path_factory.mktemp("walk")
    without = [a for e in WITHOUT for a in ("--without", e)]
    assert main(["simulate", "--exercise", "walking", "--duration", "45", "--seed", "9", *without, "--output", str(take)]) == 0
    return take / "session.xdf"


def _session(tmp_path):
    rig = fake_rig()
    live = attach(rig)
    folder = SessionFolder.create(tmp_path, "w01")
    model = OperatorModel(folder, rig, lambda p: None, ("walking",), exercise="walking")
    return rig, folder, model, MainLoop(rig, None, model, hz=75.0), live


def _finish(model, loop):
    """Wait for the background step, then one operator frame (which hands its report to the panel)."""
    wait([model.walk._future], timeout=FIT_TIMEOUT_S)
    loop.step()
    assert not model.walk.running
    return model.calibration_results["skeleton_all"]


def test_the_window_runs_the_cli_step_on_the_recording_and_applies_it_only_when_accepted(tmp_path, walk_xdf):
    rig, folder, model, loop, live = _session(tmp_path)
    before = {c.name: c.T_world_camera.copy() for c in rig.calibration.cameras}
    # nothing recorded yet: one sentence saying what to record
    refused = model.calibrate_all_from_walk()
    assert refused is not None and not refused.passed and "record the patient walking" in refused.summary
    assert not model.walk.running
    # the walk recorded in this session (a closed recording of the session folder)
    path = folder.new_file("recording")
    shutil.copy(walk_xdf, path)
    model.recordings.append(path)
    assert model.calibrate_all_from_walk() is None and model.walk.running
    report = _finish(model, loop)
    # the same table as `rehabvr calibrate skeleton --all` on the same file, the first sensor as the reference
    cli = all_step(path, rig.calibration, "kinect_1")
    assert [(c.label, c.value, c.passed) for c in report.checks] == [(c.label, c.value, c.passed) for c in cli.checks]
    assert "kinect_1 (reference)" in report.checks[0].label
    assert any(m.startswith("calibration skeleton --all ") for _, m in model.markers)
    assert report.passed, report.summary   # without the view biases, 45 s place every sensor
    assert model.walk.pending is report
    # refused by the operator: nothing changes, nothing is written
    model.answer_walk_calibration(False)
    assert model.walk.pending is None and not list(folder.path.glob("calibration_walk*.toml"))
    assert all(np.array_equal(rig.calibration.camera(n).T_world_camera, t) for n, t in before.items())
    assert rig.fusion.drift is live and model.markers[-1][1] == "calibration skeleton --all refused by the operator"
    # run again; a result without one of the session's sensors is not applied (it would stay in the old world)
    model.calibrate_all_from_walk()
    report = _finish(model, loop)
    model.walk.pending = replace(report, calibration=replace(report.calibration, cameras=report.calibration.cameras[:3]))
    model.answer_walk_calibration(True)
    assert "did not place kinect_4" in model.notices[-1] and not list(folder.path.glob("calibration_walk*.toml"))
    assert all(np.array_equal(rig.calibration.camera(n).T_world_camera, t) for n, t in before.items())
    assert rig.fusion.drift is live and model.walk.pending is None
    # accepted: the fusion, the rig and a new drift monitor take the new poses, the file is written
    model.walk.pending = report
    model.answer_walk_calibration(True)
    written = load_calibration(folder.path / "calibration_walk.toml")
    for cam in report.calibration.cameras:
        np.testing.assert_allclose(rig.fusion.cameras[cam.name].T_world_camera, cam.T_world_camera, atol=1e-12)
        np.testing.assert_allclose(rig.calibration.camera(cam.name).T_world_camera, cam.T_world_camera, atol=1e-12)
        np.testing.assert_allclose(written.camera(cam.name).T_world_camera, cam.T_world_camera, atol=1e-9)
    assert not np.allclose(rig.calibration.camera("kinect_2").T_world_camera, before["kinect_2"], atol=1e-3)
    assert rig.fusion.drift is not live and rig.fusion.drift.monitor.names == live.monitor.names
    np.testing.assert_allclose(rig.fusion.drift.monitor.positions, [c.position for c in report.calibration.cameras])
    assert "redo the robot calibration and the headset yaw" in model.markers[-1][1] and model.walk.pending is None


def test_a_recording_it_cannot_read_is_one_sentence(tmp_path):
    rig, folder, model, loop, _ = _session(tmp_path)
    path = folder.new_file("recording")
    path.write_bytes(b"not an xdf file")
    model.recordings.append(path)
    model.calibrate_all_from_walk()
    report = _finish(model, loop)
    assert not report.passed and report.error.startswith(path.name) and model.walk.pending is None


@pytest.mark.requires_gl
def test_the_panel_buttons_run_and_accept_it_through_imgui(gl_context, tmp_path, walk_xdf):
    """The calibration panel's own buttons, clicked through ImGui's input: the step's button, then Accept."""
    from app.config import parse_config
    from app.ui.overlay import UiOverlay
    from app.views import OffscreenViews, make_scene_views
    from tests.app.test_ui_offscreen import SIZE, _click

    rig, folder, model, _, _ = _session(tmp_path)
    path = folder.new_file("recording")
    shutil.copy(walk_xdf, path)
    model.recordings.append(path)
    ui = UiOverlay(gl_context)
    try:
        config = parse_config({"render": {"msaa": 0, "shadow_map_size": 512}})
        views = OffscreenViews(gl_context, make_scene_views(gl_context, config, rig.clock, headset=True, eye_size=(240, 270)),
                               (480, 270), SIZE, ui=ui)
        loop = MainLoop(rig, views, model)
        loop.step()
        assert "calibration_skeleton_all" in ui.rects and "accept_skeleton_all" not in ui.rects
        _click(ui, model, views.operator_fbo, "calibration_skeleton_all")
        assert model.walk.running or "skeleton_all" in model.calibration_results
        _finish(model, loop)
        loop.step()   # drawn with the report: Accept / Refuse offered
        assert model.walk.pending is not None and "accept_skeleton_all" in ui.rects
        _click(ui, model, views.operator_fbo, "accept_skeleton_all")
        assert (folder.path / "calibration_walk.toml").exists() and model.walk.pending is None
    finally:
        ui.release()
