"""Anisotropic filtering: the setting reaches the textures on a GPU; a software rasteriser gets none (llvmpipe's anisotropic
sampling of a surface seen edge-on next to the eye took seconds for one triangle, freezing the headset view)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from scene.components import Material
from scene.render import Renderer
from scene.render.gpu import is_software, texture_anisotropy
from scene.settings import RenderSettings


def _ctx(renderer: str):
    return SimpleNamespace(info={"GL_RENDERER": renderer})


def test_software_rasterisers_get_no_anisotropy():
    assert texture_anisotropy(_ctx("llvmpipe (LLVM 15.0.6, 256 bits)"), 8.0) == 1.0
    assert texture_anisotropy(_ctx("softpipe"), 16.0) == 1.0
    assert texture_anisotropy(_ctx("AMD Radeon RX 6600 (radeonsi, navi23, LLVM 15.0.6)"), 8.0) == 8.0
    assert texture_anisotropy(_ctx("NVIDIA GeForce GTX 1060/PCIe/SSE2"), 0.0) == 1.0   # below 1 means off
    assert is_software(_ctx("LLVMPIPE")) and not is_software(_ctx("Mesa Intel(R) UHD Graphics 620 (KBL GT2)"))


@pytest.mark.requires_gl
def test_textures_of_a_software_context_are_sampled_without_anisotropy(gl_context):
    renderer = Renderer(gl_context, RenderSettings(msaa=0, shadow_map_size=0, anisotropy=8.0))
    texture = renderer.resources.texture(Material(texture=np.full((4, 4, 3), 200, dtype=np.uint8)))
    expected = 1.0 if is_software(gl_context) else 8.0
    assert renderer.resources.anisotropy == expected and texture.anisotropy == pytest.approx(expected)
    renderer.release()
