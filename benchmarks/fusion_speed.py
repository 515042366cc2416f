"""Fusion speed: real-time step time and offline throughput, vectorised vs a per-joint Python loop.

Real time: one ``RealtimeFusion.step`` for 25 joints × 4 sensors (each sensor
with a new frame every step) at 256, 1024 and 4096 particles per joint, and
the same filter written as a per-joint loop (``tracking.fusion.loopfilter``).
App tick: what the application loop runs, as ``app.loop`` runs it — the app's default
``[fusion]`` and ``[app]`` settings (rehabvr.toml), the demo's exercise and its four sensor
nodes' frames (``app.demo.node_main``: each sensor with its own capture phase, drops and noise),
each frame arriving after its own transport delay; at every
loop frame (``loop_hz``, 75 Hz) ``update`` of the frames that arrived since the previous one,
and a ``step`` when any arrived, else when ``FUSION_MAX_GAP_S`` (1/30 s) passed since the last.
Offline: ``fuse_recording`` frames per second and × real time at 1024 and 4096
particles: forward only, forward + RTS smoother (the default) and forward-backward
particle passes (``smoother = "particle"``); one thread, then numba's threads with
``offline_threads = 0``; and the loop version of the sequential filter.  numpy/BLAS
pinned to one thread.  Targets (issue 3): real-time step ≤ 2 ms median at 1024
particles; offline ≥ 20× real time at 4096.
End to end (issue 17): ``rehabvr fuse REC.xdf --calibration C --output fused.trc`` run as a whole process on one
core (``taskset -c 0``, ``NUMBA_NUM_THREADS=1``) on a 120 s four-sensor recording (``rehabvr simulate --duration
120``, made once in the temp folder): wall and CPU time (user + sys, process start, imports and the XDF read
included) with numba's cache cold (an empty ``NUMBA_CACHE_DIR``: every kernel compiles) and warm (the same folder
again), the time from the process start to the fusion's start (recording read) and to the first fused grid frame
(the ``-v`` log lines), at 4096 particles (the default ``offline_particles``) and 1024; next to them the in-process
``fuse_recording`` on the same recording (one core too).  Targets: ≥ 20× real time at 4096, ≥ 60× at the default
count, first fused frame ≤ 1 s.

    .venv/bin/python benchmarks/fusion_speed.py [--quick] [--numpy] [--end-to-end [--repeat N] [--recording REC.xdf --calibration C]]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import resource  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

from tracking.fusion import kernels  # noqa: E402
from tracking.fusion.filter import combine_observations  # noqa: E402
from tracking.fusion.loopfilter import LoopParticleFilter  # noqa: E402
from tracking.fusion.motion import MotionModel  # noqa: E402
from tracking.fusion.offline import fuse_recording  # noqa: E402
from tracking.fusion.realtime import RealtimeFusion  # noqa: E402
from tracking.fusion.settings import FusionSettings  # noqa: E402
from tracking.skeleton import N_JOINTS, PARENT, TREE_ORDER  # noqa: E402


def _session(duration: float, seed: int = 0):
    from tracking.sim.session import session_frames, simulate_session

    s = simulate_session("walking", duration=duration, seed=seed)
    return s, [f for _, _, f in session_frames(s)]


def _app_session(exercise: str, duration: float, seed: int = 0):
    from tracking.sim.session import simulate_session

    return simulate_session(exercise, duration=duration, seed=seed)


def _frames_by_tick(frames, rate: float = 30.0):
    """Group the sensor frames into display ticks: [(t, [frames since the previous tick])]."""
    t_end = frames[-1].time
    ticks, i = [], 0
    for t in np.arange(frames[0].time + 1 / rate, t_end, 1 / rate):
        batch = []
        while i < len(frames) and frames[i].time <= t:
            batch.append(frames[i])
            i += 1
        ticks.append((float(t), batch))
    return ticks


def realtime_step_ms(calibration, ticks, particles: int, settings: FusionSettings, warmup: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Per-step (wall, CPU) time of RealtimeFusion.step (update() excluded), ms."""
    fusion = RealtimeFusion(calibration, settings, np.random.default_rng(0), particles=particles)
    wall, cpu = [], []
    for n, (t, batch) in enumerate(ticks):
        for f in batch:
            fusion.update(f)
        t0, c0 = time.perf_counter(), time.process_time()
        fusion.step(t)
        if n >= warmup:
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    return 1e3 * np.array(wall), 1e3 * np.array(cpu)


#: Transport delay of a sensor frame from capture to the main PC's inlet (LSL over the lab's network), s: uniform in this range.
ARRIVAL_DELAY_S = (0.002, 0.012)


def demo_frames(exercise: str, duration: float, seed: int = 0):
    """(calibration, [(capture time s, SkeletonFrame)]) as the demo's four sensor nodes stream them (``app.demo.node_main``:
    ``iter_frames`` of the thesis layout, each sensor with its own capture phase, drops and noise), the first
    ``duration`` seconds; the calibration the demo's fusion uses."""
    from calibration.files import Calibration
    from tracking.sim.layout import default_layout
    from tracking.sim.motion import make_motion
    from tracking.sim.session import iter_frames

    layout = default_layout()
    frames = []
    for capture, _sensor, frame in iter_frames(exercise, seed=seed, layout=Calibration(layout.cameras), loop=True,
                                               motion=make_motion(exercise, seed=seed)):
        if capture > duration:
            break
        frames.append((capture, frame))
    return layout, frames


def app_arrivals(frames, loop_hz: float, rng: np.random.Generator) -> list[tuple[float, list]]:
    """Sensor frames [(capture time s, SkeletonFrame)] as the loop sees them: [(loop frame time s, [frames arrived since the
    previous loop frame])], frames arriving at capture time + a random transport delay (ARRIVAL_DELAY_S)."""
    items = sorted(((capture + rng.uniform(*ARRIVAL_DELAY_S), n, frame) for n, (capture, frame) in enumerate(frames)),
                   key=lambda x: (x[0], x[1]))
    period, ticks, i = 1.0 / loop_hz, [], 0
    t = items[0][0]
    while i < len(items):
        t += period
        batch = []
        while i < len(items) and items[i][0] <= t:
            batch.append(items[i][2])
            i += 1
        ticks.append((t, batch))
    return ticks


#: Bytes written between loop frames in the "cold" app-tick run: the rest of an app frame (rendering, the views'
#: readback, the UI) passes more memory than the caches hold, so each fusion step starts with its particles evicted.
COLD_BYTES = 16_000_000


def app_tick_ms(calibration, ticks, settings: FusionSettings, warmup_s: float = 4.0, cold: bool = False) -> dict[str, np.ndarray | int]:
    """The fusion stage of the application loop, frame by frame, with its step policy (``app.loop``): ``update`` for
    every frame that arrived, then ``step`` when any arrived or ``FUSION_MAX_GAP_S`` passed since the last step.

    returns : {"wall", "cpu": (S,) ms per loop frame that stepped (update + step, on this thread);
    "frame_cpu": (F,) ms per loop frame (0 where nothing ran); "steps", "frames"} after ``warmup_s`` (start-up and the
    first trunk-model fit, ~3 s, are left out).  ``cold``: COLD_BYTES written between loop frames (untimed), as the rest
    of an app frame does, so the step runs on evicted caches as in the app
    """
    from app.loop import FUSION_MAX_GAP_S

    fusion = RealtimeFusion(calibration, settings, np.random.default_rng(settings.seed))
    wall, cpu, frame_cpu = [], [], []
    last_step, start = -np.inf, ticks[0][0] + warmup_s
    scratch = np.zeros(COLD_BYTES // 8) if cold else None
    for t, batch in ticks:
        if scratch is not None:
            scratch += 1.0   # (not timed) the rest of the frame evicting the caches
        t0, c0 = time.perf_counter(), time.thread_time()
        for f in batch:
            fusion.update(f)
        stepped = bool(batch) or t - last_step >= FUSION_MAX_GAP_S
        if stepped:
            fusion.step(t)
            last_step = t
        w, c = time.perf_counter() - t0, time.thread_time() - c0
        if t >= start:
            frame_cpu.append(c)
            if stepped:
                wall.append(w)
                cpu.append(c)
    return {"wall": 1e3 * np.array(wall), "cpu": 1e3 * np.array(cpu), "frame_cpu": 1e3 * np.array(frame_cpu),
            "steps": len(cpu), "frames": len(frame_cpu)}


def loop_step_ms(particles: int, steps: int, settings: FusionSettings, rng: np.random.Generator) -> np.ndarray:
    """Per-step wall time of the per-joint loop filter on 25 joints × 4 noisy sensors, ms."""
    truth = rng.normal(0, 0.3, (N_JOINTS, 3)) + [1.5, 1.5, 1.0]
    filt = LoopParticleFilter(N_JOINTS, particles, rng, settings)
    for j in range(N_JOINTS):
        filt.initialise(j, truth[j], 0.05)
    sigma = MotionModel.realtime(settings).sigma(1 / 30)
    lengths = np.full(N_JOINTS, 0.3)
    out = []
    for _ in range(steps):
        obs = truth[None] + rng.normal(0, 0.02, (4, N_JOINTS, 3))
        parent = np.where((PARENT >= 0)[:, None], truth[np.maximum(PARENT, 0)], np.nan)
        t0 = time.perf_counter()
        filt.step(obs, np.ones((4, N_JOINTS)), sigma, parent, lengths)
        out.append(time.perf_counter() - t0)
    return 1e3 * np.array(out)


def loop_offline_fps(particles: int, frames: int, settings: FusionSettings, rng: np.random.Generator) -> float:
    """Grid frames per second of the sequential filter written as loops (joint by joint down TREE_ORDER), with the
    offline filter's settings (speed scales, ESS threshold, estimate)."""
    truth = rng.normal(0, 0.3, (N_JOINTS, 3)) + [1.5, 1.5, 1.0]
    settings = replace(settings, ess_threshold=settings.offline_ess_threshold, estimate=settings.offline_estimate)
    filt = LoopParticleFilter(N_JOINTS, particles, rng, settings)
    for j in range(N_JOINTS):
        filt.initialise(j, truth[j], 0.05)
    sigma = MotionModel.offline(settings).sigma(1 / 30)
    lengths = np.full(N_JOINTS, 0.3)
    t0 = time.perf_counter()
    for _ in range(frames):
        obs = truth[None] + rng.normal(0, 0.02, (4, N_JOINTS, 3))
        mean, total = combine_observations(obs, np.ones((4, N_JOINTS)))
        est = np.full((N_JOINTS, 3), np.nan)
        for j in TREE_ORDER:  # one joint at a time, each after its parent
            sub = LoopParticleFilter.__new__(LoopParticleFilter)
            sub.rng, sub.settings, sub.n_particles = filt.rng, settings, filt.n_particles
            sub.particles, sub.logw, sub.initialised = [filt.particles[j]], [filt.logw[j]], [True]
            parent = est[PARENT[j]][None] if PARENT[j] >= 0 else None
            e, _ = sub.step(mean[None, j:j + 1], total[None, j:j + 1], sigma[j:j + 1], parent, lengths[j:j + 1])
            filt.particles[j], filt.logw[j] = sub.particles[0], sub.logw[0]
            est[j] = e[0]
    return frames / (time.perf_counter() - t0)


def offline_rate(session, particles: int, settings: FusionSettings) -> tuple[float, float, float]:
    """(frames per second, × real time on the wall clock, × real time in CPU time) of fuse_recording on the session."""
    class _Rec:
        tracks = session.tracks
        path = "<simulated>"

    t0, c0 = time.perf_counter(), time.process_time()
    traj = fuse_recording(_Rec, session.calibration_used, settings, rate=30.0, particles=particles, rng=np.random.default_rng(0))
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    duration = traj.times[-1] - traj.times[0]
    return len(traj) / elapsed, duration / elapsed, duration / cpu


def print_app_tick(duration: float, repeat: int = 1) -> None:
    """Time the app tick (``app_tick_ms``) over the demo's exercise and print the figures."""
    from app.config import load_config

    config = load_config(None)
    calibration, frames = demo_frames(config.app.demo_exercise, max(duration, 12.0))   # the trunk model is fitted after ~3 s
    app_ticks = app_arrivals(frames, config.app.loop_hz, np.random.default_rng(1))
    for _ in range(repeat):
        for cold in (False, True):
            app = app_tick_ms(calibration, app_ticks, config.fusion, cold=cold)
            print_app_figures(config, app, cold)


def print_app_figures(config, app, cold: bool = False) -> None:
    """One app-tick run's figures."""
    cpu = app["cpu"]
    print(f"app tick ({config.app.demo_exercise}, app's [fusion] settings: {config.fusion.particles} particles,"
          f" trunk model {'on' if config.fusion.trunk_model_realtime else 'off'}, joint model {config.fusion.joint_model or 'none'};"
          f" 4 unsynchronised sensors at 30 Hz, {config.app.loop_hz:.0f} Hz loop, the loop's step policy;"
          f" {f'cold caches: {COLD_BYTES // 1_000_000} MB written between frames' if cold else 'warm caches'}):")
    print(f"  per step (update + step, loop thread): median CPU {np.median(cpu):.2f} ms, 90th percentile {np.percentile(cpu, 90):.2f},"
          f" 99th {np.percentile(cpu, 99):.2f}, max {cpu.max():.2f}; median wall {np.median(app['wall']):.2f} ms")
    print(f"  per loop frame: mean CPU {app['frame_cpu'].mean():.2f} ms, median {np.median(app['frame_cpu']):.2f};"
          f" {app['steps'] / app['frames']:.2f} steps per frame; target: <= 0.6 ms median per step")


#: Offline variants timed: (label, settings changes).  The default is the forward pass with the RTS smoother.
_DEFAULT = {"smoothing": True, "smoother": "rts"}
_VARIANTS = (("forward only                 ", {"smoothing": False}),
             ("forward + RTS smoother       ", _DEFAULT),
             ("forward-backward particle    ", {"smoothing": True, "smoother": "particle"}))


#: The end-to-end recording: exercise, length (s) and seed of ``rehabvr simulate``.
E2E_TAKE = ("walking", 120.0, 1)


def e2e_recording(duration: float = E2E_TAKE[1]) -> tuple[Path, Path]:
    """(session.xdf, calibration.toml) of a ``rehabvr simulate`` take of ``duration`` s, four sensors, made once in the
    temp folder."""
    exercise, _, seed = E2E_TAKE
    folder = Path(tempfile.gettempdir()) / f"rehabvr-fusion-speed-{exercise}-{duration:g}s-seed{seed}"
    xdf, calibration = folder / "session.xdf", folder / "calibration.toml"
    if not (xdf.exists() and calibration.exists()):
        subprocess.run([sys.executable, "-m", "app.cli", "simulate", "--exercise", exercise, "--duration", f"{duration:g}",
                        "--seed", str(seed), "--output", str(folder)], check=True, stdout=subprocess.DEVNULL)
    return xdf, calibration


def one_core_env(cache_dir: Path | None = None) -> dict:
    """The environment of a one-core child: numba's and the BLAS's threads at 1 (and numba's cache in ``cache_dir``)."""
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = str(cache_dir)
    return env


#: The ``-v`` log lines of ``rehabvr fuse`` that mark its stages: (key, text in the line, what has been done by then).
STAGES = (("start", "tracks to fuse", "start-up, imports, XDF read"),
          ("reference", "reference pass done", "real-time reference pass"),
          ("grid", "grid observations done", "correspondence, splines, consensus"),
          ("view", "view bias done", "view-bias fit"),
          ("filter", "fusion: filtering", "bones, consistency weights"),
          ("first", "first grid frame fused", "first forward-filtered frame"),
          ("filtered", "particle filter done", "the whole filter"))


def _child_cpu(pid: int) -> float:
    """User + system CPU time of a running process so far, s (from /proc; NaN where there is none)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def fuse_process(xdf: Path, calibration: Path, particles: int, env: dict, output: Path) -> dict[str, float]:
    """Run ``rehabvr -v fuse`` as a child pinned to core 0; returns {"wall", "cpu" (user + sys)} in seconds and, for each
    of STAGES, the wall time from the process start to its log line (key) and the child's CPU time by then
    ("cpu_" + key): "start" = fusion start (imports, settings and the XDF read done), "first" = first forward-filtered
    grid frame (every joint of the first grid time through the filter; all whole-take passes come before it)."""
    pin = ["taskset", "-c", "0"] if shutil.which("taskset") else []
    cmd = pin + [sys.executable, "-m", "app.cli", "-v", "fuse", str(xdf), "--calibration", str(calibration), "--output", str(output),
                 "--particles", str(particles)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    marks: dict[str, float] = {}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    for line in proc.stderr:   # (a child's stderr is line-buffered: each line arrives when it is logged)
        now = time.perf_counter() - start
        for key, text, _ in STAGES:
            if text in line and key not in marks:
                marks[key], marks["cpu_" + key] = now, _child_cpu(proc.pid)
    if proc.wait() != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed")
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    nan = float("nan")
    return {"wall": wall, "cpu": cpu} | {k: marks.get(k, nan) for key, _, _ in STAGES for k in (key, "cpu_" + key)}


def print_stages(runs: list[dict[str, float]]) -> None:
    """Where a whole-process run's time goes: for each stage the child's CPU (and wall) time spent since the previous
    mark, median over the runs, then the rest (smoother, trunk model, joint model, writing the output, exit)."""
    parts, prev_cpu, prev_wall = [], 0.0, 0.0
    for key, _, what in STAGES:
        cpu, wall = float(np.median([r["cpu_" + key] for r in runs])), float(np.median([r[key] for r in runs]))
        parts.append(f"{what} {cpu - prev_cpu:.2f} s ({wall - prev_wall:.2f})")
        prev_cpu, prev_wall = cpu, wall
    cpu, wall = float(np.median([r["cpu"] for r in runs])), float(np.median([r["wall"] for r in runs]))
    parts.append(f"smoother, output and exit {cpu - prev_cpu:.2f} s ({wall - prev_wall:.2f})")
    print("      stages, CPU s (wall s), median: " + "; ".join(parts))


def in_process_rate(xdf: Path, calibration: Path, particles: int, repeat: int) -> list[tuple[float, float]]:
    """[(× real time on the wall clock, in CPU time)] of ``fuse_recording`` in this process (kernels loaded, recording read
    beforehand: neither counted), on core 0."""
    from calibration.files import load_calibration
    from tracking.fusion.files import load_recording

    cal = load_calibration(calibration)
    recording, _ = load_recording(xdf, cal)
    settings = FusionSettings()
    fuse_recording(recording, cal, settings, particles=64)   # kernels loaded (or compiled) before timing
    pinned = hasattr(os, "sched_setaffinity")
    cores = os.sched_getaffinity(0) if pinned else None
    if pinned:
        os.sched_setaffinity(0, {0})
    out = []
    try:
        for _ in range(repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            traj = fuse_recording(recording, cal, settings, particles=particles, rng=np.random.default_rng(settings.seed))
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            duration = traj.times[-1] - traj.times[0]
            out.append((duration / wall, duration / cpu))
    finally:
        if pinned:
            os.sched_setaffinity(0, cores)
    return out


def _span(values: list[float], fmt: str = ".2f") -> str:
    """'a' or 'a–b (median m)' of a list of figures."""
    if len(values) == 1:
        return format(values[0], fmt)
    return f"{format(min(values), fmt)}–{format(max(values), fmt)} (median {format(float(np.median(values)), fmt)})"


def print_end_to_end(xdf: Path | None, calibration: Path | None, repeat: int, cold: bool = True) -> None:
    """Time ``rehabvr fuse`` as a whole process (cold and warm numba cache) and ``fuse_recording`` in-process; print both."""
    if xdf is None:
        xdf, calibration = e2e_recording()
    from tracking.io.xdf import read_mocap_xdf

    rec = read_mocap_xdf(xdf)
    duration = max(t.times[-1] for t in rec.tracks if len(t.times)) - min(t.times[0] for t in rec.tracks if len(t.times))
    print(f"end to end: rehabvr fuse {xdf.name} ({duration:.0f} s, {len(rec.tracks)} sensor tracks) --output fused.trc as a whole process,"
          f" one core (taskset -c 0, NUMBA_NUM_THREADS=1); load average now {', '.join(f'{v:.2f}' for v in os.getloadavg())}"
          f" (the machine is shared: wall times are inflated, CPU time less so)")
    with tempfile.TemporaryDirectory(prefix="rehabvr-numba-cache-") as cache, tempfile.TemporaryDirectory() as out:
        output = Path(out) / "fused.trc"
        for particles in (4096, 1024):
            label = "default offline_particles" if particles == FusionSettings().offline_particles else "real-time default"
            runs = {"cold": [], "warm": []}
            if cold:
                fresh = Path(cache) / f"cold-{particles}"
                runs["cold"].append(fuse_process(xdf, calibration, particles, one_core_env(fresh), output))
            warm_dir = Path(cache) / "warm"
            fuse_process(xdf, calibration, particles, one_core_env(warm_dir), output)   # fills the warm cache (not counted)
            for _ in range(repeat):
                runs["warm"].append(fuse_process(xdf, calibration, particles, one_core_env(warm_dir), output))
            for kind, rs in runs.items():
                if not rs:
                    continue
                print(f"  {particles:>5} particles ({label}), numba cache {kind} ({len(rs)} run{'s' if len(rs) > 1 else ''}):"
                      f" wall {_span([r['wall'] for r in rs])} s = {_span([duration / r['wall'] for r in rs], '.1f')}x real time;"
                      f" CPU (user+sys) {_span([r['cpu'] for r in rs])} s = {_span([duration / r['cpu'] for r in rs], '.1f')}x;"
                      f" fusion starts at {_span([r['start'] for r in rs])} s, first fused frame at {_span([r['first'] for r in rs])} s wall"
                      f" = {_span([r['cpu_first'] for r in rs])} s CPU after the process start")
                print_stages(rs)
            inproc = in_process_rate(xdf, calibration, particles, max(repeat, 1))
            print(f"  {particles:>5} particles, in-process fuse_recording (recording already read, kernels loaded):"
                  f" {_span([w for w, _ in inproc], '.1f')}x real time wall, {_span([c for _, c in inproc], '.1f')}x CPU")
    print("  targets: >= 20x real time at 4096 particles, >= 60x at the default particle count, first fused frame <= 1 s")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short runs (a few seconds each)")
    parser.add_argument("--numpy", action="store_true", help="also time the offline numpy path (the fallback without numba)")
    parser.add_argument("--app", action="store_true", help="only the app tick (for alternating before/after runs)")
    parser.add_argument("--repeat", type=int, default=1, help="app tick runs (each a fresh fusion over the same arrivals); "
                        "with --end-to-end, warm runs per particle count")
    parser.add_argument("--end-to-end", action="store_true", help="only rehabvr fuse as a whole process (and in-process beside it)")
    parser.add_argument("--no-cold", action="store_true", help="with --end-to-end: skip the cold-cache runs (every kernel compiles)")
    parser.add_argument("--recording", type=Path, help="with --end-to-end: this XDF instead of the simulated 120 s take")
    parser.add_argument("--calibration", type=Path, help="with --recording: its calibration.toml")
    args = parser.parse_args(argv)
    if (args.recording is None) != (args.calibration is None):
        parser.error("--recording and --calibration go together")
    if args.end_to_end:
        print_end_to_end(args.recording, args.calibration, args.repeat, cold=not args.no_cold)
        return 0
    settings = FusionSettings()
    rng = np.random.default_rng(0)
    duration = 6.0 if args.quick else 20.0
    if args.app:
        print(f"load average now: {', '.join(f'{v:.2f}' for v in os.getloadavg())} (timings are inflated by other processes)")
        offline_rate(_app_session("walking", 2.0), 64, settings)   # numba kernels compiled (or loaded) before timing
        print_app_tick(duration, args.repeat)
        return 0
    session, frames = _session(duration)
    ticks = _frames_by_tick(frames)
    loop_steps = 10 if args.quick else 40
    print(f"load average now: {', '.join(f'{v:.2f}' for v in os.getloadavg())} (timings are inflated by other processes)")
    print(f"fused step: {'numba kernel' if kernels.HAVE_NUMBA else 'numpy (numba not installed)'}; numba compiled before timing")
    offline_rate(session, 64, settings)   # compiles (or loads) the numba kernels once, as any long-running process would
    print("real-time step, 25 joints x 4 sensors (median / 90th percentile wall ms; median CPU ms):")
    print(f"  {'particles':>9}  {'vectorised':>18}  {'cpu':>6}  {'per-joint loop':>18}  {'speed-up':>8}")
    for particles in (256, 1024, 4096):
        vec, vec_cpu = realtime_step_ms(session.calibration_used, ticks, particles, settings)
        loop = loop_step_ms(particles, loop_steps, settings, rng)
        print(f"  {particles:>9}  {np.median(vec):8.2f} / {np.percentile(vec, 90):7.2f}  {np.median(vec_cpu):6.2f}"
              f"  {np.median(loop):8.2f} / {np.percentile(loop, 90):7.2f}  {np.median(loop) / np.median(vec):7.1f}x")
    print("  target: <= 2 ms median at 1024 particles")
    print_app_tick(duration, args.repeat)
    print(f"offline fusion of a {duration:.0f} s simulated walk at 30 Hz, whole fuse_recording pipeline"
          " (x real time on the wall clock; in CPU time):")
    for particles in (1024, 4096):
        for label, variant in _VARIANTS:
            fps, xrt, xcpu = offline_rate(session, particles, replace(settings, **variant))
            if particles == 4096 and not variant["smoothing"]:
                fps_forward = fps
            default = "  <- default" if variant == _DEFAULT else ""
            print(f"  {particles:>5} particles, {label}: {fps:7.1f} frames/s = {xrt:5.1f}x real time (CPU {xcpu:5.1f}x){default}")
    if kernels.HAVE_NUMBA:
        threaded = replace(settings, offline_threads=0)
        offline_rate(session, 64, threaded)   # compiles the parallel kernel (not cached)
        for label, variant in _VARIANTS[1:]:
            fps, xrt, xcpu = offline_rate(session, 4096, replace(threaded, **variant))
            print(f"   4096 particles, offline_threads=0 ({os.cpu_count()} cores), {label}:"
                  f" {fps:7.1f} frames/s = {xrt:5.1f}x real time (CPU {xcpu:5.1f}x)")
    if kernels.HAVE_NUMBA and args.numpy:
        kernels.HAVE_NUMBA = False
        for label, variant in _VARIANTS[1:]:
            fps, xrt, xcpu = offline_rate(session, 4096, replace(settings, **variant))
            print(f"   4096 particles, numpy path, {label}: {fps:7.1f} frames/s = {xrt:5.1f}x real time (CPU {xcpu:5.1f}x)")
        kernels.HAVE_NUMBA = True
    fps_loop = loop_offline_fps(4096, 5 if args.quick else 15, settings, rng)
    print(f"  4096 particles, per-joint loop, forward only: {fps_loop:7.1f} frames/s = {fps_loop / 30:5.2f}x real time (filter only);"
          f" the whole vectorised pipeline, forward only, is {fps_forward / fps_loop:.0f}x faster")
    print("  target: >= 20x real time at 4096 particles")
    print_end_to_end(None, None, args.repeat, cold=not args.quick)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
