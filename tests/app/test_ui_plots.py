"""The plot panel's numpy window over the operator model's bounded deques: always equal to converting them whole."""

from __future__ import annotations

import collections

import numpy as np

from app.ui.plots import PlotWindow

KEYS = ("knee_left", "knee_right", "back")


def _deques(maxlen: int):
    return collections.deque(maxlen=maxlen), {k: collections.deque(maxlen=maxlen) for k in KEYS}


def _check(window: PlotWindow, times, plots) -> None:
    t, series = window.sync(times, plots)
    np.testing.assert_array_equal(t, np.asarray(times, dtype=np.float64))
    for k in KEYS:
        np.testing.assert_array_equal(series[k], np.asarray(plots[k], dtype=np.float64))
        assert series[k].flags.c_contiguous and series[k].dtype == np.float64


def test_the_window_follows_appends_past_the_deques_bound(rng):
    times, plots = _deques(maxlen=50)
    window = PlotWindow()
    _check(window, times, plots)  # empty
    t = 0.0
    for _ in range(400):
        for _ in range(int(rng.integers(0, 4))):   # zero to three fusion steps between operator frames
            t += float(rng.uniform(0.005, 0.02))
            times.append(t)
            for k in KEYS:
                plots[k].append(float(rng.normal(30.0, 10.0)))
        _check(window, times, plots)


def test_the_window_rebuilds_when_the_deques_are_cleared_or_replaced(rng):
    times, plots = _deques(maxlen=20)
    window = PlotWindow()
    for i in range(30):
        times.append(float(i))
        for k in KEYS:
            plots[k].append(float(i * len(k)))
    _check(window, times, plots)
    for d in (times, *plots.values()):
        d.clear()
    _check(window, times, plots)
    times2, plots2 = _deques(maxlen=20)
    for i in range(5):       # a new session's deques, with times before the old window's
        times2.append(float(i) - 100.0)
        for k in KEYS:
            plots2[k].append(float(-i))
    _check(window, times2, plots2)
    times2.append(-50.0)     # the series one sample behind the times (caught mid-update): the samples all of them hold
    t, series = window.sync(times2, plots2)
    assert len(t) == 5 and all(len(series[k]) == 5 for k in KEYS)
    np.testing.assert_array_equal(t, np.asarray(times2)[:5])
    for k in KEYS:
        plots2[k].append(1.0)
    _check(window, times2, plots2)
