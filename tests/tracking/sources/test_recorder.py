"""SessionRecorder: every stream in one XDF, readable by read_mocap_xdf; SIGKILL loses at most the last second."""

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tests.tolerances import TOL
from tracking.io.xdf import read_mocap_xdf
from tracking.skeleton import SkeletonFrame
from tracking.sources.recorder import FUSED_STREAM, HEADSET_STREAM, MARKER_STREAM, ROBOT_STATE_STREAM, ROBOT_STREAM, SessionRecorder

RATE = 100.0
T0 = 1000.0
ROOT = Path(__file__).resolve().parents[3]


def sample_frames(i: int) -> list[SkeletonFrame]:
    """Deterministic frames of instant i: sensor "a" sees two bodies, "b" one (depth space)."""
    t = T0 + i / RATE
    base = np.linspace(0.0, 1.0, 75).reshape(25, 3) + i * 1e-3
    states = np.ones(25)
    return [SkeletonFrame(t, "a", 7, base, states), SkeletonFrame(t, "a", 9, base + 0.5, states),
            SkeletonFrame(t, "b", 3, np.column_stack([base[:, :2] * 100, base[:, 2] + 1]), states, "depth")]


@dataclass
class Fused:
    time: float
    positions: np.ndarray
    sigma: np.ndarray
    coasting: np.ndarray
    quality: np.ndarray


def test_everything_recorded_reads_back(tmp_path):
    path = tmp_path / "session.xdf"
    with SessionRecorder(path, header={"session": "s1"}) as rec:
        rec.marker(T0, "calibration: sphere 1")
        for i in range(20):
            t = T0 + i / RATE
            for f in sample_frames(i):
                rec.record_sensor(f)
            rec.record_fused(Fused(t, sample_frames(i)[0].positions, np.full(25, 0.02), np.zeros(25), np.full(25, 0.8)))
            rec.record_headset(t, np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.1, 0.2, 1.6]))
            pose = np.eye(4)
            pose[:3, 3] = [0.5, 0.0, 0.8 + i * 1e-3]
            rec.record_robot(t, pose, {"mass": 5.0, "friction": 2.0 if i < 10 else 3.0})
        rec.marker(T0 + 0.2, "exercise stop")
    recording = read_mocap_xdf(path)
    a = recording.track("a")
    assert len(a) == 20 and a.layout == "B"
    assert list(a.body_ids[0][:3]) == [7, 9, -1]
    np.testing.assert_allclose(a.positions[5, 1], sample_frames(5)[1].positions, atol=TOL.float32)
    np.testing.assert_allclose(a.times, T0 + np.arange(20) / RATE, atol=TOL.time_s)
    b = recording.track("b")
    assert b.space == "depth" and len(b) == 20
    fused = recording.track(FUSED_STREAM)  # its own MoCap stream: layout A, world frame, Conf = fusion quality
    assert len(fused) == 20 and fused.info.get("stream_id") is not None
    np.testing.assert_allclose(fused.states[0, 0], 0.8, atol=TOL.float32)
    assert len(recording.stream(HEADSET_STREAM)) == 20
    robot = recording.stream(ROBOT_STREAM)
    np.testing.assert_allclose(np.asarray(robot.values)[3, :3], [0.5, 0.0, 0.803], atol=TOL.float32)
    assert len(recording.stream(ROBOT_STATE_STREAM)) == 2  # written only when the haptic settings change
    markers = recording.stream(MARKER_STREAM)
    assert [m[0] for m in markers.values] == ["calibration: sphere 1", "exercise stop"]


def test_fused_sample_non_finite_values_and_quality_range(tmp_path):
    import pyxdf

    pos = np.linspace(-1.0, 1.0, 75).reshape(25, 3)
    pos[2, 1], pos[4, 0], pos[5, 2] = np.nan, np.inf, -np.inf
    quality = np.linspace(-0.5, 1.5, 25)
    quality[[1, 7, 9]] = [np.nan, np.inf, -np.inf]
    path = tmp_path / "fused.xdf"
    with SessionRecorder(path) as rec:
        rec.record_fused(Fused(T0, pos, np.full(25, 0.02), np.zeros(25), quality))
        rec.record_fused(Fused(T0 + 0.01, pos, np.full(25, 0.02), np.ones(25), None))   # no quality: every joint 1
    streams, _ = pyxdf.load_xdf(str(path))
    got = np.asarray(next(s for s in streams if s["info"]["name"][0] == FUSED_STREAM)["time_series"], dtype=np.float64)
    want = np.column_stack([np.where(np.isfinite(pos), pos, 0.0), np.clip(np.nan_to_num(quality), 0.0, 1.0)]).reshape(-1)
    np.testing.assert_allclose(got[0], want, atol=TOL.float32)          # X, Y, Z, Conf per joint; NaN/inf → 0; Conf in [0, 1]
    assert got[0][4 * 7 + 3] == 1.0 and got[0][4 * 9 + 3] == 0.0 and got[0][4 * 1 + 3] == 0.0
    np.testing.assert_allclose(got[1][3::4], 1.0)


def test_fused_samples_are_stamped_with_the_instant_they_describe(tmp_path):
    """LSL stamps a sample with the instant it measures: the fused pose with its joints' described instants (their
    median), not the step's time; in order even when a step describes an earlier instant; the step's time when no
    joint has one yet."""
    from tracking.fusion.realtime import FusedSkeleton

    pos = np.zeros((25, 3))
    described = np.full(25, T0 - 0.09)
    described[:3] = [np.nan, T0 - 0.2, T0]             # unknown and outlying joints: the median holds
    steps = [FusedSkeleton(T0 - 0.5, pos, np.full(25, 0.02), np.zeros(25, bool), np.ones(25), np.full(25, np.nan)),
             FusedSkeleton(T0, pos, np.full(25, 0.02), np.zeros(25, bool), np.ones(25), described),
             FusedSkeleton(T0 + 0.01, pos, np.full(25, 0.02), np.zeros(25, bool), np.ones(25), described - 0.005),
             FusedSkeleton(T0 + 0.02, pos, np.full(25, 0.02), np.zeros(25, bool), np.ones(25), described + 0.02)]
    path = tmp_path / "stamps.xdf"
    with SessionRecorder(path) as rec:
        for fused in steps:
            rec.record_fused(fused)
    fused = read_mocap_xdf(path).track(FUSED_STREAM)
    np.testing.assert_allclose(fused.times, [T0 - 0.5, T0 - 0.09, T0 - 0.09, T0 - 0.07], atol=TOL.time_s)


def test_sigkill_keeps_all_but_the_last_second(tmp_path):
    path = tmp_path / "killed.xdf"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    child = subprocess.Popen([sys.executable, "-m", "tests.tracking.sources._record_child", str(path)], cwd=ROOT, env=env,
                             stdout=subprocess.PIPE, text=True)
    last = -1
    deadline = time.monotonic() + 30
    while last < int(2.2 * RATE) and time.monotonic() < deadline:
        line = child.stdout.readline()
        if not line:
            break
        last = int(line)
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    assert last >= int(2.2 * RATE), "the recording child did not run"
    recording = read_mocap_xdf(path, strict=False)
    a = recording.track("a")
    # everything up to one second before the kill is on disk, and what is there is intact
    assert len(a) >= last - RATE
    expected = T0 + np.arange(len(a)) / RATE
    np.testing.assert_allclose(a.times, expected, atol=TOL.time_s)
    np.testing.assert_allclose(a.positions[-1, 0], sample_frames(len(a) - 1)[0].positions, atol=TOL.float32)
    assert recording.stream(MARKER_STREAM).values[0][0] == "exercise start"


def test_a_failed_write_is_reported_and_the_rest_still_recorded(tmp_path):
    path = tmp_path / "partial.xdf"
    with SessionRecorder(path) as rec:
        good = rec.add_raw_stream("good", "MoCap", 4, 30.0, "g", {"channels": [{"label": f"c{i}"} for i in range(4)]})
        bad = rec.add_raw_stream("bad", "MoCap", 4, 30.0, "b")
        rec.append_raw(bad, np.array([1.0, 2.0]), np.zeros((2, 3), np.float32))  # wrong channel count
        rec.append_raw(good, np.array([1.0, 2.0]), np.ones((2, 4), np.float32))
        rec.clock_offset(good, 2.0, 0.5)
        rec.marker(2.0, "after the failure")
        rec.flush()
        assert rec.error is not None and "bad" in rec.error
    recording = read_mocap_xdf(path, strict=False)
    good_stream = recording.stream("good")
    np.testing.assert_allclose(good_stream.times, [1.5, 2.5], atol=TOL.time_s)  # clock offset applied by the reader
    assert recording.stream(MARKER_STREAM).values[0][0] == "after the failure"


def test_record_calls_never_wait_for_the_disk(tmp_path, monkeypatch):
    """While the writer thread is stuck on the disk, recording calls still return; close() then writes everything."""
    import threading

    from tracking.io.xdf_writer import XdfWriter

    disk_free = threading.Event()
    entered = threading.Event()
    plain_append = XdfWriter.append

    def slow_append(self, *args, **kwargs):
        entered.set()
        disk_free.wait(30.0)   # a disk that does not answer
        return plain_append(self, *args, **kwargs)

    monkeypatch.setattr(XdfWriter, "append", slow_append)
    rec = SessionRecorder(tmp_path / "slow.xdf")
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for i in range(200):
        rec.record_headset(10.0 + i / 75, q)   # each call only queues: none of them waits for slow_append
    assert entered.wait(10.0)                  # the writer thread is inside the stuck write
    for i in range(200, 300):
        rec.record_headset(10.0 + i / 75, q)
    disk_free.set()
    rec.close()
    assert rec.error is None
    headset = read_mocap_xdf(tmp_path / "slow.xdf").stream(HEADSET_STREAM)
    assert len(headset.times) == 300 and np.all(np.diff(headset.times) > 0)
