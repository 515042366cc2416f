"""A study of 20 simulated sessions: in-process against a LocalCluster on 2 cores, a warm re-run, memory per worker (#19).

The sessions are made by ``rehabvr simulate`` (several subjects, the exercises squat, lifting,
marching and flexion, a month apart; every session keeps its simulated ground truth ``truth.trc``
as its reference capture except every third, so some sessions have a reference and some do not).
Then the same study is run three times, each into its own copy of the folder and each in a fresh Python, as
``rehabvr study`` runs (after an untimed warm-up in another process that compiles the fusion kernels into numba's
on-disk cache, which every run then loads):

1. in that process (``--workers 0``), cold;
2. on a ``LocalCluster`` of 2 single-threaded worker processes, cold (the workers' start-up is inside the timed run);
3. the LocalCluster copy again with nothing changed (warm: every step is current, no cluster starts).

Printed for each run: wall and CPU time of the whole process (user+sys of it and of every process under it, all
ended and waited for: the LocalCluster's scheduler and nannies live in it, its workers and their OpenSim children are
its descendants) and of ``run_study`` alone (after the process's imports; a live OpenSim child's CPU is reported with
each of its answers), the speed-up (target ≥ 1.7×) and the CPU ratio of the two cold runs, the warm run against the
first (target ≤ 5 %), the CPU of each step summed over the sessions (in the step's process and in its children), per
worker its CPU and memory at start-up and at the end (its peak RSS and its OpenSim child's), how busy the workers
were (Dask's task stream) and how long the first to run out of tasks waited for the last, the load average before,
after and during each run, and whether the two cold runs wrote identical tables.  With ``--keep DIR`` every task's
CPU, the task stream and the load samples go to ``DIR/figures.json``.  The machine is shared: under load, the wall
times and the speed-up are distorted, and the CPU times too (other processes on the same cores slow each instruction
down: the same steps took up to 25 % more CPU at load 4-6 than alone).

``--rounds N`` makes N pairs of cold runs, in-process first in the odd rounds and LocalCluster first in the even ones
(a machine speeding up or slowing down in the middle then favours neither), each pair in fresh copies of the study, and
prints every round's figures, every round's speed-up lowest first, and the speed-up of the summed walls.

    .venv/bin/python benchmarks/study_batch.py [--quick] [--sessions N] [--rounds N] [--keep DIR]
    .venv/bin/python benchmarks/study_batch.py --dask-overhead
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import shutil
import subprocess
import sys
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
            c0, t0, began = _cpu_here(), time.perf_counter(), time.time()
            out = pipeline.run_study(study, workers=workers)
            childcall.close_servers()  # the in-process run's OpenSim child: ended, so its CPU is counted
            wall = time.perf_counter() - t0
            cpu = _cpu_here() - c0
    finally:
        pipeline.open_client = real_open
    return {"out": out, "wall": wall, "cpu": cpu, "load": load.text(), "load_samples": load.samples,
            "began": began, **info}


def raw_figures(timed: dict) -> dict:
    """A run's figures as plain data: wall, CPU, load samples, every step's CPU and wall, the task stream's compute spans."""
    run = timed["out"].run
    tasks = [{"session": s, "step": st, **{k: r.get(k) for k in ("status", "cpu_s", "thread_cpu_s", "child_cpu_s", "wall_s")}}
             for (s, st), r in run.results.items() if (s, st) in set(run.ran)]
    stream = [{"key": t["key"], "worker": t["worker"], "start": ss["start"], "stop": ss["stop"]}
              for t in timed["stream"] for ss in t.get("startstops", ()) if ss.get("action") == "compute"]
    from tracking.childcall import peak_rss_mib

    return {"wall": timed["wall"], "cpu": timed["cpu"], "began": timed["began"], "load": timed["load_samples"],
            "workers": timed["workers"], "start": timed["start"], "tasks": tasks, "stream": stream, "ran": len(run.ran),
            "failed": len(run.failures()), "where": timed["out"].where, "step_cpu": step_cpu(run), "peak_rss_mib": peak_rss_mib()}


def fresh_run(study: Path, workers: int) -> dict:
    """``timed_run`` in a fresh Python, as ``rehabvr study`` runs (its imports, numba's load of its cache, the first
    figures' fonts are all paid in the run, in-process as on the workers); its figures, plus the whole process's wall
    and CPU (user+sys of it and of every process under it, all ended and waited for) and the load during it."""
    with tempfile.TemporaryDirectory(prefix="rehabvr-bench-") as tmp, LoadSampler() as load:
        out = Path(tmp) / "run.json"
        before, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
        subprocess.run([sys.executable, __file__, "--one-run", str(study), "--workers", str(workers), "--json", str(out)], check=True)
        wall, after = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
        raw = json.loads(out.read_text(encoding="utf-8"))
    raw.update(process_wall=wall, process_cpu=(after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime),
               process_load=load.samples)
    return raw


def step_cpu(run) -> dict[str, tuple[int, float, float, float]]:
    """Per step, over the sessions it ran on: (count, CPU s in the step's process, CPU s in its child processes, CPU s
    of the step's own thread, part of the process's)."""
    out: dict[str, list] = {}
    ran = set(run.ran)
    for (session, step), r in run.results.items():
        if r.get("status") == "ok" and (session, step) in ran:
            a = out.setdefault(step, [0, 0.0, 0.0, 0.0])
            a[0] += 1
            a[1] += r.get("cpu_s", 0.0)
            a[2] += r.get("child_cpu_s", 0.0)
            a[3] += r.get("thread_cpu_s", 0.0)
    return {k: tuple(v) for k, v in out.items()}


def steps_total(raw: dict) -> float:
    """CPU s of a run's steps, in their processes and their children."""
    return sum(p + c for _, p, c, _ in raw["step_cpu"].values())


def stream_summary(stream: list[dict]) -> str:
    """From the compute spans of ``raw_figures``: busy share of the workers between the first task's start and the last one's end, and the idle tail."""
    spans: dict[str, list[tuple[float, float]]] = {}
    for t in stream:
        spans.setdefault(t["worker"], []).append((t["start"], t["stop"]))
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


def budget(local: dict, cluster: dict) -> str:
    """The bound on the speed-up from this run's CPU: S <= T_in / (busiest worker's CPU + the serial parts), with T_in
    the in-process command's CPU, a worker's CPU from its start-up to its end (its OpenSim child's included), and the
    serial parts the cluster command's wall before the first task (imports, cluster and worker start) and after the
    last one (table, study report, closing); those two are wall times, inflated by the machine's load."""
    if not cluster["stream"] or not cluster["workers"]:
        return "CPU budget: no task stream"
    busy = {a: cpu + kids - cluster["start"].get(a, (0.0, 0.0))[0] - cluster["start"].get(a, (0.0, 0.0))[1]
            for a, (cpu, kids, _, _) in cluster["workers"].items()}
    workers_total = sum(cpu + kids for cpu, kids, _, _ in cluster["workers"].values())
    before = cluster["process_wall"] - cluster["wall"] + min(t["start"] for t in cluster["stream"]) - cluster["began"]
    after = cluster["began"] + cluster["wall"] - max(t["stop"] for t in cluster["stream"])
    t_in, worst = local["process_cpu"], max(busy.values())
    return (f"CPU budget: in-process command {t_in:.1f} s CPU; LocalCluster: busiest worker {worst:.1f} s CPU "
            f"(workers {', '.join(f'{v:.1f}' for v in sorted(busy.values()))} s after their start-up), before the first task "
            f"{before:.1f} s wall, after the last {after:.1f} s wall, the client process (scheduler, nannies, client) "
            f"{cluster['process_cpu'] - workers_total:.1f} s CPU: S <= {t_in:.1f} / ({worst:.1f} + {before:.1f} + {after:.1f}) "
            f"= {t_in / (worst + before + after):.2f}x")


def _load(samples: list[float]) -> str:
    return f"load {min(samples):.1f}-{max(samples):.1f} (mean {sum(samples) / len(samples):.1f})"


def report(args, folders: tuple[Path, Path], local: dict, cluster: dict, warm: dict) -> None:
    """Print one round's figures (its in-process and LocalCluster runs, written into ``folders``) and the warm re-run's."""
    print(f"{args.sessions} sessions, {local['ran']} steps, {local['failed'] + cluster['failed']} failed")
    print("CPU = user+sys of the run's process and every process under it (workers, OpenSim and C3D children)")
    print("whole command (a fresh Python: imports and numba's cache load included, as `rehabvr study` runs):")
    for name, r in (("in-process", local), ("LocalCluster 2", cluster), ("warm re-run", warm)):
        print(f"  {name:15s} wall {r['process_wall']:7.1f} s   CPU {r['process_cpu']:7.1f} s   {_load(r['process_load'])}")
    print(f"  speed-up {local['process_wall'] / cluster['process_wall']:.2f}x (target >= 1.7x); CPU LocalCluster / in-process "
          f"{cluster['process_cpu'] / local['process_cpu']:.2f}; warm re-run {100 * warm['process_wall'] / local['process_wall']:.1f} % "
          f"of the in-process run, {100 * warm['process_wall'] / cluster['process_wall']:.1f} % of the LocalCluster one (target <= 5 %)")
    print("run_study alone (after the process's own imports):")
    for name, r in (("in-process", local), ("LocalCluster 2", cluster), ("warm re-run", warm)):
        print(f"  {name:15s} wall {r['wall']:7.1f} s   CPU {r['cpu']:7.1f} s   {_load(r['load'])}   {r['ran']} steps, {r['where']}")
    print(f"  speed-up {local['wall'] / cluster['wall']:.2f}x; warm re-run {100 * warm['wall'] / local['wall']:.1f} % of the in-process run")
    print("CPU per step, summed over sessions (in the step's process (of it, the step's own thread) + in its children):")
    a, b = local["step_cpu"], cluster["step_cpu"]
    for step in sorted(set(a) | set(b)):
        (n, p, c, t), (_, q, d, u) = a.get(step, (0, 0.0, 0.0, 0.0)), b.get(step, (0, 0.0, 0.0, 0.0))
        print(f"  {step:10s} x{n:2d}  in-process {p:6.1f} ({t:6.1f}) + {c:6.1f} s   LocalCluster {q:6.1f} ({u:6.1f}) + {d:6.1f} s")
    total_a, total_b = steps_total(local), steps_total(cluster)
    print(f"  steps' total: in-process {total_a:.1f} s, LocalCluster {total_b:.1f} s (x{total_b / total_a:.2f}: the same steps, "
          f"plus ~2.5 s of the second worker's first imports; well away from that, the machine ran one run faster than "
          f"the other); the rest of each run's CPU is the "
          f"imports, plan, table, study report, and (LocalCluster) scheduler, nannies and worker start-up")
    for address in sorted(cluster["workers"]):
        cpu0, _, rss0, _ = cluster["start"].get(address, (0.0, 0.0, 0.0, 0.0))
        cpu, kids, rss, child_rss = cluster["workers"][address]
        print(f"worker {address}: at start-up CPU {cpu0:.1f} s, {rss0:.0f} MiB; at the end CPU {cpu:.1f} s + {kids:.1f} s "
              f"in its children, peak RSS {rss:.0f} MiB + its OpenSim child's {child_rss:.0f} MiB")
    print(f"LocalCluster task stream: {stream_summary(cluster['stream'])}")
    print(budget(local, cluster))
    print(f"the in-process run's peak RSS: {local['peak_rss_mib']:.0f} MiB")
    same = (folders[0] / "results" / "study.csv").read_text() == (folders[1] / "results" / "study.csv").read_text()
    print(f"tables identical (in-process vs LocalCluster): {'yes' if same else 'NO'}")


def rounds_summary(rounds: list) -> None:
    """Every round's speed-up, lowest first, and the speed-up of the summed walls (each run's CPU and load beside it)."""
    rows = []
    for r, (order, got) in enumerate(rounds, start=1):
        a, b = got["inprocess"][1], got["cluster"][1]
        rows.append((a["process_wall"] / b["process_wall"], r, order[0], a, b))
    print(f"\n=== {len(rounds)} rounds, the speed-up of each, lowest first (target >= 1.7x):")
    for speedup, r, first, a, b in sorted(rows, key=lambda t: t[0]):
        print(f"  {speedup:.2f}x  round {r} ({'in-process' if first == 'inprocess' else 'LocalCluster'} first): in-process wall "
              f"{a['process_wall']:.1f} s (CPU {a['process_cpu']:.1f} s, {_load(a['process_load'])}), LocalCluster wall "
              f"{b['process_wall']:.1f} s (CPU {b['process_cpu']:.1f} s, {_load(b['process_load'])}); the same steps' CPU "
              f"LocalCluster / in-process {steps_total(b) / steps_total(a):.2f}")
    total_a = sum(t[3]["process_wall"] for t in rows)
    total_b = sum(t[4]["process_wall"] for t in rows)
    print(f"  summed walls: in-process {total_a:.1f} s, LocalCluster {total_b:.1f} s: {total_a / total_b:.2f}x; the in-process "
          f"runs' CPU {min(t[3]['process_cpu'] for t in rows):.1f}-{max(t[3]['process_cpu'] for t in rows):.1f} s, the "
          f"LocalCluster runs' {min(t[4]['process_cpu'] for t in rows):.1f}-{max(t[4]['process_cpu'] for t in rows):.1f} s")


def one_run(study: Path, workers: int, out: Path) -> int:
    """The child of ``fresh_run``: one timed run, its figures written to ``out`` as JSON."""
    logging.getLogger("distributed").setLevel(logging.WARNING)
    out.write_text(json.dumps(raw_figures(timed_run(study, workers)), default=float), encoding="utf-8")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="6 s sessions instead of 15 s")
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=1, metavar="N",
                        help="N pairs of cold runs, in-process and LocalCluster, the order alternating from one pair to the "
                             "next; each pair's speed-up (lowest first) and that of the summed walls")
    parser.add_argument("--keep", metavar="DIR", help="make the study in DIR and keep it (default: a temporary folder)")
    parser.add_argument("--dask-overhead", action="store_true",
                        help="only measure what Dask's periodic work costs around a busy task (defaults vs the study's settings)")
    parser.add_argument("--one-run", metavar="STUDY", help=argparse.SUPPRESS)  # the child of fresh_run
    parser.add_argument("--workers", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--json", metavar="FILE", help=argparse.SUPPRESS)
    args = parser.parse_args()
    os.environ.setdefault("LSLAPICFG", str(Path(__file__).resolve().parents[1] / "app" / "data" / "lsl_loopback.cfg"))
    if args.rounds < 1:
        parser.error("--rounds must be 1 or more")
    if args.one_run:
        return one_run(Path(args.one_run), args.workers, Path(args.json))
    if args.dask_overhead:
        dask_overhead()
        return 0
    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="rehabvr-study-"))
    template = base / "template"
    duration = 6.0 if args.quick else 15.0
    if not (template / "study.toml").exists():
        t0 = time.perf_counter()
        make_study(template, args.sessions, duration)
        print(f"simulated {args.sessions} sessions of {duration:g} s in {time.perf_counter() - t0:.0f} s ({template})")
    warmup = base / "warmup"
    shutil.rmtree(warmup, ignore_errors=True)
    first = sorted(p for p in template.iterdir() if p.is_dir())[0]
    shutil.copytree(first, warmup / first.name)
    t0 = time.perf_counter()
    # numba compiles the fusion once into its on-disk cache, which every timed run then loads (not timed)
    subprocess.run([sys.executable, "-m", "app.cli", "study", str(warmup), "--workers", "0", "--only", "fuse"], check=True,
                   stdout=subprocess.DEVNULL)
    print(f"warm-up (numba compile of the fusion kernels into its cache, not timed): {time.perf_counter() - t0:.0f} s")
    print(f"machine load before: {uptime()}  ({os.cpu_count()} cores, shared with other users: wall times are distorted)")
    rounds = []
    for r in range(args.rounds):
        # the order alternates, so that a machine getting slower or faster during the benchmark does not favour one kind
        order = ("inprocess", "cluster") if r % 2 == 0 else ("cluster", "inprocess")
        got = {}
        for name in order:
            folder = base / (name if args.rounds == 1 else f"{name}{r + 1}")
            shutil.rmtree(folder, ignore_errors=True)
            shutil.copytree(template, folder)
            got[name] = (folder, fresh_run(folder, 0 if name == "inprocess" else 2))
        rounds.append((order, got))
    warm = fresh_run(rounds[-1][1]["cluster"][0], 2)
    print(f"machine load after:  {uptime()}")
    for r, (order, got) in enumerate(rounds, start=1):
        if args.rounds > 1:
            print(f"\n=== round {r} of {args.rounds} ({', then '.join(order)})")
        report(args, (got["inprocess"][0], got["cluster"][0]), got["inprocess"][1], got["cluster"][1], warm)
    if args.rounds > 1:
        rounds_summary(rounds)
    if args.keep:
        dump = base / "figures.json"
        runs = [{"order": order, **{name: raw for name, (_, raw) in got.items()}} for order, got in rounds]
        dump.write_text(json.dumps({"rounds": runs, "warm": warm}, default=float, indent=1), encoding="utf-8")
        print(f"raw figures (every task's CPU, the task stream, the load samples): {dump}")
    else:
        shutil.rmtree(base, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
