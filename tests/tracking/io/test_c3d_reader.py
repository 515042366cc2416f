"""The streaming C3D reader (py-c3d, frame by frame) against ezc3d's own reading of the same files.

ezc3d parses the whole file at once and is the reference here; the files come from three writers: ours
(``write_c3d``, ezc3d underneath), a Vicon-Nexus-like capture with force-plate analog channels (ezc3d), and py-c3d's
own writer for the int16 (scaled) point format, which ezc3d never writes.  Every case compares labels, rate and
every cell, with the markers not seen (residual −1) exactly where ezc3d has them.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from tests.tolerances import TOL
from tracking.errors import FormatError
from tracking.io.c3d import read_c3d, write_c3d
from tracking.io.trc import UNIT_SCALE_M

ezc3d = pytest.importorskip("ezc3d")
c3d = pytest.importorskip("c3d")


def ezc3d_points(path) -> tuple[tuple[str, ...], float, np.ndarray]:
    """(labels, rate, (T, M, 3) metres with NaN where the residual is negative) as ezc3d reads the file."""
    e = ezc3d.c3d(str(path))
    point = e["parameters"]["POINT"]
    units = str(point["UNITS"]["value"][0]).strip().lower()
    pts = np.asarray(e["data"]["points"], dtype=np.float64)
    out = np.transpose(pts[:3], (2, 1, 0)) * UNIT_SCALE_M[units]
    residuals = np.asarray(e["data"]["meta_points"]["residuals"])[0]
    out[residuals.T < 0] = np.nan
    return tuple(str(s).strip() for s in point["LABELS"]["value"]), float(point["RATE"]["value"][0]), out


def assert_same_as_ezc3d(path, rtol: float = 0.0, atol: float = TOL.float32):
    labels, rate, expected = ezc3d_points(path)
    ours = read_c3d(path, isolate=False)
    assert ours.names == labels and ours.rate == pytest.approx(rate)
    assert ours.positions.shape == expected.shape
    np.testing.assert_array_equal(np.isnan(ours.positions), np.isnan(expected))
    np.testing.assert_allclose(ours.positions, expected, rtol=rtol, atol=atol, equal_nan=True)
    return ours


def nexus_like_with_analogs(path, rng: np.random.Generator, frames: int = 300, markers: int = 12, channels: int = 6,
                            per_frame: int = 10):
    """A Nexus-style C3D (100 Hz, mm, subject prefixes, residuals, gaps) with force-plate analog channels at 1 kHz."""
    e = ezc3d.c3d()
    e["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    e["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    e["parameters"]["POINT"]["LABELS"]["value"] = [f"Subject01:M{k:02d}" for k in range(markers)]
    e["parameters"]["ANALOG"]["RATE"]["value"] = [100.0 * per_frame]
    e["parameters"]["ANALOG"]["LABELS"]["value"] = [f"Force.F{k}" for k in range(channels)]
    e.add_parameter("MANUFACTURER", "SOFTWARE", ["Vicon Nexus"])
    xyz = rng.uniform(-3000.0, 3000.0, (frames, markers, 3))
    seen = rng.random((frames, markers)) > 0.15
    data = np.ones((4, markers, frames))
    data[:3] = np.transpose(np.where(seen[..., None], xyz, 0.0), (2, 1, 0))
    e["data"]["points"] = data
    e["data"]["meta_points"] = {"residuals": np.where(seen.T, rng.uniform(0.3, 1.5, seen.T.shape), -1.0)[None],
                                "camera_masks": np.zeros((7, markers, frames), dtype=bool)}
    e["data"]["analogs"] = rng.normal(0.0, 100.0, (1, channels, frames * per_frame))
    e.write(str(path))
    return path, xyz / 1000.0, seen


def int16_file(path, rng: np.random.Generator, frames: int = 80, markers: int = 7, scale: float = 0.1):
    """Points as scaled 16-bit integers (POINT:SCALE > 0), Intel, written by py-c3d (ezc3d writes floats only)."""
    writer = c3d.Writer(point_rate=50.0, point_scale=scale)
    writer.set_point_labels([f"P{k}" for k in range(markers)])
    xyz = np.round(rng.uniform(-3000.0, 3000.0, (frames, markers, 3)) / scale) * scale    # on the int16 grid
    seen = rng.random((frames, markers)) > 0.2
    rows = []
    for t in range(frames):
        p = np.zeros((markers, 5), np.float32)
        p[:, :3] = xyz[t]
        p[:, 3] = np.where(seen[t], 0.0, -1.0)
        rows.append((p, np.zeros((0, 0), np.float32)))
    writer.add_frames(rows)
    with open(path, "wb") as f, pytest.warns(UserWarning, match="analog"):
        writer.write(f)
    return path, xyz / 1000.0, seen


@pytest.mark.parametrize("units", ["mm", "m"])
def test_our_export_reads_as_ezc3d_reads_it(tmp_path, rng, units):
    pos = rng.normal(0.0, 1.0, (90, 25, 3))
    pos[:10, 3] = np.nan
    pos[rng.random((90, 25)) < 0.1] = np.nan
    path = write_c3d(tmp_path / "ours.c3d", np.arange(90) / 30.0, pos, [f"J{k}" for k in range(25)], units=units,
                     time_origin=12000.0)
    ours = assert_same_as_ezc3d(path)
    assert ours.time_origin == pytest.approx(12000.0, abs=TOL.time_s)


def test_vicon_like_capture_with_analog_channels(tmp_path, rng):
    path, xyz, seen = nexus_like_with_analogs(tmp_path / "nexus.c3d", rng)
    ours = assert_same_as_ezc3d(path)
    assert ours.names[0] == "Subject01:M00" and ours.time_origin is None
    np.testing.assert_array_equal(np.isfinite(ours.positions).all(axis=-1), seen)
    # float32 in the file: a few thousand mm to 2⁻²⁴ of itself
    np.testing.assert_allclose(ours.positions[seen], xyz[seen], rtol=TOL.float32, atol=TOL.float32)


def test_int16_scaled_points(tmp_path, rng):
    path, xyz, seen = int16_file(tmp_path / "int16.c3d", rng)
    with open(path, "rb") as f, warnings.catch_warnings():
        warnings.simplefilter("ignore")                # py-c3d notes that the file has no analog data
        assert c3d.Reader(f).point_scale > 0           # the file really is in the integer format
    ours = assert_same_as_ezc3d(path, rtol=TOL.float32)
    assert ours.rate == pytest.approx(50.0)
    np.testing.assert_array_equal(np.isfinite(ours.positions).all(axis=-1), seen)
    # py-c3d's writer truncates to the integer grid: within one step (0.1 mm) of what it was given
    np.testing.assert_allclose(ours.positions[seen], xyz[seen], atol=1.01 * 0.1e-3)


def test_vicon_reference_of_the_validation_tests(tmp_path):
    """The Nexus-like reference the validation tests and benchmarks/validate_memory.py use."""
    from tests.tracking.analysis.test_vicon_reference import write_vicon_like_c3d
    from tracking.sim.motion import make_motion

    motion = make_motion("walking", duration=6.0, seed=3, rate=120.0)
    path = write_vicon_like_c3d(tmp_path / "walk.c3d", motion, np.random.default_rng(4), start=0.5, duration=5.0)
    assert_same_as_ezc3d(path)


def test_isolated_reading_is_the_same(tmp_path, rng):
    path, _, _ = nexus_like_with_analogs(tmp_path / "nexus.c3d", rng, frames=40)
    a, b = read_c3d(path, isolate=False), read_c3d(path, isolate=True)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert a.names == b.names and a.rate == b.rate


def test_cut_anywhere_in_the_data_is_one_sentence(tmp_path, rng):
    """Cut in the parameters, in the first frame, mid-take, without the last 512-byte block (the last frames; the
    block's padding alone may go): FormatError naming the file."""
    path, _, _ = nexus_like_with_analogs(tmp_path / "nexus.c3d", rng, frames=30)
    data = path.read_bytes()
    for cut in (700, 1024 + 3, 1536 + 100, len(data) // 2, len(data) - 512):
        (tmp_path / "cut.c3d").write_bytes(data[:cut])
        with pytest.raises(FormatError, match="cut.c3d"):
            read_c3d(tmp_path / "cut.c3d", isolate=False)


def test_a_header_promising_more_frames_than_the_file_holds(tmp_path, rng):
    """A last frame of 65 535 in an intact file: refused before anything is allocated, whatever the processor."""
    path, _, _ = int16_file(tmp_path / "i.c3d", rng, frames=10)
    buf = bytearray(path.read_bytes())
    buf[8:10] = (65535).to_bytes(2, "little")                  # header word 5: last frame
    (tmp_path / "lie.c3d").write_bytes(bytes(buf))
    with pytest.raises(FormatError, match="lie.c3d.*truncated"):
        read_c3d(tmp_path / "lie.c3d", isolate=False)


def test_random_corruption_never_escapes_as_another_exception(tmp_path):
    """Bytes flipped anywhere in the header and parameter section: either a result or one FormatError, in process."""
    gen = np.random.default_rng(15)
    path = write_c3d(tmp_path / "a.c3d", np.arange(20) / 100.0, gen.normal(size=(20, 4, 3)), ["a", "b", "c", "d"])
    data = path.read_bytes()
    for _ in range(300):
        buf = bytearray(data)
        for pos in gen.integers(0, 2048, gen.integers(1, 4)):
            buf[int(pos)] = int(gen.integers(0, 256))
        (tmp_path / "m.c3d").write_bytes(bytes(buf))
        try:
            got = read_c3d(tmp_path / "m.c3d", isolate=False)
        except FormatError as exc:
            assert "m.c3d" in str(exc)
        else:
            assert got.positions.ndim == 3 and got.positions.shape[2] == 3
