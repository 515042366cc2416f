"""The angle plots' samples as numpy arrays, kept in step with the operator model's deques by appending only what is new.

``OperatorModel`` keeps the last ``plot_seconds`` of fusion times and leg/back
angles in bounded deques (one sample per fusion step).  ImPlot wants
contiguous float64 arrays; converting four 1600-sample deques on every
operator frame cost more than the rest of the plot panel, so ``PlotWindow``
copies each new sample once: the deques' times strictly increase, so the
samples newer than the last one copied are the new ones.  Whenever the deques
do not look like "the previous window plus new samples at the end" (cleared,
replaced, lengths out of step), the window is rebuilt from them in full.
Times in LSL seconds, angles in degrees.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence

import numpy as np


class PlotWindow:
    """Contiguous float64 copies of a time deque and the series deques sampled with it (same length each)."""

    def __init__(self) -> None:
        self._keys: tuple[str, ...] = ()
        self._buf = np.zeros((1, 0))   # row 0: times, then one row per series; the window is columns [start, end)
        self._start = self._end = 0

    def sync(self, times: Sequence[float], series: Mapping[str, Sequence[float]]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(times (N,), {key: (N,)}) equal to the deques' contents now (views, valid until the next call; a series caught
        one sample behind the others gives the samples all of them hold)."""
        keys = tuple(series)
        n = len(times)
        if keys != self._keys or any(len(series[k]) != n for k in keys):
            self._rebuild(times, series, keys)
        else:
            new = self._new_count(times)
            if new is None:
                self._rebuild(times, series, keys)
            elif new:
                self._append(times, series, keys, new)
        window = self._buf[:, self._start:self._end]
        return window[0], {k: window[1 + i] for i, k in enumerate(keys)}

    def _new_count(self, times: Sequence[float]) -> int | None:
        """How many samples at the end of ``times`` are newer than the window's last; None if the rest does not line up."""
        n, have = len(times), self._end - self._start
        if have == 0:
            return None if n else 0
        last = self._buf[0, self._end - 1]
        new = 0
        for t in reversed(times):  # usually one or two new samples per frame
            if t <= last:
                break
            new += 1
        kept = n - new
        if kept > have or not kept or (not new and kept != have) or times[0] != self._buf[0, self._end - kept] or times[kept - 1] != last:
            return None
        return new

    def _rebuild(self, times, series, keys) -> None:
        rows = [times, *(series[k] for k in keys)]
        n = min(len(d) for d in rows)   # a series caught mid-update: the samples every deque already has
        self._keys = keys
        self._buf = np.zeros((len(rows), 2 * max(n, 64)))
        for i, d in enumerate(rows):
            self._buf[i, :n] = np.fromiter(itertools.islice(d, n), dtype=np.float64, count=n)
        self._start, self._end = 0, n

    def _append(self, times, series, keys, new: int) -> None:
        n = len(times)
        keep = n - new
        if self._end + new > self._buf.shape[1]:   # out of room: move the kept part to the front (once per ~N samples)
            if n > self._buf.shape[1] // 2:
                self._buf = np.concatenate([self._buf, np.zeros_like(self._buf)], axis=1)
            self._buf[:, :keep] = self._buf[:, self._end - keep:self._end]
            self._start, self._end = 0, keep
        else:
            self._start = self._end - keep
        rows = [times, *(series[k] for k in keys)]
        for i, d in enumerate(rows):
            tail = list(itertools.islice(reversed(d), new))
            tail.reverse()
            self._buf[i, self._end:self._end + new] = tail
        self._end += new
