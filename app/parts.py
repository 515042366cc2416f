"""Which implementation of each subsystem the application uses: the real part, or a stand-in.

The application is built while the subsystems land.  Each ``load_*`` function
imports the real part named in the shared contracts and, only when that module
does not exist yet, falls back to a TEMPORARY stand-in from ``app.standins``,
recording the fact in ``STANDINS`` so the demo and the operator window can say
what is simulated by the app itself.  Once every part has landed, ``STANDINS``
stays empty.
"""

from __future__ import annotations

import importlib
import logging
from typing import Any

log = logging.getLogger(__name__)

#: part name → the module that stands in for it (filled as parts are loaded).
STANDINS: dict[str, str] = {}

#: part name → (real "module:attribute" or None while the app has no adapter for it yet, stand-in or None).
PARTS: dict[str, tuple[str | None, str | None]] = {
    "layout": ("tracking.sim.layout:default_layout", None),
    "make_motion": ("tracking.sim.motion:make_motion", None),
    "exercises": ("tracking.sim.motion:EXERCISES", None),
    "ingest": ("tracking.sources.ingest:LiveIngest", None),
    "recorder": ("tracking.sources.recorder:SessionRecorder", None),
    "fusion": ("tracking.fusion.realtime:RealtimeFusion", None),
    "offscreen": ("headless_render.context:OffscreenContext", None),
    "knee_angle": (None, "app.standins.processing:knee_angle"),
    "back_angle": (None, "app.standins.processing:back_angle"),
}


def _resolve(spec: str) -> Any:
    module, _, attr = spec.partition(":")
    return getattr(importlib.import_module(module), attr)


def real_available(part: str) -> bool:
    """True when the real module of ``part`` imports and has the contracted attribute."""
    if PARTS[part][0] is None:
        return False
    try:
        _resolve(PARTS[part][0])
    except (ImportError, AttributeError):
        return False
    return True


def load(part: str) -> Any:
    """The real implementation of ``part`` when it exists, else its stand-in (recorded in STANDINS)."""
    real, standin = PARTS[part]
    try:
        if real is None:
            raise ImportError("not integrated yet")
        obj = _resolve(real)
    except (ImportError, AttributeError) as exc:
        if standin is None:
            raise
        if part not in STANDINS:
            log.warning("%s: the real part (%s) is not available (%s); using the stand-in %s", part, real, exc, standin)
        STANDINS[part] = standin
        return _resolve(standin)
    STANDINS.pop(part, None)
    return obj
