"""``[analysis]`` section of rehabvr.toml."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class AnalysisSettings:
    """Validation against a reference system and session reports (thesis §3.4)."""

    #: Position error under which a joint sample counts as good, metres.
    error_threshold: float = 0.10
    #: Common resampling rate for comparisons, Hz.
    rate: float = 100.0
