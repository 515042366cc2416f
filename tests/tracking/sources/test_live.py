"""Live ingest on loopback: one scenario with every kind of sender and fault, run once for the module.

Streams (all names and source_ids carry a uuid, so parallel LSL tests never collide): a good layout-A
stream, a depth-space layout-B stream, four exact LSL-KinectV2 client emulations sharing one name (three
calibrated by source_id, one not), a stream with wrong labels, one with an incomplete layout, one with
NaN/Inf samples, one that freezes, one that restarts, one whose clock jumps backwards, one that floods,
one whose clock runs ahead, and one matching no calibrated sensor.  A SessionRecorder records it all.
"""

import time
import uuid
from dataclasses import dataclass, field, replace

import numpy as np
import pylsl
import pytest

from calibration.camera import CameraCalibration
from calibration.files import Calibration
from tests.tolerances import TOL
from tracking.io.layout import KINECT_CLIENT_STREAM_NAME
from tracking.io.xdf import read_mocap_xdf
from tracking.skeleton import SkeletonFrame
from tracking.sources.ingest import LiveIngest, survey_streams
from tracking.sources.node import KinectV2ClientOutlet
from tracking.sources.outlet import MocapOutlet, fill_desc
from tracking.sources.recorder import SessionRecorder
from tracking.sources.settings import NetworkSettings

U = uuid.uuid4().hex[:10]
TICKS = 45
#: Ticks during which the "pause" node sends nothing (a frozen node or a network drop that heals).
PAUSE = (15, 33)
RATE = 30.0
SETTINGS = NetworkSettings(stale_after=0.3, rescan_interval=0.05, clock_interval=0.3, resolve_timeout=1.0)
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


def raw_outlet(name, labels, source_id):
    info = pylsl.StreamInfo(name, "MoCap", len(labels), RATE, pylsl.cf_float32, source_id)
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


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    calib = Calibration((cam(f"good-{U}"), cam(f"depcam-{U}", f"{U}-dep"), cam(f"kv2-{U}-1", f"{U}-kv2-1"), cam(f"kv2-{U}-2", f"{U}-kv2-2"),
                         cam(f"kv2-{U}-3", f"{U}-kv2-3"), cam(f"nan-{U}"), cam(f"frz-{U}"), cam(f"rst-{U}"), cam(f"back-{U}"),
                         cam(f"flood-{U}"), cam(f"ahead-{U}"), cam(f"bad-{U}"), cam(f"pause-{U}")))
    path = tmp_path_factory.mktemp("live") / "session.xdf"
    recorder = SessionRecorder(path)
    outlets = {
        "good": MocapOutlet(f"good-{U}", f"{U}-good"),
        "dep": MocapOutlet(f"dep-{U}", f"{U}-dep", layout="B", space="depth"),
        "nan": MocapOutlet(f"nan-{U}", f"{U}-nan"),
        "frz": MocapOutlet(f"frz-{U}", f"{U}-frz"),
        "rst": MocapOutlet(f"rst-{U}", f"{U}-rst"),
        "back": MocapOutlet(f"back-{U}", f"{U}-back"),
        "flood": MocapOutlet(f"flood-{U}", f"{U}-flood"),
        "ahead": MocapOutlet(f"ahead-{U}", f"{U}-ahead"),
        "nomatch": MocapOutlet(f"nomatch-{U}", f"{U}-nomatch"),
        "pause": MocapOutlet(f"pause-{U}", f"{U}-pause"),
    }
    kv2 = [KinectV2ClientOutlet(f"{U}-kv2-{k}") for k in range(1, 5)]
    bad = raw_outlet(f"bad-{U}", [f"ch{i}" for i in range(100)], f"{U}-bad")
    partial = raw_outlet(f"lay-{U}", [f"{j}_{c}" for j in ("SpineBase", "SpineMid") for c in ("X", "Y", "Z", "Conf")], f"{U}-lay")
    ingest = LiveIngest(calib, SETTINGS, recorder=recorder, predicate=f"contains(source_id,'{U}')")
    n_streams = len(outlets) + len(kv2) + 2
    assert ingest.wait_for_streams(n_streams, timeout=8.0, matched_only=False) == n_streams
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
        while pylsl.local_clock() < target:
            sc.frames.extend(ingest.poll())
            sc.polled.extend(polled.poll())
            pylsl_sleep = max(0.0, min(0.005, target - pylsl.local_clock()))
            if pylsl_sleep:
                time.sleep(pylsl_sleep)
        now = pylsl.local_clock()
        sc.truth.setdefault("now", []).append(now)
        push("good", frame(i), now)
        push("dep", [frame(i, space="depth", body=4), frame(i + 500, space="depth", body=8)], now)
        push("nomatch", frame(i), now)
        bad.push_sample(np.zeros(100, np.float32), now)
        partial.push_sample(np.zeros(8, np.float32), now)
        sample = outlets["nan"].encode([frame(i)])
        if i % 5 == 2:
            sample[12:15] = [np.nan, np.inf, -np.inf]  # Head X, Y, Z on the wire
        outlets["nan"].push_sample(sample, now)
        pushed["nan"] += 1
        if i < TICKS * 0.4:
            push("frz", frame(i), now)
        if i == int(TICKS * 0.4):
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
    for _ in range(40):
        time.sleep(0.01)
        sc.frames.extend(ingest.poll())
        sc.polled.extend(polled.poll())
    polled.close()
    recorder2.close()
    sc.attached = read_mocap_xdf(path.with_name("attached.xdf"), calib)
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
    sc.recording = read_mocap_xdf(path, calib, strict=False)
    return sc


def frames_of(sc, sensor):
    return [f for f in sc.frames if f.sensor == sensor]


def test_good_stream_arrives_whole_and_on_time(scenario):
    got = frames_of(scenario, f"good-{U}")
    assert len(got) == TICKS
    np.testing.assert_allclose([f.time for f in got], scenario.truth["now"], atol=TOL.time_s)
    assert [round(f.positions[0, 0] * 1e3) for f in got] == list(range(TICKS))
    s = scenario.end_stats[f"good-{U}"]
    assert s.state == "ok" and s.reasons == (), s.reasons
    assert abs(s.rate_hz - RATE) < 10 and s.latency_ms < 100 and abs(s.clock_offset_ms) < 1.0
    assert scenario.stats[f"good-{U}"].state == "lost"  # once the test stopped sending
    gaps = np.diff(scenario.truth["now"]) * RATE  # the test's own pushing may slip under load: count those gaps
    assert s.dropped == sum(int(round(g)) - 1 for g in gaps if g > 1.5) and s.retimed_ms is None


def test_depth_layout_b_keeps_both_bodies_in_depth_space(scenario):
    got = frames_of(scenario, f"depcam-{U}")
    assert {f.body_id for f in got} == {4, 8} and all(f.frame == "depth" for f in got)
    assert len(got) == 2 * TICKS
    assert scenario.stats[f"depcam-{U}"].layout == "B"


def test_lsl_kinectv2_clients_sharing_a_name_are_told_apart_and_retimed(scenario):
    for k in (1, 2, 3):
        sensor = f"kv2-{U}-{k}"
        got = frames_of(scenario, sensor)
        s = scenario.stats[sensor]
        assert s.stream == KINECT_CLIENT_STREAM_NAME and s.nominal_rate == 15.0
        assert s.retimed_ms is not None and abs(s.retimed_ms) > 100.0  # relative-to-broadcast timestamps
        assert any("re-timed" in r for r in s.reasons)
        # re-stamped on arrival: capture times land on the LSL clock near the truth
        assert len(got) >= TICKS - 4
        truth = np.array(scenario.truth["now"])
        idx = [round(f.positions[0, 0] * 1e3) for f in got]
        err = np.abs(np.array([f.time for f in got]) - truth[idx])
        assert np.median(err) < 0.02
    fourth = [u for u in scenario.unknown if f"{U}-kv2-4" in u]
    assert fourth and "matches no calibrated sensor" in fourth[0]


def test_wrong_labels_and_unknown_layout_are_refused_naming_the_stream(scenario):
    refused = {k: s for k, s in scenario.stats.items() if s.state == "refused"}
    texts = " | ".join(r for s in refused.values() for r in s.reasons)
    assert f"bad-{U}" in texts and "not Kinect v2 joints" in texts
    assert f"lay-{U}" in texts and "lacks channels" in texts
    assert not frames_of(scenario, f"bad-{U}")


def test_nan_and_inf_samples_drop_only_those_joints(scenario):
    got = frames_of(scenario, f"nan-{U}")
    assert len(got) == TICKS
    broken = [f for f in got if not np.isfinite(f.positions[3]).all()]
    assert len(broken) == TICKS // 5 + (1 if TICKS % 5 > 2 else 0)
    assert all(f.states[3] == 0.0 and np.isnan(f.positions[3]).all() and f.valid.sum() == 24 for f in broken)
    s = scenario.stats[f"nan-{U}"]
    assert s.bad_samples == len(broken) and any("NaN/Inf" in r for r in s.reasons)


def test_frozen_node_is_reported_lost_and_others_continue(scenario):
    s = scenario.stats[f"frz-{U}"]
    assert s.state == "lost" and any("no data for" in r for r in s.reasons)
    assert len(frames_of(scenario, f"frz-{U}")) == int(np.ceil(TICKS * 0.4))


def test_restarted_node_is_recovered(scenario):
    got = frames_of(scenario, f"rst-{U}")
    idx = [round(f.positions[0, 0] * 1e3) for f in got]
    assert max(idx) >= TICKS - 3, "no samples after the restart"
    assert scenario.stats[f"rst-{U}"].restarts >= 1


def test_clock_jumping_backwards_is_retimed_and_monotonic(scenario):
    got = frames_of(scenario, f"back-{U}")
    times = np.array([f.time for f in got])
    assert np.all(np.diff(times) > 0)
    s = scenario.stats[f"back-{U}"]
    assert any("jumped backwards" in r for r in s.reasons) and s.retimed_ms is not None


def test_flood_is_reported_and_nothing_is_lost(scenario):
    got = frames_of(scenario, f"flood-{U}")
    assert len(got) == scenario.pushed["flood"]
    assert scenario.stats[f"flood-{U}"].samples == scenario.pushed["flood"]


def test_clock_ahead_is_corrected(scenario):
    got = frames_of(scenario, f"ahead-{U}")
    truth = np.array(scenario.truth["now"])
    idx = [round(f.positions[0, 0] * 1e3) for f in got]
    err = np.abs(np.array([f.time for f in got]) - truth[idx])
    assert len(got) >= TICKS - 4 and np.median(err) < 0.02
    assert scenario.stats[f"ahead-{U}"].retimed_ms is not None


def test_unmatched_stream_is_listed_never_fused(scenario):
    assert any(f"nomatch-{U}" in u for u in scenario.unknown)
    assert not [f for f in scenario.frames if "nomatch" in f.sensor]


def test_recording_keeps_everything_that_arrived(scenario):
    rec = scenario.recording
    names = [t.name for t in rec.tracks] + [s.name for s in rec.streams]
    for name in (f"good-{U}", f"dep-{U}", f"nomatch-{U}", f"bad-{U}", f"lay-{U}", KINECT_CLIENT_STREAM_NAME):
        assert name in names
    good = rec.track(f"good-{U}")
    assert len(good) == TICKS and good.sensor == f"good-{U}"
    # LabRecorder-style raw times + clock offsets give back the live capture times
    np.testing.assert_allclose(good.times, scenario.truth["now"], atol=1e-3)
    flood = next(t for t in rec.tracks if t.name == f"flood-{U}")
    assert len(flood) == scenario.pushed["flood"]
    kv2 = [t for t in rec.tracks if t.name == KINECT_CLIENT_STREAM_NAME]
    assert len(kv2) == 4 and len({t.source_id for t in kv2}) == 4 and all(t.sender_ms is not None for t in kv2)
    markers = [m[0] for m in rec.stream("rehabvr-markers").values]
    assert any("re-stamped on arrival" in m for m in markers)


def test_ingest_without_receiver_threads_and_attached_recorder(scenario):
    got = [f for f in scenario.polled if f.sensor == f"good-{U}"]
    assert len(got) == TICKS and not [f for f in scenario.polled if f.sensor != f"good-{U}"]
    track = scenario.attached.track(f"good-{U}")
    assert len(track) == TICKS and track.sensor == f"good-{U}"
    np.testing.assert_allclose(track.times, [f.time for f in got], atol=1e-3)


def test_survey_lists_matched_unknown_and_refused(scenario):
    states = {k: v.state for k, v in scenario.survey.items()}
    assert states[f"good-{U}"] in ("ok", "lost", "degraded")  # matched (whether or not it had sent yet)
    assert any(s == "refused" for s in states.values()) and any(s == "unknown" for s in states.values())


def test_paused_node_is_lost_then_recovers(scenario):
    mid, end = scenario.mid_stats[f"pause-{U}"], scenario.end_stats[f"pause-{U}"]
    assert mid.state == "lost" and any("no data for" in r for r in mid.reasons)
    assert end.state in ("ok", "degraded") and not any("no data" in r for r in end.reasons)
    assert len(frames_of(scenario, f"pause-{U}")) == scenario.pushed["pause"]
    # the healthy streams were not disturbed meanwhile
    assert scenario.mid_stats[f"good-{U}"].state == "ok"
