"""The study table: one row per session, written as Parquet (pyarrow) and CSV.

Columns: who and when (session, subject, date, exercise), the fusion (duration, frames, share
of joint samples fused, coasting, median spread), the measures (ranges of motion in degrees,
repetitions, seconds in each lift phase, repetition peaks with their spread), the validation
against a reference capture where one exists (``val_*``), the OpenSim angles (``ik_*``, degrees),
the session's status and error, and the path of its report relative to the output folder.
Timings are left out, so two runs of the same study give identical tables.
"""

from __future__ import annotations

import math
from pathlib import Path

from app.study import cache
from app.study.discover import SessionSpec

#: Result fields that are bookkeeping, not measures.
_NOT_COLUMNS = {"step", "session", "key", "status", "error", "traceback", "wall_s", "cpu_s", "thread_cpu_s", "child_cpu_s", "segments", "resynced", "t0",
                "mot", "model", "html"}
#: Leading columns, in this order; the rest follow sorted.
FIRST = ("session", "subject", "date", "exercise", "status", "error", "duration_s", "frames", "fused_pct", "coasting_pct",
         "median_spread_cm")


def session_row(spec: SessionSpec, results: dict[tuple[str, str], dict], out_root: Path) -> dict:
    """The table row of one session from its steps' results (missing steps leave their columns empty)."""
    row: dict = {"session": spec.name, "subject": spec.subject, "date": spec.date, "exercise": spec.exercise}
    errors = []
    for step in ("fuse", "measures", "validate", "kinematics", "report"):
        r = results.get((spec.name, step))
        if r is None:
            continue
        if r.get("status") != "ok":
            if r.get("status") == "failed":
                errors.append(f"{step}: {r.get('error', '')}")
            continue
        prefix = "ik_" if step == "kinematics" else ""
        for k, v in r.items():
            if k in _NOT_COLUMNS or (k == "exercise" and spec.exercise):
                continue
            row[prefix + k if prefix and not k.startswith(prefix) else k] = v
        if step == "report":
            row["report"] = (cache.step_dir(out_root, spec, "report") / r["html"]).relative_to(out_root).as_posix()
    row["status"] = "failed" if errors else ("ok" if (spec.name, "fuse") in results else "not run")
    row["error"] = "; ".join(errors)
    return row


def study_rows(specs: list[SessionSpec], results: dict[tuple[str, str], dict], out_root: Path) -> list[dict]:
    """Rows of every session, sorted by subject, date and session, all with the same columns."""
    rows = [session_row(s, results, out_root) for s in specs]
    rows.sort(key=lambda r: (r["subject"], r["date"], r["session"]))
    columns = list(FIRST) + sorted({k for r in rows for k in r} - set(FIRST))
    return [{c: r.get(c) for c in columns} for r in rows]


def write_table(rows: list[dict], out_root: Path) -> tuple[Path, Path]:
    """``study.parquet`` and ``study.csv`` in ``out_root``; numbers as float64 (NaN where missing), text as strings."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    columns = list(rows[0]) if rows else list(FIRST)
    arrays = {}
    for c in columns:
        values = [r.get(c) for r in rows]
        numeric = all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in values)
        if numeric and any(v is not None for v in values):
            arrays[c] = pa.array([math.nan if v is None else float(v) for v in values], pa.float64())
        else:
            arrays[c] = pa.array(["" if v is None else str(v) for v in values], pa.string())
    table = pa.table(arrays)
    out_root.mkdir(parents=True, exist_ok=True)
    parquet, csv = out_root / "study.parquet", out_root / "study.csv"
    pq.write_table(table, parquet)
    pacsv.write_csv(table, csv)
    return parquet, csv


def read_table(path: str | Path):
    """A written study table as a pyarrow Table (Parquet)."""
    import pyarrow.parquet as pq

    return pq.read_table(path)
