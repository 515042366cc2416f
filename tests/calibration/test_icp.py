import numpy as np
import pytest

from calibration.camera import CameraCalibration
from calibration.frames import make_pose, matrix_to_rodrigues, rodrigues_to_matrix, transform_points
from calibration.icp import estimate_normals, icp, voxel_down
from calibration.refine import SharedVolume, edge_pixels, refine_extrinsics
from calibration.rigid import fit_rigid, pose_difference
from tracking.errors import CalibrationError


def box_surface(rng, n=3000):
    """Points on the faces of two stacked, offset boxes — an asymmetric shape."""
    pts = []
    for centre, half in (((0, 0, 0.2), (0.3, 0.2, 0.2)), ((0.15, 0.1, 0.5), (0.1, 0.08, 0.1))):
        p = rng.uniform(-1, 1, size=(n, 3))
        axis = rng.integers(0, 3, size=n)
        p[np.arange(n), axis] = np.sign(p[np.arange(n), axis])
        pts.append(np.asarray(centre) + p * half)
    return np.vstack(pts)


@pytest.mark.parametrize("method", ["point_to_plane", "point_to_point"])
def test_icp_recovers_a_small_misalignment(rng, method):
    target = box_surface(rng, 1500)
    delta = make_pose(rodrigues_to_matrix([0.01, -0.015, 0.02]), [0.012, -0.008, 0.01])
    source = transform_points(np.linalg.inv(delta), box_surface(rng, 1500)) + rng.normal(scale=0.001, size=(3000, 3))
    res = icp(source, target, max_distance=0.05, iterations=40, method=method)
    dm, ddeg = pose_difference(res.pose, delta)
    assert dm < 0.004 and ddeg < 0.3 and res.fitness > 0.8 and res.inlier_rmse < 0.01


def test_icp_errors_and_helpers(rng):
    pts = box_surface(rng, 500)
    with pytest.raises(CalibrationError, match="pair"):
        icp(pts, pts + 1.0, max_distance=0.01, what="refine of camera 'k2'")
    with pytest.raises(CalibrationError, match="too small"):
        icp(pts[:10], pts)
    with pytest.raises(CalibrationError, match="unknown ICP method"):
        icp(pts, pts, method="magic")
    down = voxel_down(pts, 0.05)
    assert 10 < len(down) < len(pts)
    plane = np.column_stack([rng.uniform(size=(200, 2)), np.zeros(200)])
    assert np.allclose(np.abs(estimate_normals(plane)[:, 2]), 1.0, atol=1e-6)
    depth = np.ones((5, 6))
    depth[:, 3:] = 2.0
    assert edge_pixels(depth)[:, 2:4].all() and not edge_pixels(depth)[:, 0].any()
    vol = SharedVolume((0.0, 0.0), 1.0, 2.0)
    assert len(vol.crop(np.array([[0, 0, 1.0], [0, 0, 0.01], [3, 0, 1]]))) == 1


def _camera(name, pose):
    t_cw = np.linalg.inv(pose)
    k = np.array([[365.0, 0, 256], [0, 365.0, 212], [0, 0, 1]])
    return CameraCalibration(name, (512, 424), k, np.zeros(5), matrix_to_rodrigues(t_cw[:3, :3]), t_cw[:3, 3])


def test_refinement_that_worsens_sphere_residuals_is_refused(rng):
    """ICP on a sphere slides one view onto another (thesis fig. 2.7): the sphere check must refuse it."""
    cams = [_camera("k1", make_pose(np.eye(3), [0, -2.0, 1.0])), _camera("k2", make_pose(np.eye(3), [2.0, 0, 1.0]))]
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ball = np.array([0.0, 0.0, 1.0]) + 0.1 * d
    positions = np.array([[0, 0, 1.0], [1, 0, 1.0], [0, 1, 1.0]])
    centres = {c.name: c.world_to_camera(positions) for c in cams}
    clouds = {"k1": ball, "k2": ball + [0.02, 0.0, 0.0]}  # k2's view of the ball is 2 cm off, its spheres are not
    res = refine_extrinsics(cams, clouds, "k1", 0.05, 30, "point_to_plane", centres, positions)
    rep = res.reports["k2"]
    assert not rep.accepted and "sphere residual" in rep.reason
    assert np.allclose(res.cameras[1].T_world_camera, cams[1].T_world_camera)
    ok = refine_extrinsics(cams, clouds, "k1", 0.05, 30, "point_to_plane")  # without sphere data: accepted
    assert ok.reports["k2"].accepted and ok.reports["k2"].change_m > 0.01
    with pytest.raises(CalibrationError, match="reference camera 'k9'"):
        refine_extrinsics(cams, clouds, "k9", 0.05, 30, "point_to_plane")


def test_joint_refinement_pulls_three_cameras_together(rng):
    """Three cameras seeing one asymmetric object, two of them 1–2 cm / ~0.5° off: refined to a few mm."""
    truth = [make_pose(rodrigues_to_matrix([0, 0, a]) @ rodrigues_to_matrix([-1.9, 0, 0]), [2.0 * np.cos(a + 1.57), 2.0 * np.sin(a + 1.57), 1.5])
             for a in (0.0, 2.1, -2.1)]
    cams_true = [_camera(f"k{i + 1}", t) for i, t in enumerate(truth)]
    world = box_surface(rng, 2500)
    local = [transform_points(np.linalg.inv(t), world) + rng.normal(scale=0.001, size=world.shape) for t in truth]
    coarse = [truth[0]] + [make_pose(rodrigues_to_matrix(rng.normal(scale=0.006, size=3)), rng.normal(scale=0.01, size=3)) @ t for t in truth[1:]]
    cams = [_camera(c.name, p) for c, p in zip(cams_true, coarse)]
    clouds = {c.name: voxel_down(transform_points(p, pts), 0.01) for c, p, pts in zip(cams, coarse, local)}
    res = refine_extrinsics(cams, clouds, "k1", 0.04, 30, "point_to_plane")
    for cam, t in zip(res.cameras[1:], truth[1:]):
        dm, ddeg = pose_difference(cam.T_world_camera, t)
        assert dm < 0.005 and ddeg < 0.25
    assert all(r.accepted and r.icp.fitness > 0.3 for r in res.reports.values())


def test_refine_corrects_a_depth_offset_that_biased_the_coarse_pose(rng):
    """One camera's depth offset is 10 mm off: its ball centres and its object cloud lie 10 mm too far along its rays, so
    the coarse pose fitted to those centres is biased.  With the offset term refine corrects the offset and the pose,
    and keeps it only because the sphere residuals (which ICP never saw) drop; the unbiased cameras keep theirs."""
    truth = [make_pose(rodrigues_to_matrix([0, 0, a]) @ rodrigues_to_matrix([-1.9, 0, 0]), [2.0 * np.cos(a + 1.57), 2.0 * np.sin(a + 1.57), 1.5])
             for a in (0.0, 1.6, 3.1, -1.6)]
    world = box_surface(rng, 2500)
    positions = np.array([[-0.5, -0.4, 0.8], [0.6, -0.3, 1.1], [0.1, 0.6, 0.5], [-0.3, 0.2, 1.4]])
    bias = {"k3": 0.010}
    cams, clouds, centres = [], {}, {}
    for i, t in enumerate(truth):
        name = f"k{i + 1}"
        inv = np.linalg.inv(t)
        local = transform_points(inv, world) + rng.normal(scale=0.001, size=world.shape)
        ball = transform_points(inv, positions) + rng.normal(scale=0.0005, size=positions.shape)
        b = bias.get(name, 0.0)
        local = local + b * local / np.linalg.norm(local, axis=1, keepdims=True)
        ball = ball + b * ball / np.linalg.norm(ball, axis=1, keepdims=True)
        fit = fit_rigid(ball, positions)  # the coarse pose: camera-frame centres onto the world positions
        coarse = fit.pose
        cams.append(_camera(name, coarse))
        clouds[name] = voxel_down(transform_points(coarse, local), 0.01)
        centres[name] = ball
    before = pose_difference(cams[2].T_world_camera, truth[2])
    sigma = {c.name: 0.01 for c in cams}
    res = refine_extrinsics(cams, clouds, "k1", 0.04, 30, "point_to_plane", centres, positions, offset_sigma=sigma)
    rep = res.reports["k3"]
    assert rep.accepted and "corrected" in rep.offset_note
    assert abs(rep.offset_change_m - 0.010) < 0.003 and abs(res.cameras[2].depth_offset - rep.offset_change_m) < 1e-12
    after = pose_difference(res.cameras[2].T_world_camera, truth[2])
    assert before[0] > 0.004 and after[0] < 0.5 * before[0]
    assert all(abs(res.reports[n].offset_change_m) < 0.003 for n in ("k2", "k4"))
    # without the term (no prior given) the offset is never touched
    plain = refine_extrinsics(cams, clouds, "k1", 0.04, 30, "point_to_plane", centres, positions)
    assert all(r.offset_change_m == 0.0 and c.depth_offset == 0.0 for r, c in zip(plain.reports.values(), plain.cameras[1:]))
