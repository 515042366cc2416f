"""The operator UI drawn over the operator view: ImGui + ImPlot contexts, the panels and their renderer.

One ``UiOverlay`` per operator view (a glfw window or an EGL framebuffer).
Input comes from ``app.windows`` (mouse, keys) when there is a window;
offscreen the UI is drawn without input, and tests drive the model directly.
"""

from __future__ import annotations

import time
from typing import Any

from imgui_bundle import imgui, implot

from app.ui.imgui_gl import ImguiRenderer
from app.ui.panels import draw_operator_ui
from app.ui.plots import PlotWindow


class UiOverlay:
    """ImGui context, ImPlot context and renderer bound to one GL context ``ctx``."""

    def __init__(self, ctx: Any) -> None:
        self.imgui_ctx = imgui.create_context()
        imgui.set_current_context(self.imgui_ctx)
        self.implot_ctx = implot.create_context()
        implot.set_current_context(self.implot_ctx)
        io = imgui.get_io()
        io.set_ini_filename("")  # no imgui.ini next to the user's files
        io.config_flags |= imgui.ConfigFlags_.nav_enable_keyboard
        imgui.style_colors_dark()
        self.renderer = ImguiRenderer(ctx)
        self._last = time.perf_counter()
        self.frames = 0
        #: Where each tracked control was drawn last frame: key → (x0, y0, x1, y1) in ImGui units.
        self.rects: dict[str, tuple[float, float, float, float]] = {}
        self.plots = PlotWindow()

    def activate(self) -> None:
        imgui.set_current_context(self.imgui_ctx)
        implot.set_current_context(self.implot_ctx)

    def draw(self, model: Any, size: tuple[int, int], fb_size: tuple[int, int] | None = None, before_render: Any = None) -> None:
        """Build the panels from ``model`` and draw them into the bound framebuffer.

        size : (w, h) window size in ImGui units; fb_size : framebuffer pixels (default = size)
        before_render : optional callback(io) run after new_frame, before the panels (e.g. injected input)
        """
        self.activate()
        io = imgui.get_io()
        now = time.perf_counter()
        io.delta_time = max(now - self._last, 1e-4)
        self._last = now
        io.display_size = imgui.ImVec2(float(size[0]), float(size[1]))
        imgui.new_frame()
        if before_render is not None:
            before_render(io)
        draw_operator_ui(model, size, self.rects, self.plots)
        imgui.render()
        self.renderer.render(imgui.get_draw_data(), fb_size or size)
        self.frames += 1

    @property
    def wants_mouse(self) -> bool:
        """True when the pointer is over a panel (the 3-D view should not orbit then)."""
        self.activate()
        return bool(imgui.get_io().want_capture_mouse)

    def release(self) -> None:
        self.activate()
        self.renderer.release()
        implot.destroy_context(self.implot_ctx)
        imgui.destroy_context(self.imgui_ctx)
