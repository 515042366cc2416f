"""Offscreen contexts, frame sinks, image comparison and rendering a recorded session."""

from __future__ import annotations

import numpy as np
import pytest

from headless_render.compare import compare_images
from headless_render.context import OffscreenContext
from headless_render.session import load_session, render_session
from headless_render.simsession import crate_pose
from headless_render.video import FrameSink
from scene.settings import RenderSettings
from scene.skinning import Rig
from tracking.errors import DeviceError, FormatError


def test_unknown_backend_is_a_clear_error():
    with pytest.raises(DeviceError, match="unknown offscreen backend"):
        OffscreenContext("vulkan")


def test_compare_images_passes_noise_and_fails_a_moved_object(rng):
    img = np.zeros((60, 80, 3), np.uint8)
    img[20:40, 20:40] = 200
    noisy = np.clip(img + rng.integers(-5, 6, img.shape), 0, 255).astype(np.uint8)
    assert compare_images(noisy, img).passed
    moved = np.roll(img, 6, axis=1)
    result = compare_images(moved, img)
    assert not result.passed and result.bad_fraction > 0.01
    assert not compare_images(img[:50], img).passed


def test_frame_sink_writes_png_folders_single_pngs_and_mp4(tmp_path):
    frames = [np.full((32, 48, 3), v, np.uint8) for v in (0, 120, 240)]
    with FrameSink(tmp_path / "frames", 10) as sink:
        for f in frames:
            sink.write(f)
    assert [p.name for p in sink.paths] == ["frame_00000.png", "frame_00001.png", "frame_00002.png"]
    with FrameSink(tmp_path / "one.png") as one:
        for f in frames:
            one.write(f)
    assert one.paths == [tmp_path / "one.png"]
    with FrameSink(tmp_path / "clip.mp4", 10) as video:
        for f in frames:
            video.write(f)
    import imageio.v2 as imageio

    got = [f for f in imageio.get_reader(str(tmp_path / "clip.mp4"))]
    assert len(got) == 3 and abs(int(got[2].mean()) - 240) < 6
    with pytest.raises(FormatError):
        FrameSink(tmp_path / "missing" / "x.mp4")


def _write_session(path, rest):
    from tracking.sources.recorder import SessionRecorder

    class Fused:
        def __init__(self, t, pos):
            self.time, self.positions = t, pos
            self.sigma, self.coasting, self.quality = np.full(25, 0.01), np.zeros(25, bool), np.ones(25)

    with SessionRecorder(path) as rec:
        for k in range(6):
            t = 100.0 + k / 10
            rec.record_fused(Fused(t, rest + [0.05 * k, 0.0, 0.0]))
            rec.record_robot(t, crate_pose(np.array([0.45, 0.0, 0.9 + 0.02 * k]), 0.0))
            rec.record_headset(t, np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.7]))


def test_load_session_reads_fused_robot_and_headset_streams(tmp_path):
    from assets.models import avatar_rest

    rest = avatar_rest()
    _write_session(tmp_path / "s.xdf", rest)
    s = load_session(tmp_path / "s.xdf")
    assert len(s.fused_times) == 6 and s.fused_times[0] == 0.0
    np.testing.assert_allclose(s.fused[3], rest + [0.15, 0, 0], atol=1e-5)
    pos, coasting, eff, head = s.at(0.35)
    np.testing.assert_allclose(pos, rest + [0.15, 0, 0], atol=1e-5)
    np.testing.assert_allclose(eff[:3, 3], [0.45, 0.0, 0.96], atol=1e-5)
    np.testing.assert_allclose(eff[:3, :3] @ [0, 1, 0], [0, 1, 0], atol=1e-5)  # the model's handle axis (y) across the subject's facing
    np.testing.assert_allclose(head[:3, 3], [0, 0, 1.7], atol=1e-6)
    with pytest.raises(FormatError):
        load_session(tmp_path / "nope.xdf")
    (tmp_path / "bad.xdf").write_bytes(b"XDF:garbage")
    with pytest.raises(FormatError):
        load_session(tmp_path / "bad.xdf")


@pytest.mark.requires_gl
@pytest.mark.parametrize("view", ["operator", "left-eye", "headset"])
def test_render_session_views_to_frames(tmp_path, view):
    from assets.models import avatar_rest

    _write_session(tmp_path / "s.xdf", avatar_rest())
    s = load_session(tmp_path / "s.xdf")
    files = render_session(s, view, tmp_path / "out", size=(64, 48), fps=10, settings=RenderSettings(msaa=0, shadow_map_size=256))
    assert len(files) == 5
    from headless_render.compare import load_png

    img = load_png(files[-1])
    assert img.shape == (48, 64, 3) and img.std() > 5
    with pytest.raises(FormatError):
        render_session(s, "top", tmp_path / "x.png")


def test_rig_rest_lengths_match_bones():
    from assets.models import avatar_rest

    assert Rig(avatar_rest()).rest_lengths.shape == (24,)


def test_raw_sensor_skeletons_are_moved_to_world_with_the_calibration(tmp_path):
    from assets.models import avatar_rest
    from calibration.files import save_calibration
    from tracking.sim.layout import default_layout
    from tracking.skeleton import SkeletonFrame
    from tracking.sources.recorder import SessionRecorder

    calib = default_layout()
    save_calibration(calib, tmp_path / "calibration.toml")
    cam = calib.cameras[0]
    world = avatar_rest()
    kinect = cam.world_to_kinect(world)
    with SessionRecorder(tmp_path / "s.xdf") as rec:
        for k in range(4):
            t = 50.0 + k / 10
            rec.record_sensor(SkeletonFrame(t, cam.name, 7, kinect, np.ones(25)))
    s = load_session(tmp_path / "s.xdf", raw=True)  # sensors only: fused on load with the calibration beside it
    assert len(s.fused_times) >= 2
    np.testing.assert_allclose(s.raw[cam.name][1][-1], world, atol=1e-4)
    assert set(s.raw_at(0.25)) == {cam.name} and s.raw_at(5.0) == {}
    (tmp_path / "calibration.toml").unlink()
    with pytest.raises(FormatError, match="calibration"):
        load_session(tmp_path / "s.xdf")


@pytest.mark.requires_gl
def test_snapshot_of_the_default_lab(tmp_path):
    from headless_render.compare import load_png
    from headless_render.snapshot import save_snapshot
    from scene.lab import build_default_scene

    lab = build_default_scene()
    path = save_snapshot(tmp_path / "lab.png", lab, lab.cameras["operator"], (80, 60), RenderSettings(msaa=0, shadow_map_size=256))
    img = load_png(path)
    assert img.shape == (60, 80, 3) and img.std() > 10


@pytest.mark.requires_gl
def test_render_session_takes_the_subjects_bone_lengths(tmp_path):
    from assets.models import avatar_rest
    from tracking.fusion.bones import BoneLengths, save_bones
    from tracking.skeleton import bone_lengths

    rest = avatar_rest()
    _write_session(tmp_path / "s.xdf", rest)
    lengths = Rig(rest).rest_lengths * 1.1
    save_bones(BoneLengths(lengths), tmp_path / "bones.toml")
    s = load_session(tmp_path / "s.xdf")
    from headless_render.session import scene_for_session

    lab = scene_for_session(s)
    np.testing.assert_allclose(lab.avatar.bones, lengths)
    lab.set_skeleton(rest)
    np.testing.assert_allclose(bone_lengths(lab.avatar.pose.joints), lengths, atol=1e-9)
    files = render_session(s, "operator", tmp_path / "one.png", size=(32, 24), time=0.2, settings=RenderSettings(msaa=0, shadow_map_size=0))
    assert files == [tmp_path / "one.png"]
    from tracking.errors import RehabvrError

    with pytest.raises(RehabvrError):
        render_session(s, "operator", tmp_path / "two.png", size=(32, 24), time=0.2, bones=tmp_path / "missing.toml")
