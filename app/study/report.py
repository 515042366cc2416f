"""The study report: per subject, each measure across sessions with its trend and the trend's uncertainty.

One self-contained HTML file (figures embedded as PNG).  For every subject and measure, the
sessions' values are plotted against the days since the subject's first session (or the session
order when dates are missing), with each session's spread across its repetitions as error bars
where the measure has one.  The trend is the least-squares line through them; its uncertainty is
the 95 % confidence interval of the slope, slope ± t(0.975, n − 2) · SE (Student's t, n ≥ 3
sessions).  A trend counts as improving or worsening only when that interval excludes zero,
in the direction that is better for that measure (a larger knee range; a smaller trunk flexion
when lifting, i.e. a straighter back).  Each session row links to its own report.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass
from html import escape

import numpy as np


@dataclass(frozen=True)
class Measure:
    """A study-table column followed across sessions; ``better`` = +1 when larger is better, −1 when smaller is."""

    label: str
    column: str
    better: int
    spread: str = ""  # column of the per-session SD across repetitions ("" = none)
    sign: float = 1.0  # multiply the column (OpenSim lumbar extension → flexion)


MEASURES = (
    Measure("knee flexion range, left (°)", "knee_flexion_left_range", +1),
    Measure("knee flexion range, right (°)", "knee_flexion_right_range", +1),
    Measure("peak knee flexion per repetition, left (°)", "knee_peak_left_mean", +1, "knee_peak_left_sd"),
    Measure("peak knee flexion per repetition, right (°)", "knee_peak_right_mean", +1, "knee_peak_right_sd"),
    Measure("peak trunk flexion per repetition (°, lower = straighter back)", "trunk_peak_mean", -1, "trunk_peak_sd"),
    Measure("time bent over (% of the session)", "bent_pct", -1),
    Measure("OpenSim knee flexion, left, max (°)", "ik_knee_angle_l_max", +1),
    Measure("OpenSim knee flexion, right, max (°)", "ik_knee_angle_r_max", +1),
    Measure("OpenSim lumbar flexion, max (°, lower = straighter back)", "ik_lumbar_extension_min", -1, sign=-1.0),
    Measure("fusion error against the reference (cm)", "val_mean_error_cm", -1),
)


@dataclass(frozen=True)
class Trend:
    """Least-squares slope per unit of x (per week, or per session), its 95 % CI half-width (NaN for n < 3), and n."""

    slope: float
    half_width: float
    n: int
    unit: str

    def verdict(self, better: int) -> str:
        if self.n < 2 or not math.isfinite(self.slope):
            return "one session: no trend yet"
        if self.n == 2:
            return "two sessions: no uncertainty yet"
        if not math.isfinite(self.half_width) or abs(self.slope) <= self.half_width:  # (a constant measure has no stderr)
            return "no clear change"
        return "improving" if self.slope * better > 0 else "worsening"


def _float(v) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return math.nan
    return f


def trend(x: np.ndarray, y: np.ndarray, unit: str) -> Trend:
    """OLS slope of y on x with its 95 % confidence half-width (scipy.stats.linregress and Student's t)."""
    from scipy import stats

    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size < 2 or np.ptp(x) == 0:
        return Trend(math.nan, math.nan, int(x.size), unit)
    fit = stats.linregress(x, y)
    half = float(stats.t.ppf(0.975, x.size - 2) * fit.stderr) if x.size >= 3 else math.nan
    return Trend(float(fit.slope), half, int(x.size), unit)


def _axis(rows: list[dict]) -> tuple[np.ndarray, str, str]:
    """x of each session: days since the first (trend per week) when every date is known, else the session order."""
    try:
        days = [_dt.date.fromisoformat(r["date"]) for r in rows]
    except (TypeError, ValueError):
        days = None
    if days and len(set(days)) == len(days):
        first = min(days)
        return np.array([(d - first).days for d in days], float), "days since the first session", "week"
    return np.arange(len(rows), dtype=float), "session", "session"


def subject_figure(rows: list[dict], measures: list[Measure]) -> str:
    """One panel per measure: the sessions' values (± their spread) and the trend line with its 95 % band."""
    from tracking.analysis.report import _figure, _png

    x, xlabel, unit = _axis(rows)
    fig, axes = _figure(len(measures), 1.9)
    per = 7.0 if unit == "week" else 1.0
    for a, m in zip(axes, measures):
        y = np.array([m.sign * _float(r.get(m.column)) for r in rows])
        err = np.array([_float(r.get(m.spread)) for r in rows]) if m.spread else None
        a.errorbar(x, y, yerr=None if err is None else np.nan_to_num(err), fmt="o", ms=4, capsize=3, color="k")
        t = trend(x, y, unit)
        if math.isfinite(t.slope):
            ok = np.isfinite(y)
            xs = np.linspace(x[ok].min(), x[ok].max(), 20)
            line = np.mean(y[ok]) + t.slope * (xs - np.mean(x[ok]))
            a.plot(xs, line, "-", color="tab:blue", lw=1.2)
            if math.isfinite(t.half_width):
                spread = t.half_width * (xs - np.mean(x[ok]))
                a.fill_between(xs, line - np.abs(spread), line + np.abs(spread), color="tab:blue", alpha=0.15)
        a.set_ylabel(m.label.split(" (")[0], fontsize=7)
        a.set_title(f"{m.label}: {_trend_text(t, per)}", fontsize=8, loc="left")
        a.grid(alpha=0.3)
    axes[-1].set_xlabel(xlabel)
    return _png(fig)


def _trend_text(t: Trend, per: float) -> str:
    if not math.isfinite(t.slope):
        return "no trend (one session)"
    ci = f" ± {t.half_width * per:.2f}" if math.isfinite(t.half_width) else ""
    return f"{t.slope * per:+.2f}{ci} per {t.unit}"


def subject_panels(rows: list[dict]) -> list[tuple[str, list[dict], list[Measure]]]:
    """Per subject (sorted): its rows and the measures it has a value of (what ``subject_figure`` draws)."""
    panels = []
    for subject in sorted({r["subject"] for r in rows}):
        mine = [r for r in rows if r["subject"] == subject]
        panels.append((subject, mine, [m for m in MEASURES if any(math.isfinite(_float(r.get(m.column))) for r in mine)]))
    return panels


def figure_inputs(rows: list[dict], measures: list[Measure]) -> str:
    """What ``subject_figure(rows, measures)`` draws from, as text: equal texts give equal figures."""
    return repr(([m.label for m in measures],
                 [(r.get("date"), [(_float(r.get(m.column)), _float(r.get(m.spread)) if m.spread else None) for m in measures])
                  for r in rows]))


def subject_figure_of_results(specs: list, out_root: str, keys: list[tuple[str, str]],
                              results: list[dict]) -> tuple[str, str] | None:
    """One subject's figure from its sessions' step results (a task on a cluster's worker, drawn as soon as those steps
    are done): (``figure_inputs`` of the rows it drew, the figure), or None when the subject has no measure to draw.

    specs : the subject's sessions;  keys, results : (session, step) and that step's result, for the steps whose
    results go into the table's measures (every step but the session report)
    """
    from pathlib import Path

    from app.study.table import study_rows

    rows = study_rows(specs, {tuple(k): r for k, r in zip(keys, results)}, Path(out_root))
    ((_, mine, measures),) = subject_panels(rows)
    return (figure_inputs(mine, measures), subject_figure(mine, measures)) if measures else None


def study_html_of_figures(title: str, rows: list[dict], failures: list[dict], early: dict) -> str:
    """``build_study_html`` with the subjects' figures drawn while the steps ran (a task on a cluster's worker).

    early : subject → what ``subject_figure_of_results`` returned (a Dask future's value); a figure is kept only when
        drawn from the same values as these rows (``figure_inputs``), else drawn again here
    """
    figures = {}
    for subject, mine, measures in subject_panels(rows):
        got = early.get(subject)
        if measures and got is not None and got[0] == figure_inputs(mine, measures):
            figures[subject] = got[1]
    return build_study_html(title, rows, failures, figures)


def build_study_html(title: str, rows: list[dict], failures: list[dict], figures: dict[str, str] | None = None) -> str:
    """The whole study report as one HTML string.

    figures : subject → its ``subject_figure`` (base64 PNG), when drawn elsewhere (on a cluster's workers); else drawn here
    """
    from tracking.analysis.report import STYLE

    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{escape(title)}</title><style>{STYLE}"
             ".improving{color:#1a7f37;font-weight:bold}.worsening{color:#b42318;font-weight:bold}</style></head><body>"
             f"<h1>{escape(title)}</h1>"]
    subjects = sorted({r["subject"] for r in rows})
    parts.append(f"<p>{len(rows)} sessions of {len(subjects)} subjects. Trends are least-squares lines with the 95 % "
                 "confidence interval of their slope; a trend is called improving or worsening only when that interval "
                 "excludes zero. Error bars: the spread (SD) of the measure across the session's repetitions.</p>")
    if failures:
        parts.append("<h2>Sessions with errors</h2><ul>" + "".join(
            f"<li class='worsening'>{escape(f['session'])} — {escape(f['step'])}: {escape(str(f.get('error', '')))}</li>"
            for f in failures) + "</ul>")
    for subject, mine, measures in subject_panels(rows):
        parts.append(f"<section class='take'><h2>Subject {escape(subject)}</h2>")
        x, _, unit = _axis(mine)
        per = 7.0 if unit == "week" else 1.0
        trends = "".join(
            f"<tr><th>{escape(m.label)}</th><td>{_trend_text(t, per)}</td><td class='{v.split()[0]}'>{escape(v)}</td></tr>"
            for m in measures for t in [trend(x, np.array([m.sign * _float(r.get(m.column)) for r in mine]), unit)]
            for v in [t.verdict(m.better)])
        parts.append(f"<table class='trends'><caption>Trends across sessions</caption><thead><tr><th>measure</th><th>slope (95 % CI)"
                     f"</th><th>verdict</th></tr></thead><tbody>{trends}</tbody></table>")
        head = "<tr><th>session</th><th>date</th><th>exercise</th><th>duration (s)</th><th>knee range L/R (°)</th>" \
               "<th>peak trunk flexion (°)</th><th>fusion error (cm)</th><th>status</th><th>report</th></tr>"
        body = "".join(
            f"<tr><td>{escape(r['session'])}</td><td>{escape(r['date'] or '—')}</td><td>{escape(str(r.get('exercise') or ''))}</td>"
            f"<td>{_float(r.get('duration_s')):.1f}</td><td>{_float(r.get('knee_flexion_left_range')):.0f} / "
            f"{_float(r.get('knee_flexion_right_range')):.0f}</td><td>{_float(r.get('trunk_peak_mean')):.0f}</td>"
            f"<td>{_float(r.get('val_mean_error_cm')):.1f}</td><td>{escape(str(r['status']))}</td>"
            + (f"<td><a href='{escape(str(r['report']))}'>session report</a></td>" if r.get("report") else "<td>—</td>") + "</tr>"
            for r in mine)
        parts.append(f"<table class='sessions'><caption>Sessions</caption><thead>{head}</thead><tbody>{body}</tbody></table>")
        if measures:
            from tracking.analysis.report import _img

            figure = (figures or {}).get(subject) or subject_figure(mine, measures)
            parts.append(_img(figure, f"Measures of {subject} across sessions, with trends"))
        parts.append("</section>")
    parts.append("</body></html>")
    return "\n".join(parts)
