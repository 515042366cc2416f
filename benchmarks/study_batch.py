"""A study of 20 simulated sessions: in-process against a LocalCluster on 2 cores, a warm re-run, memory per worker (#19).

The sessions are made by ``rehabvr simulate`` (several subjects, the exercises squat, lifting,
marching and flexion, a month apart; every session keeps its simulated ground truth ``truth.trc``
as its reference capture except every third, so some sessions have a reference and some do not).
Then the same study is run three times, each into its own copy of the folder:

1. in this process (``--workers 0``), cold (after an untimed warm-up that compiles numba's
   on-disk cache of the fusion kernels);
2. on a ``LocalCluster`` of 2 single-threaded worker processes, cold (the workers load that cache;
   their start-up is inside the timed run);
3. the LocalCluster copy again with nothing changed (warm: every step is current, no cluster starts).

Printed: wall time and CPU time of each run (user+sys of the run's process and of every process
under it: the LocalCluster's scheduler and nannies live in this process, its workers and their
OpenSim children are its descendants, counted when they end, and a live OpenSim child's CPU is
reported with each of its answers), the speed-up (target ≥ 1.7×) and the CPU ratio of the two
runs, the warm run against the first (target ≤ 5 %), the CPU of each step summed over the
sessions (in the step's process and in its children), per worker its CPU and memory at start-up
and at the end (its peak RSS and its OpenSim child's), how busy the workers were (Dask's task
stream) and how long the first to run out of tasks waited for the last, the load average before,
after and during each run, and whether the two cold runs wrote identical tables.  The machine is
shared: under load, the wall times and the speed-up are distorted, the CPU times much less so.

    .venv/bin/python benchmarks/study_batch.py [--quick] [--sessions N] [--keep DIR]
    .venv/bin/python benchmarks/study_batch.py --dask-overhead
"""

from __future__ import annotations

import argparse
import logging
import os
import resource
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path

EXERCISES = ("squat", "lifting", "marching", "flexion")


def make_study(root: Path, sessions: int, duration: float) -> None:
    """``sessions`` simulated session folders: 5 subjects, one exercise each, monthly, a reference for 2 in 3."""
    from app.cli import main

    for i in range(sessions):
        subject, visit = f"P{101 + i % 5:03d}", i // 5
        folder = root / f"2026{1 + visit:02d}{10 + i % 5:02d}-100000_{subject}"
        exercise = EXERCISES[i % 5 % len(EXERCISES)]
        code = main(["simulate", "--exercise", exercise, "--duration", f"{duration:g}", "--seed", str(1000 + i), "--output", str(folder)])
        if code != 0:
            raise SystemExit(f"rehabvr simulate failed for {folder}")
        if i % 3 == 2:
            (folder / "truth.trc").unlink()  # no reference capture for this session
    (root / "study.toml").write_text('[study]\nname = "benchmark study"\n', encoding="utf-8")


def worker_usage() -> tuple[float, float, float, float]:
    """In a worker: (its user+sys CPU s, its children's — the OpenSim child included — s, its peak RSS MiB, its OpenSim
    child's peak RSS MiB)."""
    from tracking import childcall

    r = resource.getrusage(resource.RUSAGE_SELF)
    child_rss = max((s.peak_rss_mib for s in list(childcall._ALL)), default=0.0)
    return r.ru_utime + r.ru_stime, childcall.children_cpu(), childcall.peak_rss_mib(), child_rss


class LoadSampler:
    """The 1-minute load average every few seconds while a run goes on (the machine is shared)."""

    def __init__(self, every: float = 5.0) -> None:
        self.samples: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, args=(every,), daemon=True)

    def _loop(self, every: float) -> None:
        while not self._stop.is_set():
            self.samples.append(os.getloadavg()[0])
            self._stop.wait(every)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def text(self) -> str:
        return f"load {min(self.samples):.1f}-{max(self.samples):.1f} (mean {sum(self.samples) / len(self.samples):.1f})"


def _cpu_here() -> float:
    """User+sys CPU s of this process and of all its children (finished ones, and live server children so far)."""
    from tracking import childcall

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime + childcall.children_cpu()


def timed_run(study: Path, workers: int) -> dict:
    """Run the study; wall, CPU (this process and every process under it: the LocalCluster's workers and their OpenSim
    children are its descendants), the load during the run, per worker its CPU and peak memory (at start-up and at the
    end) and the task stream (LocalCluster)."""
    from app.study import pipeline, runner
    from tracking import childcall

    info: dict = {"workers": {}, "start": {}, "stream": []}
    real_open = runner.open_client

    def open_and_watch(scheduler=None, n=None):
        from distributed import get_task_stream

        client, cluster = real_open(scheduler, n)
        client.wait_for_workers(n or 1)
        info["start"] = client.run(worker_usage)
        stream = get_task_stream(client)
        stream.__enter__()
        real_close = client.close

        def close(*a, **k):  # after the steps and the study report's figures, before the workers go
            client.close = real_close
            info["workers"] = client.run(worker_usage)
            stream.__exit__(None, None, None)
            info["stream"] = stream.data
            return real_close(*a, **k)

        client.close = close
        return client, cluster

    pipeline.open_client = open_and_watch
    try:
        with LoadSampler() as load:
            c0, t0 = _cpu_here(), time.perf_counter()
            out = pipeline.run_study(study, workers=workers)
            childcall.close_servers()  # the in-process run's OpenSim child: ended, so its CPU is counted
            wall = time.perf_counter() - t0
            cpu = _cpu_here() - c0
    finally:
        pipeline.open_client = real_open
    return {"out": out, "wall": wall, "cpu": cpu, "load": load.text(), **info}


def step_cpu(run) -> dict[str, tuple[int, float, float]]:
    """Per step, over the sessions it ran on: (count, CPU s in the step's process, CPU s in its child processes)."""
    out: dict[str, list] = {}
    ran = set(run.ran)
    for (session, step), r in run.results.items():
        if r.get("status") == "ok" and (session, step) in ran:
            a = out.setdefault(step, [0, 0.0, 0.0])
            a[0] += 1
            a[1] += r.get("cpu_s", 0.0)
            a[2] += r.get("child_cpu_s", 0.0)
    return {k: tuple(v) for k, v in out.items()}


def stream_summary(stream: list[dict]) -> str:
    """Busy share of the workers between the first task's start and the last one's end, and the idle tail."""
    spans: dict[str, list[tuple[float, float]]] = {}
    for t in stream:
        for ss in t.get("startstops", ()):
            if ss.get("action") == "compute":
                spans.setdefault(t["worker"], []).append((ss["start"], ss["stop"]))
    if not spans:
        return "no task stream"
    first = min(a for v in spans.values() for a, _ in v)
    last = max(b for v in spans.values() for _, b in v)
    busy = sum(b - a for v in spans.values() for a, b in v)
    tail = last - min(max(b for _, b in v) for v in spans.values())
    return (f"tasks computing {100 * busy / (len(spans) * (last - first)):.0f} % of the {len(spans)} workers' time over "
            f"{last - first:.0f} s; the first worker to run out of tasks waited {tail:.1f} s for the last one")


def _draw_figures(n: int) -> float:
    """A task of ``n`` matplotlib figures; the CPU seconds of the task's own thread."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = time.thread_time()
    for _ in range(n):
        fig, axes = plt.subplots(4, 1)
        for a in axes:
            a.plot(range(100))
        fig.savefig(io.BytesIO(), format="png")
        plt.close(fig)
    return time.thread_time() - t


def _process_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def dask_overhead(repeats: int = 2, figures: int = 25) -> None:
    """What Dask's own periodic work costs around a busy task: one worker, Dask's defaults against the study's
    ``LOCAL_CLUSTER_CONFIG``; the worker's CPU beyond the task's thread, and the client process's (scheduler, nanny)."""
    import dask
    from distributed import Client, LocalCluster

    from app.study.runner import LOCAL_CLUSTER_CONFIG

    for i in range(repeats):
        for name, config in (("Dask defaults", {}), ("LOCAL_CLUSTER_CONFIG", LOCAL_CLUSTER_CONFIG)):
            with dask.config.set(config), LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                                       dashboard_address=None) as lc, Client(lc) as client:
                client.submit(_draw_figures, 1, pure=False).result()  # imports
                w0, c0 = next(iter(client.run(_process_cpu).values())), _process_cpu()
                task = client.submit(_draw_figures, figures, pure=False).result()
                w1, c1 = next(iter(client.run(_process_cpu).values())), _process_cpu()
            print(f"run {i + 1}, {name:21s}: task {task:5.2f} s CPU; the worker beyond it {100 * (w1 - w0 - task) / task:5.1f} %; "
                  f"the client process (scheduler, nanny) {c1 - c0:.2f} s   load {os.getloadavg()[0]:.1f}")


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="6 s sessions instead of 15 s")
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--keep", metavar="DIR", help="make the study in DIR and keep it (default: a temporary folder)")
    parser.add_argument("--dask-overhead", action="store_true",
                        help="only measure what Dask's periodic work costs around a busy task (defaults vs the study's settings)")
    args = parser.parse_args()
    if args.dask_overhead:
        dask_overhead()
        return 0
    logging.getLogger("distributed").setLevel(logging.WARNING)
    os.environ.setdefault("LSLAPICFG", str(Path(__file__).resolve().parents[1] / "app" / "data" / "lsl_loopback.cfg"))
    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="rehabvr-study-"))
    template = base / "template"
    duration = 6.0 if args.quick else 15.0
    if not (template / "study.toml").exists():
        t0 = time.perf_counter()
        make_study(template, args.sessions, duration)
        print(f"simulated {args.sessions} sessions of {duration:g} s in {time.perf_counter() - t0:.0f} s ({template})")
    for name in ("inprocess", "cluster"):
        shutil.rmtree(base / name, ignore_errors=True)
        shutil.copytree(template, base / name)
    warmup = base / "warmup"
    shutil.rmtree(warmup, ignore_errors=True)
    first = sorted(p for p in template.iterdir() if p.is_dir())[0]
    shutil.copytree(first, warmup / first.name)
    t0 = time.perf_counter()
    from app.study.pipeline import run_study

    run_study(warmup, workers=0, only=("fuse",))  # numba compiles the fusion once into its on-disk cache (not timed)
    print(f"warm-up (numba compile of the fusion kernels, not timed): {time.perf_counter() - t0:.0f} s")
    print(f"machine load before: {uptime()}  ({os.cpu_count()} cores, shared with other users: wall times are distorted)")
    local = timed_run(base / "inprocess", 0)
    cluster = timed_run(base / "cluster", 2)
    warm = timed_run(base / "cluster", 2)
    print(f"machine load after:  {uptime()}")
    steps = len(local["out"].run.ran)
    failed = len(local["out"].run.failures()) + len(cluster["out"].run.failures())
    print(f"{args.sessions} sessions, {steps} steps, {failed} failed")
    print("CPU = user+sys of the run's process and every process under it (workers, OpenSim and C3D children)")
    print(f"in-process      wall {local['wall']:7.1f} s   CPU {local['cpu']:7.1f} s   {local['load']}")
    print(f"LocalCluster 2  wall {cluster['wall']:7.1f} s   CPU {cluster['cpu']:7.1f} s   {cluster['load']}")
    print(f"speed-up        {local['wall'] / cluster['wall']:.2f}x (target >= 1.7x); "
          f"CPU LocalCluster / in-process {cluster['cpu'] / local['cpu']:.2f}")
    print(f"warm re-run     wall {warm['wall']:7.2f} s = {100 * warm['wall'] / cluster['wall']:.1f} % of the LocalCluster run, "
          f"{100 * warm['wall'] / local['wall']:.1f} % of the in-process one (target <= 5 %); CPU {warm['cpu']:.1f} s; "
          f"{len(warm['out'].run.ran)} steps ran, {warm['out'].where}")
    print("CPU per step, summed over sessions (in the step's process + in its children):")
    a, b = step_cpu(local["out"].run), step_cpu(cluster["out"].run)
    for step in sorted(set(a) | set(b)):
        (n, p, c), (_, q, d) = a.get(step, (0, 0.0, 0.0)), b.get(step, (0, 0.0, 0.0))
        print(f"  {step:10s} x{n:2d}  in-process {p:6.1f} + {c:6.1f} s   LocalCluster {q:6.1f} + {d:6.1f} s")
    total_a = sum(p + c for _, p, c in a.values())
    total_b = sum(p + c for _, p, c in b.values())
    print(f"  steps' total: in-process {total_a:.1f} s, LocalCluster {total_b:.1f} s; the rest of each run's CPU is the "
          f"plan, table, study report, and (LocalCluster) scheduler, nannies and worker start-up")
    for address in sorted(cluster["workers"]):
        cpu0, _, rss0, _ = cluster["start"].get(address, (0.0, 0.0, 0.0, 0.0))
        cpu, kids, rss, child_rss = cluster["workers"][address]
        print(f"worker {address}: at start-up CPU {cpu0:.1f} s, {rss0:.0f} MiB; at the end CPU {cpu:.1f} s + {kids:.1f} s "
              f"in its children, peak RSS {rss:.0f} MiB + its OpenSim child's {child_rss:.0f} MiB")
    print(f"LocalCluster task stream: {stream_summary(cluster['stream'])}")
    from tracking.childcall import peak_rss_mib

    print(f"this process's peak RSS (in-process run included): {peak_rss_mib():.0f} MiB")
    same = (base / "inprocess" / "results" / "study.csv").read_text() == (base / "cluster" / "results" / "study.csv").read_text()
    print(f"tables identical (in-process vs LocalCluster): {'yes' if same else 'NO'}")
    if not args.keep:
        shutil.rmtree(base, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
