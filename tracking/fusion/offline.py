"""Offline fusion of a recording (thesis §2.3.3 "Fusion des poses en post-traitement").

Every sensor's skeletons are aligned to world and cleaned, matched to a
reference skeleton (a quick real-time pass) to pick the subject's body and
undo mirroring, weighted by quality, and resampled with cubic splines onto
one fixed time grid (gaps longer than ``max_gap`` stay gaps).  The joints are
then fused level by level down the skeleton tree from SpineBase, each joint's
particles weighted by the sensors and by its bone-length constraint to the
parent fused at the same instant, with more particles than in real time;
optionally the same filter also runs backward in time and both passes are
combined.  Outputs are world coordinates, metres, on the grid's times (s).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from calibration.files import Calibration
from tracking.fusion import kernels, obskernels
from tracking.fusion.align import points_to_world
from tracking.fusion.bones import BoneLengths
from tracking.fusion.consistency import consistency_weights
from tracking.fusion.correspondence import apply_mirror, is_mirrored, legs_swapped, nanmedian, select_bodies, swap_legs
from tracking.fusion.filter import ParticleBank, bone_loglik, combine_observations, student_loglik
from tracking.fusion.inputs import FusionInputError, RoomBounds, SkipLog, clean_joints, clean_times, clip_to_common_span
from tracking.fusion.jointmodel import JointModel, joint_model_from_settings
from tracking.fusion.motion import MotionModel
from tracking.fusion.quality import anti_jitter_series, band_parabola, combined_quality, observation_quality
from tracking.fusion.realtime import CONSENSUS_MIN, SAME_CAPTURE_S, RealtimeFusion
from tracking.fusion.settings import FusionSettings
from tracking.fusion.smoother import rts_constant_velocity
from tracking.fusion.trunk import apply_trunk_model, fit_trunk_model
from tracking.fusion.viewbias import ViewBias, remove_from_take, view_bias_from_settings
from tracking.skeleton import BONES, N_JOINTS, PARENT, TREE_ORDER, SkeletonFrame, bone_lengths

log = logging.getLogger(__name__)

#: Rate of the quick real-time pass that provides the reference skeleton, Hz.
REFERENCE_RATE_HZ = 12.0


@dataclass(frozen=True, eq=False)
class FusedTrajectory:
    """A fused recording.

    times : (T,) s;  positions : (T, 25, 3) world m (NaN where a joint was never seen)
    sigma : (T, 25) m — particle spread;  coasting : (T, 25) bool — no usable observation near that time
    quality : (T, 25) — combined observation quality;  skipped : {sensor: {reason: count}} bad input left out
    offsets : {sensor: s} clock offsets applied before fusing;  bones : the lengths used by the constraint
    view_bias : the view bias removed (the take's own fit and/or the product's; its latencies were removed from the stamps)
    """

    times: np.ndarray
    positions: np.ndarray
    sigma: np.ndarray
    coasting: np.ndarray
    quality: np.ndarray | None = None
    skipped: dict = field(default_factory=dict)
    offsets: dict = field(default_factory=dict)
    bones: BoneLengths | None = None
    view_bias: ViewBias | None = None

    def __len__(self) -> int:
        return int(self.times.size)


@dataclass(frozen=True, eq=False)
class PreparedTrack:
    """One sensor's samples after cleaning: times (N,) s, positions (N, B, 25, 3) world m, states (N, B, 25)."""

    sensor: str
    position: np.ndarray
    times: np.ndarray
    positions: np.ndarray
    states: np.ndarray


def _camera_for(track, calibration: Calibration):
    names = {c.name: c for c in calibration.cameras}
    if getattr(track, "sensor", None) in names:
        return names[track.sensor]
    return calibration.match_stream(getattr(track, "source_id", None) or None, getattr(track, "hostname", None) or None,
                                    getattr(track, "name", None))


def prepare_tracks(recording, calibration: Calibration, settings: FusionSettings, skips: SkipLog) -> list[PreparedTrack]:
    """Align, clean and time-check every track of ``recording`` (anything with ``.tracks`` of MocapTrack)."""
    bounds = RoomBounds.from_calibration(calibration, settings)
    out = []
    for track in recording.tracks:
        key = getattr(track, "sensor", None) or track.name
        n = len(track.times)
        if n == 0:
            skips.skip(key, "empty")
            continue
        camera = _camera_for(track, calibration)
        if camera is None:
            skips.skip(key, "uncalibrated", n, f"known cameras: {', '.join(c.name for c in calibration.cameras) or 'none'}")
            continue
        pos = np.asarray(track.positions, dtype=np.float64)
        states = np.asarray(track.states, dtype=np.float64)
        if pos.ndim != 4 or pos.shape[2:] != (N_JOINTS, 3) or states.shape != pos.shape[:3] or pos.shape[0] != n:
            skips.skip(camera.name, "bad_shape", n)
            continue
        keep = clean_times(track.times, skips, camera.name, settings.clock_jump)
        if len(keep) == 0:
            continue
        space = "depth" if getattr(track, "space", "kinect") == "depth" else "kinect"
        absent = np.asarray(track.body_ids)[keep] < 0
        pos, states = pos[keep], states[keep].copy()
        pos = np.where(absent[..., None, None], np.nan, pos)
        states[absent] = 0.0
        with np.errstate(invalid="ignore"):
            world = points_to_world(pos, space, camera)
        world, states = clean_joints(world, states, bounds, skips, camera.name)
        out.append(PreparedTrack(camera.name, camera.position, np.asarray(track.times, dtype=np.float64)[keep], world, states))
    out = _merge_restarted(out)
    spans = {t.sensor: (t.times[0], t.times[-1]) for t in out}
    windows = clip_to_common_span(spans, max(settings.clock_jump, 1.0))
    clipped = []
    for t in out:
        lo, hi = windows[t.sensor]
        ok = (t.times >= lo) & (t.times <= hi)
        skips.skip(t.sensor, "clock_jump", int((~ok).sum()), "samples far outside the other sensors' time span")
        if ok.any():
            clipped.append(PreparedTrack(t.sensor, t.position, t.times[ok], t.positions[ok], t.states[ok]))
    return clipped


def _merge_restarted(tracks: list[PreparedTrack]) -> list[PreparedTrack]:
    """One track per sensor: a node that restarted mid-recording left several streams for the same sensor.

    Their samples are joined in time order (a time seen twice keeps its first sample), so nothing
    recorded before the restart is lost.
    """
    by_sensor: dict[str, list[PreparedTrack]] = {}
    for t in tracks:
        by_sensor.setdefault(t.sensor, []).append(t)
    merged = []
    for sensor, parts in by_sensor.items():
        if len(parts) == 1:
            merged.append(parts[0])
            continue
        bodies = max(p.positions.shape[1] for p in parts)  # a restart may change the layout (A: 1 body, B: 6)
        pos = np.concatenate([np.pad(p.positions, ((0, 0), (0, bodies - p.positions.shape[1]), (0, 0), (0, 0)),
                                     constant_values=np.nan) for p in parts])
        states = np.concatenate([np.pad(p.states, ((0, 0), (0, bodies - p.states.shape[1]), (0, 0))) for p in parts])
        times = np.concatenate([p.times for p in parts])
        _, first = np.unique(times, return_index=True)  # sorted by time, duplicates dropped
        merged.append(PreparedTrack(sensor, parts[0].position, times[first], pos[first], states[first]))
    return merged


def _interp_rows(t: np.ndarray, times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Linear interpolation of (T, ...) ``values`` at (N,) ``t`` (NaN outside), per column."""
    flat = values.reshape(len(times), -1)
    out = np.zeros((len(t), flat.shape[1]))
    for k in range(flat.shape[1]):
        ok = np.isfinite(flat[:, k])
        out[:, k] = np.interp(t, times[ok], flat[ok, k], left=np.nan, right=np.nan) if ok.sum() >= 2 else np.nan
    return out.reshape((len(t),) + values.shape[1:])


def _anti_jitter(raw: np.ndarray, rise: float) -> np.ndarray:
    """``anti_jitter_series`` of (N, 25) raw qualities, compiled when numba is there (``obskernels``, the same numbers)."""
    if not obskernels.HAVE_NUMBA:
        return anti_jitter_series(raw, rise)
    out = np.zeros(raw.shape)
    obskernels.anti_jitter_series(np.ascontiguousarray(raw, dtype=np.float64), float(rise), out)
    return out


def correspond_track(track: PreparedTrack, ref_times: np.ndarray, ref_positions: np.ndarray, ref_sigma: np.ndarray,
                     settings: FusionSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Pick the subject's body and undo mirroring for every sample of one track, then weigh it.

    ref_* : reference skeleton (R, 25, 3) world m and spread (R, 25) m at ``ref_times``
    returns : positions (N, 25, 3) world m, states (N, 25), quality (N, 25) after anti-jitter, stats
    """
    ref = _interp_rows(track.times, ref_times, ref_positions)
    sig = _interp_rows(track.times, ref_times, np.where(np.isfinite(ref_sigma), ref_sigma, 1.0))
    body = select_bodies(track.positions, ref, settings.max_body_distance)
    n = len(track.times)
    rows = np.arange(n)
    pos = track.positions[rows, np.maximum(body, 0)]
    st = track.states[rows, np.maximum(body, 0)].copy()
    pos[body < 0] = np.nan
    st[body < 0] = 0.0
    mirrored = is_mirrored(pos, ref, settings.mirror_margin)
    pos, st = apply_mirror(pos, st, mirrored)
    if settings.leg_swap_check:
        pos, st = swap_legs(pos, st, legs_swapped(pos, ref, settings.leg_swap_margin))
    slack = 3.0 * np.where(np.isfinite(sig), sig, 1.0)
    view = np.where(mirrored, settings.mirrored_weight, 1.0)[:, None]
    raw = observation_quality(pos, st, track.position, ref, settings, slack) * view
    quality = _anti_jitter(raw, settings.quality_rise)
    unjudged = _anti_jitter(observation_quality(pos, st, track.position, None, settings) * view, settings.quality_rise)
    stats = {"frames": n, "mirrored": int(mirrored.sum()), "no_subject": int((body < 0).sum()), "unjudged": unjudged}
    return pos, st, quality, stats


def consensus_quality(observations: np.ndarray, judged: np.ndarray, unjudged: np.ndarray, settings: FusionSettings) -> np.ndarray:
    """Grid qualities with each joint judged against the sensors' median where at least three see it well.

    observations : (K, T, 25, 3) world m;  judged : (K, T, 25) qualities including the distance to the
    reference pass;  unjudged : (K, T, 25) the same without that distance term
    returns : (K, T, 25) — unjudged × distance-to-median curve where ≥ CONSENSUS_MIN sensors have
    unjudged quality ≥ 0.5, else ``judged`` (the lagging reference must not reject a fast, agreed move)
    """
    good = np.isfinite(observations).all(axis=-1) & (unjudged >= 0.5)
    usable = good.sum(axis=0) >= CONSENSUS_MIN
    if not usable.any():
        return judged
    median = nanmedian(np.where(good[..., None], observations, np.nan), axis=0)
    d = np.linalg.norm(observations - median[None], axis=-1)
    agreed = unjudged * band_parabola(d, 0.0, settings.reference_band, settings.reference_falloff)
    return np.where(usable[None] & np.isfinite(d), agreed, judged)


def spline_resample(times: np.ndarray, positions: np.ndarray, quality: np.ndarray, grid: np.ndarray, max_gap: float,
                    min_quality: float) -> tuple[np.ndarray, np.ndarray]:
    """Cubic-spline resampling of one sensor's joints and qualities onto ``grid``.

    times : (N,) s increasing;  positions : (N, 25, 3) world m;  quality : (N, 25);  grid : (T,) s
    Samples below ``min_quality`` count as missing.  A grid time whose bracketing usable samples are
    more than ``max_gap`` apart, or outside the usable span, is a gap: NaN position, quality 0.
    returns : (positions (T, 25, 3), quality (T, 25) in [0, 1])
    """
    out_p = np.full((len(grid), N_JOINTS, 3), np.nan)
    out_q = np.zeros((len(grid), N_JOINTS))
    usable_rows = np.isfinite(positions).all(axis=-1) & (quality >= min_quality)     # (N, 25)
    if obskernels.HAVE_NUMBA:   # the loop below, joint by joint, in one compiled call (the same values)
        obskernels.resample_joints(np.ascontiguousarray(times, dtype=np.float64), np.ascontiguousarray(positions, dtype=np.float64),
                                   np.ascontiguousarray(quality, dtype=np.float64), np.ascontiguousarray(usable_rows),
                                   np.ascontiguousarray(grid, dtype=np.float64), float(max_gap), out_p, out_q)
        return out_p, out_q
    # joints usable at exactly the same samples share one spline fit (one call, 4 columns per joint)
    groups: dict[bytes, list[int]] = {}
    for j in range(N_JOINTS):
        groups.setdefault(np.packbits(usable_rows[:, j]).tobytes(), []).append(j)
    for joints in groups.values():
        ok = usable_rows[:, joints[0]]
        t = times[ok]
        if len(t) < 2:
            continue
        nxt = np.searchsorted(t, grid, side="left")
        inside = (nxt > 0) & (nxt < len(t)) | (grid == t[0])
        nxt_c = np.clip(nxt, 1, len(t) - 1)
        gap = t[nxt_c] - t[nxt_c - 1]
        exact = (nxt < len(t)) & (t[np.minimum(nxt, len(t) - 1)] == grid)   # grid times that are samples (t is sorted)
        usable = (inside & (gap <= max_gap)) | exact
        if not usable.any():
            continue
        pick = np.ix_(np.flatnonzero(ok), joints)   # (only the group's joints are copied, not every joint per group)
        columns = np.concatenate([positions[pick], quality[pick][..., None]], axis=-1).reshape(len(t), -1)
        if len(t) >= 4:
            from scipy.interpolate import CubicSpline   # (only without numba: the kernel above is the same curve)

            values = CubicSpline(t, columns, axis=0)(grid[usable])
        else:
            values = np.column_stack([np.interp(grid[usable], t, c) for c in columns.T])
        values = values.reshape(-1, len(joints), 4)
        rows = np.flatnonzero(usable)
        out_p[rows[:, None], joints] = values[..., :3]
        out_q[rows[:, None], joints] = np.clip(values[..., 3], 0.0, 1.0)
    return out_p, out_q


def _depths() -> np.ndarray:
    """(25,) depth of each joint in the tree (SpineBase 0): a joint's parent is one level up."""
    depth = np.zeros(N_JOINTS, dtype=int)
    for j in TREE_ORDER:
        if PARENT[j] >= 0:
            depth[j] = depth[PARENT[j]] + 1
    return depth


DEPTH = _depths()


def sequential_filter(grids: list[np.ndarray], means: list[np.ndarray], totals: list[np.ndarray], lengths: np.ndarray,
                      settings: FusionSettings, particles: int, rng: np.random.Generator,
                      observations: list[np.ndarray] | None = None, qualities: list[np.ndarray] | None = None,
                      progress: Callable[[int, int], None] | None = None) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Fuse grid-aligned observations joint by joint down the tree (thesis §2.3.2, fig. 2.14), for several sequences.

    grids : S arrays (T,) s, increasing (a backward pass passes −reversed times);
    means : S arrays (T, 25, 3) quality-weighted mean observation, world m;  totals : S arrays (T, 25) summed quality
    observations, qualities : S arrays (K, T, 25, 3) and (K, T, 25), needed by the "student" likelihood
    lengths : (25,) bone length ending at each joint, m (NaN: no constraint)
    returns : per sequence (positions (T, 25, 3), sigma (T, 25), observed (T, 25) bool)

    Each joint must see its parent's estimate of the same instant, so the tree is processed as a
    wavefront: at pipeline step n a joint of depth d filters time n − d, its parent having filtered
    that time at step n − 1.  Every joint of every sequence is thus advanced by one vectorised
    ``ParticleBank`` call per step (the sequences share one bank of S × 25 joint filters).
    """
    s = settings
    n_seq, n_t = len(grids), len(grids[0])
    n_j = n_seq * N_JOINTS
    depth = np.tile(DEPTH, n_seq)
    parent = np.concatenate([np.where(PARENT >= 0, PARENT + k * N_JOINTS, -1) for k in range(n_seq)])
    has_parent = parent >= 0
    length = np.tile(lengths, n_seq)
    joint = np.tile(np.arange(N_JOINTS), n_seq)
    seq = np.repeat(np.arange(n_seq), N_JOINTS)
    grid = np.stack(grids)              # (S, T)
    mean = np.stack(means)              # (S, T, 25, 3)
    total = np.stack(totals)            # (S, T, 25)
    obs_all = np.stack(observations) if observations is not None else None   # (S, K, T, 25, 3)
    q_all = np.stack(qualities) if qualities is not None else None
    use_bones = s.bone_constraint and np.isfinite(lengths).any()
    positions = np.full((n_seq, n_t, N_JOINTS, 3), np.nan)
    sigma = np.full((n_seq, n_t, N_JOINTS), np.inf)
    observed = total > 0
    bank = ParticleBank(n_j, particles, rng, replace(s, ess_threshold=s.offline_ess_threshold))
    bank.threads = s.offline_threads
    motion = MotionModel.offline(s, n_seq)
    velocity = np.zeros((n_j, 3))
    last_obs = np.full(n_j, -np.inf)
    n_steps = n_t + int(DEPTH.max())
    # flat views: row (k·T + t)·25 + j of the (S, T, 25) arrays, so each step indexes with one integer array
    mean_f, total_f, observed_f = mean.reshape(-1, 3), total.reshape(-1), observed.reshape(-1)
    pos_f, sigma_f = positions.reshape(-1, 3), sigma.reshape(-1)
    base = seq * n_t * N_JOINTS + joint                        # (n_j,) row of time 0
    sig_per_s = motion.sigma_per_second()                       # σ for dt = 1 s; scaled by dt each step
    parent_shift = joint[parent[has_parent]] - joint[has_parent]   # parent's row at the child's instant = child row + shift
    # time step into each grid time (the first: one output period), so each step indexes it once
    dt_table = np.concatenate([np.full((n_seq, 1), 1.0 / s.offline_rate), np.diff(grid, axis=1)], axis=1)
    # once every joint is placed, the numba wavefront step does a whole step, bookkeeping included (same results)
    fast = kernels.HAVE_NUMBA and obs_all is None and s.resampling == "systematic"
    wavefront = kernels.wavefront_for_threads(bank.threads) if fast else None
    if wavefront is not None:
        grid_f, dt_f, grid0 = np.ascontiguousarray(grid).reshape(-1), np.ascontiguousarray(dt_table).reshape(-1), seq * n_t
        shift_f = np.where(has_parent, PARENT[joint] - joint, 0)
        use_max = s.estimate == "max_weight"
        ess_min = bank.settings.ess_threshold * bank.n_particles
        two_var_obs, motion_params = 2.0 * s.observation_sigma * s.observation_sigma, motion.kernel_params()
    log.info("fusion: filtering %d grid frames, %d joint filters of %d particles", n_t, n_j, particles)
    for n in range(n_steps):
        if n == DEPTH.max() + 1:   # (benchmarks/fusion_speed.py times the first fused frame by this line)
            log.info("fusion: first grid frame fused")
        if wavefront is not None and not bank.initialised.all():
            # joints still to place (the start, or a joint never seen well): initialised here as below, then the
            # wavefront runs the step if any joint is live (a step without one goes through the loop below)
            t_idx = n - depth
            active = (t_idx >= 0) & (t_idx < n_t)
            row = base + np.clip(t_idx, 0, n_t - 1) * N_JOINTS
            m = np.where(active[:, None], mean_f[row], np.nan)
            tot = np.where(active, total_f[row], 0.0)
            bank.initialise(active & (tot >= s.init_quality), m, s.init_spread)
            ready = bool((active & bank.initialised).any())
        else:
            ready = wavefront is not None
        if ready:
            pool, offsets, uniforms = bank.kernel_draws()
            bank.kernel_stepped(wavefront(n, depth, n_t, base, grid0, grid_f, dt_f, mean_f, total_f, observed_f, pos_f, sigma_f,
                                          velocity, last_obs, bank.initialised, shift_f, length, bool(use_bones), sig_per_s,
                                          motion_params, two_var_obs, bank.x, bank.logw, pool, offsets, uniforms, ess_min, use_max))
            if progress is not None and (n % 50 == 0 or n == n_steps - 1):
                progress(n + 1, n_steps)
            continue
        t_idx = n - depth
        active = (t_idx >= 0) & (t_idx < n_t)
        all_active = bool(active.all())
        ti = t_idx if all_active else np.clip(t_idx, 0, n_t - 1)
        row = base + ti * N_JOINTS
        now = grid[seq, ti]
        m = mean_f[row]
        tot = total_f[row]
        if not all_active:
            m[~active] = np.nan
            tot = np.where(active, tot, 0.0)
        if not bank.initialised.all():
            bank.initialise(active & (tot >= s.init_quality), m, s.init_spread)
        live = active & bank.initialised
        if live.any():
            prev_row = np.where(t_idx > 0, row - N_JOINTS, row)
            dt = dt_table[seq, ti]
            drift = motion.grid_drift(velocity, dt, motion.coasting(now, last_obs) | ~live)
            sig = np.where(live, sig_per_s * dt, 0.0)
            par = None
            if use_bones:
                par = np.full((n_j, 3), np.nan)
                par[has_parent] = pos_f[row[has_parent] + parent_shift]
                par[~live] = np.nan
            if obs_all is None:
                est, spread = bank.fused_step(sig, drift, m, np.where(live, tot, 0.0), s.observation_sigma, par,
                                              length if use_bones else None, motion.bone_sigma, live)
            else:
                bank.predict(sig, drift)
                o = obs_all[seq, :, ti, joint].transpose(1, 0, 2)
                qq = np.where(live[None], q_all[seq, :, ti, joint].T, 0.0)
                loglik = student_loglik(bank.x, o, qq, s.observation_sigma, s.student_dof)
                if use_bones:
                    loglik += bone_loglik(bank.x, par, length, motion.bone_sigma)
                bank.weigh(loglik)
                est, spread = bank.estimate(s.estimate)
                bank.resample()
            motion.update_velocity(velocity, est, pos_f[prev_row], dt, live & (t_idx > 0))
            pos_f[row[live]] = est[live]
            sigma_f[row[live]] = spread[live]
        seen = active & observed_f[row]
        last_obs[seen] = now[seen]
        motion.decay(velocity, active & motion.coasting(now, last_obs))
        if progress is not None and (n % 50 == 0 or n == n_steps - 1):
            progress(n + 1, n_steps)
    return [(positions[k], sigma[k], observed[k]) for k in range(n_seq)]


def _coasting(grid: np.ndarray, observed: np.ndarray, coast_after: float, both_sides: bool) -> np.ndarray:
    """(T, 25) bool — no observation within ``coast_after`` before (and, when ``both_sides``, after) each time."""
    out = np.zeros_like(observed)
    for j in range(N_JOINTS):
        t_obs = grid[observed[:, j]]
        if not len(t_obs):
            out[:, j] = True
            continue
        k = np.searchsorted(t_obs, grid, side="right")
        before = np.where(k > 0, grid - t_obs[np.maximum(k - 1, 0)], np.inf)
        after = np.where(k < len(t_obs), t_obs[np.minimum(k, len(t_obs) - 1)] - grid, np.inf)
        out[:, j] = (np.minimum(before, after) if both_sides else before) > coast_after
    return out


def reference_pass(tracks: list[PreparedTrack], calibration: Calibration, settings: FusionSettings, rng: np.random.Generator,
                   bones: BoneLengths | None, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quick real-time fusion over the recording: the reference skeleton (times, (R, 25, 3), (R, 25) sigma)."""
    # the reference is matched against raw sensor skeletons, so it stays in the Kinect joint definition; it keeps the
    # fixed transition noise (the offline settings were chosen with it; the adaptive noise steadies what is displayed)
    fusion = RealtimeFusion(calibration, replace(settings, joint_model="", trunk_model_realtime=False, adaptive_noise=False), rng, bones,
                            particles=settings.reference_particles, warm=False)
    # every (sample, body) with a joint, in time order (ties: track, sample, then body order)
    hits = [np.nonzero(np.isfinite(tr.positions).any(axis=(2, 3))) for tr in tracks]
    frame_times = np.concatenate([tr.times[i] for tr, (i, _) in zip(tracks, hits)])
    order = np.argsort(frame_times, kind="stable")
    frame_times = frame_times[order]
    which = np.concatenate([np.full(len(i), k) for k, (i, _) in enumerate(hits)])[order].tolist()
    sample = np.concatenate([i for i, _ in hits])[order].tolist()
    body = np.concatenate([b for _, b in hits])[order].tolist()
    times = frame_times.tolist()
    steps = np.arange(t0, t1 + 0.5 / REFERENCE_RATE_HZ, 1.0 / REFERENCE_RATE_HZ)
    pos = np.full((len(steps), N_JOINTS, 3), np.nan)
    sig = np.full((len(steps), N_JOINTS), np.inf)
    ends = np.searchsorted(frame_times, steps, side="right").tolist()   # frames ends[n−1]:ends[n] arrive before step n
    k = 0
    for n, t in enumerate(steps.tolist()):
        batch = range(k, ends[n])
        k = ends[n]
        if fusion.has_reference():
            # a step fuses only each sensor's latest capture (update() drops the older ones), so once the
            # start-up is over (its frontal scores use every frame) the older frames need not be filed
            latest = {which[f]: times[f] for f in batch}
            batch = [f for f in batch if times[f] >= latest[which[f]] - SAME_CAPTURE_S]
        for f in batch:
            tr, i, b = tracks[which[f]], sample[f], body[f]
            fusion.file_cleaned(SkeletonFrame(times[f], tr.sensor, b, tr.positions[i, b], tr.states[i, b], "world"))
        out = fusion.step(t)
        pos[n], sig[n] = out.positions, out.sigma
    return steps, pos, sig


def grid_observations(tracks: list[PreparedTrack], ref_t: np.ndarray, ref_p: np.ndarray, ref_s: np.ndarray, grid: np.ndarray,
                      s: FusionSettings) -> tuple[np.ndarray, np.ndarray]:
    """Every sensor's subject on the grid: (observations (K, T, 25, 3) world m, NaN missing; qualities (K, T, 25)).

    Bodies picked and mirrors undone against the reference pass (ref_t, ref_p, ref_s: ``reference_pass``), each
    sensor's joints and qualities resampled by splines, then judged against the other sensors (``consensus_quality``).
    """
    obs, qual, unjudged = [], [], []
    for tr in tracks:
        pos, _, q, stats = correspond_track(tr, ref_t, ref_p, ref_s, s)
        log.info("fusion: %s: %d frames, %d mirrored, %d without the subject", tr.sensor, stats["frames"], stats["mirrored"], stats["no_subject"])
        p_grid, q_grid = spline_resample(tr.times, pos, q, grid, s.max_gap, s.min_quality)
        obs.append(p_grid)
        qual.append(q_grid)
        u = _interp_rows(grid, tr.times, np.where(np.isfinite(pos).all(axis=-1), stats["unjudged"], np.nan))
        unjudged.append(np.where(np.isfinite(p_grid).all(axis=-1), np.nan_to_num(u), 0.0))
    obs_a = np.stack(obs)
    return obs_a, consensus_quality(obs_a, np.stack(qual), np.stack(unjudged), s)


def fuse_recording(recording, calibration: Calibration, settings: FusionSettings | None = None, bones: BoneLengths | None = None,
                   rate: float = 30.0, particles: int | None = None, progress: Callable[[int, int], None] | None = None,
                   rng: np.random.Generator | None = None, offsets: dict[str, float] | None = None,
                   joint_model: JointModel | None = None, view_bias: ViewBias | None = None) -> FusedTrajectory:
    """Fuse a whole recording offline.

    recording : ``MocapRecording`` (``.tracks`` of ``MocapTrack``; positions in Kinect or depth space)
    calibration : the lab's calibration;  settings : ``[fusion]``;  bones : calibrated lengths (else estimated)
    rate : output grid rate, Hz;  particles : per joint (default ``settings.offline_particles``)
    progress : called as progress(done, total) while filtering;  offsets : informational, already applied
    joint_model : correction to anatomical joint centres applied to the output (default: ``settings.joint_model``)
    view_bias : per-sensor view bias and latency removed from the sensors' joints (default: ``settings.view_bias``)
    Raises FusionInputError when no track has usable samples.
    """
    s = settings or FusionSettings()
    rng = rng if rng is not None else np.random.default_rng(s.seed)
    joint_model = joint_model if joint_model is not None else joint_model_from_settings(s.joint_model)
    if not rate > 0:
        raise FusionInputError(f"the output rate must be positive, got {rate} Hz")
    skips = SkipLog()
    log.info("fusion: %d tracks to fuse", len(recording.tracks))
    tracks = prepare_tracks(recording, calibration, s, skips)
    view = view_bias if view_bias is not None else view_bias_from_settings(s.view_bias)
    if view is not None:   # each sensor stamped its frames its calibrated latency after their capture
        tracks = [replace(t, times=t.times - view.latency_of(t.sensor)) for t in tracks]
    tracks = [t for t in tracks if np.isfinite(t.positions).any()]
    if not tracks:
        reasons = "; ".join(skips.lines()) or "the recording holds no skeleton samples"
        raise FusionInputError(f"nothing usable to fuse in {getattr(recording, 'path', 'the recording')} ({reasons})")
    t0 = min(t.times[0] for t in tracks)
    t1 = max(t.times[-1] for t in tracks)
    grid = t0 + np.arange(int(np.floor((t1 - t0) * rate + 1e-9)) + 1) / rate
    ref_t, ref_p, ref_s = reference_pass(tracks, calibration, s, rng, bones, t0, t1)
    log.info("fusion: reference pass done (%d steps)", len(ref_t))   # (benchmarks/fusion_speed.py times the stages by these lines)
    obs_a, qual_a = grid_observations(tracks, ref_t, ref_p, ref_s, grid, s)
    log.info("fusion: grid observations done (%d sensors x %d grid frames)", obs_a.shape[0], len(grid))
    # each sensor's pull along its line of sight, seen in the disagreement between the sensors (viewbias.py)
    obs_a, view = remove_from_take([t.sensor for t in tracks], np.array([t.position for t in tracks]), obs_a,
                                   np.where(qual_a >= s.min_quality, qual_a, 0.0), _interp_rows(grid, ref_t, ref_p), view,
                                   s.view_bias_self)
    log.info("fusion: view bias done")
    if bones is None:
        with np.errstate(invalid="ignore"):
            ref_lengths = bone_lengths(ref_p)
        good = np.isfinite(ref_s) & (ref_s < 0.05)
        ok = np.array([good[:, p] & good[:, c] for p, c in BONES]).T
        lengths24 = nanmedian(np.where(ok, ref_lengths, np.nan), axis=0)
        lengths24 = np.where(np.isfinite(lengths24) & (lengths24 > 0.005), lengths24, np.nan)
        bones_used = BoneLengths(lengths24, metadata={"estimated": "median fused bone lengths of the recording"})
    else:
        bones_used = bones
    lengths = bones_used.per_joint()
    n_particles = particles or s.offline_particles
    q = np.where(qual_a >= s.min_quality, qual_a, 0.0)
    if s.consistency_weights:
        # each sensor's joints weighed by their agreement with the other sensors over the take (consistency.py)
        q = q * consistency_weights(obs_a, q)[:, None, :]
    k = obs_a.shape[0]
    mean, total = combine_observations(obs_a.reshape(k, -1, 3), q.reshape(k, -1))
    mean, total = mean.reshape(len(grid), N_JOINTS, 3), total.reshape(len(grid), N_JOINTS)
    grids, means, totals = [grid], [mean], [total]
    obs_list, q_list = ([obs_a], [q]) if s.likelihood == "student" else (None, None)
    particle_backward = s.smoothing and s.smoother != "rts"
    if particle_backward:
        grids.append(-grid[::-1])
        means.append(mean[::-1])
        totals.append(total[::-1])
        if obs_list is not None:
            obs_list.append(obs_a[:, ::-1])
            q_list.append(q[:, ::-1])
    passes = sequential_filter(grids, means, totals, lengths, replace(s, estimate=s.offline_estimate), n_particles, rng,
                               obs_list, q_list, progress)
    log.info("fusion: particle filter done")
    fwd_p, fwd_s, observed = passes[0]
    coasting = _coasting(grid, observed, s.coast_after, both_sides=s.smoothing)
    if particle_backward:
        bwd_p, bwd_s = passes[1][0][::-1], passes[1][1][::-1]
        # two-pass combination: inverse-variance weighted mean of the forward and backward estimates
        wf = np.where(np.isfinite(fwd_p).all(axis=-1), 1.0 / np.maximum(fwd_s, 1e-4) ** 2, 0.0)
        wb = np.where(np.isfinite(bwd_p).all(axis=-1), 1.0 / np.maximum(bwd_s, 1e-4) ** 2, 0.0)
        wsum = wf + wb
        with np.errstate(invalid="ignore", divide="ignore"):
            positions = (np.nan_to_num(fwd_p) * wf[..., None] + np.nan_to_num(bwd_p) * wb[..., None]) / wsum[..., None]
            sigma = np.where(wsum > 0, 1.0 / np.sqrt(wsum), np.inf)
        positions[wsum == 0] = np.nan
    else:
        positions, sigma = fwd_p, fwd_s
    if s.smoothing and s.smoother != "particle":
        # fixed-interval RTS over the per-joint moments, constant-velocity model (tracking/fusion/smoother.py)
        positions, sigma = rts_constant_velocity(grid, positions, sigma, np.full(N_JOINTS, s.smoother_accel))
    if s.trunk_model and s.trunk_weight > 0:
        trunk = fit_trunk_model(positions)
        if trunk is not None:
            positions = apply_trunk_model(positions, trunk, s.trunk_weight)
    if joint_model is not None:
        positions = joint_model.apply(positions)
    quality = combined_quality(qual_a)
    return FusedTrajectory(grid, positions, sigma, coasting, quality, skips.by_sensor(), dict(offsets or {}), bones_used, view)
