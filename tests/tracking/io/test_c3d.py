"""C3D written by ezc3d, read back by the streaming reader: round trip, units, truncated files, marker→joint mapping."""

from __future__ import annotations

import numpy as np
import pytest

from tests.tolerances import TOL
from tracking.errors import FormatError
from tracking.io.c3d import read_c3d, write_c3d
from tracking.skeleton import JOINT_INDEX, JOINT_NAMES


@pytest.mark.parametrize("units", ["mm", "m"])
def test_round_trip(tmp_path, rng, units):
    times = np.arange(12) / 100.0
    pos = rng.normal(0, 1, size=(12, 3, 3))
    pos[4, 1] = np.nan
    path = write_c3d(tmp_path / "a.c3d", times, pos, ["LKNE", "RKNE", "HEAD"], units=units)
    data = read_c3d(path)
    assert data.names == ("LKNE", "RKNE", "HEAD") and data.rate == pytest.approx(100.0)
    np.testing.assert_allclose(data.positions, pos, atol=TOL.float32 * 10, equal_nan=True)
    np.testing.assert_allclose(data.times, times, atol=TOL.time_s)


def test_truncated_file_is_a_format_error(tmp_path, rng):
    path = write_c3d(tmp_path / "a.c3d", np.arange(50) / 100.0, rng.normal(size=(50, 4, 3)), ["A", "B", "C", "D"])
    data = path.read_bytes()
    for cut in (0, 100, 511, 600, 1100, 1600, len(data) - 600):
        (tmp_path / "t.c3d").write_bytes(data[:cut])
        with pytest.raises(FormatError, match="t.c3d"):
            read_c3d(tmp_path / "t.c3d")


def test_mapping_builds_kinect_joints(tmp_path, rng):
    pos = rng.normal(size=(6, 3, 3))
    path = write_c3d(tmp_path / "v.c3d", np.arange(6) / 100.0, pos, ["Sub:LKNE", "Sub:LKNM", "Sub:HEAD"])
    mapping = tmp_path / "map.toml"
    mapping.write_text('[joints]\nKneeLeft = ["LKNE", "LKNM"]\nHead = "HEAD"\n')
    data = read_c3d(path, mapping)
    assert data.names == JOINT_NAMES and data.positions.shape == (6, 25, 3)
    np.testing.assert_allclose(data.positions[:, JOINT_INDEX["KneeLeft"]], pos[:, :2].mean(axis=1), atol=1e-5)
    np.testing.assert_allclose(data.positions[:, JOINT_INDEX["Head"]], pos[:, 2], atol=1e-5)
    assert np.isnan(data.positions[:, JOINT_INDEX["SpineBase"]]).all()
    mapping.write_text('[joints]\nKneeLeft = ["LKNX"]\n')
    with pytest.raises(FormatError, match="LKNX"):
        read_c3d(path, mapping)
    mapping.write_text('[joints]\nKnee = ["LKNE"]\n')
    with pytest.raises(FormatError, match="not a Kinect v2 joint"):
        read_c3d(path, mapping)


def test_not_a_c3d(tmp_path):
    (tmp_path / "x.c3d").write_bytes(b"hello" * 200)
    with pytest.raises(FormatError, match="not a C3D"):
        read_c3d(tmp_path / "x.c3d")


def test_corrupted_parameter_section_never_crashes(tmp_path, rng):
    """ezc3d segfaults on some corrupted parameter bytes (found by fuzzing); the reader, in this process, gives FormatError
    on them (the first case is one that killed an in-process ezc3d with SIGSEGV), also when isolated in a child."""
    path = write_c3d(tmp_path / "a.c3d", np.arange(10) / 100.0, rng.normal(size=(10, 3, 3)), ["a", "b", "c"])
    data = path.read_bytes()
    cases = [[(604, 245), (1574, 229)]] + [[(int(p), int(v))] for p, v in zip(rng.integers(512, 1536, 5), rng.integers(0, 256, 5))]
    for k, edits in enumerate(cases):
        buf = bytearray(data)
        for pos, value in edits:
            buf[pos] = value
        (tmp_path / "m.c3d").write_bytes(bytes(buf))
        if k == 0:  # this one kills an in-process ezc3d with SIGSEGV
            for isolate in (False, True):
                with pytest.raises(FormatError, match="m.c3d"):
                    read_c3d(tmp_path / "m.c3d", isolate=isolate)
            continue
        try:
            read_c3d(tmp_path / "m.c3d")
        except FormatError as exc:
            assert "m.c3d" in str(exc)
