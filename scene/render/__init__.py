"""The moderngl renderer (the only GL code outside ``headless_render``): surfaces, shadows, stereo, distortion."""

from scene.render.renderer import Renderer
from scene.render.stereo import StereoRenderer

__all__ = ["Renderer", "StereoRenderer"]
