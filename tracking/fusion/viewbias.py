"""View-dependent sensor bias and sensor latency: estimated from what several views see, removed before fusing.

A depth sensor sees the body's surface facing it, so its skeleton's joints lie
toward it along its own line of sight (the body tracker pushes each part's
surface back into the body by one fixed depth, Shotton et al. 2011 §3.2, and
the anatomical centre is deeper than that where the part is thick).  The pull
points a different way for each sensor, so the sensors disagree by it: four
views of one joint are not four samples of one point but four points pulled
apart along four lines of sight.  That disagreement is observable without
any reference system, which is what this module fits.  The part common to
every sensor (the Kinect joint definition) is invisible among them and is the
joint model's (``jointmodel.py``, fitted against a reference system).

Model, sensor k, joint j, instant t (world W, metres):

    y_kj(t) = x_j(t) + b_kj(t) · u_kj(t) + e,     b_kj(t) = δ_k + β_j + γ_j cos 2φ_k(t) [+ ε_kj]

u_kj the unit vector from the joint to sensor k, φ_k the horizontal angle between the body's facing and the
direction to sensor k (cos 2φ: +1 seen from the front or back, −1 from the side, where a trunk is deeper),
δ_k a per-sensor depth offset, β_j, γ_j per body part, ε_kj an optional per-sensor-and-joint constant.  The
true joints x_j(t) are nuisance parameters: for given θ = (δ, β, γ, ε) the best x_j(t) is the quality-weighted
mean of the corrected observations, and substituting it leaves a linear least-squares problem in θ alone,

    min_θ Σ_t Σ_j Σ_k w_kj(t) |(y_kj − ȳ_j) − (D_kj − D̄_j) θ|²,     D_kj = u_kj g_kjᵀ (3 × P),

with g_kj(t) the model's feature vector, bars the w-weighted means over the sensors at that instant.  Its normal
equations are accumulated joint by joint; the gauge δ_k + c, β_j − c is fixed by the minimum-norm solution;
residuals beyond ``OUTLIER_SIGMAS`` robust sigmas are left out and the fit repeated once.  Hand-written: no
library fits a nuisance-eliminated, sensor-geometric model like this.

The product (``ViewBias``: the fitted terms and each sensor's capture-to-stamp latency) is a calibration file
(``save_view_bias`` / ``load_view_bias``, TOML), fitted by ``rehabvr fuse --fit-view-bias`` (pull terms, from
the recording alone; with ``--latency-reference`` also the latencies, ``estimate_lag`` against a reference on
the recording's clock), and applied by the fusion in real time (``[fusion] view_bias``) and offline (where by default the take's own
pull terms are fitted too, ``view_bias_self``).  Every function takes and returns arrays, so a drift monitor can
refit it on a window and compare.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tracking.errors import FormatError
from tracking.skeleton import JOINT_INDEX, JOINT_NAMES, N_JOINTS
from tracking.tomlfile import read_product

FORMAT = "rehabvr-view-bias"
VERSION = 1
J = JOINT_INDEX
#: Joints a left/right mirror maps onto themselves: a sensor's latency is measured on them, so frames seen from
#: behind (labels swapped) do not count as errors.
CENTRE_JOINTS = tuple(J[n] for n in ("SpineBase", "SpineMid", "SpineShoulder", "Neck", "Head"))
#: Model terms: "sensor" δ_k, "joint" β_j, "joint_cos2" γ_j, "sensor_joint" ε_kj.
TERMS = ("sensor", "joint", "joint_cos2", "sensor_joint")
DEFAULT_TERMS = ("sensor", "joint", "joint_cos2")
#: A sample whose residual is beyond this many robust sigmas (1.4826 × MAD) is left out of the refit.
OUTLIER_SIGMAS = 3.0
#: Least weight of a sample to take part (qualities below it carry no information here).
MIN_WEIGHT = 0.05
#: Fewer usable (sensor, instant) samples than this for a joint: its terms stay zero.
MIN_SAMPLES = 60
#: Relative singular-value cut of the normal equations (the gauge freedom, unobserved terms).
RCOND = 1e-8
#: |b| above this is not a view bias but a mistake (a fit on too little data), metres.
MAX_PULL_M = 0.2


@dataclass(frozen=True, eq=False)
class ViewBias:
    """Per-sensor view bias and latency.

    sensors : tuple of sensor (camera) names, the order of the per-sensor arrays
    depth : (K,) δ_k, metres, + toward the sensor;  joint : (25,) β_j, metres;  joint_cos2 : (25,) γ_j, metres
    sensor_joint : (K, 25) ε_kj, metres (zeros when that term was not fitted)
    latency : (K,) capture-to-stamp delay of each sensor, s (0 = not calibrated)
    metadata : free text about the fit
    """

    sensors: tuple[str, ...]
    depth: np.ndarray
    joint: np.ndarray
    joint_cos2: np.ndarray
    sensor_joint: np.ndarray
    latency: np.ndarray
    metadata: dict = field(default_factory=dict)

    @classmethod
    def zero(cls, sensors: tuple[str, ...] | list[str]) -> ViewBias:
        """No bias and no latency for these sensors."""
        k = len(sensors)
        return cls(tuple(sensors), np.zeros(k), np.zeros(N_JOINTS), np.zeros(N_JOINTS), np.zeros((k, N_JOINTS)), np.zeros(k))

    def index(self, names: list[str] | tuple[str, ...]) -> np.ndarray:
        """(K',) row of each name in ``sensors``, −1 for a sensor the product does not know."""
        where = {n: i for i, n in enumerate(self.sensors)}
        return np.array([where.get(n, -1) for n in names], dtype=np.int64)

    def latency_of(self, name: str) -> float:
        """Calibrated latency of one sensor, s (0 when unknown)."""
        i = self.index([name])[0]
        return float(self.latency[i]) if i >= 0 else 0.0

    def with_latency(self, latency: dict[str, float]) -> ViewBias:
        """The same product with these sensors' latencies (s) set."""
        lat = self.latency.copy()
        for name, value in latency.items():
            i = self.index([name])[0]
            if i >= 0 and np.isfinite(value):
                lat[i] = float(value)
        return ViewBias(self.sensors, self.depth, self.joint, self.joint_cos2, self.sensor_joint, lat, dict(self.metadata))

    def with_pull(self, other: ViewBias) -> ViewBias:
        """This product's latencies with ``other``'s pull terms (for its sensors; the rest keep theirs)."""
        rows = other.index(self.sensors)
        ok = rows >= 0
        depth, sj = self.depth.copy(), self.sensor_joint.copy()
        depth[ok], sj[ok] = other.depth[rows[ok]], other.sensor_joint[rows[ok]]
        return ViewBias(self.sensors, depth, other.joint.copy(), other.joint_cos2.copy(), sj, self.latency.copy(),
                        {**self.metadata, **other.metadata})

    def pull(self, names: list[str] | tuple[str, ...], reference: np.ndarray, sensor_positions: np.ndarray) -> np.ndarray:
        """b_kj (K', ..., 25) metres for the sensors ``names`` at ``sensor_positions`` (K', 3), the body at
        ``reference`` (..., 25, 3) world m (NaN → 0); a sensor the product does not know gets 0."""
        rows = self.index(names)
        c2 = cos2_facing(reference, sensor_positions)                       # (K', ...)
        r = np.maximum(rows, 0)
        shape = (len(rows),) + (1,) * (c2.ndim - 1) + (N_JOINTS,)
        b = (self.depth[r].reshape(shape[:-1] + (1,)) + self.joint + self.joint_cos2 * c2[..., None]
             + self.sensor_joint[r].reshape(shape))
        b = np.where((rows >= 0).reshape(shape[:-1] + (1,)), b, 0.0)
        return np.clip(np.nan_to_num(b), -MAX_PULL_M, MAX_PULL_M)

    def correct(self, names: list[str] | tuple[str, ...], observations: np.ndarray, reference: np.ndarray,
                sensor_positions: np.ndarray) -> np.ndarray:
        """Observations (K', ..., 25, 3) world m of sensors ``names`` with their pull removed: y − b u.

        reference : (..., 25, 3) world m — the body used for the lines of sight and the facing (a fused pose)
        """
        u = lines_of_sight(reference, sensor_positions)
        return observations - self.pull(names, reference, sensor_positions)[..., None] * u


def average_view_bias(models: list[ViewBias], metadata: dict | None = None) -> ViewBias:
    """The mean of several fits of the same sensors (e.g. one per calibration take): every term and latency averaged
    over the models that know each sensor; the sensors are those of the first model."""
    first = models[0]
    out = ViewBias.zero(first.sensors)
    depth, sj, lat, n = np.zeros_like(out.depth), np.zeros_like(out.sensor_joint), np.zeros_like(out.latency), np.zeros(len(first.sensors))
    for m in models:
        rows = m.index(first.sensors)
        ok = rows >= 0
        depth[ok] += m.depth[rows[ok]]
        sj[ok] += m.sensor_joint[rows[ok]]
        lat[ok] += m.latency[rows[ok]]
        n += ok
    n = np.maximum(n, 1)
    return ViewBias(first.sensors, depth / n, np.mean([m.joint for m in models], axis=0), np.mean([m.joint_cos2 for m in models], axis=0),
                    sj / n[:, None], lat / n, dict(metadata or {"averaged_over": len(models)}))


# ---------------------------------------------------------------- geometry

def lines_of_sight(reference: np.ndarray, sensor_positions: np.ndarray) -> np.ndarray:
    """(K, ..., 25, 3) unit vectors from each joint of ``reference`` (..., 25, 3) to each sensor (K, 3); 0 where NaN."""
    ref = np.asarray(reference, dtype=np.float64)
    eye = np.asarray(sensor_positions, dtype=np.float64).reshape((-1,) + (1,) * (ref.ndim - 1) + (3,))
    v = eye - ref[None]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = v / np.linalg.norm(v, axis=-1, keepdims=True)
    return np.nan_to_num(u)


def cos2_facing(reference: np.ndarray, sensor_positions: np.ndarray) -> np.ndarray:
    """(K, ...) cos 2φ, φ the horizontal angle between the body's facing (hips: left × up) and the direction from
    SpineBase to each sensor; 0 where the pose is missing.

    reference : (..., 25, 3) world m;  sensor_positions : (K, 3) world m
    """
    ref = np.asarray(reference, dtype=np.float64)
    left = ref[..., J["HipLeft"], :2] - ref[..., J["HipRight"], :2]
    facing = np.stack([left[..., 1], -left[..., 0]], axis=-1)                # (left, 0) × ẑ, horizontal
    eye = np.asarray(sensor_positions, dtype=np.float64)[:, :2].reshape((-1,) + (1,) * (ref.ndim - 2) + (2,))
    to_eye = eye - ref[None, ..., J["SpineBase"], :2]
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.sum(facing[None] * to_eye, axis=-1) / (np.linalg.norm(facing, axis=-1)[None] * np.linalg.norm(to_eye, axis=-1))
    # cos 2φ = 2 cos² φ − 1
    return np.nan_to_num(2.0 * np.clip(cos, -1.0, 1.0) ** 2 - 1.0)


# ---------------------------------------------------------------- fit

def _columns(n_sensors: int, terms: tuple[str, ...]) -> dict[str, tuple[int, int]]:
    """Column block (start, size) of each term in θ."""
    sizes = {"sensor": n_sensors, "joint": N_JOINTS, "joint_cos2": N_JOINTS, "sensor_joint": n_sensors * N_JOINTS}
    out, start = {}, 0
    for t in terms:
        out[t] = (start, sizes[t])
        start += sizes[t]
    return out


def _joint_features(j: int, c2: np.ndarray, cols: dict[str, tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """Joint j's features g_kj(t) on the few columns of θ they touch: (g (K, T, L), their columns in θ (L,)).

    c2 : (K, T) cos 2φ_k(t)
    """
    k, t = c2.shape
    blocks, index = [], []
    eye = np.broadcast_to(np.eye(k)[:, None, :], (k, t, k))
    if "sensor" in cols:
        blocks.append(eye)
        index.append(cols["sensor"][0] + np.arange(k))
    if "joint" in cols:
        blocks.append(np.ones((k, t, 1)))
        index.append([cols["joint"][0] + j])
    if "joint_cos2" in cols:
        blocks.append(c2[..., None])
        index.append([cols["joint_cos2"][0] + j])
    if "sensor_joint" in cols:
        blocks.append(eye)
        index.append(cols["sensor_joint"][0] + np.arange(k) * N_JOINTS + j)
    return np.concatenate(blocks, axis=-1), np.concatenate([np.asarray(i, dtype=np.int64) for i in index])


def _joint_normal(y: np.ndarray, w: np.ndarray, u: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One joint's share of the normal equations, without forming the (K, T, 3, P) design.

    y (K, T, 3) world m, w (K, T) weights, u (K, T, 3) unit lines of sight, g (K, T, P) features →
    (N (P, P), h (P,), usable w (K, T), ȳ (T, 3)).  With D_k = u_k g_kᵀ and uᵀu = 1,
    Σ_k w_k (D_k − D̄)ᵀ(D_k − D̄) = Σ_mn M_mn g_m g_nᵀ,  M_mn = w_m δ_mn − w_m w_n (u_m·u_n) / W,
    and Σ_k w_k (D_k − D̄)ᵀ (y_k − ȳ) = Σ_k w_k g_k u_k·(y_k − ȳ)   (Σ_k w_k (y_k − ȳ) = 0).
    """
    w = np.where(np.isfinite(y).all(axis=-1) & (w >= MIN_WEIGHT), w, 0.0)
    w = np.where(((w > 0).sum(axis=0) >= 2)[None], w, 0.0)                   # instants seen by two sensors or more
    total = np.maximum(w.sum(axis=0), 1e-12)                                  # (T,)
    y0 = np.nan_to_num(y)
    y_bar = np.einsum("kt,kta->ta", w, y0) / total[:, None]
    uu = np.einsum("mta,nta->tmn", u, u)                                       # (T, K, K)
    m = -np.einsum("mt,nt->tmn", w, w) * uu / total[:, None, None]
    k = w.shape[0]
    m[:, np.arange(k), np.arange(k)] += w.T
    gt = np.ascontiguousarray(g.transpose(1, 0, 2))                            # (T, K, P)
    h_rows = np.einsum("tmn,tnp->tmp", m, gt, optimize=True)                   # (T, K, P)
    normal = np.tensordot(gt, h_rows, axes=([0, 1], [0, 1]))                   # Σ_tk g g·h: BLAS, ~8x einsum's loop
    proj = np.einsum("kta,kta->kt", u, y0 - y_bar[None])
    return normal, np.einsum("kt,ktp->p", w * proj, g), w, y_bar


def _residuals(y: np.ndarray, w: np.ndarray, u: np.ndarray, g: np.ndarray, y_bar: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """(K, T) |(y_k − ȳ) − (u_k b_k − Σ_m ω_m u_m b_m)| of one joint (NaN where w = 0)."""
    b = g @ theta                                                              # (K, T)
    total = np.maximum(w.sum(axis=0), 1e-12)
    ub = u * b[..., None]
    mean_ub = np.einsum("kt,kta->ta", w, ub) / total[:, None]
    e = (np.nan_to_num(y) - y_bar[None]) - (ub - mean_ub[None])
    return np.where(w > 0, np.linalg.norm(e, axis=-1), np.nan)


def fit_view_bias(observations: np.ndarray, quality: np.ndarray, sensor_positions: np.ndarray, reference: np.ndarray,
                  sensors: tuple[str, ...] | list[str], terms: tuple[str, ...] = DEFAULT_TERMS, metadata: dict | None = None) -> ViewBias:
    """Fit the view bias of K sensors from their grid-aligned observations of one body (no reference system).

    observations : (K, T, 25, 3) world m (NaN missing), after mirror / body correspondence
    quality : (K, T, 25) weights in [0, 1];  sensor_positions : (K, 3) world m
    reference : (T, 25, 3) world m — a fused pose for the lines of sight and the facing (NaN allowed)
    sensors : K names;  terms : subset of ``TERMS``
    returns : a ``ViewBias`` with zero latencies (``with_latency`` sets them)
    """
    obs = np.asarray(observations, dtype=np.float64)
    q = np.asarray(quality, dtype=np.float64)
    k, n_t = obs.shape[:2]
    unknown = set(terms) - set(TERMS)
    if unknown or obs.ndim != 4 or obs.shape[2:] != (N_JOINTS, 3) or q.shape != obs.shape[:3] or len(sensors) != k:
        raise FormatError(f"view-bias fit needs observations (K, T, 25, 3), qualities (K, T, 25) and K sensor names, "
                          f"terms from {TERMS}; got {obs.shape}, {q.shape}, {len(sensors)} names, terms {terms}")
    ref = np.where(np.isfinite(reference), reference, np.nan)
    u_all = lines_of_sight(ref, sensor_positions)                             # (K, T, 25, 3)
    c2_all = cos2_facing(ref, sensor_positions)                               # (K, T)
    has_ref = np.isfinite(ref).all(axis=-1)                                    # (T, 25)
    cols = _columns(k, tuple(terms))
    n_p = sum(size for _, size in cols.values())
    keep = np.ones((k, n_t, N_JOINTS), dtype=bool)
    theta = np.zeros(n_p)
    used = 0
    for round_ in range(2):
        normal, rhs = np.zeros((n_p, n_p)), np.zeros(n_p)
        systems = []
        used = 0
        for j in range(N_JOINTS):
            w = np.where(keep[:, :, j] & has_ref[None, :, j], q[:, :, j], 0.0)
            g, at = _joint_features(j, c2_all, cols)
            nj, hj, w, y_bar = _joint_normal(obs[:, :, j], w, u_all[:, :, j], g)
            n = int((w > 0).sum())
            if n < MIN_SAMPLES:
                systems.append(None)
                continue
            used += n
            normal[np.ix_(at, at)] += nj
            rhs[at] += hj
            systems.append((w, g, y_bar, at))
        if not used:
            break
        theta = np.linalg.lstsq(normal, rhs, rcond=RCOND)[0]                  # minimum norm: fixes the gauge
        if round_ == 1:
            break
        # leave out the samples far from the fit (mirror mistakes, outliers), then refit once
        res = [_residuals(obs[:, :, j], sj[0], u_all[:, :, j], sj[1], sj[2], theta[sj[3]]) if sj is not None else None
               for j, sj in enumerate(systems)]
        flat = np.concatenate([x[np.isfinite(x)] for x in res if x is not None])
        med = np.median(flat)
        cut = med + OUTLIER_SIGMAS * 1.4826 * np.median(np.abs(flat - med))
        for j, x in enumerate(res):
            if x is not None:
                keep[:, :, j] = ~(x > cut)
    part = {name: theta[start:start + size] for name, (start, size) in cols.items()}
    meta = dict(metadata or {})
    meta.setdefault("terms", list(terms))
    meta.setdefault("samples", int(used))
    return ViewBias(tuple(sensors), part.get("sensor", np.zeros(k)).copy(), part.get("joint", np.zeros(N_JOINTS)).copy(),
                    part.get("joint_cos2", np.zeros(N_JOINTS)).copy(),
                    part.get("sensor_joint", np.zeros(k * N_JOINTS)).reshape(k, N_JOINTS).copy(), np.zeros(k), meta)


#: Sample interval of the velocities compared by ``estimate_lag``, s.
LAG_GRID_S = 1.0 / 120.0
#: Gaussian smoothing (σ, s) applied alike to both velocities: a step-wise output (a real-time estimate that jumps
#: at each step, a prediction refitted at each new estimate) is compared by its motion, not by its steps.
LAG_SMOOTH_S = 0.04
#: Grid points farther than this from the trajectory's nearest sample are gaps, s.
LAG_MAX_GAP_S = 0.1


def _uniform(times: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """(N, C) samples at increasing ``times`` linearly interpolated at ``grid`` per column, NaN in gaps."""
    out = np.full((grid.size, values.shape[1]), np.nan)
    for c in range(values.shape[1]):
        ok = np.isfinite(values[:, c])
        if ok.sum() < 2:
            continue
        tc = times[ok]
        out[:, c] = np.interp(grid, tc, values[ok, c], left=np.nan, right=np.nan)
        k = np.clip(np.searchsorted(tc, grid), 1, tc.size - 1)
        out[np.minimum(grid - tc[k - 1], tc[k] - grid) > LAG_MAX_GAP_S, c] = np.nan
    return out


def _smooth_velocity(values: np.ndarray, spacing: float) -> np.ndarray:
    """(G, C) uniformly sampled positions → Gaussian-smoothed velocities (G, C), NaN where the input was NaN."""
    from scipy.ndimage import gaussian_filter1d

    missing = ~np.isfinite(values)
    filled = values.copy()
    idx = np.arange(values.shape[0])
    for c in range(values.shape[1]):
        ok = ~missing[:, c]
        filled[:, c] = np.interp(idx, idx[ok], values[ok, c]) if ok.sum() >= 2 else 0.0
    v = gaussian_filter1d(filled, LAG_SMOOTH_S / spacing, axis=0, order=1) / spacing
    # within 3σ of a gap or of either end the smoothed velocity is made up (filled or reflected samples): left out
    reach = int(np.ceil(3.0 * LAG_SMOOTH_S / spacing))
    edge = np.ones((reach, values.shape[1]), dtype=bool)
    padded = np.concatenate([edge, missing, edge])
    near = np.lib.stride_tricks.sliding_window_view(padded, 2 * reach + 1, axis=0).any(axis=-1)
    v[near] = np.nan
    return v


def estimate_lag(times: np.ndarray, positions: np.ndarray, reference_times: np.ndarray, reference: np.ndarray,
                 max_lag: float = 0.25, step: float = 0.002, joints: tuple[int, ...] | None = None, on: str = "velocity") -> float:
    """How late a joint trajectory is against a reference system on the same clock, s: a sensor's capture-to-stamp
    latency (its stamps and world joints), or the residual lag of a fused output.

    times : (N,) stamps, s, increasing;  positions : (N, 25, 3) joints in world, m (NaN missing)
    reference_times : (R,) s;  reference : (R, 25, 3) world m (anatomical centres; NaN missing)
    joints : only these joints (e.g. ``CENTRE_JOINTS`` for a single sensor, whose mirrored frames swap the rest)
    on : "velocity" — τ minimises the mean squared difference between the trajectory's velocities at t and the
    reference's at t − τ, both resampled every ``LAG_GRID_S`` and smoothed alike (Gaussian derivative, σ
    ``LAG_SMOOTH_S``): an offset fixed in the body's frame (the joint definition, the head a centimetre forward)
    moves with the body, so while walking forward it looks like a lead or a lag of the positions (1 cm at 0.3 m/s
    is 33 ms), while it barely changes the velocities — for a sensor's own latency;  "position" — the same on the
    positions, each joint's mean difference removed (the thesis's brute-force alignment, §3.4.2): the lag of the
    motion as a whole, which a prediction that follows the slow motion and not a 2 Hz gait bob removes, where the
    velocities weigh the bob most — for an output's residual lag, on a take without body-frame offsets.
    Over τ ∈ [−max_lag, max_lag] in ``step`` s, refined by a parabola through the best three; NaN without overlap.
    """
    t = np.asarray(times, dtype=np.float64)
    p = np.asarray(positions, dtype=np.float64)
    ref_t = np.asarray(reference_times, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    if joints is not None:
        p, ref = p[:, list(joints)], ref[:, list(joints)]
    lo, hi = max(t[0], ref_t[0]) if t.size else 0.0, min(t[-1], ref_t[-1]) if t.size else 0.0
    if t.size < 3 or hi - lo < 1.0:
        return float("nan")
    grid = np.arange(lo, hi, LAG_GRID_S)
    ref_grid = np.arange(ref_t[0], ref_t[-1], LAG_GRID_S)
    vel = _uniform(t, p.reshape(len(t), -1), grid)
    ref_v = _uniform(ref_t, ref.reshape(len(ref_t), -1), ref_grid)
    if on == "velocity":
        vel, ref_v = _smooth_velocity(vel, LAG_GRID_S), _smooth_velocity(ref_v, LAG_GRID_S)
    elif on != "position":
        raise ValueError(f"estimate_lag compares 'velocity' or 'position', not {on!r}")
    lags = np.arange(-max_lag, max_lag + step / 2, step)
    cost = np.full(lags.size, np.nan)
    for i, tau in enumerate(lags):
        shifted = grid - tau
        inside = (shifted >= ref_grid[0]) & (shifted <= ref_grid[-1])
        if inside.sum() < 30:
            continue
        at = np.stack([np.interp(shifted[inside], ref_grid, ref_v[:, c]) for c in range(ref_v.shape[1])], axis=1)
        d = vel[inside] - at
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)     # columns without data
            if on == "position":
                d = d - np.nanmean(d, axis=0)
            cost[i] = np.nanmean(d**2)
    if not np.isfinite(cost).any():
        return float("nan")
    b = int(np.nanargmin(cost))
    if 0 < b < lags.size - 1 and np.isfinite(cost[b - 1:b + 2]).all():
        c0, c1, c2 = cost[b - 1:b + 2]
        den = c0 - 2 * c1 + c2
        if den > 0:
            return float(lags[b] + 0.5 * step * (c0 - c2) / den)
    return float(lags[b])


# ---------------------------------------------------------------- TOML

def save_view_bias(path: str | os.PathLike, model: ViewBias) -> Path:
    """Write ``model`` as TOML: format/version, [metadata], [sensors.<name>] depth / latency (/ joints), [joints.<Name>]."""
    import tomli_w

    doc = {"format": FORMAT, "version": VERSION,
           "units": "metres and seconds; pull b = depth + constant + cos2 x cos(2 phi) (+ the sensor's per-joint term), "
                    "positive toward the sensor along its line of sight; latency = capture-to-stamp delay",
           "metadata": {k: v for k, v in model.metadata.items() if v is not None}, "sensors": {}, "joints": {}}
    for i, name in enumerate(model.sensors):
        entry = {"depth": round(float(model.depth[i]), 6), "latency": round(float(model.latency[i]), 6)}
        if np.any(model.sensor_joint[i] != 0):
            entry["joints"] = [round(float(v), 6) for v in model.sensor_joint[i]]
        doc["sensors"][name] = entry
    for j, name in enumerate(JOINT_NAMES):
        doc["joints"][name] = {"constant": round(float(model.joint[j]), 6), "cos2": round(float(model.joint_cos2[j]), 6)}
    path = Path(path)
    path.write_text("# rehabvr view bias: per-sensor pull along the line of sight and latency, see docs/fusion.md\n"
                    + tomli_w.dumps(doc), encoding="utf-8")
    return path


def _number(value, where: str, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value) or not low <= value <= high:
        raise FormatError(f"{where} must be a number from {low} to {high}, got {value!r}")
    return float(value)


def load_view_bias(path: str | os.PathLike) -> ViewBias:
    """Read a view-bias TOML file; any problem raises one FormatError sentence naming the file."""
    path = Path(path)
    doc = read_product(path, FormatError, "view-bias file", FORMAT, VERSION, "a rehabvr view bias", "(fit one with `rehabvr fuse … --fit-view-bias`)")
    sensors, joints = doc.get("sensors"), doc.get("joints", {})
    if not isinstance(sensors, dict) or not sensors or not isinstance(joints, dict):
        raise FormatError(f"view-bias file {path} needs a [sensors.<name>] table per sensor (and optional [joints.<Name>])")
    names = tuple(sensors)
    model = ViewBias.zero(names)
    for i, name in enumerate(names):
        entry = sensors[name]
        if not isinstance(entry, dict) or set(entry) - {"depth", "latency", "joints"}:
            raise FormatError(f"view-bias file {path}: [sensors.{name}] may hold only depth, latency and joints")
        model.depth[i] = _number(entry.get("depth", 0.0), f"view-bias file {path}: sensors.{name}.depth", -MAX_PULL_M, MAX_PULL_M)
        model.latency[i] = _number(entry.get("latency", 0.0), f"view-bias file {path}: sensors.{name}.latency", 0.0, 1.0)
        if "joints" in entry:
            v = entry["joints"]
            if not isinstance(v, list) or len(v) != N_JOINTS:
                raise FormatError(f"view-bias file {path}: sensors.{name}.joints must list 25 numbers (metres), got {v!r}")
            model.sensor_joint[i] = [_number(x, f"view-bias file {path}: sensors.{name}.joints", -MAX_PULL_M, MAX_PULL_M) for x in v]
    for name, entry in joints.items():
        if name not in J:
            raise FormatError(f"view-bias file {path} names an unknown joint {name!r}")
        if not isinstance(entry, dict) or set(entry) - {"constant", "cos2"}:
            raise FormatError(f"view-bias file {path}: [joints.{name}] may hold only constant and cos2")
        model.joint[J[name]] = _number(entry.get("constant", 0.0), f"view-bias file {path}: joints.{name}.constant", -MAX_PULL_M, MAX_PULL_M)
        model.joint_cos2[J[name]] = _number(entry.get("cos2", 0.0), f"view-bias file {path}: joints.{name}.cos2", -MAX_PULL_M, MAX_PULL_M)
    meta = doc.get("metadata", {})
    return ViewBias(model.sensors, model.depth, model.joint, model.joint_cos2, model.sensor_joint, model.latency,
                    dict(meta) if isinstance(meta, dict) else {})


def view_bias_from_settings(path: str) -> ViewBias | None:
    """The ``[fusion] view_bias`` setting → the loaded product, or None when empty (off)."""
    return load_view_bias(path) if path else None


def remove_from_take(names: list[str], sensor_positions: np.ndarray, observations: np.ndarray, quality: np.ndarray,
                     reference: np.ndarray, product: ViewBias | None, fit_self: bool) -> tuple[np.ndarray, ViewBias | None]:
    """Offline: a take's grid-aligned observations with the view bias removed, and the bias used.

    names : K sensors;  sensor_positions : (K, 3);  observations : (K, T, 25, 3) world m;  quality : (K, T, 25)
    reference : (T, 25, 3) a first fused pose (lines of sight, facing);  product : the calibration file's (or None)
    fit_self : fit the take's own pull terms (they replace the product's; its latencies stay)
    """
    view = product
    if fit_self and len(names) >= 2:
        own = fit_view_bias(observations, quality, sensor_positions, reference, names, metadata={"fitted_on": "this take"})
        view = own if product is None else product.with_pull(own)
    if view is None:
        return observations, None
    return view.correct(names, observations, reference, sensor_positions), view
