"""A LabRecorder-made file of four LSL-KinectV2 clients (relative timestamps, clock offsets) re-fuses."""

import numpy as np
import pytest

from calibration.camera import CameraCalibration
from calibration.files import Calibration
from tracking.io.layout import KINECT_CLIENT_NOMINAL_RATE_HZ, KINECT_CLIENT_STREAM_NAME, ChannelMap
from tracking.io.xdf import XdfWriter, read_mocap_xdf
from tracking.sim.session import simulate_session
from tracking.sources.node import KINECT_CLIENT_ACQUISITION, kinect_client_channels
from tracking.sources.resync import apply_offsets, estimate_offsets

#: Seconds each client had been broadcasting before the take started, and LabRecorder's measured clock offsets.
BROADCAST_AGE = (3.1, 7.4, 12.0, 20.5)
CLOCK_OFFSET = (0.0, 0.25, -0.1, 0.0)


@pytest.fixture(scope="module")
def lab_file(tmp_path_factory):
    session = simulate_session("squat", duration=10.0, seed=4)
    cams = tuple(CameraCalibration(c.name, c.size, c.matrix, c.distortions, c.rotation, c.translation,
                                   source_id=f"KINECT-{i:04d}") for i, c in enumerate(session.calibration.cameras))
    calib = Calibration(cams)
    path = tmp_path_factory.mktemp("lr") / "labrecorder.xdf"
    channels = kinect_client_channels()
    cmap = ChannelMap.from_channels(channels, KINECT_CLIENT_STREAM_NAME)
    with XdfWriter(path, flush_interval=0) as w:
        for k, track in enumerate(session.tracks):
            sid = w.add_stream(KINECT_CLIENT_STREAM_NAME, "MoCap", 101, KINECT_CLIENT_NOMINAL_RATE_HZ, "float32", f"KINECT-{k:04d}",
                               channels, {"acquisition": KINECT_CLIENT_ACQUISITION}, hostname=f"nuc-{k + 1}")
            # the client stamps local_clock() − broadcast start, on a machine whose clock LabRecorder sees offset
            stamps = track.times - session.start_time + BROADCAST_AGE[k] - CLOCK_OFFSET[k]
            pos = np.where(np.isfinite(track.positions), track.positions, 0.0)
            samples = cmap.encode(pos, track.states, timestamps_ms=np.full(len(track), 1.7e12))
            w.append(sid, stamps, samples)
            for t in (stamps[0], stamps[-1]):
                w.clock_offset(sid, t + CLOCK_OFFSET[k], CLOCK_OFFSET[k])
    return session, calib, path


def test_tracks_are_matched_and_clock_offsets_applied(lab_file):
    session, calib, path = lab_file
    rec = read_mocap_xdf(path, calib)
    assert sorted(t.sensor for t in rec.tracks) == sorted(c.name for c in calib.cameras)
    for t in rec.tracks:
        k = int(t.source_id[-1])
        assert t.name == KINECT_CLIENT_STREAM_NAME and t.sender_ms is not None
        start = session.tracks[k].times[0] - session.start_time
        assert abs(t.times[0] - (start + BROADCAST_AGE[k])) < 1e-3  # LabRecorder's offsets applied by the reader


def test_resync_recovers_the_broadcast_starts_and_fusion_runs(lab_file):
    session, calib, path = lab_file
    rec = read_mocap_xdf(path, calib)
    offsets = estimate_offsets(rec)
    # relative to each other the tracks must move by the differences of their broadcast ages
    by_k = {int(t.source_id[-1]): offsets[t.key] for t in rec.tracks}
    for k in range(1, 4):
        assert abs((by_k[k] - by_k[0]) - (BROADCAST_AGE[0] - BROADCAST_AGE[k])) < 0.04, by_k
    fixed, applied = apply_offsets(rec, offsets)
    assert len(applied) >= 3
    from tracking.fusion.offline import fuse_recording

    fused = fuse_recording(fixed, calib, rate=15.0, particles=64, rng=np.random.default_rng(0))
    ref = next(t for t in fixed.tracks if t.key not in applied)
    k_ref = int(ref.source_id[-1])
    truth_t = session.truth.times
    # fused times are on the reference client's clock: truth time = fused time − its broadcast age
    idx = np.searchsorted(truth_t, fused.times - BROADCAST_AGE[k_ref]).clip(0, len(truth_t) - 1)
    err = np.linalg.norm(fused.positions - session.truth.positions[idx], axis=-1)
    assert np.nanmedian(err) < 0.10
