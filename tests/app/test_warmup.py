"""``rehabvr warmup`` leaves every cached numba kernel module compiled in numba's on-disk cache, so the user's first
``rehabvr fuse`` (or live session) loads kernels instead of compiling them."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _cached_kernel_modules() -> set[str]:
    """Module names (file stems) of the project's sources that define ``cache=True`` numba kernels."""
    out = set()
    for folder in ("tracking", "scene", "calibration", "app", "robot"):
        for path in (ROOT / folder).rglob("*.py"):
            if path.name != "warmup.py" and re.search(r"njit\([^)]*cache=True", path.read_text(encoding="utf-8")):
                out.add(path.stem)
    return out


def test_warmup_fills_numba_cache_for_every_cached_kernel_module(tmp_path):
    pytest.importorskip("numba")
    modules = _cached_kernel_modules()
    assert {"kernels", "stepkernels", "obskernels", "skinning_kernel"} <= modules   # (the scan finds them)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    done = subprocess.run([sys.executable, "-m", "app.cli", "warmup"], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=900)
    assert done.returncode == 0, done.stderr
    assert "compiled and cached" in done.stdout and "wrote" not in done.stdout   # (the take's own output is kept quiet)
    indexed = {p.name.split(".")[0] for p in (tmp_path / "cache").rglob("*.nbi")}
    assert modules <= indexed, f"kernel modules the warm-up does not compile: {sorted(modules - indexed)}"
