"""The vectorised particle filter: likelihoods, bone constraint, resampling, estimate, noise pool."""

from dataclasses import replace

import numpy as np
import pytest

from tracking.fusion.filter import (
    NoisePool,
    ParticleBank,
    bone_loglik,
    combine_observations,
    effective_sample_size,
    gaussian_loglik,
    normalise,
    stratified_resample,
    student_loglik,
    systematic_resample,
    transition_sigma,
)
from tracking.fusion.settings import FusionSettings

S = FusionSettings()


@pytest.mark.parametrize("resampler", [systematic_resample, stratified_resample])
def test_resampling_keeps_particles_in_proportion_to_weight(resampler, rng):
    p = 2000
    w = rng.random((3, p)) ** 4
    w[2] = 0.0
    w[2, 17] = 1.0
    w /= w.sum(axis=1, keepdims=True)
    counts = np.zeros((3, p))
    for _ in range(20):
        idx = resampler(w, rng)
        assert idx.shape == (3, p) and idx.min() >= 0 and idx.max() < p
        for r in range(3):
            counts[r] += np.bincount(idx[r], minlength=p)
    assert (idx[2] == 17).all()
    # heavy particles are copied about P·w times on average
    heavy = w[0] > 5.0 / p
    np.testing.assert_allclose(counts[0][heavy] / 20, p * w[0][heavy], rtol=0.35)


def test_systematic_resampling_copies_each_particle_floor_or_ceil_times(rng):
    w = normalise(rng.normal(size=(2, 500)))
    idx = systematic_resample(w, rng)
    counts = np.stack([np.bincount(row, minlength=500) for row in idx])
    assert (np.abs(counts - 500 * w) < 1.0 + 1e-9).all()


def test_effective_sample_size():
    p = 100
    np.testing.assert_allclose(effective_sample_size(np.full((2, p), 1 / p)), [p, p])
    one = np.zeros((1, p))
    one[0, 3] = 1
    assert effective_sample_size(one)[0] == pytest.approx(1.0)


def test_collapsed_gaussian_equals_sum_over_sensors(rng):
    x = rng.normal(0, 0.1, (3, 2, 50)).astype(np.float32)
    obs = rng.normal(0, 0.05, (4, 2, 3))
    q = rng.random((4, 2))
    mean, total = combine_observations(obs, q)
    collapsed = gaussian_loglik(x, mean, total, 0.03)
    direct = sum(-q[k][:, None] * ((x - obs[k].T[:, :, None]) ** 2).sum(0) / (2 * 0.03 ** 2) for k in range(4))
    diff = collapsed - direct  # equal up to a constant per joint
    np.testing.assert_allclose(diff - diff[:, :1], 0, atol=2e-2 * np.abs(direct).max() * 1e-3 + 1e-3)


def test_missing_observations_give_no_information():
    obs = np.full((2, 3, 3), np.nan)
    obs[0, 0] = [1, 2, 3]
    mean, total = combine_observations(obs, np.ones((2, 3)))
    np.testing.assert_allclose(mean[0], [1, 2, 3])
    assert np.isnan(mean[1:]).all() and total.tolist() == [1, 0, 0]
    x = np.zeros((3, 3, 10), dtype=np.float32)
    assert (gaussian_loglik(x, mean, total, 0.03)[1:] == 0).all()
    assert (student_loglik(x, obs, np.ones((2, 3)), 0.03, 4.0)[1:] == 0).all()


def test_student_likelihood_is_robust_to_an_outlier(rng):
    x = np.zeros((3, 1, 2), dtype=np.float32)
    x[0, 0, 1] = 0.5  # particle 1 sits on the outlier
    obs = np.zeros((3, 1, 3))
    obs[2, 0, 0] = 0.5
    q = np.ones((3, 1))
    robust = student_loglik(x, obs, q, 0.03, 4.0)[0]
    mean, total = combine_observations(obs, q)
    gauss = gaussian_loglik(x, mean, total, 0.03)[0]
    assert robust[0] > robust[1]  # two sensors agree on 0, one outlier at 0.5
    assert gauss[1] < gauss[0]


def test_bone_constraint_pulls_particles_onto_the_parent_sphere(rng):
    bank = ParticleBank(1, 4000, rng, replace(S, noise_pool=0))
    parent = np.array([[0.0, 0.0, 1.0]])
    bank.initialise(np.array([True]), np.array([[0.3, 0.0, 1.0]]), 0.15)
    ll = bone_loglik(bank.x, parent, np.array([0.25]), 0.01)
    w = bank.weigh(ll)
    d = np.linalg.norm(bank.particles[0] - parent[0], axis=1)
    assert abs(np.sum(w[0] * d) - 0.25) < 0.01
    assert np.std(d) > 0.05  # before weighting the spread was wide
    # no parent → no constraint
    assert (bone_loglik(bank.x, np.full((1, 3), np.nan), np.array([0.25]), 0.01) == 0).all()


def test_bank_converges_on_observations_and_estimates_mean_and_max(rng):
    bank = ParticleBank(2, 1024, rng, S)
    truth = np.array([[1.0, 1.0, 1.0], [2.0, 1.5, 0.5]])
    bank.initialise(np.array([True, True]), truth + 0.1, 0.05)
    for _ in range(40):
        bank.predict(np.full(2, 0.005))
        obs = truth[None] + rng.normal(0, 0.02, (4, 2, 3))
        mean, total = combine_observations(obs, np.ones((4, 2)))
        bank.weigh(gaussian_loglik(bank.x, mean, total, 0.035))
        est, sigma = bank.estimate("mean")
        bank.resample()
    assert np.linalg.norm(est - truth, axis=1).max() < 0.02
    assert (sigma < 0.03).all()
    best, _ = bank.estimate("max_weight")
    assert np.linalg.norm(best - truth, axis=1).max() < 0.05
    assert bank.resample_count > 0


def test_uninitialised_joints_report_nan_and_infinite_spread(rng):
    bank = ParticleBank(3, 64, rng, S)
    bank.initialise(np.array([True, False, False]), np.zeros((3, 3)), 0.01)
    est, sigma = bank.estimate()
    assert np.isfinite(est[0]).all() and np.isnan(est[1:]).all() and np.isinf(sigma[1:]).all()


def test_transition_sigma_three_sigma_rule():
    s = replace(S, adaptive_noise=False)
    np.testing.assert_allclose(transition_sigma(0.03, np.array([3.0]), None, s), [0.03])
    s = replace(S, adaptive_noise=True, adaptive_gain=2.0, min_speed=0.5)
    sig = transition_sigma(0.03, np.array([3.0, 3.0, 3.0]), np.array([0.0, 1.0, 10.0]), s)
    np.testing.assert_allclose(sig, np.array([0.5, 2.0, 3.0]) * 0.01)


def test_noise_pool_is_standard_normal_and_varies(rng):
    pool = NoisePool(rng, 3000, steps=8)
    draws = np.stack([pool.draw(3000).copy() for _ in range(50)])
    assert abs(draws.mean()) < 0.02 and abs(draws.std() - 1) < 0.02
    assert not np.array_equal(draws[0], draws[1])
    fresh = NoisePool(rng, 100, steps=0)
    assert fresh.draw(100).shape == (100,)
    with pytest.raises(ValueError):
        pool.draw(3001)
