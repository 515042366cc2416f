"""A writer killed with SIGKILL leaves a file that loads up to its last complete chunk."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyxdf
import pytest

from tracking.io.xdf import read_mocap_xdf

ROOT = Path(__file__).resolve().parents[3]

CHILD = r"""
import sys
import numpy as np
from tracking.io.xdf import XdfWriter, add_mocap_stream
w = XdfWriter(sys.argv[1], flush_interval=0.01)
sid, cmap = add_mocap_stream(w, "kinect_1", source_id="crash", nominal_srate=30.0)
mk = w.add_stream("Markers", "Markers", 1, 0.0, "string")
pos = np.zeros((1, 1, 25, 3))
i = 0
while True:
    pos[:] = i + 1  # never all zeros (that would read as "no body")
    w.append(sid, [float(i)], cmap.encode(pos, np.ones((1, 1, 25))))
    if i % 10 == 9:
        w.append(mk, [float(i)], [[f"m{i}"]])
        w.flush()
        print(i + 1, flush=True)
    i += 1
"""


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX SIGKILL")
def test_sigkill_mid_recording(tmp_path):
    path = tmp_path / "killed.xdf"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    flushed = 0
    try:
        for line in proc.stdout:
            flushed = int(line)
            if flushed >= 300:
                break
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
        proc.stderr.close()
    assert flushed >= 300, "the child writer did not start"
    rec = read_mocap_xdf(path)
    track = rec.tracks[0]
    assert len(track) >= flushed  # everything flushed before the kill is there
    # sample i holds the value i + 1 in every coordinate: no torn or shifted samples
    np.testing.assert_array_equal(track.positions[:, 0, 0, 0], track.times + 1)
    np.testing.assert_array_equal(track.times, np.arange(len(track)))
    assert len(rec.stream("Markers")) >= flushed // 10
    # no footer was written; if the kill landed between chunks plain pyxdf reads it too
    if not rec.problems:
        streams, _ = pyxdf.load_xdf(str(path))
        assert "footer" not in streams[0]
