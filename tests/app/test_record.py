"""``rehabvr record`` on loopback: two simulated sensor nodes recorded with no calibration, read back by pyxdf and by
the project's reader; Ctrl-C ends the recording with a complete file; bad arguments are one sentence."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from tracking.sources.lslcfg import private_loopback_config

ROOT = Path(__file__).resolve().parents[2]


def _env(tmp_path: Path) -> dict:
    # its own LSL port range on 127.0.0.1: parallel LSL tests never see these streams
    return dict(os.environ, PYTHONPATH=str(ROOT), LSLAPICFG=str(private_loopback_config(tmp_path)))


def _nodes(tmp_path: Path, tag: str, seconds: float) -> list[subprocess.Popen]:
    env = _env(tmp_path)
    return [subprocess.Popen([sys.executable, "-m", "app.cli", "sensor-node", "--source", "simulate", "--sensor", sensor,
                              "--name", f"rec-{tag}-{sensor}", "--source-id", f"rec-{tag}-{sensor}", "--duration", str(seconds),
                              "--quiet", "--exercise", "walking"],
                             cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            for sensor in ("kinect_1", "kinect_2")]


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.terminate()
    for p in procs:
        p.wait(timeout=20)


def _mocap(path: Path, tag: str):
    import pyxdf

    streams, _ = pyxdf.load_xdf(str(path))
    return {s["info"]["name"][0]: s for s in streams if s["info"]["name"][0].startswith(f"rec-{tag}")}


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Two simulated sensor nodes on a private loopback LSL network, for the module's recordings: (folder, tag)."""
    folder = tmp_path_factory.mktemp("record")
    tag = uuid.uuid4().hex[:8]
    nodes = _nodes(folder, tag, 120)
    yield folder, tag
    _stop(nodes)


def test_two_nodes_are_recorded_without_a_calibration_and_read_back(lab):
    from tracking.io.xdf import read_mocap_xdf

    folder, tag = lab
    out = folder / "walk.xdf"
    proc = subprocess.run([sys.executable, "-m", "app.cli", "record", str(out), "--duration", "3", "--streams", "2",
                           "--wait", "30"], cwd=ROOT, env=_env(folder), capture_output=True, text=True, timeout=90)
    assert proc.returncode == 0, proc.stderr[-2000:] + proc.stdout
    assert "recording 2 streams" in proc.stdout and "wrote" in proc.stdout
    streams = _mocap(out, tag)
    assert set(streams) == {f"rec-{tag}-kinect_1", f"rec-{tag}-kinect_2"}
    for s in streams.values():
        assert s["info"]["type"][0] == "MoCap"
        assert np.all(np.diff(s["time_stamps"]) > 0)
        assert s["time_series"].shape[1] == int(s["info"]["channel_count"][0])
    # the 3 s count once both streams deliver (30 Hz, the nodes' default rate): each holds them; the one that began
    # first also keeps what came before the other's first sample
    counts = sorted(len(s["time_stamps"]) for s in streams.values())
    assert 75 <= counts[0] <= 140, counts
    # the project's own reader takes it as a recording of two skeleton streams, with no calibration
    rec = read_mocap_xdf(out, None, strict=False)
    assert sorted(t.name for t in rec.tracks if t.name.startswith(f"rec-{tag}")) == sorted(streams)
    assert all(np.isfinite(t.positions).any() for t in rec.tracks if t.name.startswith(f"rec-{tag}"))


def test_ctrl_c_ends_the_recording_with_a_complete_file_and_a_stopped_node_is_named(lab):
    folder, tag = lab
    out = folder / "stopped.xdf"
    # a third node, stopped by the test once the recording has its samples (a fixed --duration raced the recorder's
    # start on a loaded machine: the node could be gone before it was found)
    short = subprocess.Popen([sys.executable, "-m", "app.cli", "sensor-node", "--source", "simulate", "--sensor", "kinect_3",
                              "--name", f"rec-{tag}-short", "--source-id", f"rec-{tag}-short", "--duration", "120", "--quiet"],
                             cwd=ROOT, env=_env(folder), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "record", str(out), "--streams", "3", "--wait", "30"],
                            cwd=ROOT, env=_env(folder), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()                 # "recording 3 streams …": the streams are found
        assert "recording 3 streams" in line, line + proc.stderr.read()
        seen, status = {}, ""
        deadline = time.monotonic() + 120.0
        # status lines every 5 s until both long streams deliver and the short one has delivered and stopped
        while (len(seen) < 3 or min(v for n, v in seen.items() if not n.endswith("short")) < 20 or seen[f"rec-{tag}-short"] < 1
               or not re.search(rf"rec-{tag}-short \d+ samples \(silent\)", status)):
            assert time.monotonic() < deadline, f"no status line with all three streams as expected: {status}"
            status = proc.stdout.readline()
            assert status, proc.stderr.read()
            seen = {m[1]: int(m[2]) for m in re.finditer(r"(rec-\w+-(?:kinect_\d|short)) (\d+) samples", status)}
            if short.poll() is None and seen.get(f"rec-{tag}-short", 0) >= 1:
                short.terminate()                     # the node stops while the recording goes on
                short.wait(timeout=20)
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=30)
    finally:
        for p in (proc, short):
            p.kill() if p.poll() is None else None
    assert proc.returncode == 0, err[-2000:]
    assert "Ctrl-C" in rest
    assert re.search(rf"rec-{tag}-short.*no data for [0-9.]+ s", rest), rest     # the stopped node, named
    streams = _mocap(out, tag)
    assert {n: len(s["time_stamps"]) >= seen[n] for n, s in streams.items()} == {n: True for n in seen}


@pytest.mark.parametrize("argv, message", [
    (["record", "{dir}/x.trc"], "must end in .xdf"),
    (["record", "{dir}/missing/x.xdf"], "does not exist"),
    (["record", "{dir}/x.xdf", "--duration", "-1"], "--duration must be a positive number"),
    (["record", "{dir}/x.xdf", "--streams", "0"], "--streams must be at least 1"),
    (["record", "{dir}/there.xdf"], "is never overwritten"),
])
def test_bad_arguments_are_one_sentence_and_nothing_is_written(tmp_path, capsys, argv, message):
    from app.cli import main

    (tmp_path / "there.xdf").write_bytes(b"XDF:")
    assert main([a.replace("{dir}", str(tmp_path)) for a in argv]) != 0
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert (tmp_path / "there.xdf").read_bytes() == b"XDF:"
    assert not (tmp_path / "x.xdf").exists()
