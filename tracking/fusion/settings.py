"""``[fusion]`` section of rehabvr.toml."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FusionSettings:
    """Real-time and offline particle-filter fusion (thesis §2.3)."""

    #: Particles per joint in real time.
    particles: int = 1024
    #: Particles per joint offline.
    offline_particles: int = 4096
    #: Seeds the filter's random generator.
    seed: int = 0
