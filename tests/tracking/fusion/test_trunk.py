"""Trunk model: rigid fit, lean-dependent shape, back angle steadied against slow per-joint errors."""

import numpy as np

from tracking.analysis.angles import back_angle
from tracking.fusion.trunk import TRUNK, TrunkModel, apply_trunk_model, fit_trunk_model, kabsch, trunk_template
from tracking.sim.kinect import gauss_markov
from tracking.sim.motion import make_motion
from tests.tolerances import TOL
from tracking.skeleton import JOINT_INDEX

J = JOINT_INDEX


def _wobbly(exercise: str, seed: int):
    """Truth (T, 25, 3) and the same with a slow independent error per joint (1 cm, τ 1.5 s) plus white noise."""
    m = make_motion(exercise, duration=12.0, rate=30.0, seed=seed)
    rng = np.random.default_rng(seed)
    noisy = m.positions + gauss_markov(rng, m.times, (25, 3), 0.01, 1.5) + rng.normal(0, 0.003, m.positions.shape)
    return m.positions, noisy


def _back_err(est, truth):
    return float(np.nanmean(np.abs(back_angle(est) - back_angle(truth))))


def test_kabsch_recovers_a_rigid_motion():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(8, 3))
    a = np.radians(30)
    r = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    x = (src @ r.T + [1.0, 2.0, 0.5])[None]
    w = np.ones((1, 8))
    w[0, 3] = 0.0
    x[0, 3] = np.nan                      # a missing joint does not disturb the fit
    rr, t = kabsch(src, x, w)
    np.testing.assert_allclose(rr[0], r, atol=1e-9)
    np.testing.assert_allclose(t[0], [1.0, 2.0, 0.5], atol=1e-9)


def test_trunk_model_steadies_the_back_angle_when_upright_and_when_bending():
    for exercise in ("marching", "flexion"):
        before = after = 0.0
        for seed in (3, 4, 5):     # the slow error's own average over a 12 s take varies: judge three takes
            truth, noisy = _wobbly(exercise, seed)
            out = apply_trunk_model(noisy, fit_trunk_model(noisy))
            before += _back_err(noisy, truth)
            after += _back_err(out, truth)
            other = np.setdiff1d(np.arange(25), TRUNK)
            np.testing.assert_array_equal(out[:, other], noisy[:, other])   # limbs untouched
        assert after < 0.65 * before, exercise


def test_bending_needs_the_lean_dependent_shape():
    rigid = bending = 0.0
    for seed in (4, 5):
        truth, noisy = _wobbly("flexion", seed)
        rigid += _back_err(apply_trunk_model(noisy, trunk_template(noisy)), truth)
        bending += _back_err(apply_trunk_model(noisy, fit_trunk_model(noisy)), truth)
        assert np.abs(fit_trunk_model(noisy).slope).max() > 0.005
    assert bending < 0.85 * rigid


def test_weight_blends_and_sparse_poses_stay_as_fused():
    truth, noisy = _wobbly("walking", 5)
    model = fit_trunk_model(noisy)
    half = apply_trunk_model(noisy, model, 0.5)
    full = apply_trunk_model(noisy, model, 1.0)
    np.testing.assert_allclose(half, 0.5 * (noisy + full), atol=1e-12)
    sparse = noisy[:3].copy()
    sparse[:, TRUNK[:4]] = np.nan                       # 4 of 8 trunk joints left: below MIN_JOINTS
    np.testing.assert_array_equal(apply_trunk_model(sparse, model), sparse)
    one = noisy[10].copy()
    one[J["SpineMid"]] = np.nan                         # one missing trunk joint is filled by the fit
    assert np.isfinite(apply_trunk_model(one, model)[J["SpineMid"]]).all()
    assert fit_trunk_model(np.full((10, 25, 3), np.nan)) is None


def test_online_trunk_learns_then_steadies_real_time_poses():
    from tracking.fusion.trunk import OnlineTrunk

    before = after = 0.0
    for seed in (3, 4):
        truth, noisy = _wobbly("marching", seed)
        online = OnlineTrunk()
        t = np.arange(len(noisy)) / 30.0
        out = np.array([online.apply(float(ti), p) for ti, p in zip(t, noisy)])
        # nothing learnt before min_poses poses (one per 0.1 s): the first 0.9 s pass as fused, then the model acts
        np.testing.assert_array_equal(out[:27], noisy[:27])
        assert not np.allclose(out[31:60], noisy[31:60])
        before += _back_err(noisy[120:], truth[120:])
        after += _back_err(out[120:], truth[120:])
        batch = apply_trunk_model(noisy[200:201], online.model)[0]
        np.testing.assert_allclose(online.model.apply_one(noisy[200]), batch, atol=1e-9)
    assert after < 0.7 * before


def test_realtime_fusion_applies_the_trunk_model_to_its_output_only():
    from dataclasses import replace

    from tests.tracking.fusion.simple_sim import Effects, simulate
    from tracking.fusion.realtime import RealtimeFusion
    from tracking.fusion.settings import FusionSettings

    rec = simulate("standing", duration=5.0, seed=5, effects=Effects(outlier_rate=0.0, occlusion=False))
    s = replace(FusionSettings(), particles=128)
    plain = RealtimeFusion(rec.calibration, replace(s, trunk_model_realtime=False), np.random.default_rng(0))
    trunk = RealtimeFusion(rec.calibration, s, np.random.default_rng(0))
    _, (plains, trunks) = rec.run_realtime(plain, trunk, until=4.5)
    a, b = plains[-1], trunks[-1]
    other = np.setdiff1d(np.arange(25), TRUNK)
    np.testing.assert_allclose(b.positions[other], a.positions[other], atol=1e-12)
    assert np.abs(b.positions[TRUNK] - a.positions[TRUNK]).max() > 1e-5
    np.testing.assert_allclose(trunk._estimate, plain._estimate, atol=1e-12)


def test_staged_refit_is_the_whole_fit_bit_for_bit():
    from tracking.fusion.trunk import fit_trunk_model_stages, run_stages

    _, noisy = _wobbly("lifting", 6)
    noisy = noisy[::2].copy()                               # 180 poses: several Kabsch chunks per pass
    noisy[np.random.default_rng(0).random(noisy.shape[:2]) < 0.05] = np.nan
    whole = fit_trunk_model(noisy)
    refit = fit_trunk_model(noisy, previous=whole)
    for previous, expected in ((None, whole), (whole, refit)):
        stages = fit_trunk_model_stages(noisy, previous=previous, chunk=32)
        count = 0
        while True:
            try:
                next(stages)
                count += 1
            except StopIteration as done:
                staged = done.value
                break
        assert count >= 5
        np.testing.assert_array_equal(staged.mean, expected.mean)
        np.testing.assert_array_equal(staged.slope, expected.slope)
        whole_again = run_stages(fit_trunk_model_stages(noisy, previous=previous))
        np.testing.assert_array_equal(whole_again.mean, expected.mean)


def test_online_refit_runs_one_stage_per_pose_and_swaps_the_model_in_when_done():
    from tracking.fusion.trunk import OnlineTrunk

    _, noisy = _wobbly("lifting", 7)
    t = np.arange(len(noisy)) / 30.0
    staged, whole = OnlineTrunk(chunk=16), OnlineTrunk(chunk=None)
    swaps: dict[str, list] = {"staged": [], "whole": []}
    for n, (ti, p) in enumerate(zip(t, noisy)):
        models = staged.model, whole.model
        a, b = staged.apply(float(ti), p), whole.apply(float(ti), p)
        for name, online, old in (("staged", staged, models[0]), ("whole", whole, models[1])):
            if online.model is not old:
                swaps[name].append((n, online.model))
        if len(swaps["whole"]) <= 1:         # the first fit runs whole (same poses out until the first refit is due)
            np.testing.assert_array_equal(a, b)
    assert len(swaps["whole"]) >= 4 and len(swaps["staged"]) >= len(swaps["whole"]) - 1
    assert swaps["staged"][0][0] == swaps["whole"][0][0]
    for (n_s, m_s), (n_w, m_w) in zip(swaps["staged"][1:], swaps["whole"][1:]):
        assert n_w < n_s < n_w + 30                      # some poses later (one stage per pose), well before the next refit
        np.testing.assert_array_equal(m_s.mean, m_w.mean)  # the same model: the same snapshot, the same arithmetic
        np.testing.assert_array_equal(m_s.slope, m_w.slope)


def test_compiled_apply_one_is_the_numpy_one_to_rounding():
    from tracking.fusion import kernels

    if not kernels.HAVE_NUMBA:
        return
    truth, noisy = _wobbly("lifting", 8)
    model = fit_trunk_model(noisy)
    rng = np.random.default_rng(1)
    assert np.abs(model.slope).max() > 0
    for k in range(0, len(noisy), 3):
        p = noisy[k].copy()
        p[TRUNK[rng.random(8) < 0.3]] = np.nan                # some trunk joints missing, sometimes too many
        weight = float(rng.uniform(0.2, 1.0))
        a, b = model.apply_one(p, weight), model.apply_one_numpy(p, weight)
        assert np.array_equal(np.isnan(a), np.isnan(b))
        np.testing.assert_allclose(a, b, atol=TOL.exact, rtol=0)
        assert np.array_equal(a[~np.isin(np.arange(25), TRUNK)], p[~np.isin(np.arange(25), TRUNK)], equal_nan=True)


def test_horn_rotation_is_kabsch_to_rounding_incl_reflected_and_noisy_targets():
    from tracking.fusion import kernels
    from tracking.fusion.trunk import _kabsch_one, _kabsch_one_loops

    if not kernels.HAVE_NUMBA:
        return
    rng = np.random.default_rng(4)
    for i in range(300):
        src = rng.normal(0, 0.2, (8, 3))
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w0, x, y, z = q
        rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w0 * z), 2 * (x * z + w0 * y)],
                        [2 * (x * y + w0 * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w0 * x)],
                        [2 * (x * z - w0 * y), 2 * (y * z + w0 * x), 1 - 2 * (x * x + y * y)]])
        target = src @ rot.T + rng.normal(0, 0.3 if i % 3 == 0 else 0.01, (8, 3)) + rng.normal(0, 1, 3)
        if i % 7 == 0:
            target = -target                                  # a reflection: the best proper rotation is still found
        w = rng.random(8)
        w /= w.sum()
        r_ref, t_ref = _kabsch_one(src, target, w)
        r, t = np.zeros((3, 3)), np.zeros(3)
        _kabsch_one_loops(src, target, w, r, t)
        np.testing.assert_allclose(r, r_ref, atol=TOL.exact, rtol=0)
        np.testing.assert_allclose(t, t_ref, atol=TOL.exact, rtol=0)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=TOL.exact)
        assert np.linalg.det(r) > 0


def test_a_slope_learnt_on_a_slight_lean_is_not_carried_to_a_deep_bow():
    """A model fitted on the first few degrees of a bend (what real time has learnt when a bow starts) holds its
    shape at the leans it saw and fades out beyond them: the bow's back angle stays as fused, not bent by decimetres."""
    truth, noisy = _wobbly("flexion", 4)
    lean = 90.0 - back_angle(truth)
    slight = np.flatnonzero((lean > 2.0) & (lean < 10.0))
    model = fit_trunk_model(noisy[slight])
    assert model is not None and np.abs(model.slope).max() > 0.005
    lo, hi = np.degrees(model.lean_range)
    assert hi < 15.0
    deep = np.flatnonzero(lean > hi + 12.0)
    assert deep.size > 10
    out = apply_trunk_model(noisy[deep], model)
    np.testing.assert_allclose(out, noisy[deep], atol=1e-9)        # beyond the range + the fade: as fused
    unclamped = apply_trunk_model(noisy[deep], TrunkModel(model.mean, model.slope))
    assert _back_err(unclamped, truth[deep]) > 2 * _back_err(out, truth[deep])
    from tracking.fusion import kernels

    if kernels.HAVE_NUMBA:     # the compiled real-time apply holds and fades the same way
        for k in deep[::5]:
            np.testing.assert_allclose(model.apply_one(noisy[k]), model.apply_one_numpy(noisy[k]), atol=TOL.exact, rtol=0)
            np.testing.assert_allclose(model.apply_one(noisy[k]), out[list(deep).index(k)], atol=1e-9)
