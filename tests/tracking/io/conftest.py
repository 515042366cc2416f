"""Fixtures for the IO tests: small synthetic skeleton tracks (seeded)."""

from __future__ import annotations

import numpy as np
import pytest

from tracking.io.track import MocapTrack


def make_track(rng: np.random.Generator, n: int = 12, layout: str = "A", bodies: int = 1, name: str = "kinect_1",
               source_id: str = "sid-1", hostname: str = "node-1", space: str = "kinect", rate: float = 30.0,
               t0: float = 100.0, sender: bool = False) -> MocapTrack:
    """A track of ``n`` frames with random joints (z ≥ 1 m), mixed states and some absent body slots."""
    pos = rng.normal(0.0, 0.5, size=(n, bodies, 25, 3))
    pos[..., 2] += 2.5
    if space == "depth":
        pos[..., 0] = rng.uniform(0, 512, size=(n, bodies, 25))
        pos[..., 1] = rng.uniform(0, 424, size=(n, bodies, 25))
    states = rng.choice([0.0, 0.5, 1.0], size=(n, bodies, 25), p=[0.1, 0.2, 0.7])
    ids = np.tile(np.arange(bodies) + 7, (n, 1)) if layout == "B" else np.zeros((n, 1), dtype=np.int64)
    if layout == "B":
        ids[rng.random((n, bodies)) < 0.3] = -1
        pos[ids < 0] = np.nan
        states[ids < 0] = 0.0
    times = t0 + np.arange(n) / rate
    sender_ms = 1.6e12 + np.arange(n) * 1000.0 / rate if sender else None
    return MocapTrack(name, source_id, hostname, None, layout, space, times, pos, states, ids, rate, sender_ms)


@pytest.fixture
def track_factory(rng):
    def factory(**kw):
        return make_track(rng, **kw)
    return factory
