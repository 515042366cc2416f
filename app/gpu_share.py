"""Buffers and textures of the headset context, used by the operator window's context (a glfw share group).

The operator window is created with ``share=`` the headset window, so the two
GL contexts see the same buffer and texture objects; VAOs and framebuffers
stay per context.  moderngl ties each Python object to the context that made
it (it refuses a buffer "of a different context" in ``vertex_array``), so this
adapter re-exposes the headset renderer's ``scene.render.gpu.GpuResources``
in the operator context through ``Context.external_buffer`` /
``external_texture``: one upload, two views.  Uploads happen through the
primary resources (the GL objects are shared, so it does not matter which of
the two contexts is current).  This is the only GL code in ``app/`` besides
the UI renderer.
"""

from __future__ import annotations

from typing import Any

from scene.render.gpu import GpuMesh, GpuResources


class SharedGpuResources(GpuResources):
    """``GpuResources`` for a context that shares objects with ``primary``'s context.

    ctx : moderngl.Context of the sharing window (current when this is used)
    primary : GpuResources of the context that owns the objects
    """

    def __init__(self, ctx: Any, primary: GpuResources) -> None:  # noqa: D107 - no super().__init__: nothing is uploaded here
        self.ctx = ctx
        self.primary = primary
        self._views: dict[tuple, Any] = {}
        self.white = self._texture_view(primary.white)

    def _buffer_view(self, buf: Any) -> Any:
        key = ("buffer", buf.glo, buf.size)
        view = self._views.get(key)
        if view is None:
            view = self._views[key] = self.ctx.external_buffer(buf.glo, buf.size)
        return view

    def _texture_view(self, tex: Any) -> Any:
        key = ("texture", tex.glo, tex.size)
        view = self._views.get(key)
        if view is None:
            view = self.ctx.external_texture(tex.glo, tex.size, tex.components, tex.samples, tex.dtype)
            view.filter = tex.filter
            self._views[key] = view
        return view

    def texture_view(self, texture: Any) -> Any:
        """A texture of the primary context (e.g. its shadow map) as an object of this context."""
        return self._texture_view(texture)

    def mesh(self, mesh: Any) -> GpuMesh:
        g = self.primary.mesh(mesh)
        skin = self._buffer_view(g.skin) if g.skin is not None else None
        return GpuMesh(self._buffer_view(g.vertices), self._buffer_view(g.indices), skin, g.count, g.version)

    def instances(self, mesh: Any) -> tuple[Any, int]:
        buf, n = self.primary.instances(mesh)
        return self._buffer_view(buf), n

    def texture(self, material: Any) -> Any:
        return self._texture_view(self.primary.texture(material))

    def release(self) -> None:
        """Forget the views; the objects themselves belong to (and are released by) the primary resources."""
        self._views.clear()
