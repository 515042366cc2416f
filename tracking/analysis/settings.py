"""``[analysis]`` section of rehabvr.toml."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class AnalysisSettings:
    """Validation against a reference system and session reports (thesis §3.4)."""

    #: Position error under which a joint sample counts as good, metres.
    error_threshold: float = 0.10
    #: Common resampling rate for comparisons, Hz.
    rate: float = 100.0
    #: Longest gap bridged by the cubic-spline resampling, seconds (longer gaps stay missing).
    max_gap: float = 0.5
    #: Largest time offset searched by the brute-force temporal alignment, seconds.
    max_lag: float = 10.0
    #: Seconds cut at both ends after temporal alignment (thesis: 2 s).
    trim: float = 2.0
    #: Moving-average window applied to the tracked skeleton, samples at ``rate`` (1 = off).
    smooth_window: int = 5
    #: Global alignment when no transform is given: "fit" (Kabsch on corresponding joints) or "none".
    alignment: Literal["fit", "none"] = "fit"
    #: Knee-flexion rise that counts as one repetition in reports, degrees.
    repetition_threshold_deg: float = 20.0
