"""``[app]`` section of rehabvr.toml."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class AppSettings:
    """The main loop and the demo."""

    #: Demo length when run headless, seconds.
    demo_duration: float = 30.0
    #: Frame rate of the main loop when no headset sets it, Hz.
    loop_hz: float = 75.0
