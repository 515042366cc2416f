import re

import numpy as np
import pytest

from calibration.camera import CameraCalibration
from calibration.files import Calibration, HeadsetCalibration, RobotCalibration, load_calibration, save_calibration
from calibration.frames import K_TO_CV, invert_pose, make_pose, matrix_to_rodrigues, rodrigues_to_matrix
from tests.tolerances import TOL
from tracking.errors import CalibrationError


def _camera(name="kinect_1", rvec=(0.1, -0.2, 0.3), tvec=(0.5, 1.0, 2.0), **kw):
    k = np.array([[365.0, 0, 256.0], [0, 365.0, 212.0], [0, 0, 1]])
    return CameraCalibration(name, (512, 424), k, np.array([0.09, -0.27, 0, 0, 0.1]), np.array(rvec), np.array(tvec), **kw)


def test_round_trip(tmp_path):
    robot = RobotCalibration(make_pose(rodrigues_to_matrix([0, 0, 0.5]), [1, 2, 0]), {"rms_mm": 2.0})
    calib = Calibration((_camera(source_id="abc"), _camera("kinect_2", hostname="pc2")), robot,
                        HeadsetCalibration(0.25, (0, 0.07, -0.09)), {"extrinsics": {"rms_mm": 3.1}})
    path = save_calibration(calib, tmp_path / "calibration.toml")
    back = load_calibration(path)
    assert [c.name for c in back.cameras] == ["kinect_1", "kinect_2"]
    for a, b in zip(calib.cameras, back.cameras):
        for field in ("matrix", "distortions", "rotation", "translation"):
            assert np.allclose(getattr(a, field), getattr(b, field), atol=TOL.exact)
    assert back.cameras[0].source_id == "abc" and back.cameras[1].hostname == "pc2"
    assert np.allclose(back.robot.T_world_robot, robot.T_world_robot, atol=TOL.exact)
    assert back.headset.yaw_offset == 0.25
    assert back.metadata["extrinsics"]["rms_mm"] == 3.1


def test_kinect_world_round_trip_and_axes(rng):
    cam = _camera()
    p = rng.normal(size=(25, 3))
    w = cam.kinect_to_world(p)
    assert np.allclose(cam.world_to_kinect(w), p, atol=TOL.exact)
    # The OpenCV camera point is diag(-1,-1,1) times the Kinect one.
    assert np.allclose(cam.world_to_camera(w), p @ K_TO_CV.T, atol=TOL.exact)
    assert np.allclose(cam.T_world_kinect[:3, :3] @ p[0] + cam.T_world_kinect[:3, 3], w[0], atol=TOL.exact)
    assert np.allclose(invert_pose(cam.T_world_camera), cam.T_camera_world, atol=TOL.exact)


def test_camera_centre_is_where_the_camera_sees_zero():
    cam = _camera()
    assert np.allclose(cam.world_to_camera(cam.position), 0, atol=TOL.exact)


def test_matching_prefers_source_id_then_hostname_then_name():
    calib = Calibration((_camera("a", source_id="S1", hostname="h1"), _camera("b", hostname="h2")))
    assert calib.match_stream("S1", "h2", "b").name == "a"
    assert calib.match_stream(None, "h2", "a").name == "b"
    assert calib.match_stream(None, None, "b").name == "b"
    assert calib.match_stream("nope", "nope", "EuroMov-Mocap-Kinect") is None


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("[cam_1]", "[camx]"), r"no \[cam_N\]"),
    (lambda t: t.replace('name = "kinect_1"\n', ""), "missing name"),
    (lambda t: t.replace("size = [", "size = [1, "), "size"),
    (lambda t: re.sub(r"T_world_robot = \[\n?.*?\]\n", "T_world_robot = [[2.0,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n", t, flags=re.S), "orthonormal"),
    (lambda t: t + "\n[[[", "not valid TOML"),
])
def test_bad_files_raise_one_clear_error(tmp_path, edit, message):
    path = save_calibration(Calibration((_camera(),)), tmp_path / "c.toml")
    path.write_text(edit(path.read_text()))
    with pytest.raises(CalibrationError, match=message):
        load_calibration(path)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(CalibrationError, match="does not exist"):
        load_calibration(tmp_path / "none.toml")


def test_rotation_matrix_is_accepted_and_reflection_refused():
    r = rodrigues_to_matrix([0.3, 0.2, 0.1])
    assert np.allclose(_camera(rvec=r).rotation, matrix_to_rodrigues(r))
    with pytest.raises(CalibrationError):
        _camera(rvec=np.diag([1.0, 1.0, -1.0]))
