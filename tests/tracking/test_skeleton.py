import numpy as np
import pytest

from tracking.errors import FormatError
from tracking.skeleton import (
    BONES, JOINT_NAMES, MIRROR, N_JOINTS, PARENT, ROOT, TREE_ORDER, Joint, SkeletonFrame, bone_lengths,
)


def test_joint_order_matches_the_sdk():
    assert N_JOINTS == 25
    assert JOINT_NAMES[0] == "SpineBase" and JOINT_NAMES[-1] == "ThumbRight"
    assert Joint.SpineShoulder == 20 and Joint.HandTipLeft == 21


def test_tree_is_rooted_at_spine_base_and_ordered_parent_first():
    assert PARENT[ROOT] == -1 and (PARENT >= 0).sum() == 24
    seen = set()
    for j in TREE_ORDER:
        assert PARENT[j] == -1 or PARENT[j] in seen
        seen.add(j)
    assert sorted(TREE_ORDER) == list(range(25))
    assert len(BONES) == 24


def test_mirror_is_an_involution_that_swaps_sides():
    assert (MIRROR[MIRROR] == np.arange(25)).all()
    assert MIRROR[Joint.KneeLeft] == Joint.KneeRight
    assert MIRROR[Joint.Head] == Joint.Head


def test_frame_checks_shapes_and_mirrors():
    pos = np.arange(75, dtype=float).reshape(25, 3)
    f = SkeletonFrame(1.0, "k1", 7, pos, np.ones(25))
    m = f.mirrored()
    assert np.allclose(m.positions[Joint.HandLeft], pos[Joint.HandRight])
    with pytest.raises(FormatError):
        SkeletonFrame(1.0, "k1", 0, np.zeros((24, 3)), np.ones(25))
    with pytest.raises(FormatError):
        SkeletonFrame(1.0, "k1", 0, pos, np.ones(25), frame="nowhere")


def test_valid_excludes_nan_and_untracked():
    pos = np.zeros((25, 3))
    pos[3] = np.nan
    st = np.ones(25)
    st[4] = 0
    v = SkeletonFrame(0.0, "k", 0, pos, st).valid
    assert not v[3] and not v[4] and v.sum() == 23


def test_bone_lengths():
    pos = np.zeros((25, 3))
    pos[Joint.SpineMid] = [0, 0, 0.3]
    assert bone_lengths(pos)[0] == pytest.approx(0.3)
    assert bone_lengths(np.zeros((10, 25, 3))).shape == (10, 24)
