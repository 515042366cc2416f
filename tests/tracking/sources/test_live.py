"""Live ingest on loopback: one scenario with every kind of sender and fault, run once for the module.

Streams (all names and source_ids carry a uuid, so parallel LSL tests never collide): a good layout-A
stream, a depth-space layout-B stream, four exact LSL-KinectV2 client emulations sharing one name (three
calibrated by source_id, one not), a stream with wrong labels, one with an incomplete layout, one with
NaN/Inf samples, one that freezes for a while, one that restarts, one whose clock jumps backwards, one that floods,
one whose clock runs ahead, and one matching no calibrated sensor.  A SessionRecorder records it all.
"""

import os
import pickle
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

from tests.tolerances import TOL
from tests.tracking.sources._live_scenario import RATE, TICKS
from tracking.io.layout import KINECT_CLIENT_STREAM_NAME
from tracking.io.xdf import read_mocap_xdf
from tracking.sources.lslcfg import private_loopback_config

U = uuid.uuid4().hex[:10]
ROOT = Path(__file__).resolve().parents[3]
@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    out = tmp_path_factory.mktemp("live")
    # its own LSL port range (still 127.0.0.1 only): a busy machine can fill the shared one, and then streams go unfound
    env = dict(os.environ, PYTHONPATH=str(ROOT), LSLAPICFG=str(private_loopback_config(out)))
    proc = subprocess.run([sys.executable, "-m", "tests.tracking.sources._live_scenario", U, str(out)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    sc = pickle.loads((out / "scenario.pkl").read_bytes())
    sc.recording = read_mocap_xdf(out / "session.xdf", sc.calibration, strict=False)
    sc.attached = read_mocap_xdf(out / "attached.xdf", sc.calibration)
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
    # the rate measured from the stamps is the rate the test pushed at (30 Hz, or less on a loaded machine)
    now = np.asarray(scenario.truth["now"])
    assert s.rate_hz == pytest.approx((len(now) - 1) / (now[-1] - now[0]), rel=0.02)
    assert s.latency_ms < 100 and abs(s.clock_offset_ms) < 1.0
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
        # the arrival delay, not the >100 s of the raw stamps: tens of ms, plus up to one of the scenario's poll
        # intervals (a tick: 33 ms, longer when a loaded machine slows the scenario's loop)
        assert np.median(err) < 0.05 + np.median(np.diff(truth))
    fourth = [u for u in scenario.unknown if f"{U}-kv2-4" in u]
    assert fourth and "matches no calibrated sensor" in fourth[0]


def test_wrong_labels_and_unknown_layout_are_refused_naming_the_stream(scenario):
    refused = {k: s for k, s in scenario.stats.items() if s.state == "refused"}
    texts = " | ".join(r for s in refused.values() for r in s.reasons)
    assert f"bad-{U}" in texts and "not Kinect v2 joints" in texts
    assert f"lay-{U}" in texts and "lacks channels" in texts
    assert f"str-{U}" in texts and "not float32" in texts
    assert not frames_of(scenario, f"bad-{U}")


def test_nan_and_inf_samples_drop_only_those_joints(scenario):
    got = frames_of(scenario, f"nan-{U}")
    assert len(got) == TICKS
    broken = [f for f in got if not np.isfinite(f.positions[3]).all()]
    assert len(broken) == TICKS // 5 + (1 if TICKS % 5 > 2 else 0)
    assert all(f.states[3] == 0.0 and np.isnan(f.positions[3]).all() and f.valid.sum() == 24 for f in broken)
    s = scenario.stats[f"nan-{U}"]
    assert s.bad_samples == len(broken) and any("NaN/Inf" in r for r in s.reasons)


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
    assert len(got) >= TICKS - 4 and np.median(err) < 0.05  # arrival delay under load, against the 0.5 s it was ahead
    assert scenario.stats[f"ahead-{U}"].retimed_ms is not None


def test_unmatched_stream_is_listed_never_fused(scenario):
    assert any(f"nomatch-{U}" in u for u in scenario.unknown)
    assert not [f for f in scenario.frames if "nomatch" in f.sensor]


def test_recording_keeps_everything_that_arrived(scenario):
    rec = scenario.recording
    names = [t.name for t in rec.tracks] + [s.name for s in rec.streams]
    for name in (f"good-{U}", f"dep-{U}", f"nomatch-{U}", f"bad-{U}", f"lay-{U}", f"str-{U}", KINECT_CLIENT_STREAM_NAME):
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


def test_frozen_node_is_lost_then_recovers_while_others_continue(scenario):
    mid, end = scenario.mid_stats[f"pause-{U}"], scenario.end_stats[f"pause-{U}"]
    assert mid.state == "lost" and any("no data for" in r for r in mid.reasons), mid.reasons
    assert end.state in ("ok", "degraded") and not any("no data" in r for r in end.reasons)
    assert len(frames_of(scenario, f"pause-{U}")) == scenario.pushed["pause"]
    # the healthy streams were not disturbed meanwhile
    assert scenario.mid_stats[f"good-{U}"].state == "ok", scenario.mid_stats[f"good-{U}"]
