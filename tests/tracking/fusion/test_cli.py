"""`rehabvr fuse` and `rehabvr bones` on recordings written by the project's own XDF writer."""

from dataclasses import replace

import numpy as np
import pytest

from app.cli import main
from calibration.files import save_calibration
from tests.tracking.fusion.simple_sim import Effects, default_calibration, simulate
from tracking.fusion.bones import load_bones
from tracking.io.track import MocapTrack
from tracking.io.xdf import write_mocap_xdf
from tracking.skeleton import JOINT_NAMES


def _tracks(rec):
    return [MocapTrack(t.name, f"src-{t.name}", "", t.sensor, "A", "kinect", t.times, t.positions, t.states, t.body_ids, 30.0)
            for t in rec.tracks]


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuse")
    rec = simulate("standing", duration=3.0, seed=2, effects=Effects(outlier_rate=0.0, occlusion=False))
    xdf = write_mocap_xdf(folder / "session.xdf", _tracks(rec))
    calib = save_calibration(rec.calibration, folder / "calibration.toml")
    return folder, xdf, calib, rec


def test_fuse_writes_trc_with_every_joint(session, capsys):
    folder, xdf, calib, rec = session
    out = folder / "fused.trc"
    assert main(["fuse", str(xdf), "--calibration", str(calib), "--output", str(out), "--particles", "64", "--rate", "15"]) == 0
    from tracking.io.trc import read_trc

    trc = read_trc(out)
    assert tuple(trc.names) == JOINT_NAMES
    assert np.isfinite(trc.positions[10:]).all()
    truth = rec.truth_at(trc.times)
    assert np.nanmedian(np.linalg.norm(trc.positions - truth, axis=-1)) < 0.05
    assert "frames" in capsys.readouterr().out


@pytest.mark.parametrize("ext", [".c3d", ".csv"])
def test_fuse_writes_other_formats_by_extension(session, ext):
    folder, xdf, calib, _ = session
    out = folder / f"fused{ext}"
    assert main(["fuse", str(xdf), "--calibration", str(calib), "--output", str(out), "--particles", "32", "--rate", "10",
                 "--no-smoothing"]) == 0
    assert out.stat().st_size > 1000
    if ext == ".c3d":
        from tracking.io.c3d import read_c3d

        assert read_c3d(out).positions.shape[1:] == (25, 3)


def test_bones_from_a_still_pose(session):
    folder, xdf, calib, _ = session
    out = folder / "bones.toml"
    assert main(["bones", str(xdf), "--calibration", str(calib), "--start", "0.5", "--duration", "2", "--output", str(out),
                 "--particles", "64"]) == 0
    bones = load_bones(out)
    from tests.tracking.fusion.simple_sim import TEMPLATE
    from tracking.skeleton import bone_lengths

    assert np.nanmedian(np.abs(bones.lengths - bone_lengths(TEMPLATE))) < 0.03


def test_fuse_fails_with_one_sentence_when_nothing_is_usable(session, tmp_path, capsys):
    folder, xdf, _, rec = session
    other = replace(default_calibration(), cameras=tuple(replace(c, name=c.name + "_x") for c in rec.calibration.cameras))
    calib = save_calibration(other, tmp_path / "other.toml")
    assert main(["fuse", str(xdf), "--calibration", str(calib), "--output", str(tmp_path / "f.trc")]) == 1
    err = capsys.readouterr().err
    assert "nothing usable" in err and "Traceback" not in err and len(err.strip().splitlines()) <= 3
    empty = write_mocap_xdf(tmp_path / "empty.xdf", [replace(t, times=t.times[:0], positions=t.positions[:0], states=t.states[:0],
                                                            body_ids=t.body_ids[:0]) for t in _tracks(rec)])
    assert main(["fuse", str(empty), "--calibration", str(folder / "calibration.toml"), "--output", str(tmp_path / "g.trc")]) == 1
    assert main(["fuse", str(xdf), "--calibration", str(folder / "calibration.toml"), "--output", str(tmp_path / "g.xyz")]) == 1


def test_fuse_imports_only_its_own_command_module():
    """`rehabvr fuse` builds its parser alone: the other subcommands' modules (calibration steps, rendering, the app)
    and their libraries are not imported (start-up time, issue 17)."""
    import subprocess
    import sys

    code = ("import sys\nfrom app.cli import main\ntry:\n    main(['fuse', '--help'])\nexcept SystemExit:\n    pass\n"
            "print(' '.join(sorted(m for m in sys.modules if m.startswith('app.commands'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.splitlines()
    assert out[0].startswith("usage: rehabvr fuse")
    assert out[-1].split() == ["app.commands", "app.commands.fuse"]


def test_fuse_logs_each_stage_once_in_pipeline_order(session, caplog, monkeypatch):
    """The -v lines benchmarks/fusion_speed.py --end-to-end times a whole run's stages by (start-up, each whole-take
    pass, the first fused frame, the filter's end): each logged once, in pipeline order."""
    import logging
    import os
    import sys
    from pathlib import Path

    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):   # (the benchmark pins them on import)
        monkeypatch.setenv(var, os.environ.get(var, ""))
    sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))
    try:
        from fusion_speed import STAGES
    finally:
        sys.path.pop(0)
    folder, xdf, calib, _ = session
    with caplog.at_level(logging.INFO, logger="tracking.fusion.offline"):
        assert main(["fuse", str(xdf), "--calibration", str(calib), "--output", str(folder / "logged.trc"), "--particles", "32"]) == 0
    messages = [r.getMessage() for r in caplog.records if r.name == "tracking.fusion.offline"]
    where = [[i for i, m in enumerate(messages) if text in m] for _, text, _ in STAGES]
    assert all(len(w) == 1 for w in where), list(zip([k for k, _, _ in STAGES], where))
    assert [w[0] for w in where] == sorted(w[0] for w in where)
