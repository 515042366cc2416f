"""GPU copies of scene data: vertex/index/instance buffers and textures, shareable between contexts.

OpenGL shares buffers and textures between contexts created with ``share=``,
but not vertex-array objects or framebuffers, so this cache holds only the
shareable objects; each ``Renderer`` keeps its own VAOs.  Entries are keyed by
the attachment's ``uid`` and re-uploaded when its ``version`` changes.
"""

from __future__ import annotations

from dataclasses import dataclass

import moderngl
import numpy as np

from scene.components import Material, Mesh


@dataclass
class GpuMesh:
    """Buffers of one mesh; ``version`` is the mesh version they hold."""

    vertices: moderngl.Buffer          # interleaved 3f position, 3f normal, 2f uv
    indices: moderngl.Buffer
    skin: moderngl.Buffer | None       # interleaved 4f joints, 4f weights
    count: int
    version: int


#: GL_RENDERER names of software rasterisers (lower case), on which some GPU features cost far more than they give.
SOFTWARE_RENDERERS = ("llvmpipe", "softpipe", "swrast", "software rasterizer")


def is_software(ctx: moderngl.Context) -> bool:
    """Is ``ctx`` drawn by a software rasteriser (Mesa llvmpipe, softpipe…)?"""
    name = str(ctx.info.get("GL_RENDERER", "")).lower()
    return any(soft in name for soft in SOFTWARE_RENDERERS)


def texture_anisotropy(ctx: moderngl.Context, wanted: float) -> float:
    """The anisotropy textures of ``ctx`` get: ``wanted``, but 1 (off) on a software rasteriser.

    llvmpipe's anisotropic filter takes more samples the more a surface is foreshortened; one triangle of a lab table's
    side, passing a few centimetres from the eye (the patient bending over the crate), took 2.6 s to draw with
    anisotropy 8 and 3 ms without (Mesa 22.3, LLVM 15), freezing the headset view.
    """
    return 1.0 if is_software(ctx) else max(1.0, float(wanted))


class GpuResources:
    """Buffers and textures of scene attachments for one context (or a share group of contexts).

    anisotropy : most samples per texture lookup (``texture_anisotropy`` decides it from the settings and the context)
    """

    def __init__(self, ctx: moderngl.Context, anisotropy: float = 1.0) -> None:
        self.ctx = ctx
        self.anisotropy = float(anisotropy)
        self._meshes: dict[int, GpuMesh] = {}
        self._textures: dict[int, moderngl.Texture] = {}
        self._instances: dict[int, tuple[int, moderngl.Buffer, int]] = {}
        self._staging: dict[int, np.ndarray] = {}  # per instanced mesh: float32 rows the instance data is packed into
        self.white = ctx.texture((1, 1), 4, bytes([255, 255, 255, 255]))

    def mesh(self, mesh: Mesh) -> GpuMesh:
        """Upload ``mesh`` on first use or after its data changed."""
        g = self._meshes.get(mesh.uid)
        if g is not None and g.version == mesh.version:
            return g
        if g is not None:
            for buf in (g.vertices, g.indices, g.skin):
                if buf is not None:
                    buf.release()
        interleaved = np.hstack([mesh.positions, mesh.normals, mesh.uvs]).astype("f4")
        skin = None
        if mesh.joints is not None:
            skin = self.ctx.buffer(np.hstack([mesh.joints, mesh.weights]).astype("f4").tobytes())
        g = GpuMesh(self.ctx.buffer(interleaved.tobytes()), self.ctx.buffer(mesh.indices.astype("u4").tobytes()),
                    skin, int(mesh.indices.size), mesh.version)
        self._meshes[mesh.uid] = g
        return g

    def instances(self, mesh: Mesh) -> tuple[moderngl.Buffer, int]:
        """Per-instance buffer (16f matrix, 4f colour) of an instanced mesh, and the instance count."""
        cached = self._instances.get(mesh.uid)
        n = len(mesh.instances)
        if cached is not None and cached[0] == mesh.instance_version:
            return cached[1], cached[2]
        # one float32 row per instance, packed into a staging array kept per mesh (grown when needed); GLSL mat4
        # attributes are column-major: each matrix is written transposed
        rows = self._staging.get(mesh.uid)
        if rows is None or len(rows) < n:
            rows = self._staging[mesh.uid] = np.zeros((max(n, 8), 20), dtype="f4")
        rows[:n, :16].reshape(n, 4, 4)[...] = mesh.instances.transpose(0, 2, 1)
        rows[:n, 16:] = mesh.instance_colors if mesh.instance_colors is not None else mesh.material.base_color
        data = rows[:n].tobytes()
        if cached is not None and cached[1].size >= len(data) and len(data):
            buf = cached[1]
            buf.orphan()  # fresh storage, whole buffer (see Renderer._bind_skin); rows past n are not drawn
            buf.write(data.ljust(buf.size, b"\0"))
        else:
            if cached is not None:
                cached[1].release()
            buf = self.ctx.buffer(data if data else bytes(80), dynamic=True)
        self._instances[mesh.uid] = (mesh.instance_version, buf, n)
        return buf, n

    def texture(self, material: Material) -> moderngl.Texture:
        """The material's texture (mipmapped, repeating), or a 1×1 white one."""
        if material.texture is None:
            return self.white
        tex = self._textures.get(material.uid)
        if tex is None:
            img = np.ascontiguousarray(np.flipud(material.texture))  # PNG row 0 is the top; GL's v = 0 is the bottom
            tex = self.ctx.texture((img.shape[1], img.shape[0]), img.shape[2], img.tobytes())
            tex.build_mipmaps()
            tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
            tex.anisotropy = self.anisotropy
            self._textures[material.uid] = tex
        return tex

    def release(self) -> None:
        for g in self._meshes.values():
            for buf in (g.vertices, g.indices, g.skin):
                if buf is not None:
                    buf.release()
        for _, buf, _ in self._instances.values():
            buf.release()
        for tex in self._textures.values():
            tex.release()
        self.white.release()
        self._meshes.clear()
        self._instances.clear()
        self._staging.clear()
        self._textures.clear()
