"""Accuracy metrics of a tracked skeleton against a reference (thesis §3.5, tables 3.2–3.13).

Inputs are aligned trajectories ``(T, 25, 3)`` in the world frame (metres) on
one time grid, NaN where missing.  Position metrics are per joint; angle
metrics use ``tracking.analysis.angles`` (leg angle at each knee, back angle).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tracking.analysis.angles import back_angle, leg_angle
from tracking.skeleton import N_JOINTS

#: The thesis's angle names: JG / JD leg angles, D back angle.
ANGLE_KEYS = ("leg_left", "leg_right", "back")
#: Back-angle thresholds of table 3.10, degrees.
BACK_THRESHOLDS = (5.0, 7.5, 10.0, 15.0)


def joint_errors(tracked: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(T, 25) Euclidean distance per sample and joint, metres (NaN where either is missing)."""
    return np.linalg.norm(np.asarray(tracked, float) - np.asarray(reference, float), axis=-1)


def share_under(errors: np.ndarray, threshold: float) -> np.ndarray:
    """Per column, percentage of finite values below ``threshold`` (NaN for columns with none)."""
    e = np.asarray(errors, float)
    ok = np.isfinite(e)
    n = ok.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, 100.0 * ((e < threshold) & ok).sum(axis=0) / n, np.nan)


def pearson(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson r of two curves over the samples both have (NaN when fewer than 3 or one is constant)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return float("nan")
    xc, yc = x[ok] - x[ok].mean(), y[ok] - y[ok].mean()
    den = np.sqrt((xc**2).sum() * (yc**2).sum())
    # r = Σ (x − x̄)(y − ȳ) / √(Σ (x − x̄)² Σ (y − ȳ)²)
    return float((xc * yc).sum() / den) if den > 0 else float("nan")


def angle_curves(positions: np.ndarray) -> dict[str, np.ndarray]:
    """The thesis's three angle curves (degrees): leg angle left/right (ankle–knee–hip) and back angle."""
    return {"leg_left": leg_angle(positions, "Left"), "leg_right": leg_angle(positions, "Right"), "back": back_angle(positions)}


def _nanmean(x: np.ndarray, axis=None):
    x = np.asarray(x, float)
    ok = np.isfinite(x)
    n = ok.sum(axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.where(ok, x, 0.0).sum(axis=axis) / n, np.nan)


@dataclass(frozen=True, eq=False)
class SystemMetrics:
    """Accuracy of one system (the fusion or one sensor) on one take.

    mean_error : (25,) m — mean Euclidean joint error;  std_error : (25,) m
    under : (25,) % — share of samples with error below ``threshold``
    samples : (25,) int — compared samples per joint
    angle_error : {leg_left, leg_right, back} → mean absolute angle error, degrees;  angle_std : same, std
    correlation : {…} → Pearson r of the angle curves
    back_under : {threshold °: %} — back-angle reliability (table 3.10)
    """

    name: str
    threshold: float
    mean_error: np.ndarray
    std_error: np.ndarray
    under: np.ndarray
    samples: np.ndarray
    angle_error: dict[str, float]
    angle_std: dict[str, float]
    correlation: dict[str, float]
    back_under: dict[float, float] = field(default_factory=dict)

    def mean_over(self, joints: tuple[int, ...]) -> tuple[float, float]:
        """(mean error m, mean % under threshold) averaged over ``joints`` that were compared."""
        return float(_nanmean(self.mean_error[list(joints)])), float(_nanmean(self.under[list(joints)]))


def compute_metrics(name: str, tracked: np.ndarray, reference: np.ndarray, threshold: float = 0.10,
                    angles_tracked: np.ndarray | None = None, angles_reference: np.ndarray | None = None) -> SystemMetrics:
    """Position metrics on ``tracked`` vs ``reference``; angle metrics on the ``angles_*`` pair (default: the same pair).

    The thesis reports angle errors before the skeleton-model correction (§3.5) and position errors after it,
    hence the separate pair.
    """
    err = joint_errors(tracked, reference)
    ok = np.isfinite(err)
    mean = _nanmean(err, axis=0)
    std = np.array([np.std(err[ok[:, j], j]) if ok[:, j].any() else np.nan for j in range(N_JOINTS)])
    a_t = angle_curves(tracked if angles_tracked is None else angles_tracked)
    a_r = angle_curves(reference if angles_reference is None else angles_reference)
    angle_error, angle_std, corr = {}, {}, {}
    for key in ANGLE_KEYS:
        d = np.abs(a_t[key] - a_r[key])
        angle_error[key] = float(_nanmean(d))
        angle_std[key] = float(np.nanstd(d)) if np.isfinite(d).any() else float("nan")
        corr[key] = pearson(a_t[key], a_r[key])
    back_d = np.abs(a_t["back"] - a_r["back"])
    back_under = {th: float(share_under(back_d[:, None], th)[0]) for th in BACK_THRESHOLDS}
    return SystemMetrics(name, threshold, mean, std, share_under(err, threshold), ok.sum(axis=0), angle_error, angle_std, corr, back_under)
