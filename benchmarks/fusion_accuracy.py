"""Fusion accuracy on simulated sessions with ground truth (issue 3 targets, thesis §3.5).

Each exercise is simulated by ``tracking.sim`` with every sensor effect on
(noise, joint bias, occlusions, mirroring from behind, outliers, dropouts, a
passer-by) and a realistic calibration error, then compared with the truth
on a 30 Hz grid (first second left out):

- fused, real time (``RealtimeFusion``, 1024 particles, weighted mean and max-weight estimates);
- fused, offline (``fuse_recording``, 4096 particles, the default pipeline: forward pass, max-weight estimate,
  RTS smoother, trunk model; with --variants also the mean estimate, forward only, the backward particle pass
  instead of RTS, and no trunk model);
- every single sensor (its latest frame, mirrored or not, as the Kinect gave it);
- a naive baseline: the confidence-weighted average of the sensors' latest frames (no mirror handling, no filter).

Reported: mean joint error (cm) per joint and overall, share of joint samples within 10 cm
(missing samples count as misses), leg angle (knee angle between ankle–knee and hip–knee) and back
angle (SpineBase→SpineMid against the floor) mean absolute errors and Pearson r.

    .venv/bin/python benchmarks/fusion_accuracy.py [--quick] [--exercises walking marching ...] [--seeds 1 2 3]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from calibration.files import Calibration
from tracking.fusion.jointmodel import JointModel, fit_joint_model
from tracking.fusion.offline import fuse_recording
from tracking.fusion.realtime import RealtimeFusion
from tracking.fusion.settings import FusionSettings
from tracking.skeleton import JOINT_INDEX, JOINT_NAMES, N_JOINTS

WARMUP_S = 1.0
EVAL_RATE = 30.0
MAX_AGE_S = 0.1   # a sensor frame older than this at an evaluation instant counts as missing
J = JOINT_INDEX
LEGS = {"left": (J["HipLeft"], J["KneeLeft"], J["AnkleLeft"]), "right": (J["HipRight"], J["KneeRight"], J["AnkleRight"])}


# ---------------------------------------------------------------- angles and metrics

def leg_angle(p: np.ndarray, side: str) -> np.ndarray:
    """(T, 25, 3) → (T,) angle at the knee between knee→ankle and knee→hip, degrees."""
    hip, knee, ankle = (p[:, i] for i in LEGS[side])
    a, b = ankle - knee, hip - knee
    cos = (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def back_angle(p: np.ndarray) -> np.ndarray:
    """(T, 25, 3) → (T,) elevation of SpineBase→SpineMid above the floor plane, degrees."""
    v = p[:, J["SpineMid"]] - p[:, J["SpineBase"]]
    return np.degrees(np.arcsin(np.clip(v[:, 2] / np.linalg.norm(v, axis=-1), -1, 1)))


def pearson(a: np.ndarray, b: np.ndarray) -> float:
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 10 or np.std(a[ok]) < 1e-9 or np.std(b[ok]) < 1e-9:
        return float("nan")
    return float(np.corrcoef(a[ok], b[ok])[0, 1])


def segment_frames(truth: np.ndarray) -> np.ndarray:
    """(T, 25, 3, 3) local frame of each joint's segment in the truth: columns = (segment axis, lateral, third)."""
    from tracking.skeleton import PARENT

    parent = np.where(PARENT >= 0, PARENT, J["SpineBase"])
    axis = truth - truth[:, parent]
    axis[:, J["SpineBase"]] = truth[:, J["SpineMid"]] - truth[:, J["SpineBase"]]
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    lateral = (truth[:, J["HipLeft"]] - truth[:, J["HipRight"]])[:, None, :].repeat(N_JOINTS, 1)
    lateral -= (lateral * axis).sum(-1, keepdims=True) * axis
    lateral /= np.linalg.norm(lateral, axis=-1, keepdims=True)
    third = np.cross(axis, lateral)
    return np.stack([axis, lateral, third], axis=-1)


def model_aligned(est: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Remove each joint's mean bias expressed in its truth segment frame (the model alignment of thesis §3.4.3)."""
    frames = segment_frames(truth)
    local = np.einsum("tjab,tja->tjb", frames, est - truth)      # R_jᵀ (f_j − t_j)
    bias = np.nanmean(local, axis=0)                               # d_j
    return est - np.einsum("tjab,jb->tja", frames, bias)


def metrics(est: np.ndarray, truth: np.ndarray, joint_model: JointModel | None = None) -> dict:
    """Errors of (T, 25, 3) estimates against truth: raw, after model alignment, and with the joint model applied."""
    raw = metrics_raw(est, truth)
    with np.errstate(invalid="ignore"):
        aligned = metrics_raw(model_aligned(est, truth), truth)
        modelled = metrics_raw(joint_model.apply(est), truth) if joint_model is not None else None
    raw.update({f"aligned_{k}": v for k, v in aligned.items()})
    if modelled is not None:
        raw.update({f"model_{k}": v for k, v in modelled.items()})
    return raw


def metrics_raw(est: np.ndarray, truth: np.ndarray) -> dict:
    """Errors of (T, 25, 3) estimates against truth."""
    err = np.linalg.norm(est - truth, axis=-1)
    out = {"per_joint_cm": 100 * np.nanmean(err, axis=0), "mean_cm": 100 * np.nanmean(err),
           "within_10cm": 100 * np.mean(np.nan_to_num(err, nan=np.inf) < 0.10), "coverage": 100 * np.mean(np.isfinite(err))}
    for side in LEGS:
        a, b = leg_angle(est, side), leg_angle(truth, side)
        out[f"leg_{side}_deg"] = float(np.nanmean(np.abs(a - b)))
        out[f"leg_{side}_r"] = pearson(a, b)
    a, b = back_angle(est), back_angle(truth)
    out["back_deg"] = float(np.nanmean(np.abs(a - b)))
    out["back_r"] = pearson(a, b)
    out["leg_deg"] = 0.5 * (out["leg_left_deg"] + out["leg_right_deg"])
    out["leg_r"] = np.nanmean([out["leg_left_r"], out["leg_right_r"]])
    return out


# ---------------------------------------------------------------- estimators

def latest_frames(tracks, calibration: Calibration, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each sensor's latest frame at each grid time, in world: (K, T, 25, 3), states (K, T, 25)."""
    pos = np.full((len(tracks), len(grid), N_JOINTS, 3), np.nan)
    st = np.zeros((len(tracks), len(grid), N_JOINTS))
    for k, tr in enumerate(tracks):
        cam = calibration.camera(tr.sensor)
        with np.errstate(invalid="ignore"):
            world = cam.kinect_to_world(tr.positions[:, 0])
        i = np.searchsorted(tr.times, grid, side="right") - 1
        ok = (i >= 0) & (grid - tr.times[np.maximum(i, 0)] <= MAX_AGE_S) & (tr.body_ids[np.maximum(i, 0), 0] >= 0)
        pos[k, ok] = world[i[ok]]
        st[k, ok] = tr.states[i[ok], 0]
    pos[st <= 0] = np.nan
    return pos, st


def naive_average(pos: np.ndarray, states: np.ndarray) -> np.ndarray:
    """Confidence-weighted average of the sensors: (K, T, 25, 3), (K, T, 25) → (T, 25, 3)."""
    w = np.where(np.isfinite(pos).all(-1), states, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.einsum("ktj,ktjc->tjc", w, np.nan_to_num(pos)) / w.sum(0)[..., None]


def run_realtime(session, settings: FusionSettings, grid: np.ndarray, particles: int) -> tuple[np.ndarray, float]:
    """Real-time fusion stepped at the evaluation grid (frames delivered at capture time): (T, 25, 3), ms/step."""
    from tracking.sim.session import session_frames

    fusion = RealtimeFusion(session.calibration_used, settings, np.random.default_rng(settings.seed), particles=particles)
    items = list(session_frames(session))
    out = np.full((len(grid), N_JOINTS, 3), np.nan)
    i = 0
    spent = 0.0
    for n, t in enumerate(grid):
        while i < len(items) and items[i][0] <= t:
            fusion.update(items[i][2])
            i += 1
        t0 = time.perf_counter()
        out[n] = fusion.step(float(t)).positions
        spent += time.perf_counter() - t0
    return out, 1e3 * spent / len(grid)


def run_offline(session, settings: FusionSettings, grid: np.ndarray, particles: int) -> tuple[np.ndarray, float]:
    class _Rec:
        tracks = session.tracks
        path = "<simulated>"

    t0 = time.perf_counter()
    traj = fuse_recording(_Rec, session.calibration_used, settings, rate=EVAL_RATE, particles=particles,
                          rng=np.random.default_rng(settings.seed))
    elapsed = time.perf_counter() - t0
    flat = traj.positions.reshape(len(traj), -1)
    out = np.stack([np.interp(grid, traj.times, flat[:, c], left=np.nan, right=np.nan) for c in range(flat.shape[1])], 1)
    return out.reshape(len(grid), N_JOINTS, 3), (traj.times[-1] - traj.times[0]) / elapsed


# ---------------------------------------------------------------- joint model

#: Calibration takes the joint model is fitted on: other exercises AND other seeds than any evaluation take (a still
#: pose, a trunk flexion, a deep squat so that hips and knees bend through their range, a lift from the floor and a
#: turn to the left so that the arms and the facing vary too).
CALIBRATION_TAKES = (("fixed_pose", 101), ("flexion", 102), ("deep_squat", 103), ("lifting_floor", 104), ("rotation_left", 105))


#: Joints a marker-based reference reconstructs as anatomical joint centres: not the hands, hand tips and thumbs,
#: which have no joint centre (the fit leaves them uncorrected; they are still evaluated against the truth).
UNMEASURED = tuple(JOINT_INDEX[n + s] for n in ("Hand", "HandTip", "Thumb") for s in ("Left", "Right"))


def fit_benchmark_joint_model(settings: FusionSettings, particles: int, duration: float) -> JointModel:
    """The clinic's procedure on the simulator: fuse the calibration takes offline (no joint model), pair them with
    their anatomical truth in world (the reference system shares the world frame, no per-take alignment; joint
    centres only, see UNMEASURED) and fit."""
    from tracking.sim.session import simulate_session

    fused, truth, groups = [], [], []
    for k, (exercise, seed) in enumerate(CALIBRATION_TAKES):
        session = simulate_session(exercise, duration=duration, seed=seed, calibration_error=True)
        grid = np.arange(WARMUP_S, session.truth.times[-1] - 0.1, 1 / EVAL_RATE)
        fused.append(run_offline(session, replace(settings, joint_model=""), grid, particles)[0])
        reference = session.truth.at(grid)
        reference[:, list(UNMEASURED)] = np.nan
        truth.append(reference)
        groups.append(np.full(len(grid), k))
    takes = ", ".join(f"{e} seed {s}" for e, s in CALIBRATION_TAKES)
    return fit_joint_model(np.concatenate(fused), np.concatenate(truth), metadata={"fitted_from": takes},
                           groups=np.concatenate(groups))


# ---------------------------------------------------------------- report

def evaluate(exercise: str, duration: float | None, seed: int, settings: FusionSettings, rt_particles: int, off_particles: int,
             variants: bool, joint_model: JointModel | None = None) -> dict:
    from tracking.sim.session import simulate_session

    session = simulate_session(exercise, duration=duration, seed=seed, calibration_error=True)
    t_end = session.truth.times[-1]
    grid = np.arange(WARMUP_S, t_end - 0.1, 1 / EVAL_RATE)
    truth = session.truth.at(grid)
    jm = joint_model
    rows: dict[str, dict] = {}
    rt, rt_ms = run_realtime(session, settings, grid, rt_particles)
    rows["fused real time"] = metrics(rt, truth, jm)
    off, off_xrt = run_offline(session, settings, grid, off_particles)
    rows["fused offline"] = metrics(off, truth, jm)
    if variants:
        rows["real time, max-weight"] = metrics(run_realtime(session, replace(settings, estimate="max_weight"), grid, rt_particles)[0], truth, jm)
        other = "mean" if settings.offline_estimate == "max_weight" else "max_weight"
        rows[f"offline, {other}"] = metrics(run_offline(session, replace(settings, offline_estimate=other), grid, off_particles)[0], truth, jm)
        rows["offline, forward only"] = metrics(run_offline(session, replace(settings, smoothing=False), grid, off_particles)[0], truth, jm)
        rows["offline, particle f-b"] = metrics(run_offline(session, replace(settings, smoother="particle"), grid, off_particles)[0], truth, jm)
        rows["offline, no trunk model"] = metrics(run_offline(session, replace(settings, trunk_model=False), grid, off_particles)[0], truth, jm)
    pos, st = latest_frames(session.tracks, session.calibration_used, grid)
    for k, tr in enumerate(session.tracks):
        rows[f"single {tr.sensor}"] = metrics(pos[k], truth, jm)
    with np.errstate(invalid="ignore"):
        rows["naive average"] = metrics(naive_average(pos, st), truth, jm)
    return {"rows": rows, "rt_ms": rt_ms, "offline_xrt": off_xrt, "duration": t_end}


BLOCKS = (("", "raw (Kinect joint definition vs anatomical truth)"),
          ("model_", "joint model applied (fitted on other takes: " + ", ".join(f"{e} seed {s}" for e, s in CALIBRATION_TAKES) + ")"),
          ("aligned_", "after model alignment (thesis §3.4.3, fitted on this same take: optimistic)"))


def print_exercise(name: str, result: dict) -> None:
    rows = result["rows"]
    print(f"\n== {name} ({result['duration']:.0f} s; real-time step {result['rt_ms']:.2f} ms mean incl. correspondence; "
          f"offline {result['offline_xrt']:.1f}x real time)")
    for prefix, title in BLOCKS:
        if prefix + "mean_cm" not in next(iter(rows.values())):
            continue
        print(f"  {title}")
        print(f"  {'method':<24} {'mean cm':>8} {'<10 cm %':>9} {'cover %':>8} {'leg °':>7} {'leg r':>6} {'back °':>7} {'back r':>7}")
        for method, m in rows.items():
            g = {k: m[prefix + k] for k in ("mean_cm", "within_10cm", "coverage", "leg_deg", "leg_r", "back_deg", "back_r")}
            print(f"  {method:<24} {g['mean_cm']:8.2f} {g['within_10cm']:9.1f} {g['coverage']:8.1f} {g['leg_deg']:7.2f} {g['leg_r']:6.2f} "
                  f"{g['back_deg']:7.2f} {g['back_r']:7.2f}")


def print_per_joint(results: dict[str, dict]) -> None:
    methods = ["fused real time", "fused offline", "best single", "naive average"]
    modelled = "model_per_joint_cm" in next(iter(results.values()))["rows"]["fused offline"]
    columns = methods + (["offline + jmodel"] if modelled else [])
    print("\nper-joint mean error over all exercises (cm), raw" + (" and offline with the joint model:" if modelled else ":"))
    print(f"  {'joint':<14}" + "".join(f"{m:>17}" for m in columns))
    acc = {m: [] for m in columns}
    for res in results.values():
        rows = res["rows"]
        singles = {k: v for k, v in rows.items() if k.startswith("single")}
        best = min(singles.values(), key=lambda m: m["mean_cm"])
        for m in methods:
            acc[m].append((best if m == "best single" else rows[m])["per_joint_cm"])
        if modelled:
            acc["offline + jmodel"].append(rows["fused offline"]["model_per_joint_cm"])
    methods = columns
    for j, name in enumerate(JOINT_NAMES):
        print(f"  {name:<14}" + "".join(f"{np.nanmean([a[j] for a in acc[m]]):17.2f}" for m in methods))


def check_targets(results: dict[str, dict]) -> None:
    print("\ntargets (issue 3): raw, with the joint model fitted on other takes, and after same-take model alignment:")
    for name, res in results.items():
        rows = res["rows"]
        for prefix in ("", "model_", "aligned_"):
            if prefix + "mean_cm" not in rows["fused offline"]:
                continue
            tag = {"": "raw    ", "model_": "jmodel ", "aligned_": "aligned"}[prefix]
            g = {k: {m: v[prefix + m] for m in ("mean_cm", "within_10cm", "leg_deg", "back_deg")} for k, v in rows.items()}
            rt, off = g["fused real time"], g["fused offline"]
            best = min(v["mean_cm"] for k, v in g.items() if k.startswith("single"))
            naive = g["naive average"]["mean_cm"]
            checks = [
                (f"offline mean {off['mean_cm']:.2f} cm <= 0.5 x best single {best:.2f}", off["mean_cm"] <= 0.5 * best),
                (f"offline mean <= 0.7 x naive {naive:.2f}", off["mean_cm"] <= 0.7 * naive),
                (f"real-time mean {rt['mean_cm']:.2f} cm <= 0.5 x best single", rt["mean_cm"] <= 0.5 * best),
                (f"offline {off['within_10cm']:.1f} % within 10 cm >= 98 %", off["within_10cm"] >= 98.0),
                (f"real time {rt['within_10cm']:.1f} % within 10 cm >= 98 %", rt["within_10cm"] >= 98.0),
                (f"offline {100 * (1 - off['mean_cm'] / rt['mean_cm']):.0f} % more accurate than real time (>= 15 %)",
                 off["mean_cm"] <= 0.85 * rt["mean_cm"]),
            ]
            if name in ("walking", "marching"):
                checks += [(f"offline leg {off['leg_deg']:.1f}° <= 6°", off["leg_deg"] <= 6.0),
                           (f"offline back {off['back_deg']:.1f}° <= 3°", off["back_deg"] <= 3.0)]
            for text, ok in checks:
                print(f"  {name:<15} {tag} {'PASS' if ok else 'FAIL'}  {text}")


def target_checks(name: str, rows: dict, prefix: str) -> list[tuple[str, bool]]:
    """(label, passed) of the issue's targets for one take's rows and one block (prefix "", "model_", "aligned_")."""
    g = {k: {m: v[prefix + m] for m in ("mean_cm", "within_10cm", "leg_deg", "back_deg")} for k, v in rows.items()}
    rt, off = g["fused real time"], g["fused offline"]
    best = min(v["mean_cm"] for k, v in g.items() if k.startswith("single"))
    checks = [("0.5 best", off["mean_cm"] <= 0.5 * best), ("0.7 naive", off["mean_cm"] <= 0.7 * g["naive average"]["mean_cm"]),
              ("98 %", off["within_10cm"] >= 98.0), ("15 % rt", off["mean_cm"] <= 0.85 * rt["mean_cm"])]
    if name in ("walking", "marching"):
        checks += [("leg 6°", off["leg_deg"] <= 6.0), ("back 3°", off["back_deg"] <= 3.0)]
    return checks


def print_seed_summary(by_seed: dict[int, dict[str, dict]]) -> None:
    """One line per seed and take (offline targets, joint model applied when fitted, else raw), then medians."""
    first = next(iter(next(iter(by_seed.values())).values()))["rows"]["fused offline"]
    prefix = "model_" if "model_mean_cm" in first else ""
    print(f"\nsummary over seeds {', '.join(map(str, by_seed))} ({'joint model applied' if prefix else 'raw'}; offline targets; "
          "failed targets listed):")
    print(f"  {'seed':>4} {'take':<15} {'offline cm':>10} {'real time':>9} {'best 1':>7} {'ratio':>6} {'gain %':>7} {'<10cm %':>8} "
          f"{'leg °':>6} {'back °':>6}  failed")
    ratios, gains, offs, rts, fails, total = [], [], [], [], 0, 0
    for seed, results in by_seed.items():
        for name, res in results.items():
            rows = res["rows"]
            off, rt = rows["fused offline"], rows["fused real time"]
            best = min(v[prefix + "mean_cm"] for k, v in rows.items() if k.startswith("single"))
            checks = target_checks(name, rows, prefix)
            failed = [label for label, ok in checks if not ok]
            fails += len(failed)
            total += len(checks)
            ratio, gain = off[prefix + "mean_cm"] / best, 100 * (1 - off[prefix + "mean_cm"] / rt[prefix + "mean_cm"])
            ratios.append(ratio)
            gains.append(gain)
            offs.append(off[prefix + "mean_cm"])
            rts.append(rt[prefix + "mean_cm"])
            print(f"  {seed:>4} {name:<15} {off[prefix + 'mean_cm']:10.2f} {rt[prefix + 'mean_cm']:9.2f} {best:7.2f} {ratio:6.3f} {gain:7.1f} "
                  f"{off[prefix + 'within_10cm']:8.1f} {off[prefix + 'leg_deg']:6.2f} {off[prefix + 'back_deg']:6.2f}  {', '.join(failed) or '-'}")
    print(f"  mean offline {np.mean(offs):.3f} cm, real time {np.mean(rts):.3f} cm; median ratio {np.median(ratios):.3f} "
          f"(worst {max(ratios):.3f}); median gain {np.median(gains):.1f} % (least {min(gains):.1f} %); {total - fails}/{total} targets pass")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="two short takes, fewer particles offline")
    parser.add_argument("--exercises", nargs="+", default=None, help="exercises to simulate (default: walking marching lifting squat rotation_right)")
    parser.add_argument("--duration", type=float, default=None, help="take length, s (default: 20, quick 8)")
    parser.add_argument("--variants", action="store_true", help="also the other estimates, offline forward only, particle "
                                                                "forward-backward and no trunk model")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--seeds", type=int, nargs="+", default=None,
                        help="run every exercise for each of these seeds (overrides --seed) and end with a summary over them")
    parser.add_argument("--no-joint-model", action="store_true", help="skip fitting the joint model on the calibration takes")
    args = parser.parse_args(argv)
    exercises = args.exercises or (["walking", "marching"] if args.quick else ["walking", "marching", "lifting", "squat", "rotation_right"])
    duration = args.duration or (8.0 if args.quick else 20.0)
    settings = FusionSettings()
    off_particles = 1024 if args.quick else settings.offline_particles
    joint_model = None
    if not args.no_joint_model:
        t0 = time.perf_counter()
        joint_model = fit_benchmark_joint_model(settings, off_particles, duration)
        print(f"joint model fitted on {joint_model.metadata['fitted_from']} ({time.perf_counter() - t0:.0f} s); "
              f"left uncorrected (offset not reproducible across those takes): {', '.join(joint_model.metadata['not_reproducible'])}; "
              "applied to every method's output below (rows 'joint model applied')")
    by_seed = {}
    for seed in args.seeds or [args.seed]:
        if args.seeds:
            print(f"\n######## seed {seed}")
        results = {}
        for ex in exercises:
            results[ex] = evaluate(ex, duration, seed, settings, settings.particles, off_particles, args.variants, joint_model)
            print_exercise(ex, results[ex])
        print_per_joint(results)
        check_targets(results)
        by_seed[seed] = results
    if args.seeds:
        print_seed_summary(by_seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
