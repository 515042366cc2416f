"""``rehabvr demo --duration 10 --headless`` produces every file of the session folder (the one long test)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.session import SESSION_FILES

pytestmark = [pytest.mark.slow, pytest.mark.requires_gl]

ROOT = Path(__file__).resolve().parents[2]


def test_headless_demo_writes_the_whole_session_folder(tmp_path):
    env = dict(os.environ)
    env.pop("DISPLAY", None)  # headless, as on the CI machines
    proc = subprocess.run([sys.executable, "-m", "app", "demo", "--duration", "10", "--headless", "--output", str(tmp_path)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    folders = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert len(folders) == 1 and f"session folder: {folders[0]}" in proc.stdout
    folder = folders[0]
    for name in SESSION_FILES.values():
        assert (folder / name).is_file() and (folder / name).stat().st_size > 0, (name, proc.stdout[-1500:])

    from calibration.files import load_calibration
    from tracking.io.trc import read_trc
    from tracking.io.xdf import read_mocap_xdf

    calib = load_calibration(folder / "calibration.toml")
    rec = read_mocap_xdf(folder / "session.xdf", calib)
    assert {c.name for c in calib.cameras} <= {t.sensor for t in rec.tracks}  # every sensor recorded
    assert [t.name for t in rec.outputs] == ["rehabvr-fused"] and all(t.sensor for t in rec.tracks)  # fused kept apart
    assert {"rehabvr-headset", "rehabvr-robot", "rehabvr-markers"} <= {s.name for s in rec.streams}
    trc = read_trc(folder / "fused_offline.trc")
    assert trc.positions.shape[1] == 25 and np.isfinite(trc.positions).any()
    html = (folder / "report.html").read_text()
    assert "<img" in html and "data:image/png;base64" in html

    import imageio.v3 as iio

    frames = iio.imread(folder / "headset.mp4", index=None)
    assert frames.ndim == 4 and frames.shape[0] >= 25 and frames[-1].std() > 5  # ~1 s of video at least, not blank
