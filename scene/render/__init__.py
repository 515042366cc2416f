"""The moderngl renderer (the only GL code outside ``headless_render``): surfaces, shadows, stereo, distortion."""

from scene.render.renderer import Renderer

__all__ = ["Renderer"]
