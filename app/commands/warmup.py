"""``rehabvr warmup``: compile the numba kernels once into numba's on-disk cache.

Every compiled kernel (the fusion's filter steps, the offline resampling, the trunk fit, the avatar's pose solver
and the overlays' matrices) is compiled the first time a process calls it and then cached on disk
(``cache=True``; ``NUMBA_CACHE_DIR`` when set, else ``__pycache__`` beside the sources).  Without this step that
first time is the user's first ``rehabvr fuse``, ~25 s of compilation on a 2-core machine before a 120 s recording
that otherwise fuses in 3-4 s.  ``make demo`` and ``make test`` run it after installing.

The kernels are compiled for the argument types the application passes, by running the application's own paths on
a short simulated take (``simulate`` and ``fuse``, in a temporary folder) rather than by listing signatures by hand.
"""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "warmup", help="compile the numba kernels into numba's on-disk cache (run once after installing)",
        description="Fuse a 3 s simulated take offline (which also runs the real-time filter as its reference pass) "
                    "and pose the avatar and the skeleton overlay once, so that every numba kernel is compiled and "
                    "cached on disk; later processes load them instead of compiling (~25 s on a 2-core machine). "
                    "Nothing is written outside a temporary folder and numba's cache.")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import contextlib
    import io
    import logging
    import sys
    import tempfile
    import time
    from pathlib import Path

    from tracking.fusion.kernels import HAVE_NUMBA

    if not HAVE_NUMBA:
        print("rehabvr warmup: numba is not installed: the numpy paths run, nothing to compile")
        return 0
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="rehabvr-warmup-") as tmp:
        from app.cli import main as cli

        folder = Path(tmp)
        said = io.StringIO()
        quiet = logging.getLogger().level
        logging.getLogger().setLevel(logging.ERROR)   # (the take's simulated effects log warnings nobody needs here)
        try:
            with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
                # the application's offline path: XDF read, reference pass (real-time kernels), resampling, filter, smoother
                ok = cli(["simulate", "--exercise", "walking", "--duration", "3", "--seed", "1", "--output", str(folder)]) == 0
                ok = ok and cli(["fuse", str(folder / "session.xdf"), "--calibration", str(folder / "calibration.toml"),
                                 "--output", str(folder / "fused.trc"), "--particles", "64"]) == 0
        finally:
            logging.getLogger().setLevel(quiet)
        if not ok:
            print(said.getvalue() + "rehabvr warmup: the short take did not fuse (above): kernels not all compiled", file=sys.stderr)
            return 1
        from tracking.fusion.realtime import warm_up_kernels

        warm_up_kernels()   # (the live path's kernels the reference pass does not call: frame cleaning, the trunk fit)
        _scene_kernels(folder / "fused.trc")
    print(f"rehabvr warmup: numba kernels compiled and cached in {time.perf_counter() - start:.1f} s")
    return 0


def _scene_kernels(fused_trc) -> None:
    """The avatar's pose solver and the overlays' matrix kernels, on one fused frame."""
    import numpy as np

    from assets.models import avatar_rest
    from scene.overlay import segment_matrices, skeleton_matrices
    from scene.skinning import Rig, solve_pose
    from tracking.io.trc import read_trc

    trc = read_trc(fused_trc)
    frame = trc.positions[len(trc.positions) // 2].astype(np.float64)
    ok = np.isfinite(frame).all(axis=1)
    solve_pose(Rig(avatar_rest()), np.where(ok[:, None], frame, 0.0), ok)
    skeleton_matrices(frame, ok, 0.03, 0.015)
    starts = np.zeros((2, 3))
    vectors = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    segment_matrices(starts, vectors, np.linalg.norm(vectors, axis=1), 0.01)
