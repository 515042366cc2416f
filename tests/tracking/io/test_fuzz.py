"""Fuzzing: random and mutated bytes fed to the XDF, CSV and TRC readers raise only rehabvr's own errors."""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.tracking.io.conftest import make_track
from tracking.errors import RehabvrError
from tracking.io.kinect_csv import read_kinect_csv, write_kinect_csv
from tracking.io.trc import read_trc, write_trc
from tracking.io.xdf import XdfWriter, add_mocap_stream, read_mocap_xdf

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True, database=None)
_DIR = Path(tempfile.mkdtemp(prefix="rehabvr-fuzz-"))
atexit.register(shutil.rmtree, _DIR, ignore_errors=True)


def _valid_xdf() -> bytes:
    path = _DIR / "valid.xdf"
    if not path.exists():
        track = make_track(np.random.default_rng(3), n=6)
        with XdfWriter(path, flush_interval=0, boundary_interval=0) as w:
            sid, cmap = add_mocap_stream(w, "k", "src")
            m = w.add_stream("Markers", "Markers", 1, 0.0, "string")
            for i in range(0, 6, 2):
                w.append(sid, track.times[i:i + 2], cmap.encode(track.positions[i:i + 2], track.states[i:i + 2]))
                w.append(m, [track.times[i]], [[f"m{i}"]])
                w.clock_offset(sid, float(i), 0.01)
                w.flush()
    return path.read_bytes()


def _valid_csv() -> bytes:
    path = _DIR / "valid.csv"
    if not path.exists():
        write_kinect_csv(path, make_track(np.random.default_rng(4), n=4, sender=True), decimal_comma_stamps=True)
    return path.read_bytes()


def _valid_trc() -> bytes:
    path = _DIR / "valid.trc"
    if not path.exists():
        write_trc(path, np.arange(4) / 30, np.random.default_rng(5).normal(size=(4, 2, 3)), ["a", "b"], units="mm")
    return path.read_bytes()


def _only_our_errors(reader, data: bytes, name: str) -> None:
    path = _DIR / name
    path.write_bytes(data)
    try:
        reader(path)
    except RehabvrError:
        pass


def _mutate(data: bytes, edits: list[tuple[int, int]], cut: int | None) -> bytes:
    buf = bytearray(data)
    for pos, value in edits:
        buf[pos % len(buf)] = value
    return bytes(buf[:cut] if cut is not None else buf)


EDITS = st.lists(st.tuples(st.integers(0, 1 << 20), st.integers(0, 255)), min_size=1, max_size=8)
CUT = st.one_of(st.none(), st.integers(0, 1 << 16))


@FUZZ
@given(st.binary(max_size=600))
def test_xdf_random_bytes(data):
    _only_our_errors(read_mocap_xdf, data, "r.xdf")
    _only_our_errors(read_mocap_xdf, b"XDF:" + data, "m.xdf")


@FUZZ
@given(EDITS, CUT)
def test_xdf_mutated_valid_file(edits, cut):
    _only_our_errors(read_mocap_xdf, _mutate(_valid_xdf(), edits, cut), "x.xdf")


@FUZZ
@given(st.binary(max_size=400))
def test_csv_random_bytes(data):
    _only_our_errors(read_kinect_csv, data, "r.csv")
    header = b"Software : LSL_Kinect,Stream nominal rate : 15\n\n"
    _only_our_errors(read_kinect_csv, header + data, "h.csv")


@FUZZ
@given(EDITS, CUT)
def test_csv_mutated_valid_file(edits, cut):
    _only_our_errors(read_kinect_csv, _mutate(_valid_csv(), edits, cut), "x.csv")


@FUZZ
@given(EDITS, CUT)
def test_trc_mutated_valid_file(edits, cut):
    _only_our_errors(read_trc, _mutate(_valid_trc(), edits, cut), "x.trc")
