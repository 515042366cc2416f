"""Sensor extrinsics from the patient's skeleton: one sensor's pose re-estimated against the others.

Four calibrated sensors watching one person give, at every instant, four
estimates of each joint in the world frame W.  A sensor that has moved since
its calibration reports joints that sit *rigidly* off the consensus of the
others: its world-frame joints (computed with its old pose) are mapped onto the
others' consensus by one rigid transform, the correction ``C`` (``T_W_W'``), and
its true pose is ``C · T_world_camera``.  The fit is robust (Huber IRLS over a
weighted Kabsch), its uncertainty comes from a block jackknife over time (the
errors of one skeleton are correlated across joints and across neighbouring
frames, so frames are not independent samples; blocks of ``block_s`` seconds
are nearer to it), and a window whose motion cannot constrain the pose is
refused with the movement to ask for: rotation about an axis is fixed by how
far the samples spread away from that axis, so a subject standing still leaves
rotation about the vertical poorly constrained.

Arrays are in the world frame (metres); rotations are reported in degrees about
the world axes (x, y, z = vertical).  Pure maths: arrays in, small dataclasses
out (the sensor observations come from ``tracking.fusion.skeletonobs``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import t as student_t

from calibration.frames import make_pose
from calibration.rigid import fit_rigid
from tracking.errors import CalibrationError

#: Huber threshold of the robust fit: residuals beyond it weigh δ/r (joint errors of a few cm are normal), m.
HUBER_DELTA_M = 0.04
#: IRLS rounds (the weights settle in a few).
IRLS_ROUNDS = 8
#: Jackknife block length, s.  Skeleton errors stay correlated over a second or two (a joint's slow wobble, a stride,
#: a turn of the body toward a sensor): 1 s blocks were not independent and their jackknife too small (its 95 % bound
#: covered the pose error in 14 of 24 tuning takes, 2 s blocks with the Student factor in 21).
BLOCK_S = 2.0
#: Two-sided coverage of the reported bounds.
BOUND_COVERAGE = 0.95
#: Fewest blocks for a jackknife (and so for any estimate).
MIN_BLOCKS = 6
#: Fewest paired joint samples for a fit.
MIN_SAMPLES = 200
#: Fewest other sensors that must see a joint for the consensus to count it.
MIN_OTHERS = 2
#: Least quality (0–1) of a sensor's joint to take part (as a sample or in the consensus).
MIN_QUALITY = 0.5
#: Least quality of a joint in the skeleton step's fits (``run_skeleton``; the live monitor and ``--all`` keep
#: ``MIN_QUALITY``).  Joints of quality 0.4–0.5 (a product of the body's distance, its skeleton's tracked share and
#: the joint's own state and agreement: ``tracking.fusion.quality``) still carry information.  On the tuning takes
#: (labs 611–613, 30 takes of 20 s), taking them made the error of the move 0.88 × as large (geometric mean; walking
#: 0.93 ×, lifting 0.80 ×) and the 95 % bound 0.92 ×; the bound still covered 30 of 30 (29 before).
STEP_MIN_QUALITY = 0.4
#: Smallest RMS horizontal spread of the samples about the vertical axis for rotation about it to be trusted, m.
MIN_HORIZONTAL_SPREAD_M = 0.45
#: Smallest RMS spread about a horizontal axis (height range of the body, and its travel), m.
MIN_SPREAD_M = 0.35
AXES = ("x", "y", "z")


@dataclass(frozen=True, eq=False)
class RobustRigid:
    """A robust rigid fit ``b ≈ T a``: pose (4, 4) T_b_a; rms of the weighted residuals, m; weights (N,) final IRLS weights."""

    pose: np.ndarray
    rms: float
    weights: np.ndarray


def weighted_kabsch(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(4, 4) T_b_a of the weighted least-squares rigid fit, without ``fit_rigid``'s input checks (for the IRLS rounds and
    the jackknife blocks of data ``robust_rigid`` has already checked); a reflection is replaced by the nearest rotation."""
    w = w / max(w.sum(), 1e-12)
    ca, cb = w @ a, w @ b
    # H = Σ w_i (b_i − b̄)(a_i − ā)^T ;  R = U diag(1, 1, det(U V^T)) V^T   (Kabsch)
    u, _, vt = np.linalg.svd(((b - cb) * w[:, None]).T @ (a - ca))
    r = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    return make_pose(r, cb - r @ ca)


def robust_rigid(a: np.ndarray, b: np.ndarray, weights: np.ndarray | None = None, delta: float = HUBER_DELTA_M,
                 rounds: int = IRLS_ROUNDS) -> RobustRigid:
    """Huber-robust rigid fit of (N, 3) points ``a`` onto ``b`` (weighted Kabsch, ``calibration.rigid.fit_rigid``, reweighted).

    weights : (N,) prior weights (qualities), default 1
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    prior = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = prior.copy()
    pose = fit_rigid(a, b, w, what="skeleton fit").pose   # checks the data once (shape, finiteness, collinearity)
    for _ in range(rounds):
        r = np.linalg.norm(a @ pose[:3, :3].T + pose[:3, 3] - b, axis=1)
        # Huber IRLS: w_i = prior_i · min(1, δ / r_i)
        w = prior * np.minimum(1.0, delta / np.maximum(r, 1e-9))
        pose = weighted_kabsch(a, b, w)
    r = np.linalg.norm(a @ pose[:3, :3].T + pose[:3, 3] - b, axis=1)
    rms = float(np.sqrt(np.sum(w * r ** 2) / max(np.sum(w), 1e-12)))
    return RobustRigid(pose, rms, w)


def correction_parameters(pose: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """(6,) rotation vector (deg, world axes) and the translation of ``pivot`` (m) under ``pose``: the move, in words."""
    rot = Rotation.from_matrix(pose[:3, :3]).as_rotvec(degrees=True)
    moved = pose[:3, :3] @ pivot + pose[:3, 3] - pivot
    return np.concatenate([rot, moved])


def leave_one_out_consensus(observations: np.ndarray, quality: np.ndarray, sensor: int,
                            min_others: int = MIN_OTHERS, min_quality: float = MIN_QUALITY,
                            exclude: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """The other sensors' consensus of every joint: median of those seeing it well (mean of two).

    observations : (K, T, 25, 3) world m; quality : (K, T, 25); sensor : index k left out
    exclude : further sensors left out (e.g. one already believed to have moved)
    returns : consensus (T, 25, 3) (NaN where fewer than ``min_others`` others see the joint) and its weight (T, 25)
        (the mean quality of the sensors used)
    """
    obs = np.asarray(observations, dtype=np.float64)
    q = np.asarray(quality, dtype=np.float64)
    others = [k for k in range(obs.shape[0]) if k != sensor and k not in exclude]
    good = np.isfinite(obs[others]).all(axis=-1) & (q[others] >= min_quality)           # (K−1, T, 25)
    pts = np.where(good[..., None], obs[others], np.nan)
    count = good.sum(axis=0)
    consensus = _median_first_axis(pts, count)
    weight = np.where(good, q[others], 0.0).sum(axis=0) / np.maximum(count, 1)
    enough = count >= min_others
    return np.where(enough[..., None], consensus, np.nan), np.where(enough, weight, 0.0)


def _median_first_axis(values: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Median over axis 0 ignoring NaNs, for a handful of sensors: ``np.nanmedian``'s result without its masked arrays
    (40 × faster on (3, T, 25, 3)).  count : how many finite entries each column has (NaN sort last)."""
    if values.shape[0] == 0:
        return np.full(values.shape[1:], np.nan)
    ordered = np.sort(values, axis=0)
    n = np.broadcast_to(count[..., None], values.shape[1:]) if count.ndim == values.ndim - 2 else count
    lo = np.clip((n - 1) // 2, 0, values.shape[0] - 1)[None]
    hi = np.clip(n // 2, 0, values.shape[0] - 1)[None]
    med = 0.5 * (np.take_along_axis(ordered, lo, axis=0)[0] + np.take_along_axis(ordered, hi, axis=0)[0])
    return np.where(n > 0, med, np.nan)


@dataclass(frozen=True, eq=False)
class SkeletonFit:
    """One sensor's pose from the skeleton.

    correction : (4, 4) T_W_W' mapping the sensor's world-frame joints (old pose) onto the others' consensus
    T_world_camera : (4, 4) the re-estimated pose (correction · old pose)
    move : (6,) rotation vector, deg (world axes), then the translation of the sensor's optical centre, m
    sigma : (6,) 1σ of ``move`` from the block jackknife (deg, deg, deg, m, m, m)
    spread : (3,) RMS distance of the samples from the world x, y, z axes through their centroid, m
    rms : robust RMS residual, m;  samples, blocks : joint samples and time blocks used
    problems : sentences saying why the window cannot constrain the pose (empty when it can)
    factor : the multiple of ``sigma`` that makes the 95 % bound (``bound_factor``)
    """

    correction: np.ndarray
    T_world_camera: np.ndarray
    move: np.ndarray
    sigma: np.ndarray
    spread: np.ndarray
    rms: float
    samples: int
    blocks: int
    problems: tuple[str, ...] = ()
    factor: float = 2.0

    @property
    def translation_m(self) -> float:
        return float(np.linalg.norm(self.move[3:]))

    @property
    def rotation_deg(self) -> float:
        return float(np.linalg.norm(self.move[:3]))

    @property
    def translation_sigma_m(self) -> float:
        """1σ of the translation's size (root sum of the per-axis variances)."""
        return float(np.sqrt(np.sum(self.sigma[3:] ** 2)))

    @property
    def rotation_sigma_deg(self) -> float:
        return float(np.sqrt(np.sum(self.sigma[:3] ** 2)))

    @property
    def constrained(self) -> bool:
        return not self.problems


def _spread(points: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(3,) weighted RMS distance of the points from the x, y and z axes through their centroid, m."""
    w = weights / max(weights.sum(), 1e-12)
    d = points - (w[:, None] * points).sum(axis=0)
    sq = d ** 2
    return np.sqrt(np.array([(w * (sq[:, 1] + sq[:, 2])).sum(), (w * (sq[:, 0] + sq[:, 2])).sum(), (w * (sq[:, 0] + sq[:, 1])).sum()]))


def bound_factor(sigmas: list[np.ndarray], blocks: list[int], coverage: float = BOUND_COVERAGE) -> float:
    """The multiple of a (sum of independent) block-jackknife σ that bounds the error with ``coverage``: Student's t.

    A jackknife over n blocks estimates σ with n − 1 degrees of freedom, so a bound from a handful of blocks needs
    more than the normal 1.96.  sigmas : the (6,) σ of each independent estimate whose variances add; blocks : their
    block counts.  Degrees of freedom by Welch–Satterthwaite, per parameter, the smallest used:
    ν = (Σ σ_i²)² / Σ σ_i⁴ / (n_i − 1).
    """
    var = [np.asarray(x, dtype=np.float64) ** 2 for x in sigmas]
    den = sum(v ** 2 / max(n - 1, 1) for v, n in zip(var, blocks))
    nu = np.where(den > 0, sum(var) ** 2 / np.maximum(den, 1e-300), np.inf)
    return float(student_t.ppf(0.5 + coverage / 2, max(float(nu.min()), 1.0)))


def constraint_problems(spread: np.ndarray, sigma: np.ndarray, max_rotation_deg: float, max_translation_m: float,
                        min_horizontal_spread: float = MIN_HORIZONTAL_SPREAD_M, min_spread: float = MIN_SPREAD_M,
                        factor: float = 2.0) -> tuple[str, ...]:
    """Why a window cannot constrain a sensor's pose, with the movement to ask the patient for.

    sigma : (6,) 1σ of the move (deg × 3, m × 3); the limits are on its 95 % bounds (``factor`` σ, ``bound_factor``)
    """
    out = []
    if spread[2] < min_horizontal_spread:
        out.append(f"the joints spread only {spread[2]:.2f} m horizontally (need {min_horizontal_spread:.2f} m): rotation about "
                   "the vertical is poorly constrained — ask the patient to walk across the room, or step well to each side")
    for axis in (0, 1):
        if spread[axis] < min_spread:
            out.append(f"the joints spread only {spread[axis]:.2f} m about the world {AXES[axis]} axis (need {min_spread:.2f} m) — "
                       "ask for movements that reach high and low (lifting from the floor, squats)")
    weak = [f"{AXES[i]} ±{factor * sigma[i]:.2f}°" for i in range(3) if factor * sigma[i] > max_rotation_deg]
    if weak:
        out.append(f"rotation too uncertain ({', '.join(weak)} at 95 %; limit {max_rotation_deg:g}°) — record longer or more varied movement")
    position = factor * float(np.sqrt(np.sum(sigma[3:] ** 2)))
    if position > max_translation_m:
        out.append(f"position too uncertain (±{position * 1000:.1f} mm at 95 %, limit {max_translation_m * 1000:.0f} mm) — "
                   "record longer or more varied movement")
    return tuple(out)


def fit_sensor_pose(T_world_camera: np.ndarray, observations: np.ndarray, quality: np.ndarray, times: np.ndarray, sensor: int,
                    block_s: float = BLOCK_S, max_rotation_deg: float = 0.5, max_translation_m: float = 0.010,
                    min_horizontal_spread: float = MIN_HORIZONTAL_SPREAD_M, joints: np.ndarray | None = None,
                    delta: float = HUBER_DELTA_M, joint_weights: np.ndarray | None = None,
                    min_others: int = MIN_OTHERS, jackknife: bool = True, min_quality: float = MIN_QUALITY) -> SkeletonFit:
    """Re-estimate sensor ``sensor``'s pose from a window of every sensor's joints on a common time grid.

    T_world_camera : (4, 4) its current (possibly wrong) pose, with which ``observations[sensor]`` were computed
    observations : (K, T, 25, 3) world m, mirror-corrected, the subject's body only; quality : (K, T, 25) in [0, 1]
    times : (T,) s
    joint_weights : (25,) factors on each joint's weight (e.g. ``consistency_weights`` of a baseline window), default 1
    min_others : fewest other sensors whose consensus a sample is paired with
    min_quality : least quality of a joint, the sensor's own and each of the others' in the consensus
    jackknife : False skips the uncertainty (sigma zero, so only the spread rules can refuse): for intermediate rounds
    The limits (95 % bounds, deg and m) decide ``problems`` (refusal), not the estimate.  CalibrationError when too few
    samples pair up.
    """
    obs = np.asarray(observations, dtype=np.float64)
    q = np.asarray(quality, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    consensus, c_weight = leave_one_out_consensus(obs, q, sensor, min_others, min_quality)
    own = obs[sensor]
    ok = np.isfinite(own).all(axis=-1) & np.isfinite(consensus).all(axis=-1) & (q[sensor] >= min_quality) & (c_weight > 0)
    if joints is not None:
        ok &= np.isin(np.arange(ok.shape[1]), joints)[None, :]
    t_idx, j_idx = np.nonzero(ok)
    if len(t_idx) < MIN_SAMPLES:
        raise CalibrationError(f"only {len(t_idx)} joint samples seen by this sensor and at least {min_others} other(s) "
                               f"(need {MIN_SAMPLES}): the subject must be in view of it and of the others")
    a, b = own[t_idx, j_idx], consensus[t_idx, j_idx]
    w = np.sqrt(q[sensor][t_idx, j_idx] * c_weight[t_idx, j_idx])
    if joint_weights is not None:
        w = w * np.asarray(joint_weights, dtype=np.float64)[j_idx]
    block = np.floor((times[t_idx] - times[0]) / block_s).astype(np.int64)
    blocks = np.unique(block)
    if len(blocks) < MIN_BLOCKS:
        raise CalibrationError(f"the window holds {len(blocks) * block_s:.0f} s of usable joints (need {MIN_BLOCKS * block_s:.0f})")
    full = robust_rigid(a, b, w, delta)
    centre = np.asarray(T_world_camera, dtype=np.float64)[:3, 3]
    move = correction_parameters(full.pose, centre)
    # block jackknife: θ_(−i) leaving block i out; var = (n−1)/n Σ (θ_(−i) − θ̄)²
    n = len(blocks)
    sigma = np.zeros(6)
    if jackknife:
        leave = np.array([correction_parameters(robust_rigid(a[block != k], b[block != k], w[block != k], delta, rounds=3).pose,
                                                centre) for k in blocks])
        sigma = np.sqrt((n - 1) / n * np.sum((leave - leave.mean(axis=0)) ** 2, axis=0))
    spread = _spread(a, full.weights)
    factor = bound_factor([sigma], [n])
    problems = constraint_problems(spread, sigma, max_rotation_deg, max_translation_m, min_horizontal_spread, factor=factor)
    return SkeletonFit(full.pose, full.pose @ np.asarray(T_world_camera, dtype=np.float64), move, sigma, spread, full.rms,
                       int(len(a)), n, problems, factor)


def compose(correction: np.ndarray, T_world_camera: np.ndarray) -> np.ndarray:
    """The corrected pose ``correction · T_world_camera`` (both (4, 4))."""
    return np.asarray(correction, dtype=np.float64) @ np.asarray(T_world_camera, dtype=np.float64)


def move_as_pose(move: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """(4, 4) T_W_W' of a ``move`` (rotation vector deg, then the pivot's translation m) — the inverse of ``correction_parameters``."""
    r = Rotation.from_rotvec(np.asarray(move[:3], dtype=np.float64), degrees=True).as_matrix()
    pivot = np.asarray(pivot, dtype=np.float64)
    # p' = R (p − c) + c + d  ⇒  t = c + d − R c
    return make_pose(r, pivot + np.asarray(move[3:], dtype=np.float64) - r @ pivot)


def relative_pose(T_world_camera: np.ndarray, correction_now: np.ndarray, correction_baseline: np.ndarray) -> np.ndarray:
    """The pose from a disagreement *change*: ``correction_now · correction_baseline⁻¹ · T_world_camera``.

    A sensor's disagreement with the others is part pose error, part its own lasting bias (its view of the body's
    surface, its latency); measured once while its calibration was right (the baseline) and again after it moved,
    the change is the move, and the bias cancels.
    """
    return np.asarray(correction_now) @ np.linalg.inv(np.asarray(correction_baseline)) @ np.asarray(T_world_camera)


def with_sensor_pose(calib, sensor: str, T_world_camera: np.ndarray):
    """``calib`` with sensor ``sensor`` placed at ``T_world_camera`` (4, 4); every other camera and field unchanged."""
    from dataclasses import replace as dc_replace

    from calibration.frames import invert_pose, matrix_to_rodrigues

    t_cw = invert_pose(np.asarray(T_world_camera, dtype=np.float64))
    moved = dc_replace(calib.camera(sensor), rotation=matrix_to_rodrigues(t_cw[:3, :3]), translation=t_cw[:3, 3].copy())
    return dc_replace(calib, cameras=tuple(moved if c.name == sensor else c for c in calib.cameras))


@dataclass(frozen=True)
class SkeletonLimits:
    """PASS limits of the skeleton step (95 % bounds: Student's factor times the block-jackknife σ, ``bound_factor``)."""

    position_mm: float = 10.0
    rotation_deg: float = 0.5
    min_horizontal_spread_m: float = MIN_HORIZONTAL_SPREAD_M


def run_skeleton(calib, names: tuple[str, ...], times: np.ndarray, observations: np.ndarray, quality: np.ndarray, sensor: str,
                 baseline: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None, limits: SkeletonLimits = SkeletonLimits(),
                 where: str = "", systematic: np.ndarray | None = None):
    """The skeleton calibration step of one sensor, as a ``StepReport`` (the CLI and the operator window both call it).

    calib : the lab's ``Calibration`` (the sensor's pose is replaced in the result)
    names, times, observations (K, T, 25, 3) world m, quality (K, T, 25) : the window to fit (``tracking.fusion.skeletonobs``)
    baseline : (times, observations, quality) of a window while the sensor's calibration was right (before the bump):
        the fit then measures the *change* of its disagreement (``relative_pose``), which cancels its lasting bias;
        None fits the absolute disagreement (that bias, typically 1–3 cm at the sensor, stays in the result)
    where : a few words saying which window was used (for the notes)
    systematic : (6,) 1σ (deg × 3, m × 3) of an error the block jackknife cannot see (its windows all share it: e.g. the
        uncertainty of a view-bias model removed from both windows), added to the jackknife's variance
    """
    from dataclasses import replace as dc_replace

    from calibration.camera import CameraCalibration
    from calibration.report import Check, StepReport

    if sensor not in names:
        raise CalibrationError(f"calibrate skeleton: sensor {sensor!r} has no usable joints in the recording (sensors: {', '.join(names)})")
    k = names.index(sensor)
    cam: CameraCalibration = calib.camera(sensor)
    old = cam.T_world_camera
    fit = fit_sensor_pose(old, observations, quality, times, k, min_horizontal_spread=limits.min_horizontal_spread_m,
                          min_quality=STEP_MIN_QUALITY)
    new_pose, basis, sigma = fit.T_world_camera, "absolute (no baseline window: the sensor's own lasting bias stays in)", fit.sigma
    factor = fit.factor
    if baseline is not None:
        b_times, b_obs, b_q = baseline
        base = fit_sensor_pose(old, b_obs, b_q, b_times, k, min_horizontal_spread=0.0, min_quality=STEP_MIN_QUALITY)
        new_pose = relative_pose(old, fit.correction, base.correction)
        # the change of two independent estimates: their variances add
        sigma = np.sqrt(fit.sigma ** 2 + base.sigma ** 2)
        factor = bound_factor([fit.sigma, base.sigma], [fit.blocks, base.blocks])
        basis = f"relative to a baseline window of {b_times[-1] - b_times[0]:.0f} s while the calibration was right"
    if systematic is not None:
        # a known-size term: no degrees of freedom lost (Welch–Satterthwaite with n → ∞)
        factor = bound_factor([sigma, np.abs(systematic)], [fit.blocks if baseline is None else min(fit.blocks, base.blocks), 10 ** 9])
        sigma = np.sqrt(sigma ** 2 + np.asarray(systematic, dtype=np.float64) ** 2)
    problems = constraint_problems(fit.spread, sigma, limits.rotation_deg, limits.position_mm / 1000, limits.min_horizontal_spread_m,
                                   factor=factor)
    translation_sigma, rotation_sigma = float(np.sqrt(np.sum(sigma[3:] ** 2))), float(np.sqrt(np.sum(sigma[:3] ** 2)))
    move = correction_parameters(new_pose @ np.linalg.inv(old), old[:3, 3])
    span = float(times[-1] - times[0]) if len(times) else 0.0
    meta = dict(calib.metadata)
    meta.setdefault("skeleton", {})
    meta["skeleton"] = {**meta["skeleton"], sensor: {"move_rotation_deg": move[:3].tolist(), "move_translation_m": move[3:].tolist(),
                                                    "sigma": sigma.tolist(), "window_s": span, "basis": basis}}
    new_calib = dc_replace(with_sensor_pose(calib, sensor, new_pose), metadata=meta)
    checks = (
        Check(f"{sensor} moved: optical centre", float(np.linalg.norm(move[3:])) * 1000, "mm"),
        Check(f"{sensor} turned", float(np.linalg.norm(move[:3])), "deg"),
        Check("position uncertainty (95 %)", factor * translation_sigma * 1000, "mm", limits.position_mm),
        Check("rotation uncertainty (95 %)", factor * rotation_sigma, "deg", limits.rotation_deg),
        Check("movement constrains the pose (problems)", float(len(problems)), "", 0.0),
        Check("horizontal spread of the joints", float(fit.spread[2]), "m"),
        Check("robust RMS disagreement", fit.rms * 1000, "mm"),
        Check("joint samples", float(fit.samples), ""),
    )
    notes = (f"window: {where or f'{span:.0f} s'}; {basis}",
             *[f"refused: {p}" for p in problems])
    outcome = (f"{sensor} re-estimated from the skeleton: moved {np.linalg.norm(move[3:]) * 1000:.0f} mm, "
               f"turned {np.linalg.norm(move[:3]):.2f}° (±{factor * translation_sigma * 1000:.0f} mm, ±{factor * rotation_sigma:.2f}°, 95 %)")
    return StepReport("skeleton", checks, new_calib, notes, True, outcome,
                      {"move": move, "sigma": sigma, "spread": fit.spread, "problems": problems, "factor": factor,
                       "bound_m": factor * translation_sigma, "bound_deg": factor * rotation_sigma})
