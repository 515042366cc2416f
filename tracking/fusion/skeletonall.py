"""A first calibration of every sensor from the subject's skeleton, for a lab without a calibration sphere (#18, ``--all``).

Nothing here needs a calibration: each sensor's skeleton is taken in its own
camera frame (OpenCV axes, metres), and only points that a left/right mirror
maps onto themselves are compared — the midline joints and the midpoints of
the left/right pairs — so a sensor that sees the subject from behind (and
swaps the labels) or swaps the legs agrees with the others without any side
being resolved.  Then:

0. each sensor's lag against the others (its own capture-to-stamp latency) is
   measured on the heights of its points and removed (``relative_lags``):
   in a circle walk a lag looks like a turn about the circle's centre;
1. every pair of sensors is fitted robustly over time (``robust_rigid``:
   Huber IRLS over a weighted Kabsch) on the instants both see the subject;
2. a maximum-overlap spanning tree rooted at the reference sensor chains the
   pair fits, so a sensor that shares too little with the reference is placed
   through another one;
3. each sensor is refitted against the consensus of the others
   (``calibration.skeleton.fit_sensor_pose``: its block jackknife gives the
   uncertainty and its spread rules say what movement is missing);
4. the view pull every sensor's view of a point shares along its own line of
   sight (``view_pull``) is estimated from where the placed sensors disagree,
   removed in each sensor's frame, and step 3 repeated (``PULL_ROUNDS``);
5. the world frame: the floor is the plane through the ankles while they
   stand still (stance), lowered by the ankle joint's height above the
   floor; its normal is world up (+Z), the floor is Z = 0, the reference
   sensor's viewing direction along the floor is world +X, and the origin is
   on the floor below the reference sensor's optical centre.

That world differs from the sphere calibration's (origin under the first
sphere position, X toward the second) by a turn about the vertical and a
shift along the floor only: both are Z up with the floor at Z = 0.

Arrays: sensor points (K, T, P, 3) in each sensor's own camera frame, m;
poses (4, 4) ``T_target_source``.  Pure maths: arrays in, small dataclasses
and a ``StepReport`` out.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree
from scipy.stats import t as student_t

from calibration.frames import make_pose, transform_points
from calibration.skeleton import BLOCK_S, MIN_BLOCKS, MIN_SAMPLES, fit_sensor_pose, robust_rigid, with_sensor_pose
from tracking.errors import CalibrationError
from tracking.skeleton import JOINT_INDEX, MIRROR, TRACKED

#: Joints whose mirror-invariant points are compared: the midline ones as they are, the paired ones as the midpoint of
#: left and right (hands, hand tips and thumbs are left out: small, often occluded and the noisiest).
FIT_JOINTS = ("SpineBase", "SpineMid", "Neck", "Head", "SpineShoulder", "ShoulderLeft", "ElbowLeft", "WristLeft",
              "HipLeft", "KneeLeft", "AnkleLeft", "FootLeft")
_FIT_INDEX = np.array([JOINT_INDEX[n] for n in FIT_JOINTS])
_PAIR_INDEX = MIRROR[_FIT_INDEX]
#: Rows of the invariant points used for the body's up direction (SpineBase, SpineShoulder).
_UP_FROM, _UP_TO = FIT_JOINTS.index("SpineBase"), FIT_JOINTS.index("SpineShoulder")
_ANKLES = np.array([JOINT_INDEX["AnkleLeft"], JOINT_INDEX["AnkleRight"]])
#: Grid rate of the sensors' points, Hz, and the longest gap the spline bridges, s.
RATE_HZ = 30.0
MAX_GAP_S = 0.1
#: An ankle moving slower than this stands on the floor (stance), m/s, measured over ``STANCE_SPAN_S`` (a frame-to-frame
#: difference would be mostly the sensor's noise: 1–2 cm per frame at 3 m is 0.5 m/s at 30 Hz).
STANCE_SPEED_M_S = 0.2
STANCE_SPAN_S = 0.33
#: Height of the Kinect ankle joint above the floor during stance, m (chosen on the benchmark's tuning takes only).
ANKLE_HEIGHT_M = 0.092
#: Huber threshold of the floor's plane fit, m, and its IRLS rounds.
FLOOR_HUBER_M = 0.015
FLOOR_ROUNDS = 8
#: Smallest RMS distance of the stance ankles from their centroid along the floor for its tilt to be trusted, m.
MIN_FLOOR_SPREAD_M = 0.4
#: Largest lag between two sensors' stamps looked for, s (Kinect v2 latencies differ by tens of milliseconds).
MAX_LAG_S = 0.1
#: Rounds of refitting every sensor against the others' consensus.
REFINE_ROUNDS = 3
#: Rounds of the view pull's estimate, each followed by a refit of every sensor (0 leaves the pull in).
PULL_ROUNDS = 2
#: A point disagreeing with the others' mean by more than this is left out of the pull's estimate, m.
PULL_OUTLIER_M = 0.10
#: 1σ of the error every sensor's world pose carries that no jackknife over the walk can see, because the whole walk
#: shares it: the view pull left in the rigid fits, the ankle joint's height (m, deg).  Chosen on the benchmark's tuning
#: takes only: there the jackknife bounds alone covered 5 of 16 sensor poses from 60 s of walking and 0 of 16 from
#: 120 s, whose errors were no smaller (26–47 and 27–40 mm at the worst sensor).
SYSTEMATIC_M = 0.017
SYSTEMATIC_DEG = 0.3


def view_pull(obs: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(P,) the pull β_p every sensor's view of point p shares along its own line of sight, m (+ away from the sensor).

    obs (K, T, P, 3) world m, centres (K, 3) the sensors' optical centres.  Model: y_kp(t) = x_p(t) + β_p d_kp(t) + e,
    d the unit vector from sensor k to the point; eliminating x_p(t) as the mean of the sensors seeing it at t leaves
    β_p = Σ (d − d̄)·(y − ȳ) / Σ |d − d̄|² (hand-written: a one-parameter least squares per point, refitted once
    without the samples further than ``PULL_OUTLIER_M`` from the model).  A pull that differs between the points (the
    trunk seen nearer, thin limbs further) tilts a rigid fit: the head's line of sight is level, the ankles' steep.
    """
    d = obs - centres[:, None, None, :]
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    seen = np.isfinite(obs).all(axis=-1)
    beta = np.zeros(obs.shape[2])
    for _ in range(2):
        use = seen & (seen.sum(axis=0) >= 2)[None]
        n = np.maximum(use.sum(axis=0), 1)[..., None]
        y_bar = np.where(use[..., None], obs, 0.0).sum(axis=0) / n
        d_bar = np.where(use[..., None], d, 0.0).sum(axis=0) / n
        dy = np.where(use[..., None], obs - y_bar, 0.0)
        dd = np.where(use[..., None], d - d_bar, 0.0)
        beta = np.sum(dd * dy, axis=(0, 1, 3)) / np.maximum(np.sum(dd * dd, axis=(0, 1, 3)), 1e-12)
        seen = seen & ~(np.linalg.norm(dy - beta[None, None, :, None] * dd, axis=-1) > PULL_OUTLIER_M)
    return beta


def without_pull(points: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """(..., P, 3) camera-frame points with the pull ``beta`` (P,) removed along each one's ray: x = y − β ŷ."""
    return points - beta[:, None] * points / np.linalg.norm(points, axis=-1, keepdims=True)


@dataclass(frozen=True, eq=False)
class SkeletonViews:
    """Every sensor's mirror-invariant points of the subject on one time grid, each in its own camera frame.

    names (K,); times (T,) s; points (K, T, P, 3) m (NaN where not tracked; P = len(FIT_JOINTS));
    ankles (K, T, 2, 3) m, the two ankles whatever their labels (for the floor)
    """

    names: tuple[str, ...]
    times: np.ndarray
    points: np.ndarray
    ankles: np.ndarray

    def index(self, name: str) -> int:
        if name not in self.names:
            raise CalibrationError(f"calibrate skeleton --all: no sensor {name!r} in the recording (sensors: {', '.join(self.names)})")
        return self.names.index(name)


def invariant_points(positions: np.ndarray, states: np.ndarray) -> np.ndarray:
    """(..., P, 3) the points a left/right mirror maps onto themselves, from (..., 25, 3) joints and (..., 25) states.

    Midline joints as they are, paired joints as the midpoint of left and right; NaN unless every joint used is tracked.
    """
    pos = np.where((np.asarray(states) >= TRACKED)[..., None], np.asarray(positions, dtype=np.float64), np.nan)
    return 0.5 * (pos[..., _FIT_INDEX, :] + pos[..., _PAIR_INDEX, :])


def subject_body(positions: np.ndarray, states: np.ndarray, body_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One body per frame of a sensor's stream: the present body nearest where the subject usually is.

    positions (N, B, 25, 3), states (N, B, 25), body_ids (N, B) → positions (N, 25, 3), states (N, 25).  Where the
    subject usually is: the median SpineBase of the frames holding one body (all frames when none does); a passer-by
    crossing the room is further from it.
    """
    pos, st, ids = np.asarray(positions, dtype=np.float64), np.asarray(states, dtype=np.float64), np.asarray(body_ids)
    root = pos[:, :, JOINT_INDEX["SpineBase"]]
    present = (ids >= 0) & np.isfinite(root).all(axis=-1)
    single = present & (present.sum(axis=1) == 1)[:, None]
    pool = root[single] if single.any() else root[present]
    if not len(pool):
        return np.full(pos.shape[:1] + pos.shape[2:], np.nan), np.zeros(st.shape[:1] + st.shape[2:])
    centre = np.median(pool, axis=0)
    d = np.where(present, np.linalg.norm(np.nan_to_num(root - centre, nan=1e9), axis=-1), np.inf)
    slot = np.argmin(d, axis=1)
    rows = np.arange(len(slot))
    out, out_st = pos[rows, slot].copy(), st[rows, slot].copy()
    none = ~present.any(axis=1)
    out[none], out_st[none] = np.nan, 0.0
    return out, out_st


def skeleton_views(names: tuple[str, ...], times: list[np.ndarray], camera_points: list[np.ndarray], states: list[np.ndarray],
                   rate: float = RATE_HZ) -> SkeletonViews:
    """Resample every sensor's subject (camera frame) onto one grid.

    names (K,); times[k] (N_k,) s; camera_points[k] (N_k, 25, 3) the subject's joints in sensor k's camera frame, m;
    states[k] (N_k, 25).  Cubic splines over gaps up to ``MAX_GAP_S`` (``tracking.analysis.resample``).
    """
    from tracking.analysis.resample import resample_cubic, uniform_times

    spans = [(t[0], t[-1]) for t in times if len(t)]
    if not spans:
        raise CalibrationError("calibrate skeleton --all: no sensor streamed any sample")
    grid = uniform_times(min(s[0] for s in spans), max(s[1] for s in spans), rate)
    points, ankles = [], []
    for t, p, s in zip(times, camera_points, states):
        if len(t) < 2:
            points.append(np.full((len(grid), len(FIT_JOINTS), 3), np.nan))
            ankles.append(np.full((len(grid), 2, 3), np.nan))
            continue
        tracked = np.where((np.asarray(s) >= TRACKED)[..., None], p, np.nan)
        points.append(resample_cubic(t, invariant_points(p, s), grid, MAX_GAP_S))
        ankles.append(resample_cubic(t, tracked[:, _ANKLES], grid, MAX_GAP_S))
    return SkeletonViews(tuple(names), grid, np.stack(points), np.stack(ankles))


@dataclass(frozen=True, eq=False)
class FloorFit:
    """The floor in the reference sensor's camera frame.

    normal (3,) unit, up;  offset : height of the reference's optical centre above the floor, m (``n·p + offset`` is a
    point's height);  tilt_sigma_deg, height_sigma_m : block-jackknife 1σ;  factor : Student's 95 % factor;
    spread : RMS distance of the stance ankles from their centroid along the floor, m;  points : stance samples used
    """

    normal: np.ndarray
    offset: float
    tilt_sigma_deg: float
    height_sigma_m: float
    factor: float
    spread: float
    points: int


def _plane(points: np.ndarray, weights: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit normal toward ``up``, centroid) of the weighted least-squares plane through (N, 3) points."""
    w = weights / max(weights.sum(), 1e-12)
    c = w @ points
    d = points - c
    # the normal is the direction of least weighted variance: the last eigenvector of Σ w d dᵀ
    _, vecs = np.linalg.eigh((d * w[:, None]).T @ d)
    n = vecs[:, 0]
    return (n if n @ up >= 0 else -n), c


def robust_plane(points: np.ndarray, up: np.ndarray, delta: float = FLOOR_HUBER_M, rounds: int = FLOOR_ROUNDS):
    """Huber-robust plane through (N, 3) points: (normal toward ``up``, centroid, final weights)."""
    w = np.ones(len(points))
    n, c = _plane(points, w, up)
    for _ in range(rounds):
        r = np.abs((points - c) @ n)
        # Huber IRLS: w_i = min(1, δ / |r_i|)
        w = np.minimum(1.0, delta / np.maximum(r, 1e-9))
        n, c = _plane(points, w, up)
    return n, c, w


def fit_floor(ankles: np.ndarray, times: np.ndarray, up: np.ndarray, ankle_height: float = ANKLE_HEIGHT_M,
              block_s: float = BLOCK_S) -> FloorFit:
    """The floor from the standing ankles: (K, T, 2, 3) ankles in the reference frame, m; times (T,) s; up (3,) a first
    guess of up (the body's spine).  CalibrationError when too few stance samples or blocks."""
    h = max(1, int(round(STANCE_SPAN_S / 2 / max(float(np.median(np.diff(times))), 1e-6))))
    # speed over the span: |p(t + h) − p(t − h)| / (t_{i+h} − t_{i−h}); NaN (not stance) within h of either end
    speed = np.full(ankles.shape[:3], np.nan)
    span = (times[2 * h:] - times[:-2 * h])[None, :, None]
    speed[:, h:-h] = np.linalg.norm(ankles[:, 2 * h:] - ankles[:, :-2 * h], axis=-1) / span
    with np.errstate(invalid="ignore"):
        stance = np.isfinite(ankles).all(axis=-1) & (speed < STANCE_SPEED_M_S)
    k_idx, t_idx, a_idx = np.nonzero(stance)
    if len(t_idx) < MIN_SAMPLES:
        raise CalibrationError(f"the ankles stood still in view in only {len(t_idx)} samples (need {MIN_SAMPLES}): the floor "
                               "cannot be found — ask the patient to walk around the room, every step on the floor in view")
    pts = ankles[k_idx, t_idx, a_idx]
    block = np.floor((times[t_idx] - times[0]) / block_s).astype(np.int64)
    blocks = np.unique(block)
    if len(blocks) < MIN_BLOCKS:
        raise CalibrationError(f"the ankles stood still in view over only {len(blocks) * block_s:.0f} s (need "
                               f"{MIN_BLOCKS * block_s:.0f}) — ask the patient to walk around the room for longer")
    n, c, w = robust_plane(pts, up)
    # height of the reference's optical centre (the frame's origin) above the floor: −n·c + ankle height
    offset = float(-n @ c + ankle_height)
    # block jackknife of the normal (its angle to the full fit) and of the offset; var = (n−1)/n Σ (θ_(−i) − θ̄)²
    leave = [robust_plane(pts[block != b], up, rounds=3) for b in blocks]
    normals = np.array([x[0] for x in leave])
    offsets = np.array([-x[0] @ x[1] + ankle_height for x in leave])
    m = len(blocks)
    tilt = np.sqrt((m - 1) / m * np.sum((normals - normals.mean(axis=0)) ** 2))
    height = np.sqrt((m - 1) / m * np.sum((offsets - offsets.mean()) ** 2))
    along = (pts - c) - np.outer((pts - c) @ n, n)
    spread = float(np.sqrt(np.sum(w * np.sum(along ** 2, axis=1)) / w.sum()))
    factor = float(student_t.ppf(0.975, m - 1))
    return FloorFit(n, offset, float(np.degrees(tilt)), float(height), factor, spread, int(len(pts)))


def world_from_floor(floor: FloorFit, heading: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """(4, 4) T_world_reference of the convention (module docstring): +Z the floor's normal, Z = 0 the floor, +X the
    reference's viewing direction ``heading`` (its camera z axis) along the floor, the origin below its optical centre."""
    n = floor.normal
    x = heading - (heading @ n) * n
    if np.linalg.norm(x) < 0.1:
        raise CalibrationError("the reference sensor looks almost straight down: its heading along the floor is undefined; "
                               "choose another --reference-sensor")
    x /= np.linalg.norm(x)
    r = np.stack([x, np.cross(n, x), n])                  # rows: the world axes in the reference frame
    origin = -floor.offset * n                            # the floor point below the reference's optical centre
    return make_pose(r, -r @ origin)


@dataclass(frozen=True, eq=False)
class AllSensorsFit:
    """Every sensor placed relative to the reference sensor, then in the world.

    names (K,); reference : its index;  T_reference (K, 4, 4) T_ref_camera_k;  T_world (K, 4, 4) T_world_camera_k;
    sigma (K, 6) 1σ of each pose relative to the reference (rotation vector deg × 3, optical centre m × 3; zero for
    the reference);  factor (K,) Student's 95 % factor;  spread (K, 3) the fitted points' spread about the x, y, z axes
    of the reference frame, m;  samples (K,) points paired;  problems : per sensor, why the walk cannot constrain it;
    chained : per sensor, the sensor its first placement went through (itself when direct);  overlap (K, K) points
    both sensors saw;  floor : the floor fit;  pull (P,) the view pull removed from each point, m (+ away from the sensor);
    lags (K,) how late each sensor's stamps were against the others', s (removed before the fits; they sum to zero)
    """

    names: tuple[str, ...]
    reference: int
    T_reference: np.ndarray
    T_world: np.ndarray
    sigma: np.ndarray
    factor: np.ndarray
    spread: np.ndarray
    samples: np.ndarray
    problems: tuple[tuple[str, ...], ...]
    chained: tuple[str, ...]
    overlap: np.ndarray
    floor: FloorFit
    pull: np.ndarray
    lags: np.ndarray

    def bounds(self, k: int) -> tuple[float, float]:
        """(position m, rotation deg) 95 % bounds of sensor k's world pose: its fit relative to the reference, the
        floor's tilt (lever arm: its distance from the reference) and height, and the systematic term (``SYSTEMATIC_M``,
        ``SYSTEMATIC_DEG``), added in quadrature."""
        f = self.floor
        tilt = f.factor * f.tilt_sigma_deg
        reach = float(np.linalg.norm(self.T_reference[k][:3, 3]))
        rel_pos = self.factor[k] * float(np.linalg.norm(self.sigma[k, 3:]))
        rel_rot = self.factor[k] * float(np.linalg.norm(self.sigma[k, :3]))
        z = float(student_t.ppf(0.975, np.inf))
        pos = np.sqrt(rel_pos ** 2 + (f.factor * f.height_sigma_m) ** 2 + (np.radians(tilt) * reach) ** 2 + (z * SYSTEMATIC_M) ** 2)
        return float(pos), float(np.sqrt(rel_rot ** 2 + tilt ** 2 + (z * SYSTEMATIC_DEG) ** 2))


def _pair_overlap(points: np.ndarray) -> np.ndarray:
    seen = np.isfinite(points).all(axis=-1).reshape(points.shape[0], -1).astype(np.float64)   # (K, T·P)
    return seen @ seen.T


def chain_poses(views: SkeletonViews, reference: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First placements T_ref_k (K, 4, 4) by chaining pair fits along a maximum-overlap spanning tree from the reference.

    returns : poses (NaN for sensors the tree cannot reach), predecessor index per sensor (−1 for the reference and the
    unreached), overlap (K, K) points both saw
    """
    k_count = len(views.names)
    overlap = _pair_overlap(views.points)
    usable = overlap >= MIN_SAMPLES
    np.fill_diagonal(usable, False)
    # scipy's spanning tree minimises the summed weights; 1/overlap makes it the maximum-overlap tree (only the edges'
    # order matters to a spanning tree), zero meaning no edge
    weights = np.where(usable, 1.0 / np.maximum(overlap, 1.0), 0.0)
    tree = minimum_spanning_tree(weights)
    order, pred = breadth_first_order(tree, reference, directed=False, return_predecessors=True)
    poses = np.full((k_count, 4, 4), np.nan)
    poses[reference] = np.eye(4)
    flat = views.points.reshape(k_count, -1, 3)
    for k in order[1:]:
        p = pred[k]
        both = np.isfinite(flat[k]).all(axis=1) & np.isfinite(flat[p]).all(axis=1)
        # T_p_k maps sensor k's camera frame onto p's; T_ref_k = T_ref_p · T_p_k
        poses[k] = poses[p] @ robust_rigid(flat[k][both], flat[p][both]).pose
    predecessor = np.where(pred < 0, -1, pred)
    predecessor[reference] = -1
    return poses, predecessor, overlap


@dataclass(frozen=True)
class AllLimits:
    """PASS limits of ``--all`` (95 % bounds of each sensor's world pose, and of the floor).  A first calibration within
    5 cm lets the fusion and the drift monitor start; the benchmark's target (3 cm) is tighter than the systematic
    term alone allows (1.96 × ``SYSTEMATIC_M``)."""

    position_mm: float = 50.0
    rotation_deg: float = 1.5
    floor_tilt_deg: float = 1.0
    floor_height_mm: float = 20.0
    min_floor_spread_m: float = MIN_FLOOR_SPREAD_M


def relative_lags(heights: np.ndarray, times: np.ndarray, max_lag: float = MAX_LAG_S) -> np.ndarray:
    """(K,) how late each sensor's samples are against the others', s, summing to zero (only the differences matter).

    heights : (K, T, P) every sensor's points' heights in one (roughly levelled) world, m;  times (T,) s.
    Each sensor's lag d_k against the mean of the others (``tracking.fusion.viewbias.estimate_lag`` on the vertical
    velocities: the gait's bob, a foot raised) is τ_k − mean_{j≠k} τ_j; with Σ τ = 0 that is τ_k K / (K − 1).
    A sensor without a measurable lag gets 0.
    """
    from tracking.fusion.viewbias import estimate_lag

    k_count = heights.shape[0]
    d = np.zeros(k_count)
    if k_count < 2:
        return d
    for k in range(k_count):
        others = np.delete(heights, k, axis=0)
        seen = np.isfinite(others)
        mean = np.where(seen, others, 0.0).sum(axis=0) / np.where(seen.any(axis=0), seen.sum(axis=0), np.nan)
        d[k] = estimate_lag(times, heights[k], times, mean, max_lag=max_lag)
    d = np.nan_to_num(d)
    tau = d * (k_count - 1) / k_count
    return tau - tau.mean()


def shifted(views: SkeletonViews, lags: np.ndarray) -> SkeletonViews:
    """``views`` with each sensor's samples moved ``lags[k]`` s earlier (a sensor stamped late by τ saw at t − τ what it
    stamped t): cubic resampling of the grid, gaps as ``MAX_GAP_S``."""
    from tracking.analysis.resample import resample_cubic

    points = np.stack([resample_cubic(views.times - lag, views.points[k], views.times, MAX_GAP_S) for k, lag in enumerate(lags)])
    ankles = np.stack([resample_cubic(views.times - lag, views.ankles[k], views.times, MAX_GAP_S) for k, lag in enumerate(lags)])
    return replace(views, points=points, ankles=ankles)


def fit_all_sensors(views: SkeletonViews, reference: str, limits: AllLimits = AllLimits(),
                    ankle_height: float = ANKLE_HEIGHT_M, lag: bool = True) -> AllSensorsFit:
    """Place every sensor of ``views`` relative to ``reference`` and in the world (module docstring).

    lag : measure each sensor's lag against the others and remove it first (``relative_lags``)

    CalibrationError naming the sensors the walk does not place (no overlap with any placed sensor), or when the floor
    cannot be found.
    """
    ref = views.index(reference)
    k_count = len(views.names)
    poses, pred, overlap = chain_poses(views, ref)
    seen = np.isfinite(views.points).all(axis=-1).sum(axis=(1, 2))
    lost = [k for k in range(k_count) if not np.isfinite(poses[k]).all()]
    if lost:
        parts = []
        for k in lost:
            others = overlap[k].copy()
            others[k] = 0.0
            if seen[k] == 0:
                parts.append(f"{views.names[k]} never saw the subject (no tracked joints): check that it is switched on and "
                             "aimed at where the patient walks")
            else:
                best = int(np.argmax(others))
                parts.append(f"{views.names[k]} saw the subject together with another sensor in only {others[best]:.0f} joint "
                             f"samples (most with {views.names[best]}; need {MIN_SAMPLES}): ask the patient to walk through "
                             f"the part of the room it sees, in view of at least one other sensor too")
        raise CalibrationError("calibrate skeleton --all: " + "; ".join(parts))
    # a first world from the chained placements, so the refits below measure spread about the true vertical
    world = world_from_floor(_floor_of(views, poses, ankle_height))
    lags = np.zeros(k_count)
    if lag:
        # each sensor's stamps are late by its own latency; while the subject walks a circle, a lag between two sensors
        # is a turn about the circle's centre to a rigid fit, so the lags are measured first, on the heights alone
        # (a turn about the vertical leaves them unchanged), and each sensor's samples shifted back by its own
        lags = relative_lags(np.stack([transform_points(world @ p, views.points[k]) for k, p in enumerate(poses)])[..., 2],
                             views.times)
        views = shifted(views, lags)
        poses, pred, overlap = chain_poses(views, ref)
        world = world_from_floor(_floor_of(views, poses, ankle_height))
    placed = np.stack([world @ p for p in poses])                                  # T_world_k
    obs = np.stack([transform_points(placed[k], views.points[k]) for k in range(k_count)])
    quality = np.isfinite(obs).all(axis=-1).astype(np.float64)
    sigma = np.zeros((k_count, 6))
    factor = np.full(k_count, 2.0)
    spread = np.zeros((k_count, 3))
    samples = np.zeros(k_count, dtype=np.int64)
    problems: list[tuple[str, ...]] = [()] * k_count
    others = [k for k in range(k_count) if k != ref]
    points, beta = views.points, np.zeros(views.points.shape[2])
    for pull_round in range(PULL_ROUNDS + 1):
        if pull_round:
            # the pull the views share along their own lines of sight, from where the placed sensors disagree; removed in
            # each sensor's own frame (its ray is the point's direction from its optical centre, the frame's origin)
            beta = beta + view_pull(obs, placed[:, :3, 3])
            points = without_pull(views.points, beta)
            obs = np.stack([transform_points(placed[k], points[k]) for k in range(k_count)])
        for round_ in range(REFINE_ROUNDS):
            last = pull_round == PULL_ROUNDS and round_ == REFINE_ROUNDS - 1
            for k in others:
                # the consensus of whichever others see a point (one is enough: the chain already placed them all)
                try:
                    fit = fit_sensor_pose(placed[k], obs, quality, views.times, k, max_rotation_deg=limits.rotation_deg,
                                          max_translation_m=limits.position_mm / 1000, min_others=1, jackknife=last)
                except CalibrationError as exc:
                    raise CalibrationError(f"calibrate skeleton --all: {views.names[k]}: {exc} — ask the patient to walk "
                                           "longer through the part of the room it sees") from None
                placed[k] = fit.T_world_camera
                obs[k] = transform_points(fit.correction, obs[k])
                if last:
                    sigma[k], factor[k], spread[k], samples[k], problems[k] = fit.sigma, fit.factor, fit.spread, fit.samples, fit.problems
    # the floor again with the refined placements (the reference was not refitted: placed[ref] is the first world)
    poses = np.stack([np.linalg.inv(placed[ref]) @ p for p in placed])         # T_ref_k
    ankle = FIT_JOINTS.index("AnkleLeft")
    floor = _floor_of(replace(views, points=points, ankles=without_pull(views.ankles, beta[[ankle, ankle]])), poses, ankle_height)
    world = world_from_floor(floor)
    chained = tuple(views.names[k] if pred[k] in (-1, ref) else views.names[pred[k]] for k in range(k_count))
    return AllSensorsFit(views.names, ref, poses, np.stack([world @ p for p in poses]), sigma, factor, spread, samples,
                         tuple(problems), chained, overlap, floor, beta, lags)


def _floor_of(views: SkeletonViews, poses: np.ndarray, ankle_height: float) -> FloorFit:
    """The floor in the reference frame from every sensor's ankles placed with ``poses`` (K, 4, 4) T_ref_k; the first
    guess of up is the mean direction of the subject's spine (SpineBase → SpineShoulder)."""
    k_count = len(views.names)
    spine = np.concatenate([transform_points(poses[k], views.points[k][:, _UP_TO]) - transform_points(poses[k], views.points[k][:, _UP_FROM])
                            for k in range(k_count)])
    spine = spine[np.isfinite(spine).all(axis=-1)]
    if not len(spine):
        raise CalibrationError("calibrate skeleton --all: no sensor saw the subject's spine, so which way is up is unknown")
    up = np.mean(spine / np.linalg.norm(spine, axis=1, keepdims=True), axis=0)
    ankles = np.stack([transform_points(poses[k], views.ankles[k]) for k in range(k_count)])
    return fit_floor(ankles, views.times, up / np.linalg.norm(up), ankle_height)


def walk_problems(fit: AllSensorsFit, limits: AllLimits) -> tuple[str, ...]:
    """Why the walk cannot constrain the calibration, each with the movement to ask for (empty when it can)."""
    out = []
    f = fit.floor
    if f.spread < limits.min_floor_spread_m:
        out.append(f"the feet covered only {f.spread:.2f} m of floor around their centre (need {limits.min_floor_spread_m:.2f} m): "
                   "the floor's tilt is poorly constrained — ask the patient to walk around the whole room")
    for k, name in enumerate(fit.names):
        out += [f"{name}: {p}" for p in fit.problems[k]]
        pos, rot = fit.bounds(k)
        if k != fit.reference and not fit.problems[k] and (pos * 1000 > limits.position_mm or rot > limits.rotation_deg):
            out.append(f"{name}: its pose is too uncertain (±{pos * 1000:.0f} mm, ±{rot:.2f}° at 95 %) — ask the patient to walk "
                       "longer, through the whole of its view and the others'")
    return tuple(out)


def run_all(calib, views: SkeletonViews, reference: str, limits: AllLimits = AllLimits(), where: str = ""):
    """``calibrate skeleton --all`` as a ``StepReport``: every sensor's pose and its 95 % bound, the floor, PASS/FAIL.

    calib : a ``Calibration`` whose cameras give each sensor's intrinsics and stream identity (every sensor of
        ``views`` must be in it; its poses are replaced, its robot and headset tables dropped: they were in another world)
    """
    from calibration.files import Calibration
    from calibration.report import Check, StepReport

    fit = fit_all_sensors(views, reference, limits)
    problems = walk_problems(fit, limits)
    out = Calibration(cameras=tuple(calib.camera(n) for n in fit.names), metadata=dict(calib.metadata))
    checks = []
    per_sensor = {}
    for k, name in enumerate(fit.names):
        out = with_sensor_pose(out, name, fit.T_world[k])
        pos, rot = fit.bounds(k)
        centre = fit.T_world[k][:3, 3]
        per_sensor[name] = {"position_m": centre.tolist(), "bound_m": pos, "bound_deg": rot, "sigma": fit.sigma[k].tolist(),
                            "placed_through": fit.chained[k], "samples": int(fit.samples[k]), "lag_s": float(fit.lags[k])}
        via = "" if fit.chained[k] == name or k == fit.reference else f", first placed through {fit.chained[k]}"
        tag = " (reference)" if k == fit.reference else via
        checks += [Check(f"{name}{tag}: height of the optical centre", float(centre[2]), "m"),
                   Check(f"{name} position uncertainty (95 %)", pos * 1000, "mm", limits.position_mm),
                   Check(f"{name} rotation uncertainty (95 %)", rot, "deg", limits.rotation_deg)]
    f = fit.floor
    checks += [Check("floor tilt uncertainty (95 %)", f.factor * f.tilt_sigma_deg, "deg", limits.floor_tilt_deg),
               Check("floor height uncertainty (95 %)", f.factor * f.height_sigma_m * 1000, "mm", limits.floor_height_mm),
               Check("spread of the standing feet on the floor", f.spread, "m"),
               Check("movement constrains every pose (problems)", float(len(problems)), "", 0.0)]
    convention = (f"world: +Z the floor's normal (the standing ankles' plane lowered by {ANKLE_HEIGHT_M * 100:.0f} cm), Z = 0 the "
                  f"floor, +X {fit.names[fit.reference]}'s viewing direction along the floor, origin on the floor below it; "
                  "a sphere calibration's world differs by a turn about Z and a shift along the floor")
    meta = dict(out.metadata)
    meta["skeleton_all"] = {"reference": fit.names[fit.reference], "convention": convention, "window_s": float(views.times[-1] - views.times[0]),
                            "floor": {"tilt_sigma_deg": f.tilt_sigma_deg, "height_sigma_m": f.height_sigma_m, "spread_m": f.spread,
                                      "ankle_height_m": ANKLE_HEIGHT_M}, "sensors": per_sensor}
    out = replace(out, metadata=meta)
    notes = (f"window: {where or f'{views.times[-1] - views.times[0]:.0f} s'}", convention,
             *[f"refused: {p}" for p in problems])
    worst = max(fit.bounds(k)[0] for k in range(len(fit.names)))
    outcome = (f"{len(fit.names)} sensors placed from the skeleton relative to {fit.names[fit.reference]} and the floor "
               f"(worst position bound ±{worst * 1000:.0f} mm, 95 %)")
    return StepReport("skeleton --all", tuple(checks), out, notes, True, outcome,
                      {"fit": fit, "problems": problems,
                       "bound_m": {n: fit.bounds(k)[0] for k, n in enumerate(fit.names)},
                       "bound_deg": {n: fit.bounds(k)[1] for k, n in enumerate(fit.names)}})


def convention_world(T_world_reference: np.ndarray) -> np.ndarray:
    """(4, 4) T_conv_world: the ``--all`` convention built from a known world (Z up, floor Z = 0) and the reference
    sensor's true pose there — what a calibration from ``--all`` should equal, for comparing it with a known truth."""
    t = np.asarray(T_world_reference, dtype=np.float64)
    heading = t[:3, 2].copy()
    heading[2] = 0.0
    x = heading / np.linalg.norm(heading)
    r = np.stack([x, np.cross([0.0, 0.0, 1.0], x), [0.0, 0.0, 1.0]])
    origin = np.array([t[0, 3], t[1, 3], 0.0])
    return make_pose(r, -r @ origin)

