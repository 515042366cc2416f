"""What the loop draws: the patient's two eyes (headset frame) and the operator's third-person view.

``SceneViews`` turns a frame's state into the scene (avatar bones from the
fused skeleton, crate pose from the robot, eye cameras from the head pose)
and asks the renderer to draw it into framebuffers it is given; it holds no
window.  ``OffscreenViews`` owns EGL framebuffers for a headless session
and feeds the MP4 sinks; ``app.windows`` provides the on-screen equivalent.
World W, Z up, metres; times on the LSL clock.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from app.ui.orbit import OrbitCamera, eye_views, perspective

log = logging.getLogger(__name__)

#: DK2 per-eye vertical field of view used for the eye projections, radians (about 100°).
EYE_FOV_Y = np.deg2rad(100.0)


class SceneViews:
    """The scene state shared by the headset and operator views, and how each is drawn.

    renderer : the scene renderer (scene.render.Renderer or its stand-in), bound to the context
    calibration : Calibration — sensor positions are drawn in the operator view
    """

    def __init__(self, renderer: Any, calibration: Any, clock: Any) -> None:
        self.renderer = renderer
        self.calibration = calibration
        self.clock = clock
        self.orbit = OrbitCamera()
        self.scene: dict[str, Any] = {"sensors": [c.position for c in calibration.cameras]}
        self.left_view = self.right_view = np.eye(4)

    def update_scene(self, state: Any, model: Any) -> None:
        """Avatar bones, crate pose and eye cameras from one frame's state."""
        fused = state.fused
        self.scene["skeleton"] = None if fused is None else fused.positions
        self.scene["crate_pose"] = state.effector_pose
        self.scene["crate_stale"] = state.effector_stale
        raw = []
        if model.show_raw:
            for name, joints in model.raw_world.items():
                row = model.sensors.get(name)
                raw.append((joints, row.colour if row else (1.0, 1.0, 1.0)))
        self.scene["raw"] = raw
        if state.head is not None:
            self.left_view, self.right_view = eye_views(state.head.position, state.head.rotation)
        if fused is not None and np.isfinite(fused.positions[0]).all():
            self.orbit.target = 0.9 * np.asarray(self.orbit.target) + 0.1 * fused.positions[0]

    def skin(self) -> None:
        """Bone matrices of the avatar (done by the renderer when it has an avatar)."""

    def draw_headset(self, size: tuple[int, int]) -> None:
        """Both eyes side by side into the bound framebuffer of ``size`` (w, h)."""
        w, h = size
        proj = perspective(EYE_FOV_Y, (w / 2) / h)
        self.renderer.draw(self.left_view, proj, self.scene, (0, 0, w // 2, h))
        self.renderer.draw(self.right_view, proj, self.scene, (w // 2, 0, w - w // 2, h))

    def draw_operator(self, size: tuple[int, int]) -> None:
        """The third-person orbit view into the bound framebuffer of ``size`` (w, h)."""
        w, h = size
        self.renderer.draw(self.orbit.view(), self.orbit.projection(w / h), {**self.scene, "operator": True}, (0, 0, w, h))


def read_rgb(fbo: Any, size: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 top-row-first image of a moderngl framebuffer."""
    w, h = size
    data = np.frombuffer(fbo.read(components=3, alignment=1), dtype=np.uint8)
    return data.reshape(h, w, 3)[::-1].copy()


class OffscreenViews:
    """Headless views: headset and operator framebuffers in an EGL context, written to MP4 at ``fps``.

    ctx : moderngl.Context (EGL standalone)
    sinks : dict with optional "headset" / "operator" VideoSink
    ui : optional app.ui.overlay.UiOverlay drawn over the operator view
    """

    def __init__(self, ctx: Any, scene_views: SceneViews, headset_size: tuple[int, int], operator_size: tuple[int, int],
                 sinks: dict[str, Any] | None = None, fps: float = 25.0, ui: Any = None) -> None:
        self.ctx = ctx
        self.views = scene_views
        self.headset_size, self.operator_size = tuple(headset_size), tuple(operator_size)
        self.headset_fbo = ctx.simple_framebuffer(self.headset_size)
        self.operator_fbo = ctx.simple_framebuffer(self.operator_size)
        self.sinks = sinks or {}
        self.fps = fps
        self.ui = ui
        self._next_video: float | None = None
        self.last_images: dict[str, np.ndarray] = {}

    def update_scene(self, state: Any, model: Any) -> None:
        self.views.update_scene(state, model)

    def skin(self) -> None:
        self.views.skin()

    def draw(self, state: Any, model: Any) -> float:
        """Draw both views; at each video tick read them back and queue them. Returns the present time."""
        self.headset_fbo.use()
        self.headset_fbo.clear(0.08, 0.08, 0.1, 1.0, depth=1.0)
        self.views.draw_headset(self.headset_size)
        self.operator_fbo.use()
        self.operator_fbo.clear(0.12, 0.12, 0.14, 1.0, depth=1.0)
        self.views.draw_operator(self.operator_size)
        if self.ui is not None:
            self.ui.draw(model, self.operator_size)
        now = self.views.clock()
        if self._next_video is None:
            self._next_video = now
        if now >= self._next_video:
            copies = 1 + int((now - self._next_video) * self.fps)
            self._next_video += copies / self.fps
            for name, fbo, size in (("headset", self.headset_fbo, self.headset_size), ("operator", self.operator_fbo, self.operator_size)):
                image = read_rgb(fbo, size)
                self.last_images[name] = image
                if name in self.sinks:
                    self.sinks[name].push(image, copies)
        else:
            self.ctx.finish()
        return self.views.clock()

    def release(self) -> None:
        self.headset_fbo.release()
        self.operator_fbo.release()
