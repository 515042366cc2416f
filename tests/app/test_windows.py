"""Both glfw windows open, render and close cleanly under Xvfb; closing the operator window ends the session."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.requires_display

ROOT = Path(__file__).resolve().parents[2]


def test_closing_the_operator_window_ends_the_session_cleanly(tmp_path):
    # A separate process: GLX windows and the EGL contexts other tests make must not share one process.
    proc = subprocess.run([sys.executable, "-m", "tests.app.window_session", str(tmp_path)], cwd=ROOT, env=dict(os.environ),
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    seen = json.loads(proc.stdout.strip().splitlines()[-1])
    assert seen["windows"] == [1, 1]  # headset and operator windows open
    assert seen["frames_before_close"] >= 5 and seen["ui_frames"] >= 2  # both drew frames (the operator view every other one)
    assert seen["shadow_passes"][0] >= 5 and seen["shadow_passes"][1] == 0 and seen["operator_shadowed"]  # one shadow map per frame
    assert seen["quit"] and seen["frames"] >= seen["frames_before_close"]
    assert seen["robot_safe"] and not seen["recording"]  # robot told to go safe, recording closed
    assert seen["last_marker"] == "recording stop"
    assert seen["glfw_owners"] == 0  # glfw terminated by its one owner
