"""Peak memory and CPU of ``rehabvr validate`` on a 10-minute take against a Vicon-like reference on its own clock.

The fused skeleton is the simulated walk's anatomical truth at 30 Hz with 2 cm noise, on the LSL recorder's clock
(t0 = 12 000 s): once as ``rehabvr fuse`` writes it now (times from 0, ``TimeOrigin=12000``) and once as an older
export wrote it (times at 12 000 s, no origin).  The reference is a Vicon-Nexus-like C3D of the same walk (100 Hz,
its own zero 3 s into the take, its own lab frame; the test suite's ``write_vicon_like_c3d``).  Each ``validate`` runs
in its own process under ``/usr/bin/time -v``: maximum resident set size, user+sys CPU and wall time are printed.
The C3D is read in validate's own process (no child), so its peak is the whole command's.
``--tree DIR`` runs another checkout (e.g. ``git archive ef7635c`` unpacked) on the same files for comparison.

    .venv/bin/python benchmarks/validate_memory.py [--minutes 10] [--tree /tmp/old]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.tracking.analysis.test_vicon_reference import write_vicon_like_c3d  # noqa: E402
from tracking.io.trc import write_trc  # noqa: E402
from tracking.sim.motion import make_motion  # noqa: E402
from tracking.skeleton import JOINT_NAMES  # noqa: E402

T0 = 12_000.0
VICON_START = 3.0


def measure(tree: Path, fused: Path, reference: Path, command: list[str] | None = None) -> dict:
    """Run ``rehabvr validate`` of ``tree`` (or ``command``) under /usr/bin/time -v; its figures and the offset it printed."""
    env = dict(os.environ, PYTHONPATH=str(tree), COLUMNS="200")
    env.setdefault("LSLAPICFG", str(tree / "app" / "data" / "lsl_loopback.cfg"))
    cmd = ["/usr/bin/time", "-v", *(command or [sys.executable, "-m", "app.cli", "validate", str(fused), "--reference",
                                               str(reference), "--output", str(fused.parent / f"csv-{fused.stem}")])]
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    err = proc.stderr

    def field(name: str) -> float:
        m = re.search(rf"{re.escape(name)}: ([\d.:]+)", err)
        if not m:
            return float("nan")
        value = m.group(1)
        if ":" in value:   # wall clock h:mm:ss or m:ss.ss
            parts = [float(p) for p in value.split(":")]
            return sum(p * 60 ** i for i, p in enumerate(reversed(parts)))
        return float(value)

    flat = " ".join(proc.stdout.split())
    offset = re.search(r"fused time − reference time = ([+-][\d.]+) s", flat)
    lag = re.search(r"lag ([+-][\d.]+) s", flat)
    last = (err.strip().splitlines() or [""])
    message = next((ln for ln in last if ln.startswith("rehabvr validate:")), "")
    return {"rc": proc.returncode, "rss_mb": field("Maximum resident set size (kbytes)") / 1024.0,
            "cpu_s": field("User time (seconds)") + field("System time (seconds)"), "wall_s": field("Elapsed (wall clock) time (h:mm:ss or m:ss)"),
            "offset": float(offset.group(1)) if offset else (float(lag.group(1)) if lag else float("nan")), "message": message}


def measure_reading(tree: Path, reference: Path) -> dict:
    """Peak memory of only reading ``reference`` the way validate does (``tracking.io.c3d``: py-c3d streaming the
    frames into one positions array; ezc3d's whole-file parse, before, was 489 MB of validate's 534)."""
    code = f"from tracking.analysis.reference import load_reference; load_reference({str(reference)!r})"
    return measure(tree, reference, reference, command=[sys.executable, "-c", code])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--tree", type=Path, action="append", default=[], help="another checkout to run on the same files")
    args = parser.parse_args(argv)
    duration = 60.0 * args.minutes
    motion = make_motion("walking", duration=duration, seed=7, rate=120.0)
    rng = np.random.default_rng(7)
    t = np.arange(0.0, duration - 0.05, 1 / 30.0)
    fused = motion.at(t) + rng.normal(0.0, 0.02, (t.size, len(JOINT_NAMES), 3))
    with tempfile.TemporaryDirectory(prefix="rehabvr-validate-memory-") as tmp:
        tmp = Path(tmp)
        now = write_trc(tmp / "fused.trc", t, fused, JOINT_NAMES, time_origin=T0)
        old = write_trc(tmp / "fused_recorder_clock.trc", t + T0, fused, JOINT_NAMES)
        ref = write_vicon_like_c3d(tmp / "walk.c3d", motion, rng, start=VICON_START, duration=duration - VICON_START - 1.0)
        print(f"{args.minutes:g}-minute walk: fused {t.size} frames at 30 Hz (t0 = {T0:.0f} s), Vicon-like C3D at 100 Hz "
              f"from its own zero ({VICON_START} s into the take); true offset {T0 + VICON_START:.3f} s")
        print("(shared machine: wall times are distorted by the other processes; CPU is user+sys)")
        print(f"  {'tree':<22} {'fused file':<26} {'exit':>4} {'peak RSS MB':>12} {'CPU s':>7} {'wall s':>7}  offset found / message")
        reading = measure_reading(ROOT, ref)
        print(f"  {'reading the C3D alone':<22} {ref.name:<26} {reading['rc']:>4} {reading['rss_mb']:12.0f} "
              f"{reading['cpu_s']:7.1f} {reading['wall_s']:7.1f}  (tracking.analysis.reference.load_reference)", flush=True)
        for tree in [ROOT, *args.tree]:
            for fused_path in (now, old):
                r = measure(tree, fused_path, ref)
                print(f"  {str(tree)[-22:]:<22} {fused_path.name:<26} {r['rc']:>4} {r['rss_mb']:12.0f} {r['cpu_s']:7.1f} "
                      f"{r['wall_s']:7.1f}  {r['offset']:+.3f} {r['message'][:90]}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
