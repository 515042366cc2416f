"""LabRecorder files of simulated sensor PCs (``tracking.sim.lsl_clients``): LSL-KinectV2 relative stamps placed by the
header, a sensor PC rebooting mid-take split and re-placed, and what pyxdf makes of the same files."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import pyxdf

from tracking.io.xdf import read_mocap_xdf
from tracking.io.layout import KINECT_CLIENT_STREAM_NAME
from tracking.sim.lsl_clients import RECORDER_START, NodeClock, SenderTiming, draw_senders, write_lab_recording
from tracking.sim.session import simulate_session
from tracking.sources.node import KINECT_CLIENT_MARKER_STREAM
from tracking.sources.resync import MIN_REFINEMENT_S

DOWN, UP = RECORDER_START + 5.0, RECORDER_START + 9.0


@pytest.fixture(scope="module")
def take():
    return simulate_session("lifting", duration=14.0, seed=5)


def _truth(take, sensor):
    k = [t.sensor for t in take.tracks].index(sensor)
    return RECORDER_START + take.tracks[k].times


def _time_errors(take, track) -> np.ndarray:
    """Each recorded sample's distance to the nearest true frame time of its sensor, s."""
    truth = _truth(take, track.sensor)
    i = np.searchsorted(truth, track.times).clip(1, truth.size - 1)
    return np.minimum(np.abs(truth[i] - track.times), np.abs(truth[i - 1] - track.times))


def test_client_streams_are_placed_by_their_header(take, tmp_path):
    senders = draw_senders(4, np.random.default_rng(11))
    path = write_lab_recording(tmp_path / "clients.xdf", take.tracks, senders, "client", np.random.default_rng(1))
    rec = read_mocap_xdf(path, take.calibration)
    assert sorted(t.sensor for t in rec.tracks) == sorted(t.sensor for t in take.tracks)
    for t in rec.tracks:
        assert t.name == KINECT_CLIENT_STREAM_NAME and t.sender_ms is not None
        placement = t.info["placement"]
        assert placement.source == "header + clock offsets" and placement.refinement == 0.0, placement.describe()
        # placed to within the client's outlet-creation delay (2-10 ms) plus the offset noise
        assert np.median(_time_errors(take, t)) < 0.011, placement.describe()
    markers = rec.stream(KINECT_CLIENT_MARKER_STREAM)
    firsts = sorted(t.times[0] for t in rec.tracks)
    assert all(m[0] == "Start : Start broadcasting" for m in markers.values)
    assert abs(float(np.min(markers.times)) - firsts[0]) < 0.05   # the marker stream is placed by its header too


def test_pyxdf_maps_relative_stamps_with_the_drift_extrapolated_over_the_uptime(take, tmp_path):
    """20 ppm of drift and a PC up for a day: pyxdf's line, evaluated at the raw (relative) stamps instead of where
    the offsets were measured, misplaces the client by ~1.7 s; the header placement stays within milliseconds."""
    day = 86_400.0
    sender = SenderTiming(NodeClock(day - RECORDER_START * (1 + 20e-6), 20.0), RECORDER_START - 60.0)
    path = write_lab_recording(tmp_path / "drift.xdf", take.tracks[:1], [sender], "client", np.random.default_rng(2))
    logging.getLogger("pyxdf").setLevel(logging.CRITICAL)
    streams, _ = pyxdf.load_xdf(str(path), synchronize_clocks=True, dejitter_timestamps=False)
    theirs = next(s for s in streams if s["info"]["name"][0] == KINECT_CLIENT_STREAM_NAME)
    ours = read_mocap_xdf(path, take.calibration, timing="offsets").tracks[0]
    truth = _truth(take, ours.sensor)
    assert np.max(_time_errors(take, ours)) < 0.011
    # pyxdf: stamp + offset(stamp) — the relative stamps were never on the sender's clock at all
    assert np.abs(np.asarray(theirs["time_stamps"])[0] - truth[0]) > 1000.0


@pytest.mark.parametrize("stamping", ["lsl", "client"])
def test_a_rebooting_sensor_pc_is_split_and_each_piece_replaced(take, tmp_path, stamping):
    senders = draw_senders(4, np.random.default_rng(4))
    senders[1] = senders[1].with_reboot(DOWN, UP)
    path = write_lab_recording(tmp_path / f"reboot-{stamping}.xdf", take.tracks, senders, stamping, np.random.default_rng(3))
    pieces = read_mocap_xdf(path, take.calibration, timing="pieces").tracks
    k2 = [t for t in pieces if t.sensor == "kinect_2"]
    assert len(k2) == 2 and len(pieces) == 5
    expected = "lsl" if stamping == "lsl" else "unknown"   # a restarted client's new created_at is not in the file
    assert [t.info["timing"]["stamping"] for t in k2] == [stamping if stamping == "lsl" else "relative", expected]
    rec = read_mocap_xdf(path, take.calibration)
    assert len(rec.tracks) == 4
    track = rec.track("kinect_2")
    assert track.info["placement"].pieces == 2 and "2 pieces" in track.info["placement"].describe()
    assert np.all(np.diff(track.times) > 0)
    assert not np.any((track.times > DOWN) & (track.times < UP))   # nothing was recorded while the PC was down
    errors = _time_errors(take, track)
    if stamping == "lsl":
        assert np.max(errors) < 0.002
    else:   # the first piece by its header, the second by the correlation (which scatters by tens of ms)
        assert np.median(errors[track.times < DOWN]) < 0.011 and np.median(errors[track.times > UP]) < 0.1
    # the offline fusion's resampling keeps the downtime a gap: no spline joins the two pieces
    from tracking.fusion.offline import spline_resample

    grid = np.arange(track.times[0], track.times[-1], 1 / 30)
    pos, quality = spline_resample(track.times, track.positions[:, 0], track.states[:, 0], grid, 0.5, 0.1)
    down = (grid > DOWN + 0.6) & (grid < UP - 0.6)
    assert down.any() and not np.isfinite(pos[down]).any() and not quality[down].any()


def test_without_created_at_the_whole_take_is_searched_and_said(take, tmp_path):
    senders = draw_senders(4, np.random.default_rng(11))
    path = write_lab_recording(tmp_path / "noheader.xdf", take.tracks, senders, "client", np.random.default_rng(1),
                               header_created_at=False)
    rec = read_mocap_xdf(path, take.calibration)
    sources = sorted(t.info["placement"].source for t in rec.tracks)
    assert sources == ["correlation (whole take)"] * 4
    notes = " ".join(t.info["placement"].note for t in rec.tracks)
    assert "periodic motion may alias" in notes and "correlated against it" in notes
    # the same file read without any correlation: nothing can be placed, every stream is left out and said so
    bare = read_mocap_xdf(path, take.calibration, timing="offsets")
    assert bare.tracks == [] and len(bare.problems) == 4 and all("could not be placed" in p for p in bare.problems)


def test_a_header_off_by_a_fifth_of_a_second_is_caught_by_the_bounded_correlation(take, tmp_path):
    """A client whose outlet came 0.2 s after it read its clock origin: the header places it 0.2 s late; the correlation
    within ±0.25 s (against the three others' median) brings it back, the others stay on their header."""
    from dataclasses import replace

    senders = draw_senders(4, np.random.default_rng(11))
    senders[2] = replace(senders[2], creation_delay=0.2)
    path = write_lab_recording(tmp_path / "late.xdf", take.tracks, senders, "client", np.random.default_rng(1))
    rec = read_mocap_xdf(path, take.calibration)
    late = rec.track("kinect_3")
    placement = late.info["placement"]
    assert placement.source == "header + clock offsets + correlation" and abs(placement.refinement + 0.2) < 0.06, placement
    assert np.median(_time_errors(take, late)) < 0.06
    for t in rec.tracks:
        if t is not late:
            assert t.info["placement"].refinement == 0.0, t.info["placement"].describe()


def test_a_walk_whose_lags_disagree_keeps_every_header_placement(tmp_path):
    """On a walk each sensor's joint speed is its own mix of the near and the far leg, so the lags between correctly
    placed streams scatter by a fraction of a step: one stream's median lag here is ~150 ms (beyond MIN_REFINEMENT_S)
    from lags 230 ms apart.  It is not applied (the placement says why), and every stream stays where its header put it."""
    s = simulate_session("walking", duration=12.0, seed=6, bias_seed=9)
    senders = draw_senders(4, np.random.default_rng(12), handler_delay=(0.03, 0.06), handler_jitter=0.004)
    path = write_lab_recording(tmp_path / "walk.xdf", s.tracks, senders, "client", np.random.default_rng(13))
    rec = read_mocap_xdf(path, s.calibration)
    placements = [t.info["placement"] for t in rec.tracks]
    assert all(p.source == "header + clock offsets" and p.refinement == 0.0 for p in placements), placements
    kept = [p for p in placements if "disagree" in p.note]
    assert kept and all(abs(p.found) >= MIN_REFINEMENT_S for p in kept), placements
    for t in rec.tracks:
        assert np.median(_time_errors(s, t)) < 0.08   # (each PC's 30-60 ms handler delay is in its stamps)


def test_fusing_a_half_length_recording_says_what_was_recovered(take, tmp_path, capsys):
    from app.cli import main
    from calibration.files import save_calibration

    senders = draw_senders(4, np.random.default_rng(11))
    full = write_lab_recording(tmp_path / "full.xdf", take.tracks, senders, "lsl", np.random.default_rng(1))
    data = full.read_bytes()
    half = tmp_path / "half.xdf"
    half.write_bytes(data[: len(data) // 2])
    calib = save_calibration(take.calibration, tmp_path / "calibration.toml")
    out = tmp_path / "fused.trc"
    assert main(["fuse", str(half), "--calibration", str(calib), "--output", str(out), "--particles", "64"]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert f"ends at byte {len(data) // 2} without the footers" in err and "recovered" in err, err
    assert "s of data ending at" in err and out.exists()


def test_latency_calibration_of_client_stamped_streams(tmp_path, capsys):
    """``fuse --fit-view-bias --latency-reference`` on LSL-KinectV2 streams (relative stamps placed by ``created_at``)
    against a reference on the recorder clock: each sender's latency is what an LSL sender stamping at the same push
    measures (its sensor's own latency plus its PC's frame-handler delay) plus the outlet's creation delay — what the
    lab calibrates once and takes off the stamps of later takes.  (The estimate itself scatters by ~20 ms on a 12 s
    walk, the same for both; a stream the bounded correlation moved keeps that move in its latency.)"""
    from app.cli import main
    from calibration.files import save_calibration
    from tracking.analysis.reference import sensor_trajectories
    from tracking.fusion.viewbias import CENTRE_JOINTS, estimate_lag, load_view_bias
    from tracking.io.trc import write_trc
    from tracking.skeleton import JOINT_NAMES

    s = simulate_session("walking", duration=12.0, seed=6, bias_seed=9)
    senders = draw_senders(4, np.random.default_rng(12), handler_delay=(0.03, 0.06), handler_jitter=0.004)
    xdf = write_lab_recording(tmp_path / "clients.xdf", s.tracks, senders, "client", np.random.default_rng(13))
    calib = save_calibration(s.calibration, tmp_path / "calibration.toml")
    # the reference keeps the recorder clock as its time origin (a marker system synchronised to the recorder)
    truth = write_trc(tmp_path / "truth.trc", s.truth.times, s.truth.positions, JOINT_NAMES, time_origin=RECORDER_START)
    out = tmp_path / "vb.toml"
    assert main(["fuse", str(xdf), "--calibration", str(calib), "--particles", "64", "--rate", "15", "--seed", "1",
                 "--output", str(tmp_path / "a.trc"), "--fit-view-bias", str(out), "--latency-reference", str(truth)]) == 0
    assert "view bias of 4 sensors" in capsys.readouterr().out
    model = load_view_bias(out)
    push = write_lab_recording(tmp_path / "push.xdf", s.tracks, senders, "lsl-push", np.random.default_rng(13))
    at_push = {t.name: estimate_lag(t.times, t.positions, RECORDER_START + s.truth.times, s.truth.positions, joints=CENTRE_JOINTS)
               for t in sensor_trajectories(read_mocap_xdf(push, s.calibration), s.calibration)}
    placements = {t.sensor: t.info["placement"] for t in read_mocap_xdf(xdf, s.calibration).tracks}
    header_placed = 0
    for track, sender in zip(s.tracks, senders):
        got = model.latency_of(track.sensor)
        assert 0.05 < got < 0.3, (track.sensor, got)
        if placements[track.sensor].refinement == 0.0:
            header_placed += 1
            assert abs(got - at_push[track.sensor] - sender.creation_delay) < 0.004, (track.sensor, got, at_push[track.sensor])
        else:
            assert "correlation" in placements[track.sensor].source
    assert header_placed >= 3


def test_an_lsl_sender_stamping_at_push_is_on_its_clock_but_late(take, tmp_path):
    """``lsl-push``: stamps on the PC's LSL clock (placed by the clock offsets alone), each its handler delay late."""
    from dataclasses import replace

    senders = [replace(s, handler_delay=0.04) for s in draw_senders(4, np.random.default_rng(11))]
    path = write_lab_recording(tmp_path / "push.xdf", take.tracks, senders, "lsl-push", np.random.default_rng(1))
    rec = read_mocap_xdf(path, take.calibration)
    assert sorted(t.info["placement"].source for t in rec.tracks) == ["clock offsets"] * 4
    for t in rec.tracks:
        late = t.times - _truth(take, t.sensor)[: len(t.times)]
        assert abs(np.median(late) - 0.04) < 0.002
    with pytest.raises(ValueError, match="stamping must be one of"):
        write_lab_recording(tmp_path / "x.xdf", take.tracks, senders, "push", np.random.default_rng(1))
