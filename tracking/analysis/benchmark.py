"""The thesis's validation campaign on the simulator: ten exercises, simulate → fuse → validate (tables 3.4–3.13).

Each exercise is simulated with the realistic sensor effects and a realistic
calibration error, fused offline (``tracking.fusion.offline``), and compared
with the simulated anatomical truth; the skeleton-model bias comes from a
fixed-pose take, as in thesis §3.4.3.  Positions are world metres (tables in
cm), angles degrees.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from tracking.analysis import tables as T
from tracking.analysis.metrics import SystemMetrics
from tracking.analysis.reference import Trajectory, fuse, sensor_trajectories
from tracking.analysis.settings import AnalysisSettings
from tracking.analysis.validate import validate_all
from tracking.sim.exercises import EXERCISES, THESIS_NAMES
from tracking.sim.session import simulate_session

#: Exercises whose angles barely move: their Pearson r measures noise, so table 3.5 leaves them out.
STATIC = ("fixed_pose", "flexion", "rotation_right", "rotation_left")


def _take(exercise: str, seed: int, duration: float | None) -> tuple[Trajectory, list[Trajectory], Trajectory]:
    from tracking.io.track import MocapRecording

    s = simulate_session(exercise, duration=duration, seed=seed, calibration_error=True)
    recording = MocapRecording(None, s.tracks)
    fused = fuse(recording, s.calibration_used)
    return (Trajectory(fused.times, fused.positions, "Fusion"), sensor_trajectories(recording, s.calibration_used),
            Trajectory(s.truth.times, s.truth.positions, exercise))


def run_campaign(duration: float | None = None, settings: AnalysisSettings | None = None, exercises: tuple[str, ...] = EXERCISES,
                 progress: Callable[[str], None] | None = None) -> dict[str, list[SystemMetrics]]:
    """exercise → [fusion metrics, sensor metrics…] (duration None = each exercise's natural length)."""
    s = settings or AnalysisSettings()
    still = _take("fixed_pose", 100, duration)
    out = {}
    for i, ex in enumerate(exercises):
        fused, sensors, ref = _take(ex, i + 1, duration)
        results = validate_all(fused, sensors, ref, s, still=still)
        out[ex] = [r.metrics for r in results]
        if progress:
            progress(f"{ex}: lag {results[0].lag:+.3f} s, mean error {100 * np.nanmean(results[0].metrics.mean_error):.2f} cm")
    return out


def campaign_tables(out: dict[str, list[SystemMetrics]]) -> list[T.Table]:
    """Tables 3.11, 3.12, 3.13, 3.5, 3.4, an all-exercise position summary and per-exercise 3.6–3.9 / 3.2–3.3 / 3.10."""
    name = {ex: THESIS_NAMES.get(ex, ex) for ex in out}
    fusion = {ex: replace(m[0], name=name[ex]) for ex, m in out.items()}
    tables = [T.with_summary(T.position_error(list(fusion.values()), "Table 3.11 — distance euclidienne, fusion (cm)"))]
    legs = tuple((name[ex], (m.angle_error["leg_left"], m.angle_error["leg_right"], 0.5 * (m.angle_error["leg_left"] + m.angle_error["leg_right"])))
                 for ex, m in fusion.items())
    tables.append(T.with_summary(T.Table("Table 3.12 — erreur angulaire jambes, fusion", ("JG", "JD", "Moyenne"), legs, "°")))
    tables.append(T.with_summary(T.Table("Table 3.13 — erreur angulaire dos, fusion", ("D",), tuple((name[ex], (m.angle_error["back"],))
                                                                                                   for ex, m in fusion.items()), "°")))
    moving = [m for ex, m in fusion.items() if ex not in STATIC]
    if moving:
        tables.append(T.with_summary(T.correlation(moving, "Table 3.5 — corrélation des angles mesurés (r), fusion"), std=False))
    keys = ("leg_right", "leg_left", "back")
    rows, pos_rows = [], []
    for label, pick in (("Kinects", lambda ms: ms[1:]), ("Fusion", lambda ms: ms[:1])):
        per = np.array([[np.nanmean([m.angle_error[k] for m in pick(ms)] or [np.nan]) for k in keys] for ms in out.values()])
        rows.append((label, tuple(np.nanmean(per, axis=0)) + tuple(np.nanstd(per, axis=0))))
        err = np.array([[np.nanmean([100 * m.mean_error[j] for m in pick(ms)] or [np.nan]) for j in T.POSITION_COLUMNS.values()]
                        for ms in out.values()])
        under = np.array([[np.nanmean([m.under[j] for m in pick(ms)] or [np.nan]) for j in T.POSITION_COLUMNS.values()]
                          for ms in out.values()])
        pos_rows.append((f"{label} (cm)", tuple(np.nanmean(err, axis=0)) + (float(np.nanmean(err)),)))
        pos_rows.append((f"{label} (% < 10 cm)", tuple(np.nanmean(under, axis=0)) + (float(np.nanmean(under)),)))
    tables.append(T.Table("Table 3.4 — erreur angulaire sur l'ensemble des exercices: moyenne | écart-type",
                          ("JD", "JG", "D", "σ JD", "σ JG", "σ D"), tuple(rows), "°"))
    tables.append(T.Table("Ensemble des exercices — erreur de position et fiabilité < 10 cm", (*T.POSITION_COLUMNS, "Moyenne"),
                          tuple(pos_rows), ""))
    for ex in ("marching", "lifting", "squat", "walking"):
        if ex in out:
            tables.append(T.position_reliability(out[ex], f"Fiabilité en position < 10 cm — {name[ex]} (tables 3.6–3.9)"))
            tables.append(T.angle_error(out[ex], f"Erreurs angulaires moyennes — {name[ex]} (tables 3.2–3.3)"))
    back = [fusion[ex] for ex in ("marching", "lifting", "squat", "walking") if ex in fusion]
    if back:
        tables.append(T.back_reliability(back, "Table 3.10 — fiabilité en angle du dos, fusion"))
    return tables
