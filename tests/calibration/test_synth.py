import numpy as np

from calibration import synth
from calibration.backproject import depth_to_cloud
from calibration.raycast import Box, HoledPlate, Plane, Sphere, cast
from calibration.frames import make_pose


def test_depth_offset_noise_and_flying_pixels(rng):
    cam = synth.kinect_camera("k", rng, depth_offset=0.03)
    wall = [Plane(np.array([0, 0, 2.0]), np.array([0, 0, -1.0]))]  # camera at the world origin looking along +Z
    clean = synth.render_depth(cam, wall, rng, synth.NO_NOISE)
    centre = clean[212, 256]
    assert abs(centre - 2.030) < 0.002  # Z + offset (the centre ray is nearly the axis)
    noisy = synth.render_depth(cam, wall, rng)
    assert noisy.dtype == np.uint16 and 1.0 < np.std(noisy[150:250, 200:300].astype(float)) < 5.0
    # Back-projection with the offset restores the wall at 2 m everywhere, corners included.
    assert np.abs(depth_to_cloud(cam, clean)[:, 2] - 2.0).max() < 1e-3
    step = wall + [Box(make_pose(np.eye(3), [0.3, 0, 1.0]), np.array([0.3, 1.0, 0.05]))]
    edges = synth.render_depth(cam, step, rng, synth.DepthNoise(sigma_a=0, sigma_b=0, flying_probability=1.0, quantise=False))
    between = (edges > 1.1) & (edges < 1.9)
    assert 50 < between.sum() < 2000  # flying pixels along the box's edges only


def test_primitives_intersect_where_expected():
    o = np.zeros(3)
    d = np.array([[0, 0, 1.0], [1.0, 0, 0]])
    assert np.allclose(Sphere(np.array([0, 0, 3.0]), 1.0).intersect(o, d), [2.0, np.inf])
    plate = HoledPlate(make_pose(np.eye(3), [0, 0, 2.0]), 2, 2, 0.1, 0.02, 0.01)
    assert np.isinf(plate.intersect(o, np.array([[0, 0, 1.0]]))[0])  # straight through hole (0, 0)
    hit = plate.intersect(o, np.array([[0.05, 0.0, 2.0]]) / np.linalg.norm([0.05, 0, 2.0]))
    assert np.isfinite(hit[0])
    t, mat, which = cast([plate, Plane(np.array([0, 0, 3.0]), np.array([0, 0, -1.0]))], o, np.array([[0, 0, 1.0]]))
    assert t[0] == 3.0 and which[0] == 1 and mat[0] == synth.MAT_DIFFUSE


def test_infrared_markers_are_hollow(rng):
    cam = synth.kinect_camera("k", rng)
    scene = synth.effector_scene(make_pose(np.eye(3), [0, 0, 1.0]), np.array([[0, 0, -0.25]]), 0.03)
    ir = synth.render_ir(cam, scene, rng)
    uv = cam.project(np.array([[0, 0, 0.75]]))[0]
    u, v = int(round(uv[0])), int(round(uv[1]))
    assert ir[v, u] < 40000 and (ir[v - 16:v + 17, u - 16:u + 17] == 65535).sum() > 20
