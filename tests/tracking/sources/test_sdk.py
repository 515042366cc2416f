"""SDK body frames → SkeletonFrames → stream samples (layouts A/B, Kinect and depth space)."""

import uuid

import numpy as np
import pytest

from calibration.backproject import backproject
from calibration.frames import K_TO_CV
from tests.tolerances import TOL
from tracking.errors import FormatError
from tracking.io.layout import ChannelMap
from tracking.sim.layout import default_layout
from tracking.skeleton import JOINT_NAMES, SkeletonFrame
from tracking.sources.sdk import BodyTrackerSDK, TrackingIdMap, bodies_to_frames, body_to_frame, frame_to_body, kinect_to_depth_space


def make_body(rng, tracking_id=72057594037928517, states=None):
    pos = rng.uniform([-0.5, -0.8, 1.5], [0.5, 0.8, 3.5], size=(25, 3))
    states = np.full(25, 2) if states is None else states
    joints = {name: {"Position": {"X": p[0], "Y": p[1], "Z": p[2]}, "TrackingState": int(s)} for name, p, s in zip(JOINT_NAMES, pos, states)}
    return {"TrackingId": tracking_id, "IsTracked": True, "IsRestricted": True, "ClippedEdges": 8, "Joints": joints}, pos


def test_body_converts_positions_states_ids_and_flags(rng):
    states = np.full(25, 2)
    states[3], states[7] = 1, 0
    body, pos = make_body(rng, states=states)
    ids = TrackingIdMap()
    f = body_to_frame(body, "kinect_1", 12.5, ids)
    np.testing.assert_allclose(f.positions[states > 0], pos[states > 0], atol=TOL.exact)
    assert np.isnan(f.positions[7]).all() and f.states[7] == 0.0 and f.states[3] == 0.5 and f.states[0] == 1.0
    assert f.body_id == 1 and f.time == 12.5 and f.sensor == "kinect_1"
    assert f.extras["body_flags"] == 2 | (8 << 2)  # restricted + clipped bottom
    assert body_to_frame({**body, "TrackingId": 5}, "kinect_1", 0.0, ids).body_id == 2
    assert body_to_frame(body, "kinect_1", 0.0, ids).body_id == 1  # same SDK id → same small id


def test_layout_b_round_trip_of_two_bodies(rng):
    a, _ = make_body(rng, 111)
    b, _ = make_body(rng, 222)
    frames = bodies_to_frames([a, {"IsTracked": False, "Joints": {}}, b], "k", 1.0, TrackingIdMap())
    assert [f.body_id for f in frames] == [1, 2]
    cmap = ChannelMap.for_layout("B")
    pos = np.full((1, 6, 25, 3), np.nan)
    st = np.zeros((1, 6, 25))
    ids = np.full((1, 6), -1)
    flags = np.zeros((1, 6), dtype=np.int64)
    for k, f in enumerate(frames):
        pos[0, k], st[0, k], ids[0, k], flags[0, k] = f.positions, f.states, f.body_id, f.extras["body_flags"]
    sample = cmap.encode(pos, st, ids, flags)
    p2, s2, i2 = cmap.decode(sample)
    np.testing.assert_allclose(p2[0, :2], pos[0, :2], atol=TOL.float32)
    assert list(i2[0]) == [1, 2, -1, -1, -1, -1]
    assert cmap.body_flags(sample)[0, 0] == 1 | frames[0].extras["body_flags"]


def test_depth_space_from_intrinsics_backprojects_to_the_same_point(rng):
    cam = default_layout().cameras[0]
    body, pos = make_body(rng)
    f = body_to_frame(body, cam.name, 0.0, space="depth", matrix=cam.matrix, distortions=cam.distortions)
    assert f.frame == "depth"
    back = backproject(cam, f.positions[:, :2], f.positions[:, 2]) @ K_TO_CV.T  # camera → Kinect axes
    np.testing.assert_allclose(back, pos, atol=TOL.position_m)
    # the SDK's own CoordinateMapper output wins when every joint has it
    for joint in body["Joints"].values():
        joint["DepthPosition"] = {"X": 100.0, "Y": 50.0}
    g = body_to_frame(body, cam.name, 0.0, space="depth")
    np.testing.assert_allclose(g.positions[:, :2], 100.0 * np.array([1.0, 0.5]) + 0 * g.positions[:, :2], atol=TOL.exact)
    assert np.isnan(kinect_to_depth_space(np.array([[0.0, 0.0, -1.0]]), cam.matrix, cam.distortions)).all()


@pytest.mark.parametrize("mutate, message", [
    (lambda b: b["Joints"].update({"Tail": {"Position": {"X": 0, "Y": 0, "Z": 0}, "TrackingState": 2}}), "unknown joint 'Tail'"),
    (lambda b: b["Joints"]["Head"].update({"TrackingState": 7}), "TrackingState 7"),
    (lambda b: b["Joints"]["Head"].update({"Position": {"X": 1.0}}), "position has 1 values"),
    (lambda b: b["Joints"]["Head"].pop("Position"), "no X, Y, Z position"),
    (lambda b: b.pop("Joints"), "no Joints"),
])
def test_malformed_sdk_bodies_are_named(rng, mutate, message):
    body, _ = make_body(rng)
    mutate(body)
    with pytest.raises(FormatError, match=message):
        body_to_frame(body, "kinect_3", 0.0)


def test_depth_without_intrinsics_is_refused(rng):
    body, _ = make_body(rng)
    with pytest.raises(FormatError, match="intrinsics"):
        body_to_frame(body, "kinect_3", 0.0, space="depth")


def test_frame_to_body_inverse_and_protocol(rng):
    pos = rng.normal(size=(25, 3))
    states = np.where(rng.random(25) > 0.3, 1.0, 0.5)
    frame = SkeletonFrame(3.0, "k", 1, pos, states)
    back = body_to_frame(frame_to_body(frame), "k", 3.0)
    np.testing.assert_allclose(back.positions, pos, atol=TOL.exact)
    np.testing.assert_array_equal(back.states, states)

    class Fake:
        serial = "abc"

        def open(self): ...

        def read(self, timeout): return None

        def close(self): ...

    assert isinstance(Fake(), BodyTrackerSDK)


def test_outlet_encodes_sdk_frames(rng):
    from tracking.sources.outlet import MocapOutlet

    body, pos = make_body(rng)
    frame = body_to_frame(body, "k", 0.0)
    out = MocapOutlet(f"enc-{uuid.uuid4().hex[:8]}", layout="A")
    sample = out.encode([frame])
    p, s, ids = out.channel_map.decode(sample[None])
    np.testing.assert_allclose(p[0, 0], pos, atol=TOL.float32)
    with pytest.raises(FormatError, match="depth-space"):
        MocapOutlet(f"enc-{uuid.uuid4().hex[:8]}", space="depth").encode([frame])
    # layout A carries one body: with two, the one seen best goes out
    half = SkeletonFrame(0.0, "k", 2, np.where(np.arange(25)[:, None] < 10, pos, np.nan), np.ones(25))
    p2, _, _ = out.channel_map.decode(out.encode([half, frame])[None])
    np.testing.assert_allclose(p2[0, 0], pos, atol=TOL.float32)
    out.close()


def test_depth_variant_lands_where_the_kinect_space_frame_does():
    from tracking.fusion.align import frame_to_world
    from tracking.sources.node import pattern_source, to_depth_space

    cam = default_layout().cameras[2]
    frame = next(pattern_source(cam.name)).frames[0]
    depth = to_depth_space([frame], cam.matrix, cam.distortions)[0]
    np.testing.assert_allclose(frame_to_world(depth, cam).positions, cam.kinect_to_world(frame.positions), atol=TOL.position_m)
