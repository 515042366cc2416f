"""LabRecorder's reference XDF files (tests/outside/xdf, MIT), read in place: clocks, resets, empty streams.

Our reader maps stamps to the recorder clock itself (``tracking.io.xdf_clock``); on these ordinary LSL streams it must
agree with pyxdf's own ``synchronize_clocks`` (including the clock reset of ``clock_resets.xdf``).
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np
import pytest
import pyxdf

from tracking.errors import FormatError
from tracking.io.xdf import load_xdf_streams, read_mocap_xdf

FIXTURES = Path(__file__).resolve().parents[2] / "outside" / "xdf"   # the repository's copy (tests/outside/README.md)
NAMES = ("minimal", "clock_resets", "empty_streams")


def _pyxdf(path: Path) -> dict[str, np.ndarray]:
    logging.getLogger("pyxdf").setLevel(logging.CRITICAL)
    streams, _ = pyxdf.load_xdf(str(path), synchronize_clocks=True, dejitter_timestamps=False)
    return {s["info"]["name"][0]: np.asarray(s["time_stamps"]) for s in streams}


@pytest.mark.parametrize("name", NAMES)
def test_clock_correction_agrees_with_pyxdf(name):
    path = FIXTURES / f"{name}.xdf"
    ours, _, notes = load_xdf_streams(path)
    theirs = _pyxdf(path)
    assert notes == ()   # closed recordings, nothing dropped
    for stream in ours:
        label = stream["info"]["name"][0]
        times = np.asarray(stream["time_stamps"])
        assert times.shape == theirs[label].shape
        if times.size:
            np.testing.assert_allclose(times, theirs[label], rtol=0, atol=1e-4, err_msg=label)


def test_clock_reset_splits_each_stream_where_the_sender_rebooted():
    ours, _, _ = load_xdf_streams(FIXTURES / "clock_resets.xdf")
    by_name = {s["info"]["name"][0]: s for s in ours}
    eeg = by_name["BioSemi"]
    raw = np.asarray(eeg["raw_time_stamps"])
    jump = int(np.flatnonzero(np.diff(raw) < -1.0)[0]) + 1   # the stamps fall from ~653 000 s to ~255 s there
    pieces = eeg["pieces"]
    assert [(p.start, p.stop) for p in pieces] == [(0, jump), (jump, raw.size)]
    assert [p.stamping for p in pieces] == ["lsl", "lsl"] and pieces[0].clock_segment != pieces[1].clock_segment
    # the first samples after the reboot were written before the first offset of the new clock: still the new segment
    assert abs(pieces[0].offset - (-652340.284)) < 0.01 and abs(pieces[1].offset - 1121.166) < 0.01
    times = np.asarray(eeg["time_stamps"])
    assert np.all(np.diff(times) > 0)   # on the recorder clock, one monotonic record across the reboot
    markers = by_name["MyMarkerStream"]
    assert len(markers["pieces"]) == 2


def test_minimal_stream_without_offsets_stays_where_the_others_are():
    """minimal.xdf's string stream has no clock offsets and a created_at far above its stamps: it is not a
    relative-stamping sender, because its raw stamps already overlap the other stream's recorder times."""
    rec = read_mocap_xdf(FIXTURES / "minimal.xdf")
    assert rec.tracks == [] and [s.name for s in rec.streams] == ["SendDataC", "SendDataString"]
    c, text = rec.stream("SendDataC"), rec.stream("SendDataString")
    np.testing.assert_allclose(c.times, np.arange(5.1, 5.95, 0.1) - 0.1, atol=1e-9)
    np.testing.assert_allclose(text.times, np.arange(5.1, 5.95, 0.1), atol=1e-9)
    assert [row[0] for row in text.values[1:5]] == ["Hello", "World", "from", "LSL"]


def test_empty_streams_are_kept_and_named():
    rec = read_mocap_xdf(FIXTURES / "empty_streams.xdf")
    sizes = {s.name: len(s) for s in rec.streams}
    assert sizes == {"Empty data stream: test stream 0 counter": 0, "Data stream: test stream 0 counter": 10, "ctrl": 1,
                     "Empty marker stream: test stream 0 counter": 0}
    assert rec.tracks == [] and rec.problems == ()


def test_truncated_copy_says_what_was_recovered(tmp_path):
    """A half-length copy (the fixtures stay read-only): the reader says where the file ends and how much it kept."""
    src = FIXTURES / "clock_resets.xdf"
    data = src.read_bytes()
    cut = tmp_path / "half.xdf"
    cut.write_bytes(data[: len(data) // 2])
    rec = read_mocap_xdf(cut)
    text = " ".join(rec.problems)
    assert f"cut off at byte {len(data) // 2}" in text and f"ends at byte {len(data) // 2} without the footers" in text
    assert "recovered" in text and "on the recorder clock" in text
    full = read_mocap_xdf(src)
    assert 0 < len(rec.stream("BioSemi")) < len(full.stream("BioSemi"))
    copy = tmp_path / "copy.xdf"
    shutil.copy(src, copy)
    assert read_mocap_xdf(copy).problems == ()


def test_a_folder_or_text_file_is_one_sentence(tmp_path):
    with pytest.raises(FormatError, match="is a folder"):
        read_mocap_xdf(tmp_path)
    (tmp_path / "x.xdf").write_text("hello")
    with pytest.raises(FormatError, match="not an XDF file"):
        read_mocap_xdf(tmp_path / "x.xdf")


@pytest.mark.parametrize("name", NAMES)
def test_commands_on_a_file_without_skeletons_say_so_in_one_sentence(name, tmp_path, capsys):
    """fuse, render and report on LabRecorder's files (no MoCap stream): one sentence each, exit 1, no pyxdf chatter."""
    from app.cli import main
    from calibration.files import save_calibration
    from tracking.sim.layout import default_layout

    calib = save_calibration(default_layout(), tmp_path / "calibration.toml")
    path = FIXTURES / f"{name}.xdf"
    runs = {
        "fuse": ["fuse", str(path), "--calibration", str(calib), "--output", str(tmp_path / "fused.trc")],
        "render": ["render", str(path), "--calibration", str(calib), "--output", str(tmp_path / "frame.png"), "--time", "0"],
        "report": ["report", str(path), "--calibration", str(calib), "--no-reference", "--output", str(tmp_path / "r.html")],
    }
    for command, argv in runs.items():
        assert main(argv) == 1, command
        out, err = capsys.readouterr()
        text = out + err
        assert "Traceback" not in text and "clock-segments" not in text and "pyxdf" not in text.lower(), (command, text)
        assert any(s in err for s in ("no MoCap skeleton stream", "nor any MoCap skeleton stream", "holds no skeleton samples")), err
        assert str(path) in err
        assert err.strip().splitlines()[-1].startswith(f"rehabvr {command}: "), (command, err)
    assert not (tmp_path / "fused.trc").exists()


def test_repository_copies_are_the_shared_fixtures_unchanged():
    """The copies under tests/outside/xdf are byte for byte the shared LabRecorder files, when those are present."""
    shared = Path(__file__).resolve().parents[4] / "shared" / "fixtures" / "xdf"
    if not shared.is_dir():
        pytest.skip(f"the shared fixtures folder {shared} is not on this machine (a clean CI checkout has only the copies)")
    for name in (*NAMES, "LICENSE"):
        suffix = "" if name == "LICENSE" else ".xdf"
        assert (FIXTURES / f"{name}{suffix}").read_bytes() == (shared / f"{name}{suffix}").read_bytes(), name
