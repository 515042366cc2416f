"""The compiled overlay kernels give exactly the numpy references' matrices (skeletons, cables)."""

from __future__ import annotations

import numpy as np
import pytest

from scene.overlay import segment_matrices, segment_matrices_reference, skeleton_matrices, skeleton_matrices_reference
from scene.overlay_kernel import HAVE_NUMBA
from tracking.skeleton import N_JOINTS

pytestmark = pytest.mark.skipif(not HAVE_NUMBA, reason="numba missing: the references run")


def test_skeletons_match_the_reference_with_missing_joints_and_degenerate_bones(rng):
    for trial in range(300):
        p = rng.normal(0.0, 0.5, (N_JOINTS, 3)) + [0.0, 0.0, 1.0]
        if trial % 3 == 1:
            p[rng.integers(0, N_JOINTS, 4)] = np.nan       # lost joints
        if trial % 5 == 2:
            p[3] = p[2]                                     # a zero-length bone
            p[8, 1:] = p[4, 1:]                             # a bone along world x (the other helper axis)
        valid = None if trial % 2 else rng.random(N_JOINTS) > 0.2
        joints, bones = skeleton_matrices(p, valid, 0.025, 0.012)
        ref_joints, ref_bones = skeleton_matrices_reference(p, valid, 0.025, 0.012)
        np.testing.assert_array_equal(joints, ref_joints)
        np.testing.assert_array_equal(bones, ref_bones)


def test_segments_match_the_reference(rng):
    starts = rng.normal(0.0, 1.0, (200, 3))
    vectors = rng.normal(0.0, 1.0, (200, 3))
    vectors[::7, 1:] = 0.0                                  # along x
    lengths = np.linalg.norm(vectors, axis=1)
    np.testing.assert_array_equal(segment_matrices(starts, vectors, lengths, 0.003),
                                  segment_matrices_reference(starts, vectors, lengths, 0.003))
    assert segment_matrices(starts[:0], vectors[:0], lengths[:0], 0.003).shape == (0, 4, 4)
