"""Main-loop frame cost of the demo, offscreen: CPU time per stage, the 13.3 ms budget, capture-to-display latency.

The embedded demo's lab (four simulated sensor nodes on LSL loopback, the
simulated DK2 through the real HID decoder, the robot simulator over UDP) feeds
the application's main loop, rendered offscreen through EGL with the operator UI.
Three phases, each a third of ``--duration``:

1. **as deployed** (llvmpipe, the headless sizes [app] headless_*_size): the
   frame wall time, the share of frames within the DK2's 13.3 ms, and the
   end-to-end latency from a sensor's capture (the node's LSL timestamp) to the
   end of the frame that first shows it (after glFinish);
2. **CPU only** (llvmpipe, 16 × 16 render targets: almost no rasterisation);
3. **no-op GPU** (a child process with ``GALLIUM_NOOP=1 GALLIUM_THREAD=0``: Mesa validates and
   submits every GL call but renders nothing — glReadPixels returns what was in
   memory, checked at start), at the deployed sizes.  On a machine without a
   GPU this is the honest "everything except the GPU's own work" figure.

Per-stage figures are CPU time of the loop thread (``time.thread_time``):
work other threads do — the LSL receivers, the recorder's writer, the headset
reader thread, which also runs the simulated DK2's report synthesis (the
headset firmware's work in a real session) — is not in them.  Target:
everything except the GPU's own work ≤ 4 ms median per frame.  So that work moved
off the loop thread stays in sight, each phase also prints every thread's CPU
per frame (mean, from the kernel's per-thread accounting): the loop thread, the
headset reader, the LSL receivers, the recorder, and native threads (liblsl's;
on llvmpipe, Mesa's rasteriser threads).  Other processes
compete for this machine's two cores, which inflates every figure.

    .venv/bin/python benchmarks/app_frame.py [--duration 60] [--quick] [--no-noop] [--seed N]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

BUDGET_MS = 1e3 / 75.0
#: Kernel clock ticks per second (/proc/<pid>/task/<tid>/stat counts CPU time in these).
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
#: Python thread name prefixes → the group the per-thread table shows them in.
THREAD_GROUPS = (("MainThread", "loop (main thread)"), ("headset-reader", "headset reader"), ("lsl-", "LSL receivers"),
                 ("recorder-", "recorder writer"), ("xdf-flush-", "recorder writer"), ("frame-stall-watch", "stall watch"))
CPU_TARGET_MS = 4.0
TINY = (16, 16)
#: Seed of the simulated lab.  Its first take's four capture phases are spread over the 33 ms sensor period
#: (4.5, 10.0, 14.3, 19.9 ms), so new sensor data reaches most loop frames and the fusion steps on them — the
#: harder case; the demo's seed 0 has them within 5 ms of each other (the fusion then steps on about half the frames).
DEFAULT_SEED = 3


def thread_cpu() -> dict[int, float]:
    """CPU seconds (user + system) of every thread of this process so far, by native thread id (Linux /proc)."""
    out = {}
    for task in Path("/proc/self/task").iterdir():
        try:
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:   # the thread ended meanwhile
            continue
        out[int(task.name)] = (int(fields[11]) + int(fields[12])) / CLOCK_TICKS   # utime, stime (fields 14, 15 of stat)
    return out


def thread_groups(before: dict[int, float], after: dict[int, float], frames: int) -> dict[str, float]:
    """ms of CPU per frame of each thread group between two ``thread_cpu`` snapshots; threads Python did not start
    (liblsl's, Mesa's) are "native (liblsl, Mesa)"."""
    names = {t.native_id: t.name for t in threading.enumerate()}
    groups: dict[str, float] = {}
    for tid, cpu in after.items():
        name = names.get(tid)
        group = "native (liblsl, Mesa)" if name is None else next((g for prefix, g in THREAD_GROUPS if name.startswith(prefix)), "other Python")
        groups[group] = groups.get(group, 0.0) + (cpu - before.get(tid, 0.0)) * 1e3 / max(frames, 1)
    return groups


#: CPU seconds the simulated DK2 spent synthesising its reports (its firmware's work in a real session), all threads.
SIMULATOR_CPU = [0.0]


def count_simulator_cpu() -> None:
    """Time every simulated DK2 report's synthesis (``SimulatedHeadset._next_report``) with the calling thread's clock."""
    from tracking.headset.sim import SimulatedHeadset

    plain = SimulatedHeadset._next_report
    if getattr(plain, "counted", False):
        return

    def timed(self):
        t0 = time.thread_time()
        try:
            return plain(self)
        finally:
            SIMULATOR_CPU[0] += time.thread_time() - t0

    timed.counted = True
    SimulatedHeadset._next_report = timed


def run_phase(config, lab, rig, seconds: float, headset_size, operator_size, eye_size) -> dict:
    """Run the loop offscreen for ``seconds``; returns its FrameStats summary plus per-frame device counts."""
    from app.loop import MainLoop
    from app.session import SessionFolder
    from app.ui.model import OperatorModel
    from app.ui.overlay import UiOverlay
    from app.views import OffscreenViews, make_scene_views
    from headless_render.context import OffscreenContext
    from tracking.sim.motion import EXERCISES
    from tracking.sources.recorder import SessionRecorder

    offscreen = OffscreenContext("egl")
    gl = offscreen.ctx
    folder = SessionFolder.create(tempfile.mkdtemp(prefix="rehabvr-bench-"), "bench")
    model = OperatorModel(folder, rig, lambda p: SessionRecorder(p, config.recording), EXERCISES)
    views = OffscreenViews(gl, make_scene_views(gl, config, rig.clock, headset=True, eye_size=eye_size), headset_size, operator_size,
                           fps=None, ui=UiOverlay(gl), operator_every=config.app.operator_every)
    loop = MainLoop(rig, views, model, hz=config.headset.refresh_hz)
    loop.prime()            # the first frame compiles the shaders (as a session does before it starts)
    model.start_recording("bench")
    rig.robot.rearm()
    loop.run(duration=1.0)  # warm-up: first uploads, font atlas
    loop.stats = type(loop.stats)(loop.period)
    reports0 = rig.headset.device.reports
    frames0 = {k: v.frames for k, v in rig.ingest.stats().items()}
    steps = 0

    def count(state) -> None:
        nonlocal steps
        steps += bool(state.fused_new)

    count_simulator_cpu()
    cpu0, sim0 = thread_cpu(), SIMULATOR_CPU[0]
    loop.run(duration=seconds, on_frame=count)
    n = max(loop.stats.frames, 1)
    summary = loop.stats.summary()
    summary["threads"] = thread_groups(cpu0, thread_cpu(), n)
    summary["simulated_dk2_ms"] = (SIMULATOR_CPU[0] - sim0) * 1e3 / n
    summary["renderer"] = gl.info.get("GL_RENDERER", "?")
    summary["reports_per_frame"] = (rig.headset.device.reports - reports0) / n
    summary["sensor_frames_per_frame"] = sum(v.frames - frames0.get(k, 0) for k, v in rig.ingest.stats().items() if v.sensor is not None) / n
    summary["fusion_steps_per_frame"] = steps / n
    summary["latency_frames"] = len(loop.stats.latency_ms)
    model.close()
    views.ui.release()
    views.release()
    offscreen.release()
    return summary


def noop_works() -> tuple[bool, str]:
    """Does GALLIUM_NOOP=1 give a no-op driver here?  (renderer name; a cleared framebuffer does not read back the clear colour)"""
    import numpy as np

    from headless_render.context import OffscreenContext

    ctx = OffscreenContext("egl")
    try:
        fbo = ctx.ctx.simple_framebuffer((8, 8))
        fbo.use()
        ctx.ctx.clear(1.0, 0.0, 0.0, 1.0)
        pixels = np.frombuffer(fbo.read(components=4), np.uint8).reshape(-1, 4)
        renderer = ctx.ctx.info.get("GL_RENDERER", "?")
        rendered = bool((pixels == (255, 0, 0, 255)).all())
        fbo.release()
    finally:
        ctx.release()
    return (not rendered and "noop" in renderer.lower()), renderer


def with_lab(body, seed: int = DEFAULT_SEED):
    """Start the simulated lab (seeded with ``seed``) and its rig, run ``body(config, lab, rig)``, stop everything."""
    from app import lslconfig

    lslconfig.use_loopback()
    from app.config import parse_config
    from app.demo import SimulatedLab, build_rig, wait_for_sensors
    from tracking.sim.layout import default_layout

    config = parse_config({})
    lab = SimulatedLab(config.app.demo_exercise, default_layout(), config.robot, config.headset, seed=seed, slow_frames=True)
    lab.start()
    rig = build_rig(lab, config)
    try:
        n = wait_for_sensors(rig, len(lab.calibration.cameras), timeout=30.0)
        return body(config, lab, rig, n)
    finally:
        rig.close()
        lab.close()


def orphan_before_write() -> None:
    """Make ``moderngl.Buffer.write`` orphan the buffer first (fresh storage), for the no-op driver only.

    Mesa's no-op driver crashes (SIGSEGV) when a buffer that an earlier draw read is written again (the
    avatar's skinning buffer every frame).  Orphaning first gives the write fresh storage; nothing is rendered
    under GALLIUM_NOOP, so the contents do not matter, and the extra call makes the submission figure a little
    larger, not smaller.
    """
    import moderngl

    plain = moderngl.Buffer.write

    def write(self, data, offset: int = 0):
        self.orphan()
        return plain(self, data, offset=offset)

    moderngl.Buffer.write = write


def child_noop(seconds: float, seed: int) -> int:
    """Phase 3 inside the GALLIUM_NOOP child: print its summary as JSON on the last line."""
    ok, renderer = noop_works()
    orphan_before_write()

    def body(config, lab, rig, n):
        a = config.app
        hw, hh = a.headless_headset_size
        return run_phase(config, lab, rig, seconds, a.headless_headset_size, a.headless_operator_size, (hw // 2, hh))

    summary = with_lab(body, seed)
    summary["noop_ok"], summary["noop_renderer"] = ok, renderer
    print(json.dumps(summary))
    return 0


def stage_table(summary: dict, indent: str = "  ") -> None:
    print(f"{indent}{'stage':<10} {'median':>8} {'mean':>8} {'p95':>8}   (ms of loop-thread CPU per frame)")
    for stage, v in summary["stages"].items():
        print(f"{indent}{stage:<10} {v['median']:>8.3f} {v['mean']:>8.3f} {v['p95']:>8.3f}")
    cpu = summary["cpu"]
    print(f"{indent}{'total':<10} {cpu['median']:>8.3f} {cpu['mean']:>8.3f} {cpu['p95']:>8.3f}   (target <= {CPU_TARGET_MS:.1f} ms median: "
          f"{'met' if cpu['median'] <= CPU_TARGET_MS else 'NOT met'})")
    threads = summary.get("threads") or {}
    if threads:
        parts = ", ".join(f"{g} {v:.2f}" for g, v in sorted(threads.items(), key=lambda kv: -kv[1]))
        print(f"{indent}every thread of the process, mean ms of CPU per frame (kernel accounting): {parts}; "
              f"all threads {sum(threads.values()):.2f}")
        print(f"{indent}  of which the simulated DK2's report synthesis (its firmware's work in a real session, mostly on the headset "
              f"reader): {summary.get('simulated_dk2_ms', float('nan')):.2f}")


def frame_lines(summary: dict, indent: str = "  ") -> None:
    w, lat = summary["wall"], summary["latency"]
    print(f"{indent}frames {summary['frames']}, missed {summary['missed']}, stalls over 1 s {summary['stalls']}, within the {BUDGET_MS:.1f} ms budget: "
          f"{100 * summary['within_budget']:.1f} %; frame wall time median {w['median']:.1f} ms, mean {w['mean']:.1f}, p95 {w['p95']:.1f}")
    print(f"{indent}capture-to-display latency median {lat['median']:.1f} ms, mean {lat['mean']:.1f}, p95 {lat['p95']:.1f} "
          f"over {summary['latency_frames']} frames")
    print(f"{indent}per frame: {summary['reports_per_frame']:.1f} IMU reports, {summary['sensor_frames_per_frame']:.2f} sensor frames, "
          f"{summary['fusion_steps_per_frame']:.2f} fusion steps (renderer {summary['renderer']})")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of loop in total (three phases), default 60")
    parser.add_argument("--quick", action="store_true", help="15 s in total")
    parser.add_argument("--no-noop", action="store_true", help="skip the GALLIUM_NOOP phase")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED,
                        help=f"seed of the simulated lab (its sensors' capture phases, noise), default {DEFAULT_SEED}")
    parser.add_argument("--child-noop", type=float, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child_noop is not None:
        return child_noop(args.child_noop, args.seed)
    total = 15.0 if args.quick else args.duration
    third = total / 3.0

    def body(config, lab, rig, n):
        a = config.app
        print(f"{n} simulated sensors streaming (lab seed {args.seed}); exercise {a.demo_exercise}; {total:.0f} s of loop in three phases")
        hw, hh = a.headless_headset_size
        deployed = run_phase(config, lab, rig, third, a.headless_headset_size, a.headless_operator_size, (hw // 2, hh))
        cpu_only = run_phase(config, lab, rig, third, TINY, TINY, (8, 16))
        return config, deployed, cpu_only

    config, deployed, cpu_only = with_lab(body, args.seed)
    noop = None
    if not args.no_noop:
        # GALLIUM_THREAD=0: Mesa's threaded GL front end would otherwise do part of every call on a helper thread that
        # the loop thread's CPU clock does not see, and the submission figure would be too low
        env = dict(os.environ, GALLIUM_NOOP="1", GALLIUM_THREAD="0")
        proc = subprocess.run([sys.executable, __file__, "--child-noop", str(third), "--seed", str(args.seed)], env=env, capture_output=True, text=True,
                              timeout=third + 180)
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
        noop = json.loads(lines[-1]) if proc.returncode == 0 and lines else None
        if noop is None:
            print(f"GALLIUM_NOOP phase failed (exit {proc.returncode}): {proc.stderr.strip().splitlines()[-1:]}")
    a = config.app
    hw, hh = a.headless_headset_size
    ow, oh = a.headless_operator_size
    print()
    print("stage figures: CPU time of the loop thread only (time.thread_time); the simulated DK2's report synthesis")
    print(f"(the headset firmware's work) runs on the headset reader thread ([headset] reader_thread = {config.headset.reader_thread}),")
    print("like the LSL receivers and the recorder's writer, so it is not in head_pose")
    print()
    print(f"phase 1 — as deployed ({hw}x{hh} headset frame + {ow}x{oh} operator view every {a.operator_every} frames, llvmpipe)")
    frame_lines(deployed)
    stage_table(deployed)
    print()
    print("phase 2 — CPU only (16x16 targets on llvmpipe: almost no rasterisation)")
    frame_lines(cpu_only)
    stage_table(cpu_only)
    if noop is not None:
        print()
        verdict = "no-op driver confirmed: the clear colour does not read back" if noop["noop_ok"] else \
            "GALLIUM_NOOP did NOT give a no-op driver here: this phase rasterised"
        print(f"phase 3 — GALLIUM_NOOP=1 GALLIUM_THREAD=0 child process at the deployed sizes ({noop['noop_renderer']}; {verdict})")
        frame_lines(noop)
        stage_table(noop)
        print("  -> phase 3's total is the figure for everything except the GPU's own work")
    return 0


if __name__ == "__main__":
    sys.exit(main())
