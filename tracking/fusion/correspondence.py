"""Correspondence of sensor skeletons with a reference skeleton (thesis §2.3.1 "Correspondance").

Kinect labels a body seen from behind as if it faced the sensor, so its left
and right limbs swap (mirror effect).  Each sensor skeleton and its mirror
are compared with a reference skeleton — the previous fused pose, or at
start-up one sensor's skeleton or the most frontal one — and the closer is
kept.  Among several bodies a sensor reports, the one nearest the reference is
the tracked subject; bodies far from it are other people and are ignored.
All arrays are world coordinates, metres; functions broadcast over leading axes.
"""

from __future__ import annotations

import warnings

import numpy as np

from tracking.skeleton import JOINT_INDEX, LEFT_JOINTS, MIRROR, RIGHT_JOINTS, TRACKED

_LATERAL = np.array(LEFT_JOINTS + RIGHT_JOINTS)
_FEET = (JOINT_INDEX["FootLeft"], JOINT_INDEX["FootRight"])
_ANKLES = (JOINT_INDEX["AnkleLeft"], JOINT_INDEX["AnkleRight"])
#: The legs' joints, left then right, and the permutation that swaps the two legs only.
_LEGS = np.array([JOINT_INDEX[n + s] for s in ("Left", "Right") for n in ("Hip", "Knee", "Ankle", "Foot")])
LEG_SWAP = np.arange(len(MIRROR))
LEG_SWAP[_LEGS] = np.roll(_LEGS, 4)
_LEG_CROSS = np.roll(np.arange(len(_LEGS)), 4)        # the same swap within the eight leg joints
#: (2, 25) every joint as labelled, then its mirror.
_IDENTITY_AND_MIRROR = np.stack([np.arange(len(MIRROR)), MIRROR])
#: (2, L) the lateral joints as labelled, then their mirrors (one gather for both labellings).
_LATERAL_BOTH_WAYS = np.stack([_LATERAL, MIRROR[_LATERAL]])


def _nanmean(x: np.ndarray, axis: int) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(x, axis=axis)


def nanmedian(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Median ignoring NaNs along ``axis`` (NaN where all are NaN); faster than np.nanmedian on small axes."""
    x = np.asarray(x, dtype=np.float64)
    if axis != -1 and axis != x.ndim - 1:
        x = np.moveaxis(x, axis, -1)
    shape, n_ax = x.shape[:-1], x.shape[-1]
    flat = np.sort(x.reshape(-1, n_ax), axis=-1)  # NaNs sort last
    n = np.isfinite(flat).sum(axis=-1)
    rows = np.arange(flat.shape[0])
    lo = flat[rows, np.maximum((n - 1) // 2, 0)]
    hi = flat[rows, np.maximum(n // 2 - (n == 0), 0)]
    return np.where(n > 0, 0.5 * (lo + hi), np.nan).reshape(shape)


def mirror_distances(positions: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean lateral-joint distance of a skeleton and of its mirror to the reference.

    positions : (..., 25, 3) world m (NaN missing);  reference : (..., 25, 3) world m
    returns : (direct (...), mirrored (...)) metres; NaN where no lateral joint is present in both
    """
    pos = np.asarray(positions, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)[..., _LATERAL, :]
    # direct and mirrored labelling in one gather: (..., 2, L) distances
    both_ways = pos[..., _LATERAL_BOTH_WAYS, :] - ref[..., None, :, :]
    dist = np.sqrt((both_ways * both_ways).sum(axis=-1))
    both = np.isfinite(dist).all(axis=-2)
    # mean over the joints present in both (plain sums, as np.nanmean computes it; this runs every real-time step)
    n = both.sum(axis=-1)
    sums = np.where(both[..., None, :], dist, 0.0).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = sums / n[..., None]
    return mean[..., 0], mean[..., 1]


def is_mirrored(positions: np.ndarray, reference: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """(...) bool — the mirrored skeleton is closer to the reference by more than ``margin`` metres."""
    direct, mirrored = mirror_distances(positions, reference)
    m, d = mirrored + margin, direct
    return np.where(np.isnan(m), np.inf, m) < np.where(np.isnan(d), np.inf, d)


def legs_swapped(positions: np.ndarray, reference: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """(...) bool — the skeleton with only its legs swapped is closer to the reference (mean over the eight leg
    joints) by more than ``margin`` metres.  In side views, while the knees overlap in the image, a Kinect may
    swap the two legs' labels and not the arms' (a partial mirror the whole-skeleton test cannot see)."""
    legs = np.asarray(positions, dtype=np.float64)[..., _LEGS, :]
    ref = np.asarray(reference, dtype=np.float64)[..., _LEGS, :]
    direct = np.sqrt(((legs - ref) ** 2).sum(axis=-1))
    crossed = np.sqrt(((legs[..., _LEG_CROSS, :] - ref) ** 2).sum(axis=-1))
    both = np.isfinite(direct) & np.isfinite(crossed)
    n = both.sum(axis=-1)
    # mean over the joints present in both (sums, not np.nanmean: this runs every real-time step)
    d, c = np.where(both, direct, 0.0).sum(axis=-1), np.where(both, crossed, 0.0).sum(axis=-1)
    return (n > 0) & (c + margin * n < d)


def swap_legs(positions: np.ndarray, states: np.ndarray, swapped: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Swap the left and right legs' joints where ``swapped``: (..., 25, 3), (..., 25), (...) bool → same shapes."""
    m = np.asarray(swapped, dtype=bool)
    pos = np.where(m[..., None, None], np.asarray(positions)[..., LEG_SWAP, :], positions)
    st = np.where(m[..., None], np.asarray(states)[..., LEG_SWAP], states)
    return pos, st


def apply_mirror(positions: np.ndarray, states: np.ndarray, mirrored: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Swap left and right joints where ``mirrored``: (..., 25, 3), (..., 25), (...) bool → same shapes."""
    m = np.asarray(mirrored, dtype=bool)
    pos = np.where(m[..., None, None], np.asarray(positions)[..., MIRROR, :], positions)
    st = np.where(m[..., None], np.asarray(states)[..., MIRROR], states)
    return pos, st


def body_distance(positions: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Median joint distance to the reference, the better of direct and mirrored labelling.

    positions : (..., 25, 3);  reference : (..., 25, 3) world m  →  (...) metres (inf when nothing overlaps)
    """
    pos = np.asarray(positions, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    both_ways = pos[..., _IDENTITY_AND_MIRROR, :] - ref[..., None, :, :]       # (..., 2, 25, 3): direct, mirrored
    median = nanmedian(np.sqrt((both_ways * both_ways).sum(axis=-1)), -1)
    best = np.fmin(median[..., 0], median[..., 1])
    return np.where(np.isnan(best), np.inf, best)


def select_bodies(positions: np.ndarray, reference: np.ndarray, max_distance: float) -> np.ndarray:
    """The body of each frame that is the tracked subject.

    positions : (..., B, 25, 3) world m, NaN for absent bodies;  reference : (..., 25, 3) world m
    returns : (...) int — index of the chosen body, −1 when every body is farther than ``max_distance``
    """
    d = body_distance(positions, np.asarray(reference)[..., None, :, :])
    best = np.argmin(d, axis=-1)
    ok = np.take_along_axis(d, best[..., None], axis=-1)[..., 0] <= max_distance
    return np.where(ok, best, -1)


def nearest_to_point(positions: np.ndarray, point: np.ndarray) -> np.ndarray:
    """(..., B, 25, 3) bodies → (...) index of the body whose centre is horizontally nearest ``point`` (3,); −1 if none."""
    centre = nanmedian(np.asarray(positions, dtype=np.float64), -2)
    d = np.linalg.norm(centre[..., :2] - np.asarray(point)[:2], axis=-1)
    d = np.nan_to_num(d, nan=np.inf)
    best = np.argmin(d, axis=-1)
    return np.where(np.isfinite(np.take_along_axis(d, best[..., None], axis=-1)[..., 0]), best, -1)


def frontal_score(positions: np.ndarray, states: np.ndarray, sensor_position: np.ndarray) -> float:
    """How likely it is that the subject faces this sensor (start-up reference heuristic).

    positions : (25, 3) world m;  states : (25,);  sensor_position : (3,) world m
    returns : score, higher = more frontal.  Feet point where the body faces whatever the
    labels say, so cos(angle between mean ankle→foot direction and body→sensor direction),
    plus the share of tracked joints (a frontal view hides fewer joints).
    """
    pos = np.asarray(positions, dtype=np.float64)
    tracked = float((np.asarray(states) >= TRACKED).mean())
    toward = np.asarray(sensor_position, dtype=np.float64)[:2] - nanmedian(pos, 0)[:2]
    feet = pos[list(_FEET), :2] - pos[list(_ANKLES), :2]
    facing = _nanmean(feet, 0)
    norm_f, norm_t = np.linalg.norm(facing), np.linalg.norm(toward)
    if not (np.isfinite(norm_f) and np.isfinite(norm_t)) or norm_f < 1e-6 or norm_t < 1e-6:
        return tracked
    return float(facing @ toward / (norm_f * norm_t)) + tracked
