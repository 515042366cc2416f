"""calibrate refine never claims what it did not do: cameras without extrinsics are an error naming them, the outcome
counts the cameras updated and says why the others were refused, a refine that updates nothing writes nothing."""

from dataclasses import replace

import numpy as np
import pytest

from calibration import synth
from calibration.files import Calibration
from calibration.frames import invert_pose, make_pose, matrix_to_rodrigues, rodrigues_to_matrix
from calibration.rigid import pose_difference
from calibration.settings import CalibrationSettings
from calibration.steps import run_refine
from calibration.uncertainty import LENS_RESPONSE, RAY_COVARIANCE, pose_covariance, with_covariance
from tracking.errors import CalibrationError

pytestmark = pytest.mark.slow  # renders nine depth images and runs ICP four times


class MemoryCapture:
    """A CaptureSource held in memory: frames[(camera, kind)] → list of images."""

    step = "refine"

    def __init__(self, frames: dict):
        self._frames = frames

    def cameras(self) -> list[str]:
        return sorted({c for c, _ in self._frames})

    def frames(self, camera: str, kind: str) -> list[np.ndarray]:
        return list(self._frames.get((camera, kind), []))

    def value(self, key, default=None):
        return default


def _placed(cam, t_world_camera):
    t_cw = invert_pose(t_world_camera)
    return replace(cam, rotation=matrix_to_rodrigues(t_cw[:3, :3]), translation=t_cw[:3, 3])


@pytest.fixture(scope="module")
def lab():
    """Three synth Kinects (true poses) and the asymmetric object at three poses, rendered in each (no background)."""
    rng = np.random.default_rng(31)
    cams = synth.lab_cameras(rng, 3)
    room = synth.room()
    frames = {}
    for pose in synth.object_poses(rng, 3):
        scene = room + synth.asymmetric_object(pose)
        for c in cams:
            frames.setdefault((c.name, "poses"), []).append(synth.render_depth(c, scene, rng))
    return cams, frames


def _biased(cams, rng, which=(1, 2)):
    """The cameras ``which`` ~1 cm / ~0.25° off (a biased coarse result), the others exact."""
    out = list(cams)
    for i in which:
        c = cams[i]
        delta = make_pose(rodrigues_to_matrix(rng.normal(scale=np.radians(0.15), size=3)), rng.normal(scale=0.008, size=3))
        out[i] = _placed(c, delta @ c.T_world_camera)
    return out


def _with_spheres(cams_true, start, rng):
    """A calibration of the ``start`` cameras holding the extrinsics step's sphere data: ball centres seen by the true
    cameras (1 mm noise) at five positions, and the world positions."""
    world = np.array([[0.5, 0.4, 1.0], [1.5, 0.4, 1.0], [0.5, 1.4, 1.0], [-0.3, 0.0, 0.7], [1.1, -0.4, 1.3]])
    meta = {"world_positions": world, "cameras": {c.name: {"sphere_centres": c.world_to_camera(world) + rng.normal(scale=0.001, size=world.shape),
                                                             "seen": np.ones(len(world), bool)} for c in cams_true}}
    return Calibration(tuple(start), metadata={"extrinsics": meta})


def test_refine_updates_only_cameras_it_brings_closer_and_says_how_many(lab):
    """The last camera's coarse pose ~1 cm / 0.25° off: refine brings it closer to the truth; a camera refine updates
    stays within 1 cm / 0.25° of the truth (three cameras, three object poses), one it refuses keeps its coarse pose, and the outcome counts them."""
    cams, frames = lab
    start = _biased(cams, np.random.default_rng(4), which=(2,))
    rep = run_refine(MemoryCapture(frames), _with_spheres(cams, start, np.random.default_rng(7)), CalibrationSettings())
    updated, refused = rep.values["updated"], rep.values["refused"]
    assert rep.writes and rep.passed and len(updated) >= 1 and len(updated) + len(refused) == 2
    assert rep.outcome.startswith(f"{len(updated)} of 3 cameras updated ({cams[0].name} is the reference")
    assert cams[2].name in updated
    dm0, _ = pose_difference(start[2].T_world_camera, cams[2].T_world_camera)
    assert pose_difference(rep.calibration.cameras[2].T_world_camera, cams[2].T_world_camera)[0] < 0.6 * dm0
    for cam, truth, s in zip(rep.calibration.cameras[1:], cams[1:], start[1:]):
        dm, ddeg = pose_difference(cam.T_world_camera, truth.T_world_camera)
        if cam.name in updated:
            assert dm < 0.010 and ddeg < 0.25
        else:
            assert np.allclose(cam.T_world_camera, s.T_world_camera) and "sphere residual would grow" in refused[cam.name]


def test_refine_refuses_a_camera_that_sees_too_little_and_names_why(lab):
    cams, frames = lab
    start = _biased(cams, np.random.default_rng(5))
    blind = {k: v for k, v in frames.items() if k[0] != cams[2].name}
    blind[(cams[2].name, "poses")] = [np.zeros_like(v) for v in frames[(cams[2].name, "poses")]]  # no depth at all
    rep = run_refine(MemoryCapture(blind), Calibration(tuple(start)), CalibrationSettings())
    assert rep.outcome.startswith("1 of 3 cameras updated")
    assert f"1 refused because {cams[2].name}: it sees too little of the object" in rep.outcome
    kept = rep.calibration.camera(cams[2].name)
    assert np.allclose(kept.T_world_camera, start[2].T_world_camera)
    assert rep.values["updated"] == [cams[1].name] and list(rep.values["refused"]) == [cams[2].name]


def test_refine_that_updates_no_camera_writes_nothing(lab):
    cams, frames = lab
    start = _biased(cams, np.random.default_rng(6))
    strict = replace(CalibrationSettings(), icp_max_rmse_mm=0.01)  # no real ICP fits this well
    rep = run_refine(MemoryCapture(frames), Calibration(tuple(start)), strict)
    assert not rep.writes and rep.outcome.startswith("no camera updated — 0 of 3 cameras updated")
    assert "2 refused because" in rep.outcome and "ICP inlier RMSE" in rep.outcome
    assert all(c.passed is not False for c in rep.checks)  # refused cameras are reported, not failed
    for cam, s in zip(rep.calibration.cameras, start):
        assert np.allclose(cam.T_world_camera, s.T_world_camera)


def test_refine_on_cameras_without_extrinsics_is_an_error_naming_them(lab):
    cams, frames = lab
    unplaced = [cams[0]] + [replace(c, rotation=np.zeros(3), translation=np.zeros(3)) for c in cams[1:]]
    with pytest.raises(CalibrationError, match=f"refine: {cams[1].name}, {cams[2].name} have no extrinsics yet"):
        run_refine(MemoryCapture(frames), Calibration(tuple(unplaced)), CalibrationSettings())


def test_cli_refine_without_extrinsics_is_one_sentence_and_writes_nothing(lab, tmp_path, capsys):
    from app.cli import main
    from calibration.captures import CaptureWriter
    from calibration.files import save_calibration

    cams, frames = lab
    unplaced = tuple(replace(c, rotation=np.zeros(3), translation=np.zeros(3)) for c in cams)
    path = save_calibration(Calibration(unplaced), tmp_path / "calibration.toml")
    before = path.read_bytes()
    w = CaptureWriter(tmp_path / "refine", "refine")
    for (name, kind), images in frames.items():
        for img in images[:1]:
            w.add(name, kind, img)
    w.close()
    assert main(["calibrate", "refine", str(tmp_path / "refine"), "--calibration", str(path)]) == 1
    err = capsys.readouterr().err
    assert "have no extrinsics yet" in err and "Traceback" not in err
    assert path.read_bytes() == before


def test_a_refined_camera_keeps_its_coarse_covariance_but_not_its_lens_split(lab):
    # The split (how the sphere pose answered its lens error) holds for the sphere pose only; a camera ICP moved keeps
    # the coarse covariance as a whole, so the robot step does not count on a cancellation the new pose lacks.
    cams, frames = lab
    start = [with_covariance(with_covariance(with_covariance(c, np.eye(6) * 1e-6), np.eye(6) * 1e-8, RAY_COVARIANCE), np.zeros((6, 4)),
                             LENS_RESPONSE) for c in _biased(cams, np.random.default_rng(4), which=(2,))]
    rep = run_refine(MemoryCapture(frames), _with_spheres(cams, start, np.random.default_rng(7)), CalibrationSettings())
    assert cams[2].name in rep.values["updated"]
    for cam in rep.calibration.cameras:
        moved = cam.name in rep.values["updated"]
        assert pose_covariance(cam) is not None
        assert (pose_covariance(cam, RAY_COVARIANCE) is None) == moved and (pose_covariance(cam, LENS_RESPONSE) is None) == moved
