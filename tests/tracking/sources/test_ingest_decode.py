"""Chunks decoded where they are pulled (the receiver thread) give the frames the loop gets by decoding them itself."""

from __future__ import annotations

import numpy as np

from tracking.io.layout import ChannelMap
from tracking.sim.layout import default_layout
from tracking.sources.ingest import LiveIngest, StreamConnection, _Chunk, _decode_samples
from tracking.sources.settings import NetworkSettings
from tracking.sources.timing import StreamClock


def _chunks(rng, cmap, n_chunks):
    out = []
    for i in range(n_chunks):
        n = 1 + (i % 3 == 0)
        pos = rng.normal(1.0, 0.5, (n, cmap.bodies, 25, 3))
        ids = rng.integers(-1, 50, (n, cmap.bodies))
        samples = cmap.encode(pos, rng.choice([0.0, 0.5, 1.0], (n, cmap.bodies, 25)), ids)
        if i % 4 == 1:
            samples[0, rng.integers(0, cmap.channel_count, 5)] = np.nan
        if i % 7 == 2:
            samples[-1, 3] = np.inf
        out.append(_Chunk(100.0 + i / 30.0 + np.arange(n) / 60.0, samples, 100.02 + i / 30.0, 0.0))
    return out


def _conn(cmap):
    conn = StreamConnection(key="k", name="s", source_id="sid", hostname="h", uid="u", nominal_rate=30.0,
                            channel_count=cmap.channel_count, sensor="kinect_1", channel_map=cmap)
    conn.clock = StreamClock(30.0, NetworkSettings())
    return conn


def test_decoded_on_pull_is_decoded_in_the_loop(rng):
    cmap = ChannelMap.for_layout("B", 6)
    ingest = LiveIngest(default_layout(), NetworkSettings(), predicate="source_id='no-such-stream-decode-test'")
    try:
        plain, early = _conn(cmap), _conn(cmap)
        got_plain, got_early = [], []
        chunks = _chunks(rng, cmap, 24)
        for lo in range(0, len(chunks), 3):                 # three chunks a frame: the merged path, and one at a time
            group = chunks[lo:lo + 3] if lo % 2 == 0 else chunks[lo:lo + 1]
            copies = [_Chunk(c.times, c.samples, c.arrival, c.offset, _decode_samples(cmap, c.samples)) for c in group]
            got_plain += ingest._frames_of(plain, group)
            got_early += ingest._frames_of(early, copies)
    finally:
        ingest.close()
    assert len(got_plain) == len(got_early) > 20 and plain.bad_samples == early.bad_samples > 0
    assert plain.problems.keys() == early.problems.keys()
    for a, b in zip(got_plain, got_early):
        assert (a.time, a.sensor, a.body_id, a.frame, a.extras) == (b.time, b.sensor, b.body_id, b.frame, b.extras)
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.states, b.states)


def test_a_bad_chunk_is_an_error_not_an_exception():
    cmap = ChannelMap.for_layout("A")
    decoded = _decode_samples(cmap, np.zeros((2, 7)))
    assert decoded.positions is None and "channels" in decoded.error
