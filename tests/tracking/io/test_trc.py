"""TRC (OpenSim, Y up) round trips in mm and m, axis convention, units honoured, bad files."""

from __future__ import annotations

import numpy as np
import pytest

from tests.tolerances import TOL
from tracking.errors import FormatError
from tracking.io.trc import read_trc, trc_to_world, world_to_trc, write_trc


@pytest.mark.parametrize("units", ["mm", "m"])
def test_round_trip(tmp_path, rng, units):
    times = np.arange(15) / 30.0
    pos = rng.normal(0, 1, size=(15, 4, 3))
    pos[3, 2] = np.nan
    path = write_trc(tmp_path / "a.trc", times, pos, ["Head", "KneeLeft", "KneeRight", "Crate"], units=units)
    data = read_trc(path)
    assert data.names == ("Head", "KneeLeft", "KneeRight", "Crate")
    assert data.rate == pytest.approx(30.0)
    np.testing.assert_allclose(data.times, times, atol=TOL.time_s)
    np.testing.assert_allclose(data.positions, pos, atol=TOL.position_m / 100, equal_nan=True)
    assert np.isnan(data.positions[3, 2]).all()


def test_axes_are_opensim_y_up(tmp_path):
    # (X, Y, Z)_trc = (X_w, Z_w, −Y_w): a point 1 m up (Z_w) is Y_trc = 1; 2 m along Y_w is Z_trc = −2
    np.testing.assert_allclose(world_to_trc(np.array([0.5, 2.0, 1.0])), [0.5, 1.0, -2.0])
    np.testing.assert_allclose(trc_to_world(world_to_trc(np.array([0.5, 2.0, 1.0]))), [0.5, 2.0, 1.0])
    path = write_trc(tmp_path / "b.trc", np.array([0.0]), np.array([[[0.5, 2.0, 1.0]]]), ["P"], units="mm")
    row = path.read_text().splitlines()[6].split("\t")
    assert [float(v) for v in row[2:5]] == pytest.approx([500.0, 1000.0, -2000.0])
    assert path.read_text().splitlines()[2].split("\t")[4] == "mm"


def test_units_field_is_honoured(tmp_path):
    path = write_trc(tmp_path / "c.trc", np.array([0.0, 0.01]), np.ones((2, 1, 3)), ["P"], units="m")
    text = path.read_text().replace("\tm\t", "\tcm\t", 1)  # same numbers, now declared centimetres
    path.write_text(text)
    np.testing.assert_allclose(read_trc(path).positions, 0.01 * np.ones((2, 1, 3)))


@pytest.mark.parametrize("mutation,match", [
    (lambda t: "hello\n" + t, "not a TRC"),
    (lambda t: t.replace("\tm\t", "\tfeet\t", 1), "Units"),
    (lambda t: "\n".join(t.splitlines()[:-3]), "truncated"),
    (lambda t: t.replace("0.000000", "abc", 1), "not a number"),
])
def test_bad_files_raise_one_format_error(tmp_path, mutation, match):
    path = write_trc(tmp_path / "d.trc", np.arange(5) / 10, np.zeros((5, 2, 3)), ["A", "B"], units="m")
    path.write_text(mutation(path.read_text()))
    with pytest.raises(FormatError, match=match) as err:
        read_trc(path)
    assert "d.trc" in str(err.value)
