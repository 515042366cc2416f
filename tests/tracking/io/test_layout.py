"""Channel layouts A (100 / 101 channels) and B, depth variant, and mislabelled headers."""

from __future__ import annotations

import numpy as np
import pytest

from tests.tolerances import TOL
from tracking.errors import FormatError
from tracking.io.layout import FLAG_TRACKED, ChannelMap, mocap_channels
from tracking.skeleton import JOINT_NAMES


def _labels(layout="A", bodies=6, timestamp=False, space="kinect"):
    chans = mocap_channels(layout, bodies, timestamp, space)
    return [c["label"] for c in chans], [c["type"] for c in chans], [c["unit"] for c in chans]


@pytest.mark.parametrize("layout,bodies,timestamp,count", [("A", 1, False, 100), ("A", 1, True, 101), ("B", 6, False, 612), ("B", 2, True, 205)])
def test_channel_counts_and_metadata(layout, bodies, timestamp, count):
    chans = mocap_channels(layout, bodies, timestamp)
    assert len(chans) == count
    first_joint = chans[1 if timestamp else 0]
    assert first_joint["type"] == "PositionX" and first_joint["unit"] == "meters"
    assert first_joint["label"].endswith("SpineBase_X")
    assert {c["type"] for c in chans} >= {"PositionX", "PositionY", "PositionZ", "Confidence"}
    cmap = ChannelMap.for_layout(layout, bodies, timestamp)
    assert cmap.channel_count == count and cmap.layout == layout and cmap.bodies == (bodies if layout == "B" else 1)
    assert (cmap.timestamp_index == 0) if timestamp else cmap.timestamp_index is None


def test_layout_a_101_channels_like_the_public_client(rng):
    labels = ["Timestamp"] + [f"{j}_{c}" for j in JOINT_NAMES for c in ("X", "Y", "Z", "Conf")]
    cmap = ChannelMap.from_header(labels, [""] * 101, "EuroMov-Mocap-Kinect")
    assert cmap.layout == "A" and cmap.timestamp_index == 0
    samples = rng.normal(size=(4, 101))
    samples[:, 0] = 1.6e12
    samples[:, 4::4] = 1.0  # confidences
    pos, states, ids = cmap.decode(samples)
    assert pos.shape == (4, 1, 25, 3) and states.shape == (4, 1, 25) and ids.shape == (4, 1)
    np.testing.assert_allclose(pos[:, 0, 3], samples[:, 13:16])  # Head = joint 3 → columns 1 + 12 …
    assert (ids == 0).all()
    np.testing.assert_array_equal(cmap.sender_timestamps_ms(samples), samples[:, 0])


def test_joints_are_found_by_label_not_by_position(rng):
    labels, types, units = _labels("A")
    order = rng.permutation(len(labels))
    shuffled = ChannelMap.from_header([labels[i] for i in order], [types[i] for i in order], "shuffled")
    plain = ChannelMap.for_layout("A")
    pos = rng.normal(size=(5, 1, 25, 3))
    states = rng.choice([0.5, 1.0], size=(5, 1, 25))
    encoded = plain.encode(pos, states)
    decoded = shuffled.decode(encoded[:, order])  # column k of the shuffled stream is labels[order[k]]
    np.testing.assert_allclose(decoded[0], pos, atol=TOL.float32)
    np.testing.assert_array_equal(decoded[1], states)


@pytest.mark.parametrize("space", ["kinect", "depth"])
@pytest.mark.parametrize("layout,bodies,timestamp", [("A", 1, False), ("A", 1, True), ("B", 6, False), ("B", 3, True)])
def test_encode_decode_round_trip(rng, layout, bodies, timestamp, space):
    cmap = ChannelMap.for_layout(layout, bodies, timestamp, space)
    assert cmap.space == space
    n = 7
    pos = rng.normal(1.0, 0.5, size=(n, cmap.bodies, 25, 3))
    states = rng.choice([0.0, 0.5, 1.0], size=(n, cmap.bodies, 25))
    ids = rng.integers(0, 1000, size=(n, cmap.bodies)) if layout == "B" else np.zeros((n, 1), dtype=np.int64)
    if layout == "B":
        ids[rng.random((n, cmap.bodies)) < 0.4] = -1
    pos[0, 0, 5] = np.nan  # a missing joint
    samples = cmap.encode(pos, states, ids, timestamps_ms=np.arange(n) * 33.0)
    assert samples.dtype == np.float32 and samples.shape == (n, cmap.channel_count)
    p2, s2, i2 = cmap.decode(samples)
    np.testing.assert_array_equal(i2, ids)
    present = ids >= 0
    np.testing.assert_allclose(p2[present], np.where(np.isnan(pos), np.nan, pos)[present], atol=1e-4, equal_nan=True)
    assert np.isnan(p2[~present]).all() and (s2[~present] == 0).all()
    if present[0, 0]:
        assert np.isnan(p2[0, 0, 5]).all() and s2[0, 0, 5] == 0.0
    if layout == "B":
        flags = cmap.body_flags(samples)
        assert ((flags & FLAG_TRACKED) != 0).tolist() == present.tolist()


def test_depth_variant_flags_and_units():
    chans = mocap_channels("A", space="depth")
    assert chans[0]["label"] == "SpineBase_U" and chans[0]["unit"] == "pixels" and chans[2]["unit"] == "meters"
    cmap = ChannelMap.from_channels(chans, "depth-node", space="depth")
    assert cmap.space == "depth"
    with pytest.raises(FormatError, match="depth-node"):
        ChannelMap.from_channels(chans, "depth-node", space="kinect")
    bad = [dict(c) for c in chans]
    bad[0]["unit"] = "meters"
    with pytest.raises(FormatError, match="pixels"):
        ChannelMap.from_channels(bad, "depth-node")


def _mutate(labels, types, i, label=None, ctype=None):
    labels, types = list(labels), list(types)
    if label is not None:
        labels[i] = label
    if ctype is not None:
        types[i] = ctype
    return labels, types


@pytest.mark.parametrize("case,match", [
    ("unknown", "not Kinect v2 joints"),
    ("wrong_type", "expected PositionY"),
    ("missing", "lacks channels"),
    ("duplicate", "two channels"),
    ("empty", "no channel labels"),
    ("mixed_prefix", "mixes"),
    ("no_tracking_id", "TrackingId"),
])
def test_mislabelled_headers_name_the_stream(case, match):
    labels, types, _ = _labels("A")
    if case == "unknown":
        labels, types = _mutate(labels, types, 5, label="Elbow_Left_Y")
    elif case == "wrong_type":
        labels, types = _mutate(labels, types, 1, ctype="PositionZ")
    elif case == "missing":
        labels, types = labels[:-4], types[:-4]
    elif case == "duplicate":
        labels, types = _mutate(labels, types, 4, label=labels[0])
    elif case == "empty":
        labels = [""] * 100
    elif case == "mixed_prefix":
        labels, types = _mutate(labels, types, 0, label="Body0_SpineBase_X")
    elif case == "no_tracking_id":
        labels, types, _ = _labels("B", 2)
        labels, types = labels[:-1], types[:-1]
    with pytest.raises(FormatError, match=match) as err:
        ChannelMap.from_header(labels, types, "node-7 stream")
    assert "node-7 stream" in str(err.value)


def test_decode_rejects_wrong_channel_count(rng):
    cmap = ChannelMap.for_layout("A")
    with pytest.raises(FormatError, match="100 channels"):
        cmap.decode(rng.normal(size=(3, 99)))


def test_all_zero_sample_is_an_absent_body():
    cmap = ChannelMap.for_layout("A", timestamp=True)
    samples = np.zeros((2, 101), dtype=np.float32)
    samples[:, 0] = 1.6e12
    pos, states, ids = cmap.decode(samples)
    assert (ids == -1).all() and np.isnan(pos).all() and (states == 0).all()


def test_finite_is_nan_to_num():
    """The decoder's fast NaN/inf replacement gives exactly np.nan_to_num's values."""
    from tracking.io.layout import _finite

    rng = np.random.default_rng(3)
    for _ in range(50):
        x = rng.normal(size=(4, 31)) * 10.0 ** rng.integers(0, 300)
        u = rng.random(x.shape)
        x[u < 0.2], x[(u > 0.2) & (u < 0.3)], x[(u > 0.3) & (u < 0.35)] = np.nan, np.inf, -np.inf
        for fill in (0.0, -1.0):
            assert np.array_equal(_finite(x, fill), np.nan_to_num(x, nan=fill))


@pytest.mark.parametrize("layout,bodies,timestamp", [("A", 1, False), ("A", 1, True), ("B", 6, False), ("B", 2, True)])
def test_decode_of_finite_samples_skips_nothing_that_matters(rng, layout, bodies, timestamp):
    """decode(all_finite=True), the live ingest's path for checked samples, gives what decode() gives."""
    cmap = ChannelMap.for_layout(layout, bodies, timestamp)
    for n in (1, 5):
        pos = rng.normal(1.0, 0.5, size=(n, cmap.bodies, 25, 3))
        pos[rng.random(pos.shape[:-1]) < 0.1] = 0.0             # joints sent as zeros
        states = rng.choice([0.0, 0.5, 1.0, 1.7], size=(n, cmap.bodies, 25))
        ids = rng.integers(-1, 1000, size=(n, cmap.bodies)) if layout == "B" else rng.integers(-1, 1, size=(n, 1))
        samples = cmap.encode(pos, states, ids).astype(np.float64)
        assert np.isfinite(samples).all()
        for a, b in zip(cmap.decode(samples), cmap.decode(samples, all_finite=True)):
            np.testing.assert_array_equal(a, b)
            assert a.dtype == b.dtype
