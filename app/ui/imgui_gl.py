"""Dear ImGui draw data → moderngl: the operator UI's renderer, for a glfw window or an EGL framebuffer.

imgui-bundle 1.93 ships pure-Python backends built on PyOpenGL
(``imgui_bundle.python_backends``); PyOpenGL needs its platform chosen to
match the context (GLX vs EGL), which breaks when the same UI is drawn
offscreen through EGL.  This renderer does the same job with moderngl, which
already owns our contexts: it honours ImGui's texture protocol
(``RendererHasTextures``: create / update / destroy font-atlas pages) and
draws each command list with scissor rectangles, as the reference OpenGL 3
backend does.  Coordinates: ImGui pixels, origin top-left; GL viewport origin
bottom-left.
"""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np
from imgui_bundle import imgui

_VS = """
#version 330
uniform mat4 proj;
in vec2 in_pos;
in vec2 in_uv;
in vec4 in_col;
out vec2 uv;
out vec4 col;
void main() { uv = in_uv; col = in_col; gl_Position = proj * vec4(in_pos, 0.0, 1.0); }
"""
_FS = """
#version 330
uniform sampler2D tex;
in vec2 uv;
in vec4 col;
out vec4 frag;
void main() { frag = col * texture(tex, uv); }
"""


class ImguiRenderer:
    """Renders ImGui draw data into the framebuffer bound on ``ctx`` (one instance per GL context).

    ctx : moderngl.Context
    external : dict tex_id → moderngl.Texture of textures the UI shows with ``imgui.image`` (optional)
    """

    def __init__(self, ctx: Any) -> None:
        self.ctx = ctx
        self.prog = ctx.program(vertex_shader=_VS, fragment_shader=_FS)
        self.vbo = ctx.buffer(reserve=1 << 16, dynamic=True)
        self.ibo = ctx.buffer(reserve=1 << 16, dynamic=True)
        self.vao = ctx.vertex_array(self.prog, [(self.vbo, "2f 2f 4f1", "in_pos", "in_uv", "in_col")], self.ibo,
                                    index_element_size=imgui.INDEX_SIZE)
        self.textures: dict[int, Any] = {}
        io = imgui.get_io()
        io.backend_flags |= imgui.BackendFlags_.renderer_has_textures
        max_size = int(ctx.info.get("GL_MAX_TEXTURE_SIZE", 8192))
        imgui.get_platform_io().renderer_texture_max_width = max_size
        imgui.get_platform_io().renderer_texture_max_height = max_size

    # -- ImGui's texture protocol -----------------------------------------------------------------
    def _update_texture(self, tex: Any) -> None:
        status = tex.status
        if status in (imgui.ImTextureStatus.want_create, imgui.ImTextureStatus.want_updates):
            pixels = np.asarray(tex.get_pixels_array(), dtype=np.uint8).reshape(tex.height, tex.width, 4)
            gl_tex = self.textures.get(tex.tex_id) if status == imgui.ImTextureStatus.want_updates else None
            if gl_tex is None or gl_tex.size != (tex.width, tex.height):
                gl_tex = self.ctx.texture((tex.width, tex.height), 4)
                gl_tex.filter = (self.ctx.LINEAR, self.ctx.LINEAR)
                gl_tex.repeat_x = gl_tex.repeat_y = False
                self.textures[gl_tex.glo] = gl_tex
                tex.set_tex_id(gl_tex.glo)
            gl_tex.write(pixels.tobytes())  # whole page: simpler than sub-rectangles, and pages are small
            tex.status = imgui.ImTextureStatus.ok
        elif status == imgui.ImTextureStatus.want_destroy:
            gl_tex = self.textures.pop(tex.tex_id, None)
            if gl_tex is not None:
                gl_tex.release()
            tex.set_tex_id(0)
            tex.status = imgui.ImTextureStatus.destroyed

    def register_texture(self, texture: Any) -> int:
        """Make a moderngl texture drawable with ``imgui.image``; returns its ImGui texture id."""
        self.textures[texture.glo] = texture
        return texture.glo

    # -- drawing -------------------------------------------------------------------------------------
    def render(self, draw_data: Any, fb_size: tuple[int, int]) -> None:
        """Draw ``draw_data`` into the bound framebuffer of ``fb_size`` (w, h) pixels."""
        for tex in imgui.get_platform_io().textures:
            if tex.status != imgui.ImTextureStatus.ok:
                self._update_texture(tex)
        io = imgui.get_io()
        dw, dh = io.display_size.x, io.display_size.y
        fb_w, fb_h = fb_size
        if dw <= 0 or dh <= 0 or draw_data.cmd_lists_count == 0:
            return
        sx, sy = fb_w / dw, fb_h / dh
        proj = np.array([[2.0 / dw, 0, 0, -1.0], [0, -2.0 / dh, 0, 1.0], [0, 0, -1.0, 0], [0, 0, 0, 1.0]], dtype="f4")
        self.prog["proj"].write(proj.T.tobytes())
        ctx = self.ctx
        ctx.enable_only(ctx.BLEND)
        ctx.blend_func = ctx.SRC_ALPHA, ctx.ONE_MINUS_SRC_ALPHA
        ctx.viewport = (0, 0, fb_w, fb_h)
        try:
            for commands in draw_data.cmd_lists:
                vtx = ctypes.string_at(commands.vtx_buffer.data_address(), commands.vtx_buffer.size() * imgui.VERTEX_SIZE)
                idx = ctypes.string_at(commands.idx_buffer.data_address(), commands.idx_buffer.size() * imgui.INDEX_SIZE)
                # fresh storage for each list (orphaning): the driver need not wait for the previous draw from these
                # buffers, and Mesa's no-op driver (GALLIUM_NOOP, benchmarks) can write them at all
                self.vbo.orphan(max(self.vbo.size, len(vtx) * 2) if len(vtx) > self.vbo.size else self.vbo.size)
                self.ibo.orphan(max(self.ibo.size, len(idx) * 2) if len(idx) > self.ibo.size else self.ibo.size)
                self.vbo.write(vtx)
                self.ibo.write(idx)
                for cmd in commands.cmd_buffer:
                    tex = self.textures.get(cmd.tex_ref.get_tex_id())
                    if tex is None:
                        continue
                    tex.use(0)
                    x0, y0, x1, y1 = cmd.clip_rect.x * sx, cmd.clip_rect.y * sy, cmd.clip_rect.z * sx, cmd.clip_rect.w * sy
                    if x1 <= x0 or y1 <= y0:
                        continue
                    ctx.scissor = (int(x0), int(fb_h - y1), int(x1 - x0), int(y1 - y0))
                    self.vao.render(ctx.TRIANGLES, vertices=cmd.elem_count, first=cmd.idx_offset)
        finally:
            ctx.scissor = None
            ctx.disable(ctx.BLEND)

    def release(self) -> None:
        for tex in imgui.get_platform_io().textures:
            if tex.status == imgui.ImTextureStatus.ok and tex.tex_id in self.textures:
                tex.status = imgui.ImTextureStatus.want_destroy
                self._update_texture(tex)
        for obj in (self.vao, self.vbo, self.ibo, self.prog):
            obj.release()
