"""std140 packing of the surface shaders' uniform blocks (``Frame``, ``Object``; see ``scene.render.shaders``).

Pure numpy: each function returns the bytes one uniform buffer holds.  Matrices
arrive row-major (numpy) and are stored column-major (GLSL); a ``mat4`` is 64
bytes and every ``vec3`` is padded to a ``vec4`` (std140 rules).  Poses are lab
world W (Z up, metres).
"""

from __future__ import annotations

import math

import numpy as np

from scene.components import Material

#: Bytes of the ``Frame`` block: two mat4, five vec4.
FRAME_BYTES = 2 * 64 + 5 * 16
#: Bytes of the ``Object`` block: two mat4, three vec4.
OBJECT_BYTES = 2 * 64 + 3 * 16
#: Uniform-block binding points (``Bones`` is the skinning matrices, ``scene.render.renderer``).
BONES_BINDING, FRAME_BINDING, OBJECT_BINDING = 0, 1, 2


def frame_block(view_proj: np.ndarray, light_vp: np.ndarray, to_light: np.ndarray, light_color: np.ndarray,
                ambient: np.ndarray, eye: np.ndarray, shadows: bool, shadow_texel: float) -> bytes:
    """The per-pass block: (4, 4) view-projection and light view-projection, unit (3,) direction toward the light
    (world), (3,) light colour and ambient (linear RGB), (3,) camera position (world, m), shadow switch and texel size (uv)."""
    out = np.zeros(FRAME_BYTES // 4, dtype=np.float32)
    out[0:16].reshape(4, 4)[...] = np.asarray(view_proj).T     # column-major, converted to float32 by the assignment
    out[16:32].reshape(4, 4)[...] = np.asarray(light_vp).T
    out[32:35] = to_light
    out[36:39] = light_color
    out[40:43] = ambient
    out[44:47] = eye
    out[48:50] = (1.0 if shadows else 0.0, shadow_texel)
    return out.tobytes()


def object_block(world: np.ndarray, material: Material) -> bytes:
    """The per-node block: (4, 4) model matrix ``T_world_node``, its normal matrix (inverse transpose of the
    rotation/scale part) and the material (base colour, emissive, shininess, metalness, unlit, texture flag)."""
    out = np.zeros(OBJECT_BYTES // 4, dtype=np.float32)
    w = np.asarray(world, dtype=np.float64)
    out[0:16].reshape(4, 4)[...] = w.T
    # the normal matrix N = inverse transpose of the 3 × 3 part, stored column-major: the rows of inv(R), then 1
    normal = out[16:32].reshape(4, 4)
    inverse = _inverse3(w[:3, :3].tolist())
    normal[:3, :3] = np.linalg.inv(w[:3, :3]) if inverse is None else inverse  # LAPACK's error for a singular part
    normal[3, 3] = 1.0
    out[32:36] = material.base_color
    out[36:39] = material.emissive
    out[40:44] = (material.shininess, material.metalness, 1.0 if material.unlit else 0.0, 0.0 if material.texture is None else 1.0)
    return out.tobytes()


def _inverse3(m: list[list[float]]) -> list[list[float]] | None:
    """Inverse of a 3 × 3 matrix (nested lists) by cofactors over the determinant, in plain floats (numpy's inverse
    costs more than all the rest of a block for a 3 × 3); None when the determinant is zero or not finite."""
    (a, b, c), (d, e, f), (g, h, i) = m
    c00, c01, c02 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * c00 + b * c01 + c * c02
    if det == 0.0 or not math.isfinite(det):
        return None
    return [[c00 / det, (c * h - b * i) / det, (b * f - c * e) / det],
            [c01 / det, (a * i - c * g) / det, (c * d - a * f) / det],
            [c02 / det, (b * g - a * h) / det, (a * e - b * d) / det]]
