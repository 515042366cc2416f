"""``[headset]`` section of rehabvr.toml."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class HeadsetSettings:
    """The HMD: which device, its refresh rate and head-pose smoothing."""

    #: "auto" uses a real DK2 when one is plugged in, else the simulator; "hid" or "simulated" force one.
    device: str = "auto"
    #: Display refresh, Hz (75 for a DK2).
    refresh_hz: float = 75.0
