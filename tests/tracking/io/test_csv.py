"""LSL-KinectV2 client CSV import (both timestamp locales), angle CSV and exports by extension."""

from __future__ import annotations

import numpy as np
import pytest

from tests.tolerances import TOL
from tracking.errors import FormatError
from tracking.io.angles_csv import read_angles_csv, write_angles_csv
from tracking.io.exports import read_trajectories, write_trajectories
from tracking.io.kinect_csv import read_kinect_csv, write_kinect_csv
from tracking.skeleton import JOINT_NAMES

#: Two rows in the exact shape of the client's documented sample file (French-locale stamp).
CLIENT_HEADER = "Software : LSL_Kinect,Version : 1.0.4.1,Stream nominal rate : 15,Sequence Name : Circular Steering Task"


def _client_file(path, rows=3, stamp='"1,594038E+12"'):
    cols = "TimeSpan," + ",".join(f"{j}_{c}" for j in JOINT_NAMES for c in ("X", "Y", "Z", "Conf"))
    body = [stamp + "," + ",".join(f"{0.01 * (k + 1) + i:.6f},{0.2:.6f},{1.5:.6f},{1 if i % 3 else 0.5}" for i in range(25))
            for k in range(rows)]
    path.write_text("\n".join([CLIENT_HEADER, "", cols, *body]) + "\n", encoding="utf-8")
    return path


def test_reads_the_clients_documented_layout(tmp_path):
    track = read_kinect_csv(_client_file(tmp_path / "LSL_Kinect_Capture_MoCap_Data--2020-07-06--14-20-30.csv"))
    assert len(track) == 3 and track.layout == "A" and track.space == "kinect"
    assert track.nominal_rate == 15.0
    # stamps rounded to 7 digits do not advance: times come from the nominal rate
    assert track.info["times_from"] == "nominal rate"
    np.testing.assert_allclose(track.times, np.arange(3) / 15.0)
    np.testing.assert_allclose(track.sender_ms, 1.594038e12)
    np.testing.assert_allclose(track.positions[1, 0, 2], [2.02, 0.2, 1.5])
    assert track.states[0, 0, 0] == 0.5 and track.states[0, 0, 1] == 1.0
    assert (track.body_ids == 0).all()


@pytest.mark.parametrize("comma", [False, True])
def test_round_trip(tmp_path, track_factory, comma):
    src = track_factory(n=9, rate=15.0, sender=True)
    back = read_kinect_csv(write_kinect_csv(tmp_path / "k.csv", src, decimal_comma_stamps=comma))
    np.testing.assert_allclose(back.positions, src.positions, atol=TOL.float32)
    np.testing.assert_array_equal(back.states, src.states)
    np.testing.assert_allclose(back.times, src.times - src.times[0], atol=1e-3)
    assert back.info["times_from"] == ("nominal rate" if comma else "timestamps")


@pytest.mark.parametrize("mutation,match", [
    (lambda t: t.replace("SpineMid_Y", "SpineMid_Q"), "not Kinect v2 joints"),
    (lambda t: t.rsplit(",", 7)[0] + "\n", "fields"),
    (lambda t: t.replace("0.200000", "zero", 1), "not a number"),
    (lambda t: t.replace("\n\n", "\nx\n", 1), "line 2"),
    (lambda t: t.split("\n")[0], "too short"),
])
def test_bad_csv_raises_one_format_error(tmp_path, mutation, match):
    path = _client_file(tmp_path / "bad.csv")
    path.write_text(mutation(path.read_text()))
    with pytest.raises(FormatError, match=match) as err:
        read_kinect_csv(path)
    assert "bad.csv" in str(err.value)


def test_truncated_last_row_can_be_dropped(tmp_path):
    path = _client_file(tmp_path / "cut.csv", rows=4)
    path.write_text(path.read_text()[:-40])
    with pytest.raises(FormatError, match="truncated"):
        read_kinect_csv(path)
    assert len(read_kinect_csv(path, allow_truncated=True)) == 3


def test_angles_csv_round_trip(tmp_path, rng):
    t = np.arange(20) / 30
    angles = {"knee_left_flexion_deg": rng.normal(size=20), "back_flexion_deg": rng.normal(size=20)}
    angles["back_flexion_deg"][3] = np.nan
    times, back = read_angles_csv(write_angles_csv(tmp_path / "angles.csv", t, angles))
    np.testing.assert_allclose(times, t, atol=TOL.time_s)
    assert list(back) == list(angles)
    for k in angles:
        np.testing.assert_allclose(back[k], angles[k], atol=TOL.time_s, equal_nan=True)
    with pytest.raises(FormatError, match="values"):
        write_angles_csv(tmp_path / "x.csv", t, {"a": np.zeros(3)})


@pytest.mark.parametrize("ext", [".trc", ".c3d", ".csv"])
def test_exports_by_extension(tmp_path, rng, ext):
    t = np.arange(10) / 30.0
    pos = rng.normal(size=(10, 3, 3))
    pos[2, 1] = np.nan
    path = write_trajectories(tmp_path / f"traj{ext}", t, pos, ["a", "b", "c"])
    times, back, names = read_trajectories(path)
    assert names == ("a", "b", "c")
    np.testing.assert_allclose(back, pos, atol=1e-5, equal_nan=True)
    np.testing.assert_allclose(times, t, atol=1e-5)


def test_unknown_export_extension(tmp_path):
    with pytest.raises(FormatError, match="unknown trajectory format"):
        write_trajectories(tmp_path / "x.bvh", np.zeros(1), np.zeros((1, 1, 3)), ["a"])


def test_wall_clock_timespan_column(tmp_path):
    """Client versions that write ``DateTime.Now`` ("yyyy-MM-dd HH:mm:ss.fff") in the TimeSpan column."""
    path = _client_file(tmp_path / "wall.csv", rows=3, stamp="2020-07-06 14:20:30.433")
    text = path.read_text().splitlines()
    for k, stamp in enumerate(("2020-07-06 14:20:30.433", "2020-07-06 14:20:30.500", "2020-07-06 14:20:30.567")):
        text[3 + k] = stamp + text[3 + k][len("2020-07-06 14:20:30.433"):]
    path.write_text("\n".join(text) + "\n")
    track = read_kinect_csv(path)
    assert track.info["times_from"] == "timestamps"
    np.testing.assert_allclose(track.times, [0.0, 0.067, 0.134], atol=TOL.time_s)
