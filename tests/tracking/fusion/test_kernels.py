"""The fused filter step: numba kernel against its numpy twin, the numpy fallback of ParticleBank, offline equivalence."""

from dataclasses import dataclass, replace

import numpy as np
import pytest

from tests.tolerances import TOL
from tracking.fusion import kernels
from tracking.fusion.filter import ParticleBank, combine_observations
from tracking.fusion.offline import fuse_recording
from tracking.fusion.settings import FusionSettings

S = FusionSettings()


def _inputs(rng, n_j=6, p=512):
    x = (rng.normal(0, 0.03, (3, n_j, p)) + np.array([1.0, 2.0, 1.0])[:, None, None]).astype(np.float32)
    logw = rng.normal(0, 0.5, (n_j, p)).astype(np.float32)
    pool = rng.standard_normal(3 * p * 8, dtype=np.float32)
    offsets = rng.integers(0, pool.size - 3 * p + 1, n_j)
    sig = np.full(n_j, 0.01)
    drift = rng.normal(0, 0.005, (n_j, 3))
    mean = np.array([1.0, 2.0, 1.0]) + rng.normal(0, 0.01, (n_j, 3))
    a = np.linspace(0.0, 2.0, n_j) / (2 * 0.035 ** 2)         # joint 0 unobserved
    parent = np.array([1.0, 2.0, 1.3]) + np.zeros((n_j, 3))
    length = np.full(n_j, 0.3)
    b = np.where(np.arange(n_j) % 2 == 0, 1 / (2 * 0.025 ** 2), 0.0)
    live = np.ones(n_j, dtype=bool)
    live[-1] = False
    return x, logw, pool, offsets, sig, drift, mean, a, parent, length, b, live, rng.random(n_j)


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("use_max", [False, True])
@pytest.mark.parametrize("ess_fraction", [0.0, 0.5, 1.01])
def test_numba_kernel_matches_its_numpy_twin(rng, use_max, ess_fraction):
    args = _inputs(rng)
    n_j, p = args[1].shape
    results = []
    for step in (kernels.fused_step, kernels.fused_step_numpy):
        x, logw = args[0].copy(), args[1].copy()
        est, spread, res = np.zeros((n_j, 3)), np.zeros(n_j), np.zeros(n_j, dtype=bool)
        step(x, logw, *args[2:12], ess_fraction * p, args[12], use_max, est, spread, res)
        results.append((x, logw, est, spread, res))
    (x1, w1, e1, s1, r1), (x2, w2, e2, s2, r2) = results
    live = args[11]
    np.testing.assert_allclose(e1[live], e2[live], atol=TOL.float32)
    np.testing.assert_allclose(s1[live], s2[live], atol=TOL.float32)
    assert (r1 == r2).all()
    if ess_fraction == 0:
        assert not r1.any()
    if ess_fraction > 1:
        assert r1[live].all() and not r1[~live].any()
    # resampled particles: the same picks except where a cumulative weight ties a position within float rounding
    same = np.abs(x1 - x2).max(axis=0) < TOL.float32
    assert same.mean() > 0.99
    np.testing.assert_array_equal(x1[:, ~live], args[0][:, ~live])     # joints not live are untouched
    np.testing.assert_allclose(w1[~r1], w2[~r1], rtol=1e-5, atol=1e-3)
    assert (w1[r1] == 0).all()


def test_fast_exp_is_accurate_enough_for_weights():
    z = np.linspace(-39.0, 0.0, 20001).astype(np.float32)
    out = kernels.exp_nonpositive_numpy(z)
    np.testing.assert_allclose(out, np.exp(z.astype(np.float64)), rtol=1e-4)
    assert kernels.exp_nonpositive_numpy(np.array([-500.0], dtype=np.float32))[0] > 0   # clamped, never 0/NaN


def _converge(settings, rng, steps=30):
    bank = ParticleBank(3, 1024, rng, settings)
    truth = np.array([[1.0, 1.0, 1.0], [2.0, 1.5, 0.5], [1.0, 1.0, 1.3]])
    bank.initialise(np.ones(3, dtype=bool), truth + 0.08, 0.05)
    parent = np.full((3, 3), np.nan)
    parent[2] = truth[0]
    lengths = np.array([np.nan, np.nan, 0.3])
    for _ in range(steps):
        obs = truth[None] + rng.normal(0, 0.02, (4, 3, 3))
        mean, total = combine_observations(obs, np.ones((4, 3)))
        est, sigma = bank.fused_step(np.full(3, 0.005), None, mean, total, 0.035, parent, lengths, 0.01)
    return est, sigma, bank


@pytest.mark.parametrize("have_numba", [True, False])
def test_fused_step_converges_with_kernel_and_with_numpy_fallback(rng, monkeypatch, have_numba):
    if have_numba and not kernels.HAVE_NUMBA:
        pytest.skip("numba not installed")
    monkeypatch.setattr(kernels, "HAVE_NUMBA", have_numba)
    est, sigma, bank = _converge(S, rng)
    truth = np.array([[1.0, 1.0, 1.0], [2.0, 1.5, 0.5], [1.0, 1.0, 1.3]])
    assert np.linalg.norm(est - truth, axis=1).max() < 0.02
    assert (sigma > 0.001).all() and (sigma < 0.03).all()
    assert bank.resample_count > 0
    # the bone term holds joint 2 on the sphere of radius 0.3 around joint 0
    assert abs(np.linalg.norm(est[2] - truth[0]) - 0.3) < 0.02
    np.testing.assert_allclose(bank.weights.sum(axis=1), 1.0, atol=1e-6)


def test_fused_step_leaves_joints_that_are_not_live_alone(rng):
    bank = ParticleBank(2, 256, rng, S)
    bank.initialise(np.ones(2, dtype=bool), np.zeros((2, 3)), 0.05)
    before = bank.x[:, 1].copy()
    est, sigma = bank.fused_step(np.full(2, 0.01), None, np.zeros((2, 3)), np.ones(2), 0.035, live=np.array([True, False]))
    np.testing.assert_array_equal(bank.x[:, 1], before)
    assert np.isfinite(est[0]).all() and np.isnan(est[1]).all() and np.isinf(sigma[1])


@dataclass
class _Recording:
    tracks: list
    path: str = "<simulated>"


def test_offline_kernel_and_numpy_paths_give_the_same_statistics(monkeypatch):
    from tracking.sim.session import simulate_session

    session = simulate_session("walking", duration=2.5, seed=3)
    settings = replace(S, reference_particles=64)
    errors = []
    for have in ([True, False] if kernels.HAVE_NUMBA else [False]):
        monkeypatch.setattr(kernels, "HAVE_NUMBA", have)
        traj = fuse_recording(_Recording(session.tracks), session.calibration_used, settings, particles=256,
                              rng=np.random.default_rng(0))
        err = np.linalg.norm(traj.positions - session.truth.at(traj.times), axis=-1)[10:-5]
        errors.append(np.nanmean(err))
        assert np.nanmean(err) < 0.06
    assert max(errors) - min(errors) < 0.01


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("estimate, unseen", [("mean", ()), ("max_weight", ()), ("mean", ("ThumbLeft", "ThumbRight"))])
def test_offline_wavefront_step_gives_the_python_loop_result(monkeypatch, estimate, unseen):
    from tracking.sim.session import simulate_session
    from tracking.skeleton import JOINT_INDEX

    session = simulate_session("marching", duration=2.0, seed=5)
    tracks = session.tracks
    if unseen:   # joints no sensor ever reports (both sides: mirroring swaps them): never placed, never all initialised
        tracks = []
        for tr in session.tracks:
            pos = np.array(tr.positions, dtype=np.float64)
            pos[:, :, [JOINT_INDEX[n] for n in unseen]] = np.nan
            tracks.append(replace(tr, positions=pos))
    settings = replace(S, reference_particles=64, estimate=estimate)
    out = []
    for wavefront in (kernels.wavefront_step, None):
        monkeypatch.setattr(kernels, "wavefront_step", wavefront)
        out.append(fuse_recording(_Recording(tracks), session.calibration_used, settings, particles=128,
                                  rng=np.random.default_rng(1)))
    assert np.isfinite(out[0].positions).all(axis=-1).mean() > 0.85
    for name in unseen:
        assert np.isnan(out[0].positions[:, JOINT_INDEX[name]]).all()
    np.testing.assert_array_equal(out[0].positions, out[1].positions)
    np.testing.assert_array_equal(out[0].sigma, out[1].sigma)
    np.testing.assert_array_equal(out[0].coasting, out[1].coasting)


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
def test_threaded_offline_wavefront_gives_the_serial_result():
    from tracking.sim.session import simulate_session

    session = simulate_session("walking", duration=1.0, seed=6)
    out = [fuse_recording(_Recording(session.tracks), session.calibration_used, replace(S, reference_particles=64, offline_threads=threads),
                          particles=64, rng=np.random.default_rng(2)) for threads in (1, 2)]
    assert kernels.wavefront_for_threads(2) is kernels.wavefront_step_parallel or kernels.numba.config.NUMBA_NUM_THREADS < 2
    assert np.isfinite(out[0].positions).all(axis=-1).mean() > 0.8
    np.testing.assert_array_equal(out[0].positions, out[1].positions)
    np.testing.assert_array_equal(out[0].sigma, out[1].sigma)


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
def test_parallel_kernel_gives_the_serial_result(rng):
    args = _inputs(rng, n_j=4, p=128)
    out = []
    for step in (kernels.step_for_threads(1), kernels.step_for_threads(2)):
        x, logw = args[0].copy(), args[1].copy()
        est, spread, res = np.zeros((4, 3)), np.zeros(4), np.zeros(4, dtype=bool)
        step(x, logw, *args[2:12], 0.9 * 128, args[12], False, est, spread, res)
        out.append((x, est, spread, res))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_allclose(out[0][1], out[1][1], atol=TOL.exact)
    assert (out[0][3] == out[1][3]).all()
    assert kernels.step_for_threads(1) is kernels.fused_step
