"""Live calibration capture: prompts, per-shot checks and retakes, the folder it writes, merging sensor PCs' folders,
and the whole path through a shipped backend (fake libfreenect2) → capture folder → `rehabvr calibrate extrinsics`."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

from calibration import synth
from calibration.captures import CaptureWriter, FolderCapture
from calibration.files import Calibration, load_calibration, save_calibration
from calibration.live import check_shot, merge_captures, nominal_camera, plan_for, record_capture
from calibration.rigid import pose_difference
from calibration.settings import CalibrationSettings
from tracking.errors import CalibrationError

SETTINGS = CalibrationSettings()
FAKES = Path(__file__).resolve().parents[1] / "fakes"


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Two synthetic Kinects, the ball at four positions, and an extrinsics capture folder of them (the truth)."""
    rng = np.random.default_rng(31)
    cams = synth.lab_cameras(rng, 2)
    folder = tmp_path_factory.mktemp("lab") / "extrinsics"
    w = CaptureWriter(folder, "extrinsics")
    room = synth.room()
    for c in cams:
        w.add(c.name, "background", synth.render_depth(c, room, rng), stem="background")
    for i, p in enumerate(synth.sphere_positions(SETTINGS.sphere_centre_height, 4)):
        scene = room + synth.sphere_on_stand(p, SETTINGS.sphere_radius)
        for c in cams:
            w.add(c.name, "positions", synth.render_depth(c, scene, rng), stem=f"position_{i + 1}")
    w.close(sphere_radius=SETTINGS.sphere_radius, sphere_centre_height=SETTINGS.sphere_centre_height)
    return cams, FolderCapture(folder)


class Replay:
    """A DepthSensor replaying a capture folder's frames in order (optionally a blank frame first: a bad shot)."""

    def __init__(self, name, frames, bad_first=0):
        self.name, self.frames, self.bad = name, list(frames), bad_first

    def grab_depth(self):
        if self.bad:
            self.bad -= 1
            return np.zeros((424, 512), dtype=np.uint16)
        return self.frames.pop(0)

    def grab_ir(self):
        return self.grab_depth()


def _frames(capture, name):
    return capture.frames(name, "background") + capture.frames(name, "positions")


def test_plans_and_unknown_steps():
    assert [s.kind for s in plan_for("robot")] == ["background_ir", "ir", "depth"]
    assert [(s.kind, s.count) for s in plan_for("extrinsics", {"positions": 5}, background=False)] == [("positions", 5)]
    with pytest.raises(CalibrationError, match="headset and reference come from their own devices"):
        plan_for("headset")
    with pytest.raises(CalibrationError, match="at least 1"):
        plan_for("intrinsics", {"views": 0})


def test_checks_find_the_ball_and_refuse_an_empty_frame(lab):
    cams, capture = lab
    cam = cams[0]
    background = capture.frames(cam.name, "background")[0]
    good = check_shot("extrinsics", "positions", cam, capture.frames(cam.name, "positions")[0], SETTINGS, background)
    assert good.ok and "ball found" in good.message
    empty = check_shot("extrinsics", "positions", cam, background, SETTINGS, background)
    assert not empty.ok and "no ball found" in empty.message
    blank = check_shot("extrinsics", "background", cam, np.zeros((424, 512), np.uint16), SETTINGS)
    assert not blank.ok and "too few" in blank.message
    assert not check_shot("extrinsics", "positions", cam, np.zeros((4, 4), np.float32), SETTINGS).ok


def test_bad_shot_is_retaken_and_the_folder_calibrates(lab, tmp_path):
    """A blank frame is flagged at once and retaken; the folder written is what `calibrate extrinsics` needs."""
    from calibration.steps import run_extrinsics

    cams, capture = lab
    sensors = [Replay(cams[0].name, _frames(capture, cams[0].name), bad_first=1), Replay(cams[1].name, _frames(capture, cams[1].name))]
    # the second camera's replay must stay in step: its first (background) frame is grabbed twice (the shot is retaken)
    sensors[1].frames.insert(0, sensors[1].frames[0])
    asked, said = [], []
    manifest = record_capture("extrinsics", sensors, tmp_path / "cap", SETTINGS, {c.name: c for c in cams},
                              prompt=lambda text: asked.append(text) or "", say=said.append)
    assert any("retake this shot" in a for a in asked) and any("BAD" in s for s in said)
    assert sum("positions" in a and "press Enter" in a for a in asked) == 4
    written = FolderCapture(manifest.parent, "extrinsics")
    assert len(written.frames(cams[0].name, "positions")) == 4 and written.value("sphere_radius") == SETTINGS.sphere_radius
    start = Calibration(tuple(cams))
    report = run_extrinsics(written, start, SETTINGS)
    assert report.passed, [(c.label, c.value) for c in report.checks]
    for est, true in zip(report.calibration.cameras, cams):
        dm, ddeg = pose_difference(est.T_world_camera, true.T_world_camera)
        assert dm < 0.02 and ddeg < 1.0


def test_repeated_bad_shots_stop_without_a_bad_folder(lab, tmp_path):
    cams, capture = lab
    sensor = Replay(cams[0].name, [], bad_first=10)
    with pytest.raises(CalibrationError, match="background 1 of 1 failed 2 times"):
        record_capture("extrinsics", [sensor], tmp_path / "cap", SETTINGS, prompt=lambda t: "", say=lambda t: None, max_attempts=2)
    # answering "k" keeps the shot, and the manifest says so
    sensor = Replay(cams[0].name, capture.frames(cams[0].name, "positions"), bad_first=1)
    manifest = record_capture("extrinsics", [sensor], tmp_path / "kept", SETTINGS, prompt=lambda t: "k" if "retake" in t else "",
                              say=lambda t: None, counts={"positions": 3})
    assert "too few" in FolderCapture(manifest.parent).value("kept_despite_checks")[0]


def test_merge_sensor_pc_folders(lab, tmp_path):
    cams, capture = lab
    parts = []
    for c in cams:
        w = CaptureWriter(tmp_path / c.name, "extrinsics")
        for f in capture.frames(c.name, "positions"):
            w.add(c.name, "positions", f)
        w.close(sphere_radius=0.1)
        parts.append(tmp_path / c.name)
    merged = FolderCapture(merge_captures(tmp_path / "all", parts).parent, "extrinsics")
    assert merged.cameras() == [c.name for c in cams]
    np.testing.assert_array_equal(merged.frames(cams[1].name, "positions")[2], capture.frames(cams[1].name, "positions")[2])
    with pytest.raises(CalibrationError, match="is in two of the captures"):
        merge_captures(tmp_path / "twice", [parts[0], parts[0]])
    short = CaptureWriter(tmp_path / "short", "extrinsics")
    short.add("kinect_9", "positions", capture.frames(cams[0].name, "positions")[0])
    short.close(sphere_radius=0.1)
    with pytest.raises(CalibrationError, match="same positions, in the same order"):
        merge_captures(tmp_path / "bad", [parts[0], tmp_path / "short"])
    other = CaptureWriter(tmp_path / "other", "extrinsics")
    other.add("kinect_8", "positions", capture.frames(cams[0].name, "positions")[0])
    other.close(sphere_radius=0.2)
    with pytest.raises(CalibrationError, match="sphere_radius"):
        merge_captures(tmp_path / "bad2", [tmp_path / "short", tmp_path / "other"])


def test_nominal_camera_is_a_kinect_v2_view():
    cam = nominal_camera("k", (512, 424))
    assert cam.matrix[0, 0] == pytest.approx(364, abs=3) and cam.matrix[1, 2] == 212


@pytest.mark.slow
def test_capture_through_a_shipped_backend_then_calibrate(lab, tmp_path, monkeypatch, capsys):
    """Each 'sensor PC' captures its camera through the libfreenect2 backend (fake library fed with the synthetic
    frames), the folders are merged, and `rehabvr calibrate extrinsics` calibrates from them."""
    from app.cli import main

    cams, capture = lab
    monkeypatch.syspath_prepend(str(FAKES))
    monkeypatch.setenv("REHABVR_FAKE_CAPTURE", str(capture.root))
    parts = []
    for c in cams:
        for name in [m for m in sys.modules if m.split(".")[0] in ("pylibfreenect2", "rehabvr_fake_feed")]:
            del sys.modules[name]
        monkeypatch.setenv("REHABVR_FAKE_SENSOR", c.name)
        out = tmp_path / f"pc-{c.name}"
        assert main(["calibrate", "capture", "extrinsics", str(out), "--device", "freenect2", "--camera", f"{c.name}=0", "--yes"]) == 0
        parts.append(str(out))
    said = capsys.readouterr().out
    assert said.count("ball found") == 8
    assert main(["calibrate", "merge", str(tmp_path / "merged"), *parts]) == 0
    path = save_calibration(Calibration(tuple(cams)), tmp_path / "calibration.toml")
    assert main(["calibrate", "extrinsics", str(tmp_path / "merged"), "--calibration", str(path)]) == 0
    for est, true in zip(load_calibration(path).cameras, cams):
        dm, ddeg = pose_difference(est.T_world_camera, true.T_world_camera)
        assert dm < 0.02 and ddeg < 1.0
    os.environ.pop("REHABVR_FAKE_CAPTURE", None)


def test_plate_shot_check_and_ball_search_read_their_settings(lab):
    """The plate check asks for ``plate_min_holes`` holes, the ball check runs RANSAC with ``ransac_*``: none built in."""
    from dataclasses import replace

    rng = np.random.default_rng(7)
    cam = synth.kinect_camera("kinect_1", rng)
    pose = synth.plate_pose_in_view(cam, rng, 7, 5, 0.1, cell=(0.5, 0.5))
    view = synth.render_depth(cam, synth.plate_scene(cam, pose, 7, 5, 0.1, 0.025, 0.006), rng)
    assert check_shot("intrinsics", "views", cam, view, SETTINGS).ok
    assert not check_shot("intrinsics", "views", cam, view, replace(SETTINGS, plate_min_holes=36)).ok  # more than the plate has
    cams, capture = lab
    background = capture.frames(cams[0].name, "background")[0]
    image = capture.frames(cams[0].name, "positions")[0]
    assert check_shot("extrinsics", "positions", cams[0], image, SETTINGS, background).ok
    assert not check_shot("extrinsics", "positions", cams[0], image, replace(SETTINGS, ransac_max_iterations=0), background).ok
