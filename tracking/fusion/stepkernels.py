"""The real-time step's book-keeping around the particle kernel, in three compiled calls (thesis §2.3.4).

``RealtimeFusion.step`` combines the sensors' observations (quality-weighted mean, eq. 2.10), builds the
transition (σ by the three-sigma rule, velocity drift), the bone constraint's parent positions, the
kernel's inputs, and after the particle step updates the coasting clock and the joint velocities.  On
25 joints that is about fifty numpy calls on arrays of 25–75 values, costlier in dispatch than in
arithmetic, so the same arithmetic is written here as numba loops (numba is the library made for
compiling such loops).  Each value is computed with the operations numpy performs, in the same order —
sums over sensors in sensor order, products as written left to right — so the results are the numpy
path's bit for bit (tested over seeded sessions).  World metres, seconds.  Without numba the caller
keeps its numpy code.
"""

from __future__ import annotations

import math

import numpy as np

from tracking.fusion.kernels import HAVE_NUMBA, numba
from tracking.fusion.motion import KERNEL_PARAMS


def combine(obs, q_raw, min_quality, q, mean, total, quality):
    """``combine_observations`` and ``combined_quality`` of K observations after the ``min_quality`` cut.

    obs (K, J, 3) world m (NaN missing);  q_raw (K, J) qualities.  Outputs: q (K, J) cut qualities;
    mean (J, 3) quality-weighted mean (NaN where the total is 0);  total (J,) summed quality of finite observations;
    quality (J,) 1 − Π_k (1 − clip(q_k, 0, 1)).
    """
    n_k, n_j = q_raw.shape
    for j in range(n_j):
        tot, m0, m1, m2, keep = 0.0, 0.0, 0.0, 0.0, 1.0
        for k in range(n_k):
            qk = q_raw[k, j] if q_raw[k, j] >= min_quality else 0.0
            q[k, j] = qk
            x, y, z = obs[k, j, 0], obs[k, j, 1], obs[k, j, 2]
            qc = qk if (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)) else 0.0
            tot += qc
            m0 += qc * (x if math.isfinite(x) else 0.0)
            m1 += qc * (y if math.isfinite(y) else 0.0)
            m2 += qc * (z if math.isfinite(z) else 0.0)
            keep *= 1.0 - min(max(qk, 0.0), 1.0)
        total[j] = tot
        if tot > 0:
            mean[j, 0], mean[j, 1], mean[j, 2] = m0 / tot, m1 / tot, m2 / tot
        else:
            mean[j, 0], mean[j, 1], mean[j, 2] = np.nan, np.nan, np.nan
        quality[j] = 1.0 - keep


def prepare(estimate, velocity, last_observed, initialised, lengths, mean, total, parent_of, v_max, floor, t, dt, use_parent, motion,
            obs_sigma, sig, drift, kmean, a, par, lng, b, live):
    """The particle kernel's inputs, as ``RealtimeFusion.step`` and ``ParticleBank.fused_step`` build them (Gaussian
    likelihood; the transition σ fixed, or following each joint's recent speed when ``motion`` says adaptive).

    estimate, velocity (J, 3) previous fused pose (world m) and velocity (m/s);  last_observed (J,) s;
    initialised (J,) bool;  lengths (J,) m bone lengths (NaN unknown);  mean (J, 3), total (J,) from ``combine``;
    parent_of (J,) int parent joint (−1 none);  v_max (J,) m/s;  floor (J,) m/s the adaptive speed's floor
    (``MotionModel.speed_floor``);  t, dt s;  use_parent: the bone constraint is on;
    motion (9,): ``MotionModel.kernel_params`` (coast_after, velocity_drift, smoothing, coast_decay, bone precision, min step,
    sigmas per maximum move, adaptive, adaptive gain);
    obs_sigma: observation σ, m.  Outputs (J, ...) as the kernel's arguments: sig, drift, kmean, a, par, lng, b, live.
    """
    coast_after, velocity_drift, b_value, min_step, per_max_move = motion[0], motion[1], motion[4], motion[5], motion[6]
    adaptive, gain = motion[7] > 0.0, motion[8]
    a_scale = 2.0 * obs_sigma * obs_sigma
    step = max(dt, min_step)
    big = np.finfo(np.float64).max
    for j in range(estimate.shape[0]):
        live[j] = initialised[j]
        # σ = v · dt / 3 (three-sigma rule, motion.transition_sigma); adaptive: v = clip(gain · |velocity|, floor, v_max)
        v = v_max[j]
        if adaptive:
            speed = math.sqrt(velocity[j, 0] * velocity[j, 0] + velocity[j, 1] * velocity[j, 1] + velocity[j, 2] * velocity[j, 2])
            if not math.isnan(speed):
                v = min(max(gain * speed, floor[j]), v_max[j])
        sig[j] = v * step / per_max_move
        coasting = (t - last_observed[j]) > coast_after
        for c in range(3):
            # drift = (velocity_drift · v) · dt, none while coasting (MotionModel.drift)
            d = 0.0 if coasting else velocity_drift * velocity[j, c] * dt
            drift[j, c] = d if math.isfinite(d) else 0.0
        tj = total[j]
        if math.isnan(tj):
            tj = 0.0
        elif math.isinf(tj):
            tj = big if tj > 0 else -big
        finite_mean = math.isfinite(mean[j, 0]) and math.isfinite(mean[j, 1]) and math.isfinite(mean[j, 2])
        tot = tj if (live[j] and finite_mean) else 0.0
        a[j] = tot / a_scale
        for c in range(3):
            kmean[j, c] = mean[j, c] if tot > 0 else 0.0
        active = False
        p0, p1, p2 = np.nan, np.nan, np.nan
        if use_parent and parent_of[j] >= 0:
            i = parent_of[j]
            p0, p1, p2 = estimate[i, 0] + velocity[i, 0] * dt, estimate[i, 1] + velocity[i, 1] * dt, estimate[i, 2] + velocity[i, 2] * dt
            active = live[j] and math.isfinite(p0) and math.isfinite(p1) and math.isfinite(p2) and math.isfinite(lengths[j])
        par[j, 0], par[j, 1], par[j, 2] = (p0, p1, p2) if active else (0.0, 0.0, 0.0)
        lng[j] = lengths[j] if active else 0.0
        b[j] = b_value if active else 0.0


def finish(est_kernel, spread_kernel, live, previous, total, initialised, t, dt, has_previous_step, motion,
           last_observed, velocity, estimate, spread, coasting):
    """After the particle kernel: the step's estimate and spread, the coasting clock and the velocity update.

    est_kernel (J, 3), spread_kernel (J,) the kernel's outputs;  live, initialised (J,) bool;  previous (J, 3) the
    previous estimate;  total (J,) observed quality;  motion (6,) as ``prepare``'s.  Updated in place: last_observed
    (J,) s, velocity (J, 3) m/s.  Outputs: estimate (J, 3) (NaN not live), spread (J,) (inf not live), coasting (J,) bool.
    """
    coast_after, smoothing, decay = motion[0], motion[2], motion[3]
    for j in range(est_kernel.shape[0]):
        for c in range(3):
            estimate[j, c] = est_kernel[j, c] if live[j] else np.nan
        spread[j] = spread_kernel[j] if live[j] else np.inf
        if total[j] > 0 and initialised[j]:
            last_observed[j] = t
        coasting[j] = ((t - last_observed[j]) > coast_after) or not initialised[j]
        if has_previous_step:
            v0, v1, v2 = (estimate[j, 0] - previous[j, 0]) / dt, (estimate[j, 1] - previous[j, 1]) / dt, (estimate[j, 2] - previous[j, 2]) / dt
            if math.isfinite(v0) and math.isfinite(v1) and math.isfinite(v2):
                # v ← α v_step + (1 − α) v  (MotionModel.update_velocity)
                velocity[j, 0] = smoothing * v0 + (1 - smoothing) * velocity[j, 0]
                velocity[j, 1] = smoothing * v1 + (1 - smoothing) * velocity[j, 1]
                velocity[j, 2] = smoothing * v2 + (1 - smoothing) * velocity[j, 2]
        if coasting[j]:   # (MotionModel.decay)
            velocity[j, 0] *= decay
            velocity[j, 1] *= decay
            velocity[j, 2] *= decay


def online_lengths(sums, counts, min_count, children, n_joints):
    """``OnlineBones.per_joint``: (J,) learnt length of the bone ending at each joint, NaN until ``min_count`` poses."""
    out = np.full(n_joints, np.nan)
    for i in range(sums.shape[0]):
        if counts[i] >= min_count:
            out[children[i]] = sums[i] / counts[i]
    return out


def add_bones(est, good, parents, children, sums, counts):
    """``OnlineBones.add``: the bone lengths of ``est`` (J, 3) whose two joints are ``good`` added to the running sums."""
    for i in range(sums.shape[0]):
        p, c = parents[i], children[i]
        dx, dy, dz = est[c, 0] - est[p, 0], est[c, 1] - est[p, 1], est[c, 2] - est[p, 2]
        length = math.sqrt((dx * dx + dy * dy) + dz * dz)
        if good[p] and good[c] and math.isfinite(length):
            sums[i] += length
            counts[i] += 1.0


def steady_step(obs, q_raw, min_quality, estimate, velocity, last_observed, initialised, lengths, bone_constraint, parent_of, v_max,
                floor, t, dt, has_previous_step, motion, obs_sigma, x, logw, pool, offsets, ess_min, uniforms, use_max,
                est, spread, coasting, quality, online, bone_sums, bone_counts, min_count, bone_parents, bone_children):
    """``combine``, ``prepare``, the particle kernel and ``finish`` in one call, for a step with every joint initialised
    (nothing to place: the usual step).  Arguments as those four functions' (motion, floor and obs_sigma as ``prepare``'s;
    the particle kernel's random inputs drawn by the caller, as ``ParticleBank.kernel_draws``).  ``online``: the bone
    lengths are the running means ``bone_sums / bone_counts`` (``lengths`` is then ignored), and this step's
    well-observed bones are added to them after the step (``OnlineBones``).  Returns (J,) bool observed and whether
    any joint resampled."""
    n_j = estimate.shape[0]
    if online:
        lengths = online_lengths(bone_sums, bone_counts, min_count, bone_children, n_j)
    mean, total = np.zeros((n_j, 3)), np.zeros(n_j)
    combine(obs, q_raw, min_quality, np.zeros(q_raw.shape), mean, total, quality)
    use_parent = False
    if bone_constraint:
        for j in range(n_j):
            if math.isfinite(lengths[j]):
                use_parent = True
    sig, a, lng, b = np.zeros(n_j), np.zeros(n_j), np.zeros(n_j), np.zeros(n_j)
    drift, kmean, par = np.zeros((n_j, 3)), np.zeros((n_j, 3)), np.zeros((n_j, 3))
    live = np.zeros(n_j, dtype=np.bool_)
    prepare(estimate, velocity, last_observed, initialised, lengths, mean, total, parent_of, v_max, floor, t, dt, use_parent, motion,
            obs_sigma, sig, drift, kmean, a, par, lng, b, live)
    k_est, k_spread, resampled = np.zeros((n_j, 3)), np.zeros(n_j), np.zeros(n_j, dtype=np.bool_)
    _particle_step(x, logw, pool, offsets, sig, drift, kmean, a, par, lng, b, live, ess_min, uniforms, use_max, k_est, k_spread, resampled)
    finish(k_est, k_spread, live, estimate, total, initialised, t, dt, has_previous_step, motion, last_observed, velocity,
           est, spread, coasting)
    any_resampled = False
    for j in range(n_j):
        any_resampled = any_resampled or resampled[j]
    observed = total > 0
    if online:
        add_bones(est, observed & ~coasting, bone_parents, bone_children, bone_sums, bone_counts)
    return observed, any_resampled


_particle_step = None
if HAVE_NUMBA:
    from tracking.fusion.kernels import fused_step as _particle_step

    combine = numba.njit(cache=True, error_model="numpy")(combine)
    prepare = numba.njit(cache=True, error_model="numpy")(prepare)
    finish = numba.njit(cache=True, error_model="numpy")(finish)
    online_lengths = numba.njit(cache=True, error_model="numpy")(online_lengths)
    add_bones = numba.njit(cache=True, error_model="numpy")(add_bones)
    steady_step = numba.njit(cache=True, error_model="numpy")(steady_step)


def warm_up(n_joints: int) -> None:
    """Load (or compile) the kernels, and the particle kernel, once with the real call's types (before the first step)."""
    if not HAVE_NUMBA:
        return
    from tracking.fusion import kernels

    j = n_joints
    z1, z3, live = np.zeros(j), np.zeros((j, 3)), np.zeros(j, dtype=bool)
    combine(np.zeros((1, j, 3)), np.zeros((1, j)), 0.0, np.zeros((1, j)), np.zeros((j, 3)), np.zeros(j), np.zeros(j))
    prepare(z3, z3.copy(), z1, live, z1.copy(), z3.copy(), z1.copy(), np.full(j, -1, dtype=np.int64), z1.copy(), z1.copy(), 0.0, 0.1,
            False, np.ones(len(KERNEL_PARAMS)), 0.035, z1.copy(), z3.copy(), z3.copy(), z1.copy(), z3.copy(), z1.copy(), z1.copy(), live.copy())
    kernels.fused_step(np.zeros((3, j, 4), dtype=np.float32), np.zeros((j, 4), dtype=np.float32), np.zeros(64, dtype=np.float32),
                       np.zeros(j, dtype=np.int64), z1.copy(), z3.copy(), z3.copy(), z1.copy(), z3.copy(), z1.copy(), z1.copy(),
                       live.copy(), 1.0, z1.copy(), False, z3.copy(), z1.copy(), live.copy())
    finish(z3.copy(), z1.copy(), live.copy(), z3.copy(), z1.copy(), live.copy(), 0.0, 0.1, False, np.ones(len(KERNEL_PARAMS)), z1.copy(), z3.copy(),
           z3.copy(), z1.copy(), live.copy())
    steady_step(np.zeros((1, j, 3)), np.zeros((1, j)), 0.0, z3.copy(), z3.copy(), z1.copy(), live.copy(), z1.copy(), True,
                np.full(j, -1, dtype=np.int64), z1.copy(), z1.copy(), 0.0, 0.1, False, np.ones(len(KERNEL_PARAMS)), 0.035,
                np.zeros((3, j, 4), dtype=np.float32),
                np.zeros((j, 4), dtype=np.float32), np.zeros(64, dtype=np.float32), np.zeros(j, dtype=np.int64), 1.0, z1.copy(), False,
                z3.copy(), z1.copy(), live.copy(), z1.copy(), True, np.zeros(j - 1), np.zeros(j - 1), 1,
                np.zeros(j - 1, dtype=np.int64), np.ones(j - 1, dtype=np.int64))
