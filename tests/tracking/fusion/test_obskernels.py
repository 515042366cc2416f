"""The compiled real-time paths (obskernels, the one-frame clean) against the numpy functions they replace: the same numbers, bit for bit."""

import numpy as np
import pytest

from tests.tolerances import TOL
from tests.tracking.fusion.simple_sim import TEMPLATE
from tracking.fusion import obskernels
from tracking.fusion.correspondence import LEG_SWAP, body_distance
from tracking.fusion.realtime import CONSENSUS_MIN, RealtimeFusion
from tracking.fusion.settings import FusionSettings
from tracking.skeleton import INFERRED, MIRROR, NOT_TRACKED, TRACKED

pytestmark = pytest.mark.skipif(not obskernels.HAVE_NUMBA, reason="numba not installed (the numpy path runs)")


def _bodies(rng, k, reference):
    """k noisy skeletons near ``reference``: some mirrored, some with the legs swapped, joints missing or inferred."""
    pos = reference[None] + rng.normal(0, 0.03, (k, 25, 3))
    for i in range(k):
        if rng.random() < 0.35:
            pos[i] = pos[i][MIRROR]
        if rng.random() < 0.35:
            pos[i] = pos[i][LEG_SWAP]
    pos[rng.random((k, 25)) < 0.15] = np.nan
    states = rng.choice([NOT_TRACKED, INFERRED, TRACKED, TRACKED, TRACKED], (k, 25)).astype(np.float64)
    states[np.isnan(pos).any(axis=-1)] = NOT_TRACKED
    if rng.random() < 0.1:
        pos[0] = np.nan
    return pos, states


def _fusion(settings):
    from tests.tracking.fusion.simple_sim import default_calibration

    return RealtimeFusion(default_calibration(), settings, np.random.default_rng(0))


@pytest.mark.parametrize("leg_check", [True, False])
def test_observe_matches_the_numpy_path(rng, leg_check):
    settings = FusionSettings(leg_swap_check=leg_check)
    fusion = _fusion(settings)
    params = obskernels.observation_params(settings, CONSENSUS_MIN)
    flips = 0
    for trial in range(150):
        k = int(rng.integers(1, 5))
        reference = TEMPLATE + [1.5, 1.5, 0.0] + rng.normal(0, 0.01, (25, 3))
        if trial % 10 == 0:
            reference[rng.random(25) < 0.2] = np.nan
        pos, st = _bodies(rng, k, reference)
        slack = rng.uniform(0, 0.1, 25) if trial % 2 else np.zeros(25)
        sensors = rng.uniform(-0.5, 3.5, (k, 3))
        previous = rng.random((k, 25))
        q_ref, m_ref, p_ref, s_ref = fusion._judge(pos.copy(), st.copy(), reference, slack, sensors, previous)
        quality, mirrored, judge = np.zeros((k, 25)), np.zeros(k, dtype=bool), np.zeros((25, 3))
        p, s = pos.copy(), st.copy()
        obskernels.observe(p, s, reference, slack, sensors, previous, params, quality, mirrored, judge)
        flips += int(mirrored.sum())
        assert np.array_equal(mirrored, m_ref)
        assert np.array_equal(p, p_ref, equal_nan=True) and np.array_equal(s, s_ref)
        assert np.array_equal(quality, q_ref), np.abs(quality - q_ref).max()
    assert flips > 20   # the mirror branch was exercised


def test_body_distances_match_the_numpy_path(rng):
    reference = TEMPLATE + [1.5, 1.5, 0.0]
    for _ in range(100):
        n = int(rng.integers(1, 7))
        cands = reference[None] + rng.normal(0, 0.05, (n, 25, 3)) + rng.normal(0, 0.5, (n, 1, 3))
        cands[rng.random((n, 25)) < 0.3] = np.nan
        cands[rng.random(n) < 0.2] = np.nan
        flip = rng.random(n) < 0.3
        cands[flip] = cands[flip][:, MIRROR]
        out = np.zeros(n)
        obskernels.body_distances(cands, reference, out)
        assert np.array_equal(out, body_distance(cands, reference))


def test_one_frame_clean_matches_the_batch_path(rng):
    from tracking.fusion import inputs
    from tracking.fusion.inputs import RoomBounds, SkipLog, clean_joints

    bounds = RoomBounds(np.array([-1.5, -1.5, -0.3]), np.array([4.5, 4.5, 2.6]))
    for trial in range(200):
        pos = rng.uniform(-2.5, 5.0, (25, 3))
        pos[rng.random((25, 3)) < 0.05] = np.nan
        pos[rng.random((25, 3)) < 0.02] = np.inf * rng.choice([-1, 1])
        if trial % 3 == 0:
            pos = rng.uniform(0.0, 2.0, (25, 3))          # the usual frame: everything finite and inside
        states = rng.choice([NOT_TRACKED, INFERRED, TRACKED], 25).astype(np.float64)
        states[rng.random(25) < 0.05] = rng.choice([np.nan, np.inf, -np.inf])
        log_a, log_b = SkipLog(), SkipLog()
        a = clean_joints(pos, states, bounds, log_a, "k")
        inputs.HAVE_NUMBA = False
        try:
            b = clean_joints(pos, states, bounds, log_b, "k")
        finally:
            inputs.HAVE_NUMBA = True
        assert np.array_equal(a[0], b[0], equal_nan=True) and np.array_equal(a[1], b[1])
        assert log_a.counts == log_b.counts


@pytest.mark.parametrize("changes", [{}, {"estimate": "max_weight", "ess_threshold": 0.6}, {"bone_constraint": False, "online_bones": False},
                                     {"calibrated_bones": True}])
def test_compiled_step_is_the_numpy_step_bit_for_bit(changes):
    from dataclasses import replace

    from tests.tracking.fusion.simple_sim import TEMPLATE, Effects, simulate
    from tracking.fusion.bones import BoneLengths
    from tracking.skeleton import bone_lengths

    changes = dict(changes)
    bones = BoneLengths(bone_lengths(TEMPLATE)) if changes.pop("calibrated_bones", False) else None
    rec = simulate("marching", duration=4.0, seed=3, effects=Effects(drop_rate=0.2, other_person=True))
    settings = replace(FusionSettings(), particles=128, online_bones_after=10, **changes)
    numpy_step = RealtimeFusion(rec.calibration, settings, np.random.default_rng(0), bones=bones)
    compiled = RealtimeFusion(rec.calibration, settings, np.random.default_rng(0), bones=bones)
    assert compiled._compiled
    numpy_step._compiled = False
    _, (a, b) = rec.run_realtime(numpy_step, compiled, rate=45.0)
    for x, y in zip(a, b):
        for field in ("positions", "sigma", "coasting", "quality"):
            assert np.array_equal(getattr(x, field), getattr(y, field), equal_nan=True), field
    assert np.array_equal(numpy_step._velocity, compiled._velocity) and np.array_equal(numpy_step._last_observed, compiled._last_observed)
    assert numpy_step.bank.resample_count == compiled.bank.resample_count > 0
    assert np.array_equal(numpy_step.online_bones.sum, compiled.online_bones.sum)
    assert np.array_equal(numpy_step.online_bones.count, compiled.online_bones.count)
    assert (compiled.online_bones.count.max() > 10) == (settings.online_bones and bones is None)
    assert np.isfinite(b[-1].positions).all()


def test_not_a_knot_spline_is_scipys_cubic_spline(rng):
    """The offline resampling's compiled spline against scipy's CubicSpline (the curve it stands in for), on uneven
    sampling with long gaps, 4 to 300 knots, several columns, evaluated inside and just outside the knots."""
    from scipy.interpolate import CubicSpline

    for _ in range(60):
        n = int(rng.integers(4, 300))
        step = rng.uniform(0.01, 0.05, n) * np.where(rng.random(n) < 0.05, 40.0, 1.0)   # dropped frames and gaps
        x = 1000.0 + np.cumsum(step)
        y = rng.normal(0, 1.0, (n, int(rng.integers(1, 20))))
        xq = np.sort(rng.uniform(x[0] - 0.05, x[-1] + 0.05, 200))
        out = np.zeros((len(xq), y.shape[1]))
        obskernels.not_a_knot_spline(x, y, xq, out)
        np.testing.assert_allclose(out, CubicSpline(x, y, axis=0)(xq), rtol=0, atol=TOL.exact)


def test_spline_resample_is_the_same_with_and_without_the_kernel(rng, monkeypatch):
    """offline.spline_resample through the kernel (obskernels.resample_joints) and through its numpy loop with scipy's
    CubicSpline (the path without numba): the same grid values, gaps, short joints and grid times on samples included."""
    from tracking.fusion import offline

    times = np.cumsum(rng.uniform(0.025, 0.04, 400))
    times[200:] += 0.5                                              # a gap longer than max_gap
    pos = np.cumsum(rng.normal(0, 0.01, (400, 25, 3)), axis=0)
    quality = rng.uniform(0.0, 1.0, (400, 25))
    pos[rng.random((400, 25)) < 0.05] = np.nan
    quality[:, 5] = 0.0
    quality[[10, 11, 12], 5] = 1.0                                  # three usable samples: linear, not a spline
    quality[:, 6] = 0.0
    quality[[20, 21], 6] = 1.0                                      # two
    quality[:, 7] = 0.0                                             # none
    pos[[10, 11, 12], 5] = pos[[20, 21], 6] = 0.5
    grid = np.union1d(np.arange(times[0], times[-1], 1 / 30), times[::7])   # some grid times are sample times
    compiled = offline.spline_resample(times, pos, quality, grid, 0.3, 0.2)
    monkeypatch.setattr(obskernels, "HAVE_NUMBA", False)
    reference = offline.spline_resample(times, pos, quality, grid, 0.3, 0.2)
    for a, b in zip(compiled, reference):
        np.testing.assert_allclose(a, b, rtol=0, atol=TOL.exact)
    assert np.isnan(compiled[0]).any() and np.isfinite(compiled[0]).mean() > 0.5
    assert np.isfinite(compiled[0][:, 5]).any() and np.isfinite(compiled[0][:, 6]).any() and np.isnan(compiled[0][:, 7]).all()
