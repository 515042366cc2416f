"""Run a study's steps: plan from the cache, then execute in this process or as dask.distributed tasks.

``plan`` computes every step's key first and marks what is current, so a study with nothing
changed runs no task and starts no cluster.  ``execute`` runs the rest either in this process
(``client=None``) or on a ``distributed.Client`` — a ``LocalCluster`` of worker processes on this
machine or an existing scheduler — with the same step functions: each step is one task whose
arguments are its upstream steps' futures (or their cached results).  A task that raises is not
possible by construction (``run_step`` returns failures); a worker that dies is reported as the
failure of the steps it held.  Ctrl-C cancels what is pending and raises ``StudyInterrupted``;
every finished step is already cached, so the next run resumes.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from app.study import cache
from app.study.discover import SessionSpec
from app.study.steps import PRIORITY, STAGES, STEPS, UPSTREAM, applies, run_step, step_key

log = logging.getLogger(__name__)


class StudyInterrupted(Exception):
    """Ctrl-C during a study run: what finished is cached, the rest was cancelled."""

    def __init__(self, done: int, total: int) -> None:
        super().__init__(f"stopped after {done} of {total} steps; finished steps are cached, run again to resume")
        self.done, self.total = done, total


@dataclass
class Planned:
    """One step of one session: its key, its cached result when current, and whether this run does it."""

    spec: SessionSpec
    step: str
    key: str
    cached: dict | None
    run: bool = False


@dataclass
class StudyRun:
    """What a run did: every step's result by (session, step), what ran and what came from the cache."""

    results: dict[tuple[str, str], dict] = field(default_factory=dict)
    ran: list[tuple[str, str]] = field(default_factory=list)
    cached: list[tuple[str, str]] = field(default_factory=list)
    wall_s: float = 0.0

    def failures(self) -> list[dict]:
        return [r for r in self.results.values() if r.get("status") == "failed"]


def plan(specs: list[SessionSpec], out_root: Path, only: tuple[str, ...] = (), force: bool = False) -> dict[tuple[str, str], Planned]:
    """Every applicable step of every session, in dependency order, with ``run`` set on those this run must do.

    only : stages of ``STAGES`` to do (default: all); a wanted step whose upstream is not current runs that upstream too
    """
    wanted = {s for stage in (only or tuple(STAGES)) for s in STAGES[stage]}
    digests = cache.Digests()
    out: dict[tuple[str, str], Planned] = {}
    for spec in specs:
        keys: dict[str, str] = {}
        for step in STEPS:
            if not applies(step, spec):
                continue
            k = step_key(step, spec, {u: keys[u] for u in UPSTREAM[step] if u in keys}, digests)
            keys[step] = k
            hit = None if force else cache.load(out_root, spec, step)
            current = hit if hit and hit.get("key") == k and hit.get("status") == "ok" else None
            out[(spec.name, step)] = Planned(spec, step, k, current, run=step in wanted and current is None)
        # a step that runs needs its upstream results: run those that are not current (walk back from the last step)
        for step in reversed(STEPS):
            p = out.get((spec.name, step))
            if p is None or not p.run:
                continue
            for u in UPSTREAM[step]:
                up = out.get((spec.name, u))
                if up is not None and up.cached is None:
                    up.run = True
    return out


#: Dask settings of the LocalCluster a study starts: its default periodic work is not free on a machine the workers
#: keep busy.  Measured on one worker running ~10 s of matplotlib (CPU of the worker beyond the task's own thread /
#: of the client process, which holds the scheduler and the nannies): the defaults 25-31 % / 1.9-2.8 s, these 2.4 % /
#: 0.34 s.  The statistical profiler samples every thread's stack every 10 ms (the dashboard's profile page stays
#: empty without it); the event-loop tick runs every 20 ms in every process; the nanny reads its worker's memory every
#: 100 ms (the memory limit is still enforced, within a second); the system monitor and work stealing run less often.
#: The nanny also starts each worker with ``MALLOC_TRIM_THRESHOLD_=65536`` (Dask's default, to hand freed memory back to
#: the system sooner); setting it turns off glibc's adaptive mmap threshold, so every array over 128 KiB is mapped and
#: unmapped afresh, page faults and all.  The study's steps on three sessions, in one process with it and with a dummy
#: variable of the same length instead (the environment's size alone moves the CPU by up to 25 %, docs/study.md): 3x the
#: minor page faults (242-251 k against 76-80 k) and +0.5-0.6 s of system CPU, ~0.2 s per session.
#: Unset here, the workers allocate as any Python does (and so does the OpenSim child, which inherits their environment).
#: Workers of an existing cluster (``--scheduler``) keep their own settings (docs/study.md says which to set).
LOCAL_CLUSTER_CONFIG = {
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.scheduler.work-stealing-interval": "500ms",
}


def open_client(scheduler: str | None = None, workers: int | None = None):
    """(client, cluster): a Client of ``scheduler`` (then cluster is None), else of a new LocalCluster on 127.0.0.1
    with ``workers`` single-threaded worker processes (default: one per core) and ``LOCAL_CLUSTER_CONFIG``."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="30s"), None
    try:
        import bokeh  # noqa: F401  (the dashboard needs it; without it the cluster runs without one)

        dashboard = "127.0.0.1:0"
    except ImportError:
        dashboard = None
    with dask.config.set(LOCAL_CLUSTER_CONFIG):  # read when the scheduler, nannies and workers are made
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=dashboard, silence_logs=logging.ERROR)
        return Client(cluster), cluster


def dashboard_of(client) -> str | None:
    """The dashboard's address when the scheduler serves one."""
    try:
        return client.dashboard_link if "dashboard" in client.scheduler_info().get("services", {}) else None
    except Exception:  # an old scheduler or a closed connection: no address to show
        return None


def _lost(p: Planned, exc: BaseException) -> dict:
    return {"step": p.step, "session": p.spec.name, "key": p.key, "status": "failed",
            "error": f"the worker running it was lost ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"}


def execute(planned: dict[tuple[str, str], Planned], out_root: Path, client=None,
            progress: Callable[[int, int, dict], None] | None = None,
            submitted: Callable[[dict], None] | None = None) -> StudyRun:
    """Run the planned steps; ``progress(done, total, result)`` after each one.  Raises StudyInterrupted on Ctrl-C.

    submitted : on a cluster, called once every step is submitted with each (session, step)'s future (or its cached
        result), for tasks that depend on the steps (the study report's figures)
    """
    started = time.perf_counter()
    run = StudyRun()
    out_root = Path(out_root)
    cache.sweep(out_root)
    for k, p in planned.items():
        if not p.run and p.cached is not None:
            run.results[k] = p.cached
            run.cached.append(k)
    todo = [k for k, p in planned.items() if p.run]
    say = progress or (lambda done, total, result: None)

    def upstream_of(k: tuple[str, str], values: dict) -> list:
        name, step = k
        return [values.get((name, u), {"status": "not applicable"}) for u in UPSTREAM[step]]

    if any(planned[k].step == "kinematics" for k in todo):
        # the OpenSim child (kept for all of this process's or worker's sessions) imports OpenSim while the fusions run
        from tracking.analysis.opensim_process import prestart

        if client is None:
            prestart()
        else:
            client.run(prestart)
    if client is None:
        try:
            for i, k in enumerate(todo):
                p = planned[k]
                result = run_step(p.step, p.spec, str(out_root), p.key, *upstream_of(k, run.results))
                run.results[k] = result
                run.ran.append(k)
                say(i + 1, len(todo), result)
        except KeyboardInterrupt:
            raise StudyInterrupted(len(run.ran), len(todo)) from None
    else:
        from distributed import as_completed

        values: dict = dict(run.results)
        futures = {}
        for k in todo:  # dependency order: a step's upstream futures exist before it is submitted
            p = planned[k]
            fut = client.submit(run_step, p.step, p.spec, str(out_root), p.key, *upstream_of(k, values),
                                key=f"{p.step}-{p.spec.slug}-{p.key[:12]}", pure=False, priority=PRIORITY[p.step])
            futures[fut] = k
            values[k] = fut
        if submitted is not None:
            submitted(values)
        try:
            for i, fut in enumerate(as_completed(list(futures)), start=1):
                k = futures[fut]
                try:
                    result = fut.result()
                except Exception as exc:  # the task's worker died or its upstream's did: that session's step failed
                    result = _lost(planned[k], exc)
                run.results[k] = result
                run.ran.append(k)
                say(i, len(todo), result)
        except KeyboardInterrupt:
            client.cancel(list(futures))
            raise StudyInterrupted(len(run.ran), len(todo)) from None
    run.wall_s = time.perf_counter() - started
    return run
