"""Eight sensor nodes in separate processes (`rehabvr sensor-node`) → one ingest: once a stream flows, every sample arrives.

A node starts pushing when it sees a consumer (``--wait-for-consumers``), but liblsl's ``open_stream`` returns before
the inlet's feed is running (sccn/liblsl#176), so the first samples of a stream can be lost while a loaded machine
finishes the connection: on these 2-core machines, beside another test's processes, 5–14 of them.  From its first
sample that arrives to the last one sent, nothing may be missing, out of order or doubled."""

import os
import re
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np

from calibration.camera import CameraCalibration
from calibration.files import Calibration
from tracking.sources.ingest import LiveIngest
from tracking.sources.settings import NetworkSettings

ROOT = Path(__file__).resolve().parents[3]
NODES = 8
DURATION = 3.0


def test_eight_node_processes_ingested_at_full_rate():
    tag = f"scale-{uuid.uuid4().hex[:8]}"
    k = np.array([[365.0, 0, 256], [0, 365.0, 212], [0, 0, 1]])
    calib = Calibration(tuple(CameraCalibration(f"{tag}-{i}", (512, 424), k, np.zeros(5), np.zeros(3), np.zeros(3), source_id=f"{tag}-{i}")
                              for i in range(NODES)))
    ingest = LiveIngest(calib, NetworkSettings(rescan_interval=0.1), predicate=f"starts-with(source_id,'{tag}')")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    procs = [subprocess.Popen([sys.executable, "-m", "app.cli", "sensor-node", "--source", "pattern", "--sensor", f"{tag}-{i}",
                               "--source-id", f"{tag}-{i}", "--duration", str(DURATION), "--wait-for-consumers", "20", "--quiet"],
                              cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True) for i in range(NODES)]
    try:
        assert ingest.wait_for_streams(NODES, timeout=30.0) == NODES
        frames = []
        deadline = time.monotonic() + 60
        while any(p.poll() is None for p in procs) and time.monotonic() < deadline:
            frames += ingest.poll()
            time.sleep(1 / 75)
        drain = time.monotonic() + 1.5  # frames a starved receiver made suspect are handed out within a second
        while time.monotonic() < drain:
            frames += ingest.poll()
            time.sleep(0.05)
        sent = {}
        for i, p in enumerate(procs):
            out, _ = p.communicate(timeout=10)
            sent[f"{tag}-{i}"] = int(re.search(r"sent (\d+) samples", out).group(1))
        stats = ingest.stats()
    finally:
        for p in procs:
            p.kill() if p.poll() is None else None
        ingest.close()
    for sensor, n in sent.items():
        got = [f for f in frames if f.sensor == sensor]
        from tracking.sources.node import probe_index
        index = [probe_index(f) for f in got]
        assert n >= DURATION * 30 * 0.8 and len(got) >= n / 2, (sensor, n, len(got), index[:8], stats[sensor])
        assert index == list(range(index[0], n)), (sensor, n, index[:8], stats[sensor])   # no gap once it flows
        times = np.array([f.time for f in got])
        assert np.all(np.diff(times) > 0)
