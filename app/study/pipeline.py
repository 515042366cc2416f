"""A study end to end: read study.toml, find the sessions, run what is not current, write the table and the report.

``workers=0`` runs every step in this process; otherwise the steps are Dask tasks on ``scheduler``
(an existing dask.distributed cluster) or on a new LocalCluster of ``workers`` processes (default
one per core).  No cluster is started when every step is current.
"""

from __future__ import annotations

import hashlib

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from app.study.config import load_study_config
from app.study.discover import SessionSpec, discover_sessions
from app.study.runner import StudyRun, dashboard_of, execute, open_client, plan
from app.study.steps import PRIORITY
from app.study.table import study_rows, write_table
from tracking.errors import ConfigError

#: Bump when build_study_html changes what it draws, so existing reports are rebuilt.
REPORT_VERSION = 1


@dataclass
class StudyOutputs:
    """What ``run_study`` did and wrote."""

    sessions: list[SessionSpec]
    run: StudyRun
    rows: list[dict]
    table: Path
    csv: Path
    report: Path
    planned: int
    where: str


#: Steps whose results go into the study report's figures (all but the session report, which only adds a link).
FIGURE_STEPS = ("fuse", "measures", "validate", "kinematics")


def _submit_figures(client, specs: list[SessionSpec], out_root: Path, values: dict) -> dict:
    """Each subject's study-report figure (~1-2 s of matplotlib) as a task on the cluster, ready as soon as the steps it
    draws from are done (then run after the ready steps, ``steps.PRIORITY``) instead of after the last step; subject →
    its future (only subjects with a step in this run: the others' results are already known)."""
    from distributed import Future

    from app.study.report import subject_figure_of_results

    by_subject: dict[str, list[SessionSpec]] = {}
    for spec in specs:
        by_subject.setdefault(spec.subject, []).append(spec)
    out = {}
    for subject, mine in sorted(by_subject.items()):
        keys = [(s.name, step) for s in mine for step in FIGURE_STEPS if (s.name, step) in values]
        if any(isinstance(values[k], Future) for k in keys):
            out[subject] = client.submit(subject_figure_of_results, mine, str(out_root), keys, [values[k] for k in keys],
                                         pure=False, priority=PRIORITY["figure"])
    return out


def _study_html_on(client, title: str, rows: list[dict], failures: list[dict], early: dict) -> str | None:
    """The study report built by one task on the cluster, from the figures drawn there while the steps ran (``early``:
    subject → future) and any others drawn by that task: this process then never imports the report's plotting and
    statistics modules (~1 s of CPU taken from the workers); None without a cluster, or when a lost worker or
    connection kept it from coming (then it is built in this process)."""
    if client is None:
        return None
    from app.study.report import study_html_of_figures

    drawn = {subject: f for subject, f in early.items() if f.status != "error"}  # a failed one: that task draws it again
    try:
        return client.submit(study_html_of_figures, title, rows, failures, drawn, pure=False, priority=PRIORITY["figure"]).result()
    except Exception:  # noqa: BLE001 — a lost worker or connection: built here instead
        return None


def _end_opensim_children(client) -> None:
    """End the OpenSim child each worker kept (~150 MB each; a worker of a lasting cluster would hold it idle), so that
    it exits with its CPU counted by its worker; a worker that cannot be reached ends its child when it goes itself."""
    from tracking.childcall import close_servers

    try:
        client.run(close_servers)
    except Exception:  # noqa: BLE001 — a lost worker or connection
        pass


def run_study(study_dir: str | Path, scheduler: str | None = None, workers: int | None = None, only: tuple[str, ...] = (),
              force: bool = False, progress: Callable[[int, int, dict], None] | None = None,
              started: Callable[[int, str, str | None], None] | None = None) -> StudyOutputs:
    """Run a study; ``started(n_steps, where, dashboard)`` is called before the first step runs."""
    study_dir = Path(study_dir)
    config = load_study_config(study_dir)
    specs = discover_sessions(study_dir, config)
    if not specs:
        raise ConfigError(f"{study_dir} holds no session folder (a folder with an .xdf recording)")
    out_root = (study_dir / config.study.output).resolve()
    planned = plan(specs, out_root, only, force)
    n_run = sum(p.run for p in planned.values())
    client = cluster = None
    where = "nothing to run (every step is current)"
    if n_run and workers == 0 and not scheduler:
        where = "in this process"
    elif n_run:
        client, cluster = open_client(scheduler, workers)
        n_workers = len(client.scheduler_info().get("workers", {}))
        where = f"{'the cluster at ' + scheduler if scheduler else 'a LocalCluster'} ({n_workers} workers)"
    try:
        if started:
            started(n_run, where, dashboard_of(client) if client is not None else None)
        early: dict = {}
        run = execute(planned, out_root, client, progress, lambda values: early.update(_submit_figures(client, specs, out_root, values)))
        rows = study_rows(specs, run.results, out_root)
        parquet, csv = write_table(rows, out_root)
        report = out_root / "study_report.html"
        # the report is a function of the study's name, its table and its failures: rebuilt only when one of them changed
        # (its figures are most of a re-run's time when every step is current: ~8 s of 20 sessions' matplotlib)
        failures = run.failures()
        key = hashlib.sha256(repr((REPORT_VERSION, config.study.name, csv.read_bytes(), sorted(map(repr, failures)))).encode()).hexdigest()
        key_file = report.with_suffix(".key")
        if not (report.is_file() and key_file.is_file() and key_file.read_text().strip() == key):
            html = _study_html_on(client, config.study.name, rows, failures, early)
            if html is None:
                from app.study.report import build_study_html   # matplotlib: imported only when a report is drawn here

                html = build_study_html(config.study.name, rows, failures)
            report.write_text(html, encoding="utf-8")
            key_file.write_text(key + "\n")
    finally:
        if client is not None:
            _end_opensim_children(client)
            client.close()
        if cluster is not None:
            cluster.close()
    return StudyOutputs(specs, run, rows, parquet, csv, report, n_run, where)

