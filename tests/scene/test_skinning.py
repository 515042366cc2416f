"""Skinning maths: rotations from a fused skeleton, bone-length scaling, fallbacks, weights, blend skinning."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from assets.models import avatar_rest, build_avatar
from scene.avatar import as_bone_array
from scene import skinning
from scene.skinning import PRIMARY_CHILD, Rig, skin_vertices, skin_weights, solve_pose, solve_pose_reference, swing
from tests.tolerances import TOL
from tracking.errors import FormatError
from tracking.skeleton import BONES, PARENT, Joint, bone_lengths

RIG = Rig(avatar_rest())


def _rigid(positions, R, t):
    return positions @ R.T + t


def test_rest_skeleton_gives_identity_matrices():
    pose = solve_pose(RIG, RIG.rest)
    np.testing.assert_allclose(pose.matrices, np.tile(np.eye(4), (25, 1, 1)), atol=1e-9)
    np.testing.assert_allclose(pose.joints, RIG.rest, atol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_rigidly_moved_skeleton_gives_that_rigid_motion_for_every_joint(seed):
    rng = np.random.default_rng(seed)
    R = Rotation.from_euler("zyx", [rng.uniform(-np.pi, np.pi), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)]).as_matrix()
    t = rng.uniform(-1, 1, 3)
    pose = solve_pose(RIG, _rigid(RIG.rest, R, t))
    for j in range(25):
        np.testing.assert_allclose(pose.rotations[j], R, atol=1e-6)
        np.testing.assert_allclose(pose.matrices[j][:3, :3], R, atol=1e-6)
        np.testing.assert_allclose(pose.matrices[j][:3, 3], t, atol=1e-6)


def test_elbow_flexion_is_a_swing_of_the_forearm_only():
    pos = RIG.rest.copy()
    elbow, wrist = int(Joint.ElbowRight), int(Joint.WristRight)
    # forearm of the right arm (along +x at rest) bent 90° forward (+y)
    for j in (wrist, int(Joint.HandRight), int(Joint.HandTipRight), int(Joint.ThumbRight)):
        d = RIG.rest[j] - RIG.rest[elbow]
        pos[j] = RIG.rest[elbow] + np.array([-d[1], d[0], d[2]])
    pose = solve_pose(RIG, pos)
    np.testing.assert_allclose(pose.rotations[int(Joint.ShoulderRight)], np.eye(3), atol=1e-9)
    np.testing.assert_allclose(pose.rotations[elbow] @ [1, 0, 0], [0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(pose.joints[wrist], pos[wrist], atol=1e-9)


def test_forward_kinematics_uses_the_calibrated_bone_lengths_and_measured_directions(rng):
    R = Rotation.from_euler("z", 0.7).as_matrix()
    measured = _rigid(RIG.rest, R, [0.3, -0.2, 0.0]) + rng.normal(0, 0.01, (25, 3))
    lengths = RIG.rest_lengths * rng.uniform(0.9, 1.1, 24)
    pose = solve_pose(RIG, measured, bone_lengths=lengths)
    np.testing.assert_allclose(bone_lengths(pose.joints), lengths, atol=1e-9)
    np.testing.assert_allclose(pose.joints[0], measured[0], atol=TOL.exact)
    # every owned segment points where the measurement points
    for j in range(25):
        c = PRIMARY_CHILD[j]
        if c >= 0:
            d_meas = measured[c] - measured[j]
            d_pose = pose.joints[c] - pose.joints[j]
            cos = d_meas @ d_pose / np.linalg.norm(d_meas) / np.linalg.norm(d_pose)
            assert cos > 1 - 1e-9
    # the stretched mesh still ends at the child joint: M_j maps rest child onto posed child
    for j in range(25):
        c = PRIMARY_CHILD[j]
        if c >= 0:
            np.testing.assert_allclose((pose.matrices[j] @ [*RIG.rest[c], 1])[:3], pose.joints[c], atol=1e-9)


def test_missing_joints_hold_the_previous_rotation_and_missing_root_holds_position():
    R = Rotation.from_euler("z", 1.0).as_matrix()
    first = solve_pose(RIG, _rigid(RIG.rest, R, [1, 0, 0]))
    pos = RIG.rest.copy()  # body turned back to rest, but the left forearm and the root are lost
    pos[[int(Joint.WristLeft), int(Joint.SpineBase)]] = np.nan
    second = solve_pose(RIG, pos, previous=first)
    np.testing.assert_allclose(second.rotations[int(Joint.ElbowLeft)], R, atol=1e-9)
    assert not second.known[int(Joint.ElbowLeft)]
    np.testing.assert_allclose(second.joints[0], first.joints[0], atol=TOL.exact)
    # without history the lost segment keeps its rest pose relative to its parent
    third = solve_pose(RIG, pos)
    np.testing.assert_allclose(third.rotations[int(Joint.ElbowLeft)], third.rotations[int(Joint.ShoulderLeft)], atol=1e-9)
    assert np.isfinite(third.matrices).all()


def test_twist_comes_from_the_hips_when_the_pelvis_turns_about_the_spine():
    axis = RIG.rest_directions[int(Joint.SpineBase)]
    R = Rotation.from_rotvec(0.5 * axis).as_matrix()  # pelvis and legs turned about the (unchanged) lower spine
    pos = RIG.rest.copy()
    lower = [int(j) for j in (Joint.HipLeft, Joint.HipRight, Joint.KneeLeft, Joint.KneeRight, Joint.AnkleLeft,
                              Joint.AnkleRight, Joint.FootLeft, Joint.FootRight)]
    pos[lower] = _rigid(RIG.rest[lower] - RIG.rest[0], R, RIG.rest[0])
    pose = solve_pose(RIG, pos)
    np.testing.assert_allclose(pose.rotations[int(Joint.SpineBase)], R, atol=1e-9)
    # coasting hips give no twist: swing only (identity here)
    coasting = np.zeros(25, bool)
    coasting[[int(Joint.HipLeft), int(Joint.HipRight)]] = True
    pose2 = solve_pose(RIG, pos, coasting=coasting)
    np.testing.assert_allclose(pose2.rotations[int(Joint.SpineBase)], np.eye(3), atol=1e-9)


def test_swing_maps_a_onto_b_including_opposite_vectors(rng):
    for _ in range(20):
        a, b = rng.normal(size=(2, 3))
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        R = swing(a, b)
        np.testing.assert_allclose(R @ a, b, atol=1e-9)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    a = np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(swing(a, -a) @ a, -a, atol=1e-9)


def test_weights_are_at_most_four_normalised_and_shared_half_half_at_joints():
    rest, geo, owner = build_avatar()
    rig = Rig(rest)
    joints, weights = skin_weights(geo.positions, owner, rig)
    assert joints.shape == weights.shape == (len(geo.positions), 4)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-9)
    assert (weights >= 0).all() and (joints >= 0).all() and (joints < 25).all()
    # a point exactly at the elbow, generated by either segment, is shared ½–½ between upper arm and forearm
    elbow = rest[int(Joint.ElbowLeft)]
    pts = np.array([elbow, elbow])
    j, w = skin_weights(pts, np.array([int(Joint.ShoulderLeft), int(Joint.ElbowLeft)]), rig)
    for row_j, row_w in zip(j, w):
        share = {int(k): 0.0 for k in row_j}
        for k, v in zip(row_j, row_w):
            share[int(k)] += v
        assert share[int(Joint.ShoulderLeft)] == pytest.approx(0.5)
        assert share[int(Joint.ElbowLeft)] == pytest.approx(0.5)


def test_blend_skinning_bends_the_mesh_smoothly_at_the_elbow():
    rest, geo, owner = build_avatar()
    rig = Rig(rest)
    joints, weights = skin_weights(geo.positions, owner, rig)
    pos = rest.copy()
    elbow = int(Joint.ElbowRight)
    for j in (int(Joint.WristRight), int(Joint.HandRight), int(Joint.HandTipRight), int(Joint.ThumbRight)):
        d = rest[j] - rest[elbow]
        pos[j] = rest[elbow] + np.array([-d[1], d[0], d[2]])
    pose = solve_pose(rig, pos)
    moved = skin_vertices(pose.matrices, geo.positions, joints, weights)
    # vertices far from the arm do not move; forearm vertices rotate; no vertex jumps further than the forearm length
    torso = owner == int(Joint.SpineMid)
    np.testing.assert_allclose(moved[torso], geo.positions[torso], atol=1e-9)
    shift = np.linalg.norm(moved - geo.positions, axis=1)
    assert shift.max() < 0.42 * np.sqrt(2)  # the hand tip, 0.41 m from the elbow, turns 90°
    # smoothness: neighbouring vertices of one triangle stay close (no tearing at the joint)
    tri = geo.indices
    edge_before = np.linalg.norm(geo.positions[tri[:, 0]] - geo.positions[tri[:, 1]], axis=1)
    edge_after = np.linalg.norm(moved[tri[:, 0]] - moved[tri[:, 1]], axis=1)
    assert (edge_after < 3 * edge_before + 0.02).all()


def test_bone_array_accepts_bone_lengths_objects_and_rejects_wrong_sizes():
    from tracking.fusion.bones import BoneLengths

    lengths = RIG.rest_lengths
    np.testing.assert_allclose(as_bone_array(BoneLengths(lengths)), lengths)
    np.testing.assert_allclose(as_bone_array(lengths), lengths)
    with pytest.raises(FormatError):
        as_bone_array(np.ones(10))
    assert len(BONES) == 24 and PARENT[0] == -1


def _compare(a, b) -> None:
    for x, y in ((a.rotations, b.rotations), (a.joints, b.joints), (a.matrices, b.matrices)):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.known, b.known)


@pytest.mark.skipif(skinning.solve_kernel is None, reason="numba not installed")
@pytest.mark.parametrize("seed", [0, 1])
def test_compiled_pose_solve_matches_the_numpy_reference(seed):
    """Noisy, partly missing, partly coasting skeletons with calibrated lengths and held rotations, frame after frame."""
    rng = np.random.default_rng(seed)
    prev_fast = prev_ref = None
    for k in range(40):
        R = Rotation.random(random_state=rng).as_matrix()
        pos = _rigid(RIG.rest + rng.normal(0, 0.03, RIG.rest.shape), R, rng.normal(0, 1, 3))
        pos[rng.random(25) < 0.1] = np.nan
        valid = rng.random(25) > 0.1 if k % 3 else None
        coasting = rng.random(25) < 0.2 if k % 2 else None
        lengths = None
        if k % 4:
            lengths = RIG.rest_lengths * rng.uniform(0.8, 1.2, len(BONES))
            lengths[rng.integers(len(BONES))] = np.nan
        if k == 20:
            pos[Joint.SpineBase] = np.nan  # root from the held pose
        fast = solve_pose(RIG, pos, valid, coasting=coasting, bone_lengths=lengths, previous=prev_fast)
        ref = solve_pose_reference(RIG, pos, valid, coasting=coasting, bone_lengths=lengths, previous=prev_ref)
        _compare(fast, ref)
        prev_fast, prev_ref = fast, ref


@pytest.mark.skipif(skinning.solve_kernel is None, reason="numba not installed")
def test_compiled_pose_solve_matches_the_reference_on_edge_cases():
    """A forearm folded back onto its rest direction (the half-turn swing), no root, nothing at all."""
    J = Joint
    folded = RIG.rest.copy()
    for j in (J.WristLeft, J.HandLeft, J.HandTipLeft, J.ThumbLeft):
        folded[j] = 2 * RIG.rest[J.ElbowLeft] - RIG.rest[j]
    no_root = RIG.rest.copy()
    no_root[J.SpineBase] = np.nan
    for pos in (folded, no_root, np.full((25, 3), np.nan)):
        _compare(solve_pose(RIG, pos), solve_pose_reference(RIG, pos))
    with pytest.raises(FormatError):
        solve_pose(RIG, np.zeros((24, 3)))


def test_pose_solve_without_numba_runs_the_reference(monkeypatch):
    pos = _rigid(RIG.rest, Rotation.from_euler("z", 30, degrees=True).as_matrix(), [0.5, 0, 0])
    monkeypatch.setattr(skinning, "solve_kernel", None)
    _compare(solve_pose(RIG, pos), solve_pose_reference(RIG, pos))
