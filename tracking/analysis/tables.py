"""Result tables in the shapes of the thesis's tables 3.2–3.13, as plain data (rendered by the CLI, CSV, HTML).

Column abbreviations follow table 3.1: CG/GG/HG left ankle/knee/hip, CD/GD/HD
right, D back (SpineBase for positions, the SpineBase→SpineMid angle for
angles), JG/JD left/right leg angle.  Position errors are in centimetres,
shares in percent, angles in degrees.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracking.analysis.metrics import BACK_THRESHOLDS, SystemMetrics
from tracking.skeleton import JOINT_NAMES, Joint

J = Joint
#: Thesis columns for position tables (table 3.1 abbreviations) → joint.
POSITION_COLUMNS: dict[str, int] = {
    "CG": J.AnkleLeft, "GG": J.KneeLeft, "HG": J.HipLeft, "CD": J.AnkleRight, "GD": J.KneeRight, "HD": J.HipRight, "D": J.SpineBase,
}
ANGLE_COLUMNS: dict[str, str] = {"JD": "leg_right", "JG": "leg_left", "D": "back"}
M_TO_CM = 100.0


@dataclass(frozen=True)
class Table:
    """A titled table: ``rows`` of (label, values) under ``columns``; ``unit`` is "cm", "%", "°" or "r"."""

    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[str, tuple[float, ...]], ...]
    unit: str = ""

    def cell(self, value: float) -> str:
        if value is None or not math.isfinite(value):
            return "–"
        if self.unit == "%":
            return f"{value:.2f}%"
        return f"{value:.2f}"


def _mean(values) -> float:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    return float(v.mean()) if v.size else float("nan")


def position_reliability(metrics: list[SystemMetrics], title: str) -> Table:
    """Tables 3.6–3.9: share of joint positions within the threshold, systems × thesis joints + mean."""
    cols = (*POSITION_COLUMNS, "Moyenne")
    rows = []
    for m in metrics:
        vals = [float(m.under[j]) for j in POSITION_COLUMNS.values()]
        rows.append((m.name, (*vals, _mean(vals))))
    return Table(title, cols, tuple(rows), "%")


def position_error(metrics: list[SystemMetrics], title: str) -> Table:
    """Table 3.11 shape: mean Euclidean joint error (cm), rows × thesis joints + mean."""
    cols = (*POSITION_COLUMNS, "Moyenne")
    rows = []
    for m in metrics:
        vals = [M_TO_CM * float(m.mean_error[j]) for j in POSITION_COLUMNS.values()]
        rows.append((m.name, (*vals, _mean(vals))))
    return Table(title, cols, tuple(rows), "cm")


def all_joint_error(metrics: list[SystemMetrics], title: str) -> Table:
    """Mean error (cm) on every Kinect joint the reference has: joints × systems."""
    have = [j for j in range(len(JOINT_NAMES)) if any(np.isfinite(m.mean_error[j]) for m in metrics)]
    rows = tuple((JOINT_NAMES[j], tuple(M_TO_CM * float(m.mean_error[j]) for m in metrics)) for j in have)
    return Table(title, tuple(m.name for m in metrics), rows, "cm")


def angle_error(metrics: list[SystemMetrics], title: str) -> Table:
    """Tables 3.2–3.3, 3.12–3.13: mean absolute angle error (°), rows × JD JG D."""
    rows = tuple((m.name, tuple(float(m.angle_error[k]) for k in ANGLE_COLUMNS.values())) for m in metrics)
    return Table(title, tuple(ANGLE_COLUMNS), rows, "°")


def correlation(metrics: list[SystemMetrics], title: str) -> Table:
    """Table 3.5: Pearson r of the angle curves, rows × JD JG D."""
    rows = tuple((m.name, tuple(float(m.correlation[k]) for k in ANGLE_COLUMNS.values())) for m in metrics)
    return Table(title, tuple(ANGLE_COLUMNS), rows, "r")


def back_reliability(metrics: list[SystemMetrics], title: str) -> Table:
    """Table 3.10: share of back-angle samples within 5, 7.5, 10, 15°."""
    cols = tuple(f"{t:g}°" for t in BACK_THRESHOLDS)
    rows = tuple((m.name, tuple(float(m.back_under[t]) for t in BACK_THRESHOLDS)) for m in metrics)
    return Table(title, cols, rows, "%")


def with_summary(table: Table, std: bool = True) -> Table:
    """Append the thesis's 'Écart-type' and 'Moyenne' rows (column-wise over the rows)."""
    data = np.array([r[1] for r in table.rows], dtype=float)
    extra = []
    if std and len(data) > 1:
        extra.append(("Écart-type", tuple(float(np.nanstd(c)) if np.isfinite(c).any() else float("nan") for c in data.T)))
    extra.append(("Moyenne", tuple(float(np.nanmean(c)) if np.isfinite(c).any() else float("nan") for c in data.T)))
    return Table(table.title, table.columns, table.rows + tuple(extra), table.unit)


def take_tables(metrics: list[SystemMetrics], exercise: str = "") -> list[Table]:
    """Every table of one take, the fusion beside each sensor (thesis tables 3.2–3.10 for that exercise)."""
    on = f" — {exercise}" if exercise else ""
    return [
        position_error(metrics, f"Distance euclidienne moyenne (cm){on}"),
        position_reliability(metrics, f"Fiabilité en position, seuil {metrics[0].threshold * M_TO_CM:g} cm{on}"),
        angle_error(metrics, f"Erreurs angulaires moyennes (degrés){on}"),
        correlation(metrics, f"Corrélation des angles mesurés (r){on}"),
        back_reliability(metrics, f"Fiabilité en angle du dos{on}"),
        all_joint_error(metrics, f"Erreur par joint (cm){on}"),
    ]


def write_csv(tables: list[Table], folder: str | os.PathLike, stem: str = "validation") -> list[Path]:
    """One CSV per table in ``folder`` (``stem_<n>.csv``), header = label + columns, plain numbers."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, t in enumerate(tables, start=1):
        path = folder / f"{stem}_{i}.csv"
        with path.open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow([f"# {t.title} ({t.unit})"])
            w.writerow(["", *t.columns])
            for label, vals in t.rows:
                w.writerow([label, *("" if not math.isfinite(v) else f"{v:.4f}" for v in vals)])
        paths.append(path)
    return paths


def to_rich(table: Table):
    """A rich.table.Table for the terminal."""
    from rich.table import Table as RichTable

    out = RichTable(title=table.title + (f" [{table.unit}]" if table.unit else ""), title_justify="left")
    out.add_column("")
    for c in table.columns:
        out.add_column(c, justify="right")
    for label, vals in table.rows:
        style = "bold" if label in ("Fusion", "Moyenne") else None
        out.add_row(label, *(table.cell(v) for v in vals), style=style)
    return out


def to_html(table: Table) -> str:
    """The table as an HTML <table> (escaped labels)."""
    from html import escape

    head = "".join(f"<th>{escape(c)}</th>" for c in ("", *table.columns))
    body = "".join(
        "<tr><th>" + escape(label) + "</th>" + "".join(f"<td>{escape(table.cell(v))}</td>" for v in vals) + "</tr>"
        for label, vals in table.rows)
    unit = f" [{escape(table.unit)}]" if table.unit else ""
    return f"<table><caption>{escape(table.title)}{unit}</caption><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
