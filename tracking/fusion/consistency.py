"""Per-sensor consistency weights: each sensor's joints weighed by how well they agree with the others (offline).

The quality weights (thesis "Mesure de qualité", ``quality.py``) are fixed
curves of distance, tracking state and view; they cannot know that, in this
lab and this take, one sensor's knee is steadily worse than another's (a
residual extrinsic error of a few tenths of a degree, a view in which the
joint wobbles more, a limb near the image's edge).  Over a whole take the
sensors see the same body, so each sensor's disagreement with the others
measures it.  Model, per sensor k and joint j: the observation's error
variance is s_kj² / q_kj(t) (the quality scales a per-sensor-joint variance);
s_kj² is estimated as the take's mean of q · |y_k − c_k|², with c_k the
quality-weighted consensus of the *other* sensors at the same grid instant
(leave-one-out, so a sensor does not vouch for itself).  The qualities are
then multiplied by median(s²) / s_kj² — inverse-variance weighting — clipped
to [``FLOOR``, ``CEILING``] so that no sensor is silenced or trusted alone; the
consensus is recomputed with the new weights and the estimate repeated once
(a poor sensor first spoils the others' consensus).

Pure numpy; observations (K, T, 25, 3) world metres on the offline grid,
qualities (K, T, 25) in [0, 1].  Tried and dropped: a rigid per-sensor
correction fitted against the same leave-one-out consensus (Kabsch): it found
each sensor's extrinsic error relative to the others to ~0.5 cm, but the
error common to the sensors cannot be seen among them, and moving the
sensors onto their average frame helped some seeds and hurt others (mean
1.82 → 1.80 cm over 15 takes; these weights: 1.82 → 1.74 cm, every take better).
A real-time twin (running sums over ~30 s of each step's leave-one-out
residuals) was tried too: real-time error unchanged (2.169 → 2.167 cm mean),
so real time keeps its per-step median consensus (``realtime.py``) alone.
"""

from __future__ import annotations

import numpy as np

#: Least summed quality of the other sensors for a joint sample to be compared with their consensus.
MIN_OTHERS = 1.0
#: Least quality of the sensor's own sample to take part.
MIN_QUALITY = 0.05
#: Fewer compared samples than this for a sensor's joint: its weight stays 1.
MIN_SAMPLES = 100
#: Range of the multipliers.
FLOOR = 0.25
CEILING = 2.0
#: Estimate–reweigh rounds.
ITERATIONS = 2


def disagreement(observations: np.ndarray, quality: np.ndarray, multipliers: np.ndarray | None = None,
                 min_samples: int = MIN_SAMPLES) -> np.ndarray:
    """Per sensor and joint, s² = mean over the take of q · |y_k − leave-one-out consensus|², m².

    observations : (K, T, 25, 3) world m (NaN missing);  quality : (K, T, 25) in [0, 1]
    multipliers : (K, 25) weights of the consensus (None: 1)
    returns : (K, 25) m², NaN where fewer than ``min_samples`` samples could be compared
    """
    finite = np.isfinite(observations).all(axis=-1)
    q = np.where(finite, np.nan_to_num(quality), 0.0)
    w = q if multipliers is None else q * multipliers[:, None, :]
    y = np.nan_to_num(observations)
    total_w = w.sum(axis=0)                                   # (T, 25)
    total_p = np.einsum("ktj,ktjc->tjc", w, y)                # (T, 25, 3)
    s2 = np.full((q.shape[0], q.shape[2]), np.nan)
    for k in range(q.shape[0]):
        others = total_w - w[k]
        use = (q[k] >= MIN_QUALITY) & (others >= MIN_OTHERS)
        with np.errstate(invalid="ignore", divide="ignore"):
            consensus = (total_p - w[k][..., None] * y[k]) / others[..., None]      # c_k = Σ_{m≠k} w_m y_m / Σ_{m≠k} w_m
            r2 = ((y[k] - consensus) ** 2).sum(axis=-1)
        n = use.sum(axis=0)
        s2[k] = np.where(n >= min_samples, np.where(use, q[k] * r2, 0.0).sum(axis=0) / np.maximum(n, 1), np.nan)
    return s2


def consistency_weights(observations: np.ndarray, quality: np.ndarray, floor: float = FLOOR, ceiling: float = CEILING,
                        iterations: int = ITERATIONS) -> np.ndarray:
    """Multipliers of the sensors' joint qualities: median(s²) / s_kj², clipped to [floor, ceiling].

    observations : (K, T, 25, 3) world m;  quality : (K, T, 25) in [0, 1]
    returns : (K, 25) ≥ 0 (1 where a sensor's joint could not be compared, or with fewer than three sensors:
    two sensors' disagreement cannot say which one is wrong)
    """
    k_sensors = observations.shape[0]
    mult = np.ones((k_sensors, observations.shape[2]))
    if k_sensors < 3:
        return mult
    for _ in range(iterations):
        s2 = disagreement(observations, quality, mult)
        if not np.isfinite(s2).any():
            return mult
        ref = np.nanmedian(s2)
        with np.errstate(invalid="ignore", divide="ignore"):
            mult = np.where(np.isfinite(s2), np.clip(ref / np.maximum(s2, 1e-12), floor, ceiling), 1.0)
    return mult

