"""After a session: re-fuse the recording offline and write the HTML report into the session folder.

The real work lives in tracking (``tracking.fusion.offline``, ``tracking.io``,
``tracking.analysis``); this module only wires a recording to them and names
the output files (``fused_offline.trc``, ``report.html``).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any
from collections.abc import Callable

from app import parts

log = logging.getLogger(__name__)


def refuse_and_report(xdf_path: Path, calibration: Any, config: Any, folder: Any,
                      progress: Callable[[str], None] | None = None) -> list[str]:
    """Write the offline re-fusion (TRC) and the report of one recording; returns notes."""
    say = progress or (lambda text: None)
    notes: list[str] = []
    trc_path = folder.new_file("fused_offline")
    from app.standins.processing import fuse_recording_file, write_report
    from tracking.io.trc import write_trc
    from tracking.skeleton import JOINT_NAMES

    parts.STANDINS["offline_fusion"] = "app.standins.processing:fuse_recording_file"
    parts.STANDINS["report"] = "app.standins.processing:write_report"
    say(f"re-fusing {xdf_path.name} offline")
    times, positions = fuse_recording_file(xdf_path, calibration)
    if len(times) == 0:
        notes.append(f"{xdf_path.name}: no sensor data to re-fuse")
        return notes
    write_trc(trc_path, times, positions, list(JOINT_NAMES))
    say(f"wrote {trc_path.name}")
    report_path = folder.new_file("report")
    write_report(report_path, times, positions)
    say(f"wrote {report_path.name}")
    return notes
