"""BVH and C3D captures as motion sources, the session API, the layout and `rehabvr simulate`."""

import math

import numpy as np
import pytest

from tests.tolerances import TOL
from tracking.errors import FormatError
from tracking.sim.effects import SensorEffects
from tracking.sim.layout import FOV_V_DEG, default_layout
from tracking.sim.motion import Motion, make_motion
from tracking.sim.session import iter_frames, simulate_session
from tracking.sim.sources import load_mapping, parse_bvh
from tracking.skeleton import JOINT_NAMES, TRACKED
from tracking.skeleton import Joint as J

BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT LeftUpLeg
  {
    OFFSET 9 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT LeftLeg
    {
      OFFSET 0 -42 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT LeftFoot
      {
        OFFSET 0 -42 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {
          OFFSET 0 -5 12
        }
      }
    }
  }
  JOINT RightUpLeg
  {
    OFFSET -9 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT RightLeg
    {
      OFFSET 0 -42 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT RightFoot
      {
        OFFSET 0 -42 0
        CHANNELS 3 Zrotation Xrotation Yrotation
      }
    }
  }
  JOINT Spine
  {
    OFFSET 0 20 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Head
    {
      OFFSET 0 50 0
      CHANNELS 3 Zrotation Xrotation Yrotation
    }
  }
}
MOTION
Frames: {frames}
Frame Time: 0.0333333
{rows}
"""


def bvh_text(frames: int = 90) -> str:
    rows = []
    for k in range(frames):
        flex = 40.0 * math.sin(math.pi * k / frames)  # left hip flexion about X (BVH x = subject's left?)
        row = [0.0, 95.0, 0.0, 0, 0, 0] + [0, -flex, 0] + [0, 2 * flex, 0] + [0, 0, 0] + [0] * 9 + [0] * 6
        rows.append(" ".join(f"{v:g}" for v in row))
    return BVH.replace("{frames}", str(frames)).replace("{rows}", "\n".join(rows))


def test_bvh_forward_kinematics_by_hand(tmp_path):
    bvh = parse_bvh(bvh_text(3))
    assert bvh.names[:3] == ("Hips", "LeftUpLeg", "LeftLeg") and bvh.motion.shape == (3, 30)
    path = tmp_path / "walk.bvh"
    path.write_text(bvh_text(91))
    m = Motion.from_bvh(path)
    # frame 0: standing, centimetres → metres, Y up → Z up: hip 0.95 m, knee 0.53 m, ankle 0.11 m
    np.testing.assert_allclose(m.positions[0, J.SpineBase], [0, 0, 0.95], atol=TOL.exact)
    np.testing.assert_allclose(m.positions[0, J.KneeLeft], [0.09, 0, 0.53], atol=TOL.exact)
    np.testing.assert_allclose(m.positions[0, J.AnkleLeft], [0.09, 0, 0.11], atol=TOL.exact)
    # mid-take: hip flexed −(−40°) about X moves the knee forward (−Z in BVH = +Y world?) by 0.42 sin 40°
    mid = m.positions[45]
    thigh = mid[J.KneeLeft] - mid[J.HipLeft]
    assert abs(np.linalg.norm(thigh) - 0.42) < 1e-9 and abs(abs(thigh[1]) - 0.42 * math.sin(math.radians(40))) < 1e-3
    assert np.isnan(m.positions[:, J.ElbowLeft]).all()


def test_bvh_drives_the_simulator(tmp_path):
    path = tmp_path / "walk.bvh"
    path.write_text(bvh_text(91))
    m = Motion.from_bvh(path)
    s = simulate_session(motion=m, effects=SensorEffects.ideal())
    cam = s.calibration.cameras[0]
    tr = s.tracks[0]
    world = cam.kinect_to_world(tr.positions[:, 0])
    ok = tr.states[:, 0] == TRACKED
    assert ok[:, J.KneeLeft].all() and not ok[:, J.ElbowLeft].any()
    np.testing.assert_allclose(world[:, J.KneeLeft], m.at(tr.times)[:, J.KneeLeft], atol=1e-6)


@pytest.mark.parametrize("bad", ["", "HIERARCHY\nROOT Hips\n{\nOFFSET 0 0\n", BVH.replace("{frames}", "5").replace("{rows}", "1 2 3")])
def test_bad_bvh_is_a_format_error(bad):
    with pytest.raises(FormatError):
        parse_bvh(bad)


def write_c3d(path, labels, points_m, rate=100.0):
    import ezc3d

    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = list(labels)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    data = np.ones((4, len(labels), points_m.shape[0]))
    data[:3] = np.transpose(points_m * 1000.0, (2, 1, 0))
    c3d["data"]["points"] = data
    c3d.write(str(path))


def test_c3d_markers_mapped_to_joints_drive_the_simulator(tmp_path):
    truth = make_motion("squat", duration=4.0, rate=100.0)
    names = ["LHJC", "RHJC", "LKNE", "LKNM", "RKJC", "LAJC", "RAJC", "PELVIS_C"]
    knee_l = truth.positions[:, J.KneeLeft]
    side = np.array([0.0, 0.05, 0.0])
    pts = np.stack([truth.positions[:, J.HipLeft], truth.positions[:, J.HipRight], knee_l + side, knee_l - side,
                    truth.positions[:, J.KneeRight], truth.positions[:, J.AnkleLeft], truth.positions[:, J.AnkleRight],
                    truth.positions[:, J.SpineBase]], axis=1)
    path = tmp_path / "squat.c3d"
    write_c3d(path, names, pts)
    mapping = tmp_path / "map.toml"
    mapping.write_text('[mapping]\nup = "z"\n[joints]\nKneeLeft = ["LKNE", "LKNM"]\nSpineBase = "PELVIS_C"\n'
                       'HipLeft = "LHJC"\nHipRight = "RHJC"\nKneeRight = "RKJC"\nAnkleLeft = "LAJC"\nAnkleRight = "RAJC"\n')
    m = Motion.from_c3d(path, mapping)
    assert m.rate == 100.0
    np.testing.assert_allclose(m.positions[:, J.KneeLeft], knee_l, atol=1e-4)  # float32 mm in the file
    s = simulate_session(motion=m, effects=SensorEffects.only("noise"), seed=1)
    tr = s.tracks[0]
    world = s.calibration.cameras[0].kinect_to_world(tr.positions[:, 0])
    err = np.linalg.norm(world[:, J.KneeLeft] - m.at(tr.times)[:, J.KneeLeft], axis=-1)
    assert 0.001 < np.nanmean(err) < 0.03
    # default aliases also find Plug-in Gait joint centres without a mapping
    auto = Motion.from_c3d(path)
    assert np.isfinite(auto.positions[:, J.HipLeft]).all()


def test_mapping_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[joints]\nKnee = "LKNE"\n')
    with pytest.raises(FormatError, match="not a Kinect joint"):
        load_mapping(bad)
    with pytest.raises(FormatError, match="does not exist"):
        load_mapping(tmp_path / "none.toml")


def test_thesis_layout():
    calib = default_layout()
    assert [c.name for c in calib.cameras] == ["kinect_1", "kinect_2", "kinect_3", "kinect_4"]
    for cam in calib.cameras:
        assert np.allclose(np.abs(cam.position[:2]), 1.5) and abs(cam.position[2] - 1.85) < TOL.exact
        r_wc = cam.R_camera_world.T
        forward, down = r_wc[:, 2], r_wc[:, 1]
        # faces the centre, pitched down by half the vertical FOV: the top ray of the view is level
        assert np.dot(forward[:2] / np.linalg.norm(forward[:2]), -cam.position[:2] / np.linalg.norm(cam.position[:2])) > 1 - 1e-9
        top = forward * math.cos(math.radians(FOV_V_DEG / 2)) - down * math.sin(math.radians(FOV_V_DEG / 2))
        assert abs(top[2]) < 1e-9
        uv = cam.project(np.array([[0.0, 0.0, 1.0]]))[0]
        assert 0 < uv[0] < 512 and 0 < uv[1] < 424


def test_session_calibration_error_and_frame_iterator():
    s = simulate_session("fixed_pose", duration=3.0, seed=4, calibration_error=(1.0, 0.02))
    moved = [np.linalg.norm(a.position - b.position) for a, b in zip(s.calibration.cameras, s.calibration_used.cameras)]
    assert all(0 < d < 0.15 for d in moved)
    exact = simulate_session("fixed_pose", duration=3.0, seed=4)
    assert exact.calibration_used is exact.calibration
    items = list(iter_frames("fixed_pose", duration=2.0, seed=4, start_time=100.0, sensors=("kinect_2",)))
    assert {name for _, name, _ in items} == {"kinect_2"}
    captures = [c for c, _, _ in items]
    assert captures == sorted(captures) and 100.0 <= captures[0] < 100.1
    looped = iter_frames("fixed_pose", duration=1.0, seed=4, loop=True)
    times = [next(looped)[0] for _ in range(4 * 31 * 2)]
    assert max(times) > 1.0
    slow = list(iter_frames("fixed_pose", duration=2.0, seed=4, sensors=["kinect_1"], rate=15.0))
    assert 25 <= len(slow) <= 31
    from tracking.errors import ConfigError

    with pytest.raises(ConfigError, match="not|none"):
        list(iter_frames("fixed_pose", duration=1.0, sensors=["nuc_9"]))
    frame = items[0][2]
    assert frame.frame == "kinect" and frame.positions.shape == (25, 3) and len(JOINT_NAMES) == 25


def test_simulate_command_writes_a_session(tmp_path):
    from app.cli import main
    from calibration.files import load_calibration
    from tracking.io.trc import read_trc
    from tracking.io.xdf import read_mocap_xdf

    out = tmp_path / "sim"
    assert main(["simulate", "--exercise", "squat", "--output", str(out), "--duration", "3", "--calibration-error",
                 "--without", "crossing"]) == 0
    calib = load_calibration(out / "calibration.toml")
    rec = read_mocap_xdf(out / "session.xdf", calib)
    assert sorted(t.sensor for t in rec.tracks) == ["kinect_1", "kinect_2", "kinect_3", "kinect_4"]
    assert all(t.layout == "A" and len(t) > 80 for t in rec.tracks)
    truth = read_trc(out / "truth.trc")
    assert truth.positions.shape[1:] == (25, 3) and (out / "calibration_true.toml").exists()


def test_one_sensor_of_a_layout_streams_what_it_streams_in_the_whole_take():
    """A demo node simulates only its own sensor: it must get that sensor's own capture phase and noise, not the first one's."""
    whole = simulate_session("lifting", duration=2.0, seed=7)
    phases = []
    for k, cam in enumerate(whole.calibration.cameras):
        alone = simulate_session("lifting", duration=2.0, seed=7, sensors=(cam.name,))
        assert [t.name for t in alone.tracks] == [cam.name]
        np.testing.assert_array_equal(alone.tracks[0].times, whole.tracks[k].times)
        np.testing.assert_array_equal(alone.tracks[0].positions, whole.tracks[k].positions)
        phases.append(alone.sensor_tracks[0].capture_times[0])
    # unsynchronised sensors: four different capture phases within one 30 Hz period
    assert len({round(p, 6) for p in phases}) == len(phases)
