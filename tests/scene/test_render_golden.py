"""Golden images: the lab from a fixed camera, the crate at a known pose, the avatar in three poses, a distorted headset frame.

Compared with ``headless_render.compare`` (pixel tolerance + correlation floor).
Regenerate after an intended visual change with ``REHABVR_UPDATE_GOLDENS=1``
(then look at the PNGs in tests/golden/ before committing them).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from headless_render.compare import compare_images, load_png, save_png
from headless_render.context import read_rgb
from scene.camera import View, look_at, perspective
from scene.lab import build_default_scene
from scene.render import Renderer, StereoRenderer
from scene.settings import RenderSettings
from scene.stereo import head_pose, level_head_rotation
from tracking import lab as layout
from tracking.skeleton import Joint

GOLDEN = Path(__file__).resolve().parents[1] / "golden"
UPDATE = os.environ.get("REHABVR_UPDATE_GOLDENS") == "1"


@pytest.fixture(scope="module")
def rig(gl_context):
    lab = build_default_scene()
    renderer = Renderer(gl_context, RenderSettings(msaa=4, shadow_map_size=1024))
    yield lab, renderer
    renderer.release()


def _check(name: str, image: np.ndarray) -> None:
    path = GOLDEN / f"{name}.png"
    if UPDATE or not path.exists():
        if not UPDATE:
            pytest.fail(f"golden {path} is missing (run with REHABVR_UPDATE_GOLDENS=1 to create it)")
        save_png(path, image)
    result = compare_images(image, load_png(path))
    assert result.passed, f"{name}: {result}"


def _shot(gl_context, renderer, scene, view, w, h) -> np.ndarray:
    fbo = gl_context.framebuffer([gl_context.texture((w, h), 4)], gl_context.depth_renderbuffer((w, h)))
    renderer.render(scene, view, fbo)
    img = read_rgb(fbo)
    fbo.release()
    return img


def _pose(name: str, rest: np.ndarray) -> np.ndarray:
    """Synthetic skeletons (independent of the simulator): rest, arms forward with elbows bent, a squat."""
    p = rest.copy()
    J = Joint
    if name == "arms_forward":
        for side, sgn in (("Left", -1), ("Right", 1)):
            elbow = p[J["Shoulder" + side]] + [0.0, 0.28, 0.0]  # upper arm forward, forearm up
            p[J["Elbow" + side]] = elbow
            p[J["Wrist" + side]] = elbow + [0.0, 0.0, 0.25]
            p[J["Hand" + side]] = elbow + [0.0, 0.0, 0.32]
            p[J["HandTip" + side]] = elbow + [0.0, 0.0, 0.41]
            p[J["Thumb" + side]] = elbow + [-sgn * 0.05, 0.0, 0.30]
    elif name == "squat":
        drop = 0.30
        upper = [j for j in J if j not in (J.KneeLeft, J.KneeRight, J.AnkleLeft, J.AnkleRight, J.FootLeft, J.FootRight)]
        p[[int(j) for j in upper]] -= [0.0, -0.05, drop]
        for side in ("Left", "Right"):
            p[J["Knee" + side]] += [0.0, 0.25, -0.08]
        p[[int(j) for j in upper]] = (Rotation.from_euler("x", 0.35).apply(p[[int(j) for j in upper]] - p[J.SpineBase])
                                       + p[J.SpineBase])
    # turn the subject to face −Y (toward the camera below), about the root
    return Rotation.from_euler("z", np.pi).apply(p - p[J.SpineBase]) + p[J.SpineBase]


@pytest.mark.requires_gl
def test_lab_from_a_fixed_camera(gl_context, rig):
    lab, renderer = rig
    lab.set_skeleton(None)
    lab.set_effector_pose(None)
    view = View.from_pose(look_at((2.8, -2.7, 2.0), (0, 0.3, 0.8)), perspective(np.radians(60), 160 / 120, 0.05, 30))
    _check("lab", _shot(gl_context, renderer, lab.scene, view, 160, 120))


@pytest.mark.requires_gl
def test_crate_at_a_known_pose(gl_context, rig):
    lab, renderer = rig
    lab.set_skeleton(None)
    T = np.eye(4)
    T[:3, 3] = layout.CRATE_SPOTS["shelf"].handle_point   # resting on the 1.30 m shelf (tracking.lab)
    lab.set_effector_pose(T)
    view = View.from_pose(look_at((1.2, -0.9, 1.9), (0.5, 0.0, 1.4)), perspective(np.radians(40), 1.0, 0.05, 30))
    _check("crate", _shot(gl_context, renderer, lab.scene, view, 128, 128))


@pytest.mark.requires_gl
@pytest.mark.parametrize("pose", ["rest", "arms_forward", "squat"])
def test_avatar_in_three_poses(gl_context, rig, pose):
    lab, renderer = rig
    lab.set_effector_pose(None)
    lab.set_skeleton(_pose(pose, lab.avatar.rig.rest))
    lab.headset_mode()
    view = View.from_pose(look_at((0.6, -2.1, 1.3), (0, 0, 0.85)), perspective(np.radians(50), 96 / 128, 0.05, 30))
    _check(f"avatar_{pose}", _shot(gl_context, renderer, lab.scene, view, 96, 128))


@pytest.mark.requires_gl
def test_distorted_headset_frame(gl_context, rig):
    lab, renderer = rig
    lab.set_skeleton(_pose("arms_forward", lab.avatar.rig.rest))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", np.pi / 2).as_matrix()   # handles toward the avatar's hands (it faces −Y)
    T[:3, 3] = (-0.10, -0.66, layout.TABLE_HEIGHT + layout.HANDLE_HEIGHT)   # resting on the right-hand table
    lab.set_effector_pose(T)
    lab.headset_mode()
    R = level_head_rotation(np.radians(-90)) @ Rotation.from_euler("x", -0.5).as_matrix()
    head = head_pose(lab.avatar.pose.joints[int(Joint.Head)] + [0, -0.08, 0.03], R)
    stereo = StereoRenderer(renderer, eye_size=(96, 108))
    fbo = gl_context.framebuffer([gl_context.texture((192, 108), 4)])
    stereo.render_headset(lab.scene, head, fbo)
    img = read_rgb(fbo)
    # outside the lens' image the panel stays black (corners), inside it is lit
    assert img[:3, :3].max() == 0 and img[50:58, 44:52].mean() > 20
    _check("headset", img)
    stereo.release()
