"""The live-ingest scenario of test_live.py, run in its own process (``python -m … U OUT_DIR``).

Streams (all names and source_ids carry a uuid, so parallel LSL tests never collide): a good layout-A
stream, a depth-space layout-B stream, four exact LSL-KinectV2 client emulations sharing one name (three
calibrated by source_id, one not), a stream with wrong labels, one with an incomplete layout, one with
NaN/Inf samples, one that freezes for a while, one that restarts, one whose clock jumps backwards, one that floods,
one whose clock runs ahead, and one matching no calibrated sensor.  A SessionRecorder records it all.
"""

import time
import uuid
from dataclasses import dataclass, field, replace

import pickle
import sys
from pathlib import Path

import numpy as np
import pylsl

from calibration.camera import CameraCalibration
from calibration.files import Calibration
from tracking.io.layout import mocap_channels
from tracking.skeleton import SkeletonFrame
from tracking.sources.ingest import LiveIngest, survey_streams
from tracking.sources.node import KinectV2ClientOutlet
from tracking.sources.outlet import MocapOutlet, fill_desc
from tracking.sources.recorder import SessionRecorder
from tracking.sources.settings import NetworkSettings

#: Tag in every stream name and source_id (set by the parent test through argv).
U = uuid.uuid4().hex[:10]
TICKS = 105
#: Tick at which the "rst" node restarts, and the longest it may keep streaming after the scenario to be found again, s.
RESTART_TICK = int(TICKS * 0.25)
RESTART_GRACE_S = 10.0
#: Ticks during which the "pause" node sends nothing (a frozen node or a network drop that heals): 1.5 s, twice
#: stale_after, so a healthy stream that the loaded test machine delays by less than 0.75 s is never taken for it.
PAUSE = (35, 80)
RATE = 30.0
SETTINGS = NetworkSettings(stale_after=0.75, rescan_interval=0.05, clock_interval=0.3, resolve_timeout=1.0)
K = np.array([[365.0, 0.0, 256.0], [0.0, 365.0, 212.0], [0.0, 0.0, 1.0]])


def cam(name, source_id=None):
    return CameraCalibration(name, (512, 424), K, np.zeros(5), np.zeros(3), np.zeros(3), source_id=source_id)


def frame(i, sensor="x", space="kinect", body=1):
    pos = np.zeros((25, 3))
    pos[:, 1] = np.linspace(-0.9, 0.7, 25)
    pos[:, 2] = 2.0
    pos[:, 0] = i * 1e-3
    if space == "depth":
        pos = np.column_stack([200 + pos[:, 0] * 100, 100 + pos[:, 1] * 100, pos[:, 2]])
    return SkeletonFrame(0.0, sensor, body, pos, np.ones(25), space)


def _arrived_after_restart(frames) -> bool:
    """True once a frame the "rst" node sent after its restart has been ingested (frame index in positions[0, 0])."""
    return any(f.sensor == f"rst-{U}" and round(f.positions[0, 0] * 1e3) > RESTART_TICK for f in frames)


def raw_outlet(name, labels, source_id, fmt=pylsl.cf_float32):
    info = pylsl.StreamInfo(name, "MoCap", len(labels), RATE, fmt, source_id)
    fill_desc(info.desc(), {"channels": [{"label": lb, "type": "", "unit": ""} for lb in labels]})
    return pylsl.StreamOutlet(info)


@dataclass
class Scenario:
    frames: list = field(default_factory=list)
    truth: dict = field(default_factory=dict)  # stream key → list of true capture times pushed
    stats: dict = field(default_factory=dict)
    unknown: list = field(default_factory=list)
    recording: object = None
    pushed: dict = field(default_factory=dict)
    polled: list = field(default_factory=list)
    attached: object = None
    survey: dict = field(default_factory=dict)
    mid_stats: dict = field(default_factory=dict)
    end_stats: dict = field(default_factory=dict)
    calibration: object = None


def run(out_dir: Path) -> Scenario:
    """Run the scenario; the recordings land in ``out_dir`` (session.xdf, attached.xdf)."""
    calib = Calibration((cam(f"good-{U}"), cam(f"depcam-{U}", f"{U}-dep"), cam(f"kv2-{U}-1", f"{U}-kv2-1"), cam(f"kv2-{U}-2", f"{U}-kv2-2"),
                         cam(f"kv2-{U}-3", f"{U}-kv2-3"), cam(f"nan-{U}"), cam(f"rst-{U}"), cam(f"back-{U}"),
                         cam(f"flood-{U}"), cam(f"ahead-{U}"), cam(f"bad-{U}"), cam(f"pause-{U}")))
    path = out_dir / "session.xdf"
    recorder = SessionRecorder(path)
    outlets = {
        "good": MocapOutlet(f"good-{U}", f"{U}-good"),
        "dep": MocapOutlet(f"dep-{U}", f"{U}-dep", layout="B", space="depth"),
        "nan": MocapOutlet(f"nan-{U}", f"{U}-nan"),
        "rst": MocapOutlet(f"rst-{U}", f"{U}-rst"),
        "back": MocapOutlet(f"back-{U}", f"{U}-back"),
        "flood": MocapOutlet(f"flood-{U}", f"{U}-flood"),
        "ahead": MocapOutlet(f"ahead-{U}", f"{U}-ahead"),
        "nomatch": MocapOutlet(f"nomatch-{U}", f"{U}-nomatch"),
        "pause": MocapOutlet(f"pause-{U}", f"{U}-pause"),
    }
    kv2 = [KinectV2ClientOutlet(f"{U}-kv2-{k}", markers=False) for k in range(1, 5)]
    bad = raw_outlet(f"bad-{U}", [f"ch{i}" for i in range(100)], f"{U}-bad")
    partial = raw_outlet(f"lay-{U}", [f"{j}_{c}" for j in ("SpineBase", "SpineMid") for c in ("X", "Y", "Z", "Conf")], f"{U}-lay")
    text = raw_outlet(f"str-{U}", [c["label"] for c in mocap_channels("A")], f"{U}-str", pylsl.cf_string)
    ingest = LiveIngest(calib, SETTINGS, recorder=recorder, predicate=f"contains(source_id,'{U}')")
    n_streams = len(outlets) + len(kv2) + 3
    found = ingest.wait_for_streams(n_streams, timeout=8.0, matched_only=False)
    # liblsl finds outlets on loopback only within the config's port range, shared by every LSL process here
    assert found == n_streams, f"only {found} of {n_streams} test streams resolved: LSL port range exhausted by other processes?"
    # every matched stream's inlet connected before the first tick (on a loaded machine the receiver threads open
    # their inlets over a second or more, and the "pause" node must have been heard before it goes silent)
    deadline = time.monotonic() + 20.0
    for o in [*outlets.values(), *kv2]:
        while not o.have_consumers() and time.monotonic() < deadline:
            time.sleep(0.01)
    # a second ingest pulling inside poll() only (no receiver threads), recording through attach_recorder
    sc = Scenario()
    polled = LiveIngest(calib, replace(SETTINGS, receiver_thread=False), predicate=f"source_id='{U}-good'")
    assert polled.wait_for_streams(1, timeout=5.0) == 1
    sc.survey = survey_streams(calib, SETTINGS, wait=1.0, predicate=f"contains(source_id,'{U}')")
    recorder2 = SessionRecorder(path.with_name("attached.xdf"))
    polled.attach_recorder(recorder2)
    pushed = {k: 0 for k in list(outlets) + ["kv2"]}

    def push(key, frames, t):
        outlets[key].push(frames, t)
        pushed[key] += 1

    start = pylsl.local_clock()
    for i in range(TICKS):
        target = start + i / RATE
        # polled at least once every tick, as the app's loop does: on a loaded machine the ticks fall behind
        # their schedule, and a loop that polled only while ahead of it would never poll at all
        while True:
            sc.frames.extend(ingest.poll())
            sc.polled.extend(polled.poll())
            pylsl_sleep = min(0.005, target - pylsl.local_clock())
            if pylsl_sleep <= 0:
                break
            time.sleep(pylsl_sleep)
        now = pylsl.local_clock()
        sc.truth.setdefault("now", []).append(now)
        push("good", frame(i), now)
        push("dep", [frame(i, space="depth", body=4), frame(i + 500, space="depth", body=8)], now)
        push("nomatch", frame(i), now)
        bad.push_sample(np.zeros(100, np.float32), now)
        partial.push_sample(np.zeros(8, np.float32), now)
        text.push_sample(["0"] * 100, now)
        sample = outlets["nan"].encode([frame(i)])
        if i % 5 == 2:
            sample[12:15] = [np.nan, np.inf, -np.inf]  # Head X, Y, Z on the wire
        outlets["nan"].push_sample(sample, now)
        pushed["nan"] += 1
        if i == RESTART_TICK:
            outlets["rst"].close()
            outlets["rst"] = MocapOutlet(f"rst-{U}", f"{U}-rst")
        push("rst", frame(i), now)
        push("back", frame(i), now - (2.0 if i >= TICKS // 2 else 0.0))
        push("ahead", frame(i), now + 0.5)
        for _ in range(10 if TICKS * 0.3 <= i < TICKS * 0.6 else 1):
            push("flood", frame(i), now)
        for node in kv2:
            node.push([frame(i)], now)
        pushed["kv2"] += 1
        if not PAUSE[0] <= i < PAUSE[1]:
            push("pause", frame(i), now)
        if i == PAUSE[1] - 1:
            sc.mid_stats = ingest.stats()
    time.sleep(0.1)
    sc.frames.extend(ingest.poll())
    sc.end_stats = ingest.stats()
    # The restarted node is found again by the resolver before its samples flow; on a loaded machine that can
    # take longer than the scenario's 1.5 s, so that node alone keeps streaming until a frame sent after the
    # restart has arrived (bounded by RESTART_GRACE_S).
    k, deadline = TICKS, time.monotonic() + RESTART_GRACE_S
    while not _arrived_after_restart(sc.frames) and time.monotonic() < deadline:
        push("rst", frame(k), pylsl.local_clock())
        k += 1
        time.sleep(1.0 / RATE)
        sc.frames.extend(ingest.poll())
    for _ in range(80):
        time.sleep(0.01)
        sc.frames.extend(ingest.poll())
        sc.polled.extend(polled.poll())
    polled.close()
    recorder2.close()
    time.sleep(SETTINGS.stale_after + 0.05)
    sc.frames.extend(ingest.poll())
    sc.stats = ingest.stats()
    sc.unknown = ingest.unknown_streams
    sc.pushed = pushed
    ingest.close()
    for node in kv2:
        node.close()
    for o in outlets.values():
        o.close()
    recorder.close()
    sc.calibration = calib
    return sc


if __name__ == "__main__":
    # run through the importable module so the pickled Scenario names its real module
    import tests.tracking.sources._live_scenario as scenario_module

    scenario_module.U = sys.argv[1]
    out = Path(sys.argv[2])
    (out / "scenario.pkl").write_bytes(pickle.dumps(scenario_module.run(out)))


