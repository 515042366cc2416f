"""Sensor node: stream headers (ours and the exact LSL-KinectV2 client), pacing, sources and CLI errors."""

import os
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest

from app.cli import main
from calibration.files import Calibration
from tests.tolerances import TOL
from tracking.errors import DeviceError
from tracking.io.layout import KINECT_CLIENT_STREAM_NAME, ChannelMap
from tracking.io.track import MocapTrack
from tracking.io.xdf import read_mocap_xdf, write_mocap_xdf
from tracking.sim.layout import default_layout
from tracking.skeleton import JOINT_NAMES, SkeletonFrame
from tracking.sources.ingest import desc_to_dict
from tracking.sources.node import (KinectV2ClientOutlet, NodeSample, SensorNode, pattern_source, probe_index, sdk_source,
                                   simulated_source, track_source)
from tracking.sources.outlet import MocapOutlet, default_source_id
from tracking.sources.sdk import frame_to_body


class Recorder:
    """A publisher that keeps what it is given."""

    def __init__(self):
        self.pushed = []

    def push(self, frames, timestamp):
        self.pushed.append((list(frames), timestamp, time.perf_counter()))


def test_mocap_outlet_header_follows_the_mocap_convention():
    name = f"hdr-{uuid.uuid4().hex[:8]}"
    out = MocapOutlet(name, layout="B", space="depth", hostname="nuc-3", nominal_rate=30.0, extra_desc={"sensor": "kinect_3"})
    desc = desc_to_dict(out.info)
    chans = desc["channels"]
    assert len(chans) == 612 == out.info.channel_count()
    assert chans[0] == {"label": "Body0_SpineBase_U", "marker": "SpineBase", "type": "PositionX", "unit": "pixels"}
    assert chans[3]["type"] == "Confidence" and chans[100]["label"] == "Body0_TrackingId"
    assert desc["layout"] == "B" and desc["space"] == "depth" and desc["hostname"] == "nuc-3" and desc["sensor"] == "kinect_3"
    assert ChannelMap.from_channels(chans, name, space=desc["space"]).layout == "B"
    assert out.source_id == default_source_id(name, "nuc-3") == MocapOutlet(name, hostname="nuc-3").source_id  # stable across restarts
    out.close()


def test_lsl_kinectv2_emulation_is_exact():
    node = KinectV2ClientOutlet(f"kinect-{uuid.uuid4().hex[:8]}")
    info = node.info
    assert (info.name(), info.type(), info.channel_count(), info.nominal_srate()) == (KINECT_CLIENT_STREAM_NAME, "MoCap", 101, 15.0)
    desc = desc_to_dict(info)
    chans = desc["channels"]
    assert chans[0] == {"label": "Timestamp", "type": "Time", "unit": "Unix time"}
    assert chans[1] == {"label": "SpineBase_X", "type": "PositionX", "unit": "meters"}
    assert chans[4] == {"label": "SpineBase_Conf", "type": "Confidence", "unit": "normalized"}
    assert [c["label"] for c in chans[1::4]] == [f"{j}_X" for j in JOINT_NAMES]
    assert desc["acquisition"] == {"manufacturer": "Microsoft", "model": "Kinect 2.0"}
    assert not np.any(node.encode([]))  # nobody selected: all zeros, timestamp included
    f = next(pattern_source("k")).frames[0]
    sample = node.encode([f])
    assert abs(sample[0] - time.time() * 1e3) < 2**24 / 128 * 1e3  # float32 Unix ms: steps of minutes
    pos, states, _ = node.channel_map.decode(sample[None])
    np.testing.assert_allclose(pos[0, 0, 1:], f.positions[1:], atol=TOL.float32)
    node.close()


def test_node_paces_stamps_and_decimates():
    pub = Recorder()
    report = SensorNode(pub, pattern_source("k", 60.0), "k", clock_offset=2.5, rate=30.0).run(duration=0.5)
    assert 14 <= report.samples <= 16  # 60 Hz source decimated to 30 Hz for 0.5 s
    idx = [probe_index(f[0]) for f, _, _ in pub.pushed]
    assert idx[:4] == [0, 2, 4, 6]
    stamps = np.array([t for _, t, _ in pub.pushed])
    np.testing.assert_allclose(np.diff(stamps), 1 / 30, atol=1e-6)  # capture schedule, not push jitter
    import pylsl

    assert abs(stamps[-1] - 2.5 - pylsl.local_clock()) < 0.1


def test_node_converts_to_depth_space_with_the_sensor_intrinsics():
    cam = default_layout().cameras[0]
    pub = Recorder()
    SensorNode(pub, pattern_source("k", 30.0, duration=0.1), "k", space="depth", camera=cam).run()
    f = pub.pushed[0][0][0]
    assert f.frame == "depth"
    np.testing.assert_allclose(f.positions[:, 2], 2.0, atol=TOL.exact)  # depth = z, metres
    assert (f.positions[:, 0] > 0).all() and (f.positions[:, 0] < cam.size[0]).all()


def test_stalled_source_is_reanchored_not_backdated():
    def stalling():
        for i, s in enumerate(pattern_source("k", 30.0, duration=0.3)):
            if i == 3:
                time.sleep(0.3)
            yield s

    import pylsl

    pub = Recorder()
    SensorNode(pub, stalling(), "k").run()
    stamps = np.array([t for _, t, _ in pub.pushed])
    assert np.all(np.diff(stamps) > 0)
    assert stamps[3] - stamps[2] > 0.25  # the stall shows as a gap, later samples are not stamped in the past
    assert abs(stamps[-1] - pylsl.local_clock()) < 0.1


def test_xdf_replay_keeps_spacing_bodies_and_loops(tmp_path):
    rng = np.random.default_rng(3)
    n = 12
    times = 100.0 + np.arange(n) / 30.0
    pos = rng.normal(size=(n, 6, 25, 3))
    ids = np.full((n, 6), -1)
    ids[:, 0], ids[::2, 2] = 5, 9
    track = MocapTrack("k2", "sid", "nuc", "k2", "B", "kinect", times, pos, np.ones((n, 6, 25)), ids, 30.0)
    path = write_mocap_xdf(tmp_path / "t.xdf", [track])
    replay = read_mocap_xdf(path).track("k2")
    samples = list(track_source(replay, "kinect_2"))
    assert len(samples) == n and samples[0].t == 0.0
    np.testing.assert_allclose([s.t for s in samples], times - times[0], atol=1e-5)
    assert [f.body_id for f in samples[0].frames] == [5, 9] and len(samples[1].frames) == 1
    np.testing.assert_allclose(samples[0].frames[1].positions, pos[0, 2], atol=TOL.float32)
    looped = track_source(replay, "kinect_2", loop=True)
    lap2 = [next(looped) for _ in range(n + 1)][-1]
    assert abs(lap2.t - n / 30.0) < 1e-5


def test_sdk_and_simulated_sources():
    class FakeSdk:
        serial = "kinect-serial-1"

        def __init__(self):
            self.opened = self.closed = False
            self.k = 0

        def open(self):
            self.opened = True

        def read(self, timeout):
            self.k += 1
            if self.k == 3:
                raise DeviceError("Kinect unplugged")
            if self.k == 5:
                return 0.0, [{"TrackingId": 1, "Joints": {"Tail": {}}}]  # malformed: skipped
            if self.k % 2:
                return None
            frame = next(pattern_source("x")).frames[0]
            return 50.0 + self.k / 30, [frame_to_body(frame, 123), {"IsTracked": False, "Joints": {}}]

        def close(self):
            self.closed = True

    sdk = FakeSdk()
    src = sdk_source(sdk, "kinect_1", retry_s=0.01)
    got = [next(src) for _ in range(3)]
    src.close()
    assert sdk.opened and sdk.closed and sdk.k == 6  # survived the unplug and skipped the malformed frame
    assert all(s.absolute and len(s.frames) == 1 and s.frames[0].sensor == "kinect_1" for s in got)
    assert got[0].t == pytest.approx(50.0 + 2 / 30) and got[1].t == pytest.approx(50.0 + 4 / 30)
    pub = Recorder()
    SensorNode(pub, iter(got), "kinect_1").run()
    assert [t for _, t, _ in pub.pushed] == [s.t for s in got]  # SDK capture times are published as they are

    cam = default_layout().cameras[1]
    sim = list(simulated_source(cam, "squat", duration=1.0, seed=0))
    assert len(sim) > 20 and all(f.sensor == cam.name and f.frame == "kinect" for s in sim for f in s.frames)
    assert np.all(np.diff([s.t for s in sim]) > 0)


@pytest.mark.parametrize("argv, message", [
    (["sensor-node", "--source", "xdf"], "needs --file"),
    (["sensor-node", "--source", "csv", "--file", "/nonexistent/take.csv"], "does not exist"),
    (["sensor-node", "--source", "sdk"], "--sdk MODULE:FACTORY"),
    (["sensor-node", "--source", "sdk", "--sdk", "no_such_module:make"], "cannot load SDK plug-in"),
])
def test_cli_errors_are_one_sentence(argv, message, capsys):
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert message in err and err.count("\n") == 0


def test_node_sample_defaults():
    s = NodeSample(0.5)
    assert s.frames == [] and not s.absolute and s.stamp_delta == 0.0
    assert isinstance(Calibration(), Calibration)
    assert SkeletonFrame(0.0, "k", 0, np.zeros((25, 3)), np.zeros(25)).frame == "kinect"


@pytest.mark.parametrize("kind", ["csv", "xdf"])
def test_cli_replays_recordings(kind, tmp_path, capsys):
    from tracking.io.kinect_csv import write_kinect_csv

    rng = np.random.default_rng(5)
    n = 9
    track = MocapTrack("k", "", "", None, "A", "kinect", np.arange(n) / 30.0, rng.normal(size=(n, 1, 25, 3)) + [0, 0, 2],
                       np.ones((n, 1, 25)), np.zeros((n, 1), dtype=int), 30.0)
    path = tmp_path / f"take.{kind}"
    if kind == "csv":
        write_kinect_csv(path, track)
        extra = []
    else:
        write_mocap_xdf(path, [track])
        extra = ["--emulate-lsl-kinectv2"]
    name = f"replay-{uuid.uuid4().hex[:8]}"
    assert main(["sensor-node", "--source", kind, "--file", str(path), "--name", name, "--source-id", name, "--quiet", *extra]) == 0
    out = capsys.readouterr().out
    sent = n  # the emulated client sends every frame it gets, as the real one does (its 15 Hz is only declared)
    assert f"sent {sent} samples ({sent} bodies)" in out


def test_private_loopback_config_moves_the_port_range_and_the_session(tmp_path):
    from app.lslconfig import LOOPBACK_CONFIG
    from tracking.sources.lslcfg import PRIVATE_PORT_RANGE, private_loopback_config

    text = private_loopback_config(tmp_path, slot=2).read_text()
    assert f"PortRange = {PRIVATE_PORT_RANGE}" in text and text.count("PortRange") == 1 and text.count("BasePort") == 1
    # the multicast query reaches every outlet on the machine whatever its port range: only the session keeps them apart
    sessions = [ln for ln in text.splitlines() if ln.startswith("SessionID")]
    assert len(sessions) == 1 and sessions[0].startswith("SessionID = rehabvr-private-2-")
    assert sessions[0] in private_loopback_config(tmp_path, slot=2).read_text().splitlines()   # one folder, one session
    (tmp_path / "other").mkdir()
    assert sessions[0] not in private_loopback_config(tmp_path / "other", slot=2).read_text().splitlines()
    keep = [ln for ln in LOOPBACK_CONFIG.read_text().splitlines() if not ln.startswith(("BasePort", "PortRange", "SessionID"))]
    assert all(ln in text.splitlines() for ln in keep)  # every loopback-only setting is still there


def test_a_private_config_does_not_see_the_default_sessions_streams(tmp_path):
    """The cross-talk that made ``rehabvr record`` in test_record take test_scale's streams.  A resolver with no outlet
    of its own sends its query to 127.0.0.1 on the one MulticastPort, where the outlet bound last answers, whatever
    its port range; the private config's own session is what keeps that outlet out.  Each side is a child process
    (liblsl reads its config once per process): an outlet of the private config, then one of the default loopback
    config, then the resolver, which must find the first and not the second."""
    from tracking.sources.lslcfg import private_loopback_config

    name = f"iso-{uuid.uuid4().hex[:8]}"
    private = dict(os.environ, LSLAPICFG=str(private_loopback_config(tmp_path)))
    publish = ("import pylsl, sys, time; o = pylsl.StreamOutlet(pylsl.StreamInfo(sys.argv[1], 'MoCap', 1, 30, 'float32', "
               "sys.argv[1])); print('up', flush=True); time.sleep(30)")
    resolve = "import pylsl, sys; print(sorted(s.name() for s in pylsl.resolve_streams(2.0) if s.name().startswith(sys.argv[1])))"
    outlets = []
    try:
        for suffix, env in (("-own", private), ("-other", os.environ)):
            outlets.append(subprocess.Popen([sys.executable, "-c", publish, name + suffix], env=env, stdout=subprocess.PIPE,
                                            stderr=subprocess.DEVNULL, text=True))
            assert outlets[-1].stdout.readline().strip() == "up"
        seen = subprocess.run([sys.executable, "-c", resolve, name], env=private, capture_output=True, text=True, timeout=60)
    finally:
        for p in outlets:
            p.kill()
            p.wait(timeout=20)
    assert seen.returncode == 0, seen.stderr[-2000:]
    assert seen.stdout.strip() == str([f"{name}-own"]), seen.stdout
