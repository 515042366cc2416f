"""Session folders never overwrite anything; the config they keep parses back; pure helpers of the windows and views."""

from __future__ import annotations

import datetime as dt
import math
import tomllib

import numpy as np
import pytest

from app.config import parse_config
from app.session import SessionFolder, check_subject
from app.ui.orbit import OrbitCamera, look_at
from app.windows import pick_headset_monitor
from tracking.errors import ConfigError


def test_folders_and_files_are_unique(tmp_path):
    now = dt.datetime(2026, 12, 12, 10, 0, 0)
    a = SessionFolder.create(tmp_path, "p07", now=now)
    b = SessionFolder.create(tmp_path, "p07", now=now)
    assert a.path != b.path and b.path.name.endswith("-2")
    first = a.new_file("recording")
    first.write_text("x")
    assert a.new_file("recording").name == "session-2.xdf"
    assert first.read_text() == "x"


@pytest.mark.parametrize("bad", ["", "Jean Dupont", "a/b", "x" * 41, "-lead"])
def test_subject_ids_are_pseudonymous(bad):
    with pytest.raises(ConfigError):
        check_subject(bad)
    assert check_subject("P-007_b") == "P-007_b"


def test_saved_config_is_a_valid_rehabvr_toml(tmp_path):
    cfg = parse_config({"app": {"loop_hz": 90.0}})
    folder = SessionFolder.create(tmp_path, "c1")
    path = folder.save_config(cfg)
    again = parse_config(tomllib.loads(path.read_text()))
    assert again.app == cfg.app and again.fusion == cfg.fusion


def test_log_goes_to_the_session_folder(tmp_path):
    import logging

    folder = SessionFolder.create(tmp_path, "l1")
    path = folder.start_log()
    logging.getLogger("app.test").info("hello session")
    folder.stop_log()
    assert "hello session" in path.read_text()


def test_headset_monitor_is_found_by_name_or_panel_size():
    primary = ("m0", "Dell U2415", (1920, 1200), True)
    rift = ("m1", "Rift DK2", (1080, 1920), False)
    rotated = ("m2", "HDMI-1", (1080, 1920), False)
    assert pick_headset_monitor([primary, rift]) == "m1"
    assert pick_headset_monitor([primary, rotated]) == "m2"
    assert pick_headset_monitor([primary]) is None
    assert pick_headset_monitor([("m3", "HDMI-1", (1920, 1080), True)]) is None  # the only (primary) screen is the operator's


def test_orbit_camera_looks_at_its_target():
    cam = OrbitCamera(target=np.array([0.0, 0.0, 1.0]), yaw=0.3, pitch=math.radians(30), distance=4.0)
    view = cam.view()
    target_cam = view[:3, :3] @ cam.target + view[:3, 3]
    assert np.allclose(target_cam[:2], 0.0, atol=1e-9) and target_cam[2] == pytest.approx(-4.0)
    cam.orbit(0.0, math.radians(200))
    assert cam.pitch <= math.radians(89.0)
    cam.zoom(100.0)
    assert cam.distance == 20.0
    assert np.allclose(look_at([0, -3, 1], [0, 0, 1])[:3, :3] @ [0, 1, 0], [0, 0, -1])


def test_video_sink_keeps_real_time_when_the_loop_is_slow(tmp_path):
    import imageio.v3 as iio

    from app.late import VideoSink

    sink = VideoSink(tmp_path / "v.mp4", fps=25.0)
    for i in range(6):
        sink.push(np.full((36, 64, 3), 40 * i, np.uint8), copies=5)  # a 5 fps loop feeding a 25 fps file
    sink.close()
    frames = iio.imread(tmp_path / "v.mp4", index=None)
    assert sink.error is None and sink.frames_dropped == 0 and frames.shape[0] == 30
    assert abs(int(frames[-1].mean()) - 200) < 10 and abs(int(frames[4].mean()) - 0) < 10
