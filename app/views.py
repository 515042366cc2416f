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
import time
from typing import Any

import numpy as np

from app.pacing import ResolutionScale
from app.ui.orbit import OrbitCamera

log = logging.getLogger(__name__)

#: Head pose used before the first fused head joint arrives: standing at the centre, facing +X, eyes at 1.65 m.
DEFAULT_HEAD = np.array([[0.0, 0.0, -1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 1.65], [0.0, 0.0, 0.0, 1.0]])


class SceneViews:
    """The lab scene shared by the headset and operator views, and how each is drawn in one GL context.

    lab : scene.lab.LabScene — the scene graph (numpy; shared by every context)
    renderer : scene.render.Renderer bound to this context
    stereo : scene.render.stereo.StereoRenderer over ``renderer`` (None: this context draws no headset view)
    clock : callable → LSL seconds
    """

    def __init__(self, lab: Any, renderer: Any, stereo: Any, clock: Any, operator_fov_deg: float = 55.0,
                 resolution: ResolutionScale | None = None) -> None:
        self.lab, self.renderer, self.stereo, self.clock = lab, renderer, stereo, clock
        #: the patient view's eye-image scale (``[render] resolution_scale``), fed with each headset frame's draw time
        self.resolution = resolution if resolution is not None else ResolutionScale(1.0)
        self.orbit = orbit_from_pose(lab.cameras["operator"].world_pose if "operator" in lab.cameras else None, operator_fov_deg)
        self.T_world_head = DEFAULT_HEAD.copy()
        self._fused: Any = None
        self._pose: np.ndarray | None = None
        self._optics_source: Any = None
        self._operator_view: tuple[tuple, Any] | None = None

    def follow_optics(self, headset: Any) -> None:
        """Take the lens pass's optics from the headset's feature reports whenever it (re)connects."""
        self._optics_source = headset

    def _update_optics(self) -> None:
        reports = getattr(self._optics_source, "optics", None)
        if self.stereo is None or reports is None or reports is getattr(self, "_optics_reports", None):
            return
        from scene.stereo import HeadsetOptics

        self._optics_reports = reports
        self.stereo.set_optics(HeadsetOptics.from_reports(reports.display, reports.lenses[0] if reports.lenses else None,
                                                          self.stereo.optics.ipd))

    def update_scene(self, state: Any, model: Any) -> None:
        """Fused-skeleton overlay, raw skeletons, crate pose and the head pose (eye cameras) from one frame."""
        self._update_optics()
        fused = state.fused
        self._fused = fused
        # the joints at this frame's display time when the fusion predicted them, else its last step's as they are
        self._pose = _display_pose(state)
        lab = self.lab
        lab.set_overlay_skeleton(self._pose)
        lab.set_raw_skeletons(dict(model.raw_world) if model.show_raw else {})
        if state.effector_pose is not None:
            lab.set_effector_pose(state.effector_pose)  # a stale pose stays where it was; the banner says so
        head = state.head
        if head is not None and np.isfinite(head.position).all():
            self.T_world_head = head.T_world_head if hasattr(head, "T_world_head") else _pose(head.rotation, head.position)

    def skin(self) -> None:
        """Avatar bone rotations and skinning matrices from the fused skeleton (uploaded by the renderer)."""
        avatar = self.lab.avatar
        if avatar is None:
            return
        fused, pose = self._fused, self._pose
        if fused is None or pose is None or not np.isfinite(pose).any():
            avatar.node.visible = False
            return
        avatar.node.visible = True
        avatar.update(pose, None, getattr(fused, "coasting", None))

    def draw_headset(self, fbo: Any) -> None:
        """Both eyes with the lens pre-warp into ``fbo`` (panel-sized), left eye on the left half; the eye images at the
        current resolution scale."""
        self.lab.headset_mode()
        self.stereo.set_eye_scale(self.resolution.scale)
        self.stereo.render_headset(self.lab.scene, self.T_world_head, fbo)

    def headset_drawn(self, seconds: float) -> None:
        """How long the last headset frame took to draw and present (wall s): the automatic resolution scale's input."""
        self.resolution.update(seconds)

    def draw_operator(self, fbo: Any, show_raw: bool, reuse_shadows: bool = False) -> None:
        """The third-person orbit view of lab, avatar, fused skeleton (and raw skeletons) into ``fbo``."""
        w, h = fbo.size
        self.lab.operator_mode(skeleton=True, raw=show_raw)
        self.renderer.render(self.lab.scene, self.operator_view(w, h), fbo, reuse_shadows=reuse_shadows)
        # hidden again until the next operator view, so frames in between ([app] operator_every) do not rebuild them
        self.lab.hide_overlays()

    def operator_view(self, width: int, height: int) -> Any:
        """The orbit camera's View for a target of ``width`` × ``height`` px (rebuilt only when the camera moved)."""
        from scene.camera import View

        o = self.orbit
        key = (tuple(np.asarray(o.target, dtype=np.float64).tolist()), o.yaw, o.pitch, o.distance, o.fov_y, width, height)
        if self._operator_view is None or self._operator_view[0] != key:
            self._operator_view = (key, View(o.view(), o.projection(width / max(height, 1)), o.eye()))
        return self._operator_view[1]


def orbit_from_pose(T_world_camera: np.ndarray | None, fov_deg: float, target_distance: float = 4.2) -> OrbitCamera:
    """An orbit camera starting where the scene's operator camera is (4, 4 T_world_camera, OpenGL axes), looking at the same point."""
    if T_world_camera is None:
        return OrbitCamera(fov_y=np.radians(fov_deg))
    eye = T_world_camera[:3, 3]
    forward = -T_world_camera[:3, 2]
    target = eye + target_distance * forward
    offset = eye - target
    return OrbitCamera(target=target, yaw=float(np.arctan2(offset[1], offset[0])),
                       pitch=float(np.arcsin(np.clip(offset[2] / target_distance, -1.0, 1.0))), distance=target_distance,
                       fov_y=np.radians(fov_deg))


def _display_pose(state: Any) -> np.ndarray | None:
    """(25, 3) what the avatar and the overlay show for a frame: its display-time pose (``FrameState.display_pose``) where
    finite, else the last fusion step's joints; None before the first step."""
    fused = state.fused
    if fused is None:
        return None
    pose = getattr(state, "display_pose", None)
    if pose is None or np.shape(pose) != np.shape(fused.positions):
        return fused.positions
    return np.where(np.isfinite(pose), pose, fused.positions)


def _pose(rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, position
    return pose


def settings_for_context(ctx: Any, settings: Any) -> Any:
    """``[render]`` settings for this context: MSAA off on a software rasteriser (its resolve blit dominates the frame;
    anisotropic filtering is turned off there by the renderer itself, ``scene.render.gpu.texture_anisotropy``)."""
    import dataclasses

    from scene.render.gpu import is_software

    if settings.msaa > 0 and is_software(ctx):
        log.info("software OpenGL (%s): multisampling off for speed", ctx.info.get("GL_RENDERER", "?"))
        return dataclasses.replace(settings, msaa=0)
    return settings


def make_scene_views(ctx: Any, config: Any, clock: Any, headset: bool, eye_size: tuple[int, int] | None = None,
                     lab: Any = None, resources: Any = None, shadows_from: Any = None, period_s: float = 1.0 / 75.0) -> SceneViews:
    """Renderer (and stereo renderer when ``headset``) for context ``ctx`` over a shared or new lab scene.

    period_s : the frame period the loop is paced to (the headset refresh), s: the automatic resolution scale keeps the
               headset view within its share of it

    resources : the GpuResources of a context ``ctx`` shares objects with (glfw ``share=``), or None for its own
    shadows_from : the Renderer of that context: its shadow map (drawn for the headset each frame) is sampled by
                   ``draw_operator(..., reuse_shadows=True)`` instead of drawing a second one (needs ``resources``)
    """
    from scene.lab import build_default_scene
    from scene.render.renderer import Renderer
    from scene.render.stereo import StereoRenderer

    lab = lab if lab is not None else build_default_scene(config.render.scene)
    render_settings = settings_for_context(ctx, config.render)
    if resources is not None:
        from app.gpu_share import SharedGpuResources

        resources = SharedGpuResources(ctx, resources)  # the other context's buffers and textures, seen from this one
    renderer = Renderer(ctx, render_settings, resources)
    if shadows_from is not None and resources is not None:
        renderer.share_shadows(shadows_from, resources.texture_view(shadows_from.shadow_texture))
    stereo = StereoRenderer(renderer, eye_size=eye_size) if headset else None
    resolution = ResolutionScale(config.render.resolution_scale, period_s, config.render.min_resolution_scale) if headset else None
    return SceneViews(lab, renderer, stereo, clock, config.render.operator_fov_deg, resolution)


def read_rgb(fbo: Any) -> np.ndarray:
    """(H, W, 3) uint8 top-row-first image of a moderngl framebuffer."""
    w, h = fbo.size
    data = np.frombuffer(fbo.read(components=3, alignment=1), dtype=np.uint8)
    return data.reshape(h, w, 3)[::-1].copy()


class OffscreenViews:
    """Headless views: headset and operator framebuffers in an EGL context, written to MP4 at ``fps``.

    ctx : moderngl.Context (EGL standalone)
    views : SceneViews with a stereo renderer
    sinks : dict with optional "headset" / "operator" VideoSink
    fps : video frame rate; None reads nothing back (benchmarks)
    ui : optional app.ui.overlay.UiOverlay drawn over the operator view
    """

    def __init__(self, ctx: Any, views: SceneViews, headset_size: tuple[int, int], operator_size: tuple[int, int],
                 sinks: dict[str, Any] | None = None, fps: float | None = 25.0, ui: Any = None, operator_every: int = 1) -> None:
        self.ctx = ctx
        self.views = views
        self.headset_size, self.operator_size = tuple(headset_size), tuple(operator_size)
        self.headset_fbo = ctx.simple_framebuffer(self.headset_size)
        self.operator_fbo = ctx.simple_framebuffer(self.operator_size)
        self.sinks = sinks or {}
        self.fps = fps
        self.ui = ui
        self._next_video: float | None = None
        self.last_images: dict[str, np.ndarray] = {}
        self.operator_every = max(1, int(operator_every))
        self._frame = 0

    def update_scene(self, state: Any, model: Any) -> None:
        self.views.update_scene(state, model)

    def skin(self) -> None:
        self.views.skin()

    def draw(self, state: Any, model: Any) -> float:
        """Draw both views; at each video tick read them back and queue them. Returns the present time."""
        start = time.perf_counter()
        self.views.draw_headset(self.headset_fbo)
        if self.views.resolution.auto:   # the automatic scale needs the headset view's own time: wait for it
            self.ctx.finish()
            self.views.headset_drawn(time.perf_counter() - start)
        if self._frame % self.operator_every == 0:
            self.views.draw_operator(self.operator_fbo, model.show_raw, reuse_shadows=True)
            if self.ui is not None:
                self.operator_fbo.use()
                self.ui.draw(model, self.operator_size)
        self._frame += 1
        now = self.views.clock()
        if self.fps is None:  # no video: wait for the GPU so the present time is real
            self.ctx.finish()
            return self.views.clock()
        if self._next_video is None:
            self._next_video = now
        if now >= self._next_video:
            copies = 1 + int((now - self._next_video) * self.fps)
            self._next_video += copies / self.fps
            for name, fbo in (("headset", self.headset_fbo), ("operator", self.operator_fbo)):
                image = read_rgb(fbo)
                self.last_images[name] = image
                if name in self.sinks:
                    self.sinks[name].push(image, copies)
        else:
            self.ctx.finish()
        return self.views.clock()

    def capture(self) -> dict[str, np.ndarray]:
        """Read both views now (screenshots, tests)."""
        return {"headset": read_rgb(self.headset_fbo), "operator": read_rgb(self.operator_fbo)}

    def release(self) -> None:
        self.headset_fbo.release()
        self.operator_fbo.release()
