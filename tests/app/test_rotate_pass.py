"""A portrait headset monitor gets the landscape panel frame turned by a quarter turn (analytic pixel check)."""

from __future__ import annotations

import numpy as np
import pytest

from app.views import read_rgb

pytestmark = pytest.mark.requires_gl


@pytest.mark.parametrize("ccw", [False, True])
def test_quarter_turn_puts_the_left_eye_at_the_top_or_bottom(gl_context, ccw):
    from app.rotate_pass import PortraitPass

    rot = PortraitPass(gl_context, (40, 20), counter_clockwise=ccw)
    rot.framebuffer.use()
    rot.framebuffer.clear(0.0, 1.0, 0.0, 1.0)  # right half (right eye) green
    gl_context.scissor = (0, 0, 20, 20)
    rot.framebuffer.clear(1.0, 0.0, 0.0, 1.0)  # left half (left eye) red
    gl_context.scissor = None
    window = gl_context.simple_framebuffer((20, 40))
    rot.present(window)
    img = read_rgb(window).astype(int)  # row 0 at the top
    top, bottom = img[2:18].mean(axis=(0, 1)), img[22:38].mean(axis=(0, 1))
    red, green = np.array([255, 0, 0]), np.array([0, 255, 0])
    expected_top = green if ccw else red  # clockwise: the landscape's left edge goes to the top
    assert np.abs(top - expected_top).max() < 5 and np.abs(bottom - (red if ccw else green)).max() < 5
    window.release()
    rot.release()
