"""``[render]`` section of rehabvr.toml."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RenderSettings:
    """The virtual scene and how it is drawn."""

    #: Scene description file; "default" is the built-in lab.
    scene: str = "default"
    #: Multisample anti-aliasing samples (0 to disable).
    msaa: int = 4
