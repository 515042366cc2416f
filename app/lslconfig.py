"""Which liblsl configuration this process uses.

liblsl reads ``LSLAPICFG`` once, when the library is first used.  Commands that
only ever talk to this machine (the demo, the simulator's live mode, tests)
call ``use_loopback()`` before touching pylsl, so nothing leaves 127.0.0.1
unless the user has pointed LSLAPICFG at a lab configuration on purpose.
"""

from __future__ import annotations

import os
from pathlib import Path

LOOPBACK_CONFIG = Path(__file__).with_name("data") / "lsl_loopback.cfg"


def use_loopback(force: bool = False) -> Path:
    """Point LSLAPICFG at the shipped loopback config unless one is already set (or ``force``)."""
    if force or not os.environ.get("LSLAPICFG"):
        os.environ["LSLAPICFG"] = str(LOOPBACK_CONFIG)
    return Path(os.environ["LSLAPICFG"])


def is_loopback() -> bool:
    """True when LSLAPICFG names the shipped loopback config."""
    current = os.environ.get("LSLAPICFG")
    return bool(current) and Path(current).resolve() == LOOPBACK_CONFIG.resolve()
