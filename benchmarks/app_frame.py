"""Main-loop frame cost of the demo, offscreen: CPU time per stage, the 13.3 ms budget, capture-to-display latency.

The embedded demo's lab (four simulated sensor nodes on LSL loopback, the
simulated DK2 through the real HID decoder, the robot simulator over UDP) feeds
the application's main loop, rendered offscreen through EGL with the operator UI.
Two phases, each half of ``--duration``:

1. **as deployed**: headset frame and operator view at the headless sizes
   ([app] headless_*_size); reports the share of frames that met the DK2's
   13.3 ms budget (wall time, GPU included) and the end-to-end latency from a
   sensor's capture time (the node's LSL timestamp) to the end of the frame
   that first shows it (after glFinish);
2. **CPU only**: the same loop with 16 × 16 render targets, so the software
   rasteriser's work (the GPU's own work on a real machine) is negligible and
   the per-stage CPU time is what a GPU machine would spend in Python: ingest,
   fusion, head pose, robot, scene update, skinning, draw submission, recording, UI.

Target: everything except the GPU's own work ≤ 4 ms median per frame.  Note
that head pose includes synthesising the simulated DK2's 1 kHz IMU reports
(work the headset's firmware does in a real session), and that on this
machine other processes compete for the two cores, which inflates every figure.

    .venv/bin/python benchmarks/app_frame.py [--duration 60] [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

BUDGET_MS = 1e3 / 75.0
CPU_TARGET_MS = 4.0
TINY = (16, 16)


def run_phase(config, lab, rig, seconds: float, headset_size, operator_size, eye_size):
    """Run the loop offscreen for ``seconds``; returns its FrameStats summary."""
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
    model.start_recording("bench")
    rig.robot.rearm()
    loop.run(duration=1.0)  # warm-up: shaders, first uploads, font atlas
    loop.stats = type(loop.stats)(loop.period)
    reports0 = rig.headset.device.reports
    frames0 = {k: v.frames for k, v in rig.ingest.stats().items()}
    loop.run(duration=seconds)
    n = max(loop.stats.frames, 1)
    loop.stats.reports_per_frame = (rig.headset.device.reports - reports0) / n
    loop.stats.sensor_frames_per_frame = sum(v.frames - frames0.get(k, 0) for k, v in rig.ingest.stats().items()
                                             if v.sensor is not None) / n
    model.close()
    views.ui.release()
    views.release()
    offscreen.release()
    return loop.stats


def median(values) -> float:
    return statistics.median(values) if values else float("nan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of loop in total (both phases), default 60")
    parser.add_argument("--quick", action="store_true", help="10 s in total")
    args = parser.parse_args()
    total = 10.0 if args.quick else args.duration

    from app import lslconfig

    lslconfig.use_loopback()
    from app.config import parse_config
    from app.demo import SimulatedLab, build_rig, wait_for_sensors
    from tracking.sim.layout import default_layout

    config = parse_config({})
    a = config.app
    lab = SimulatedLab(a.demo_exercise, default_layout(), config.robot, config.headset, slow_frames=True)
    lab.start()
    rig = build_rig(lab, config)
    try:
        n = wait_for_sensors(rig, len(lab.calibration.cameras), timeout=30.0)
        print(f"{n} simulated sensors streaming; exercise {a.demo_exercise}; {total:.0f} s of loop in two phases")
        hw, hh = a.headless_headset_size
        deployed = run_phase(config, lab, rig, total / 2, a.headless_headset_size, a.headless_operator_size, (hw // 2, hh))
        cpu_only = run_phase(dataclasses.replace(config), lab, rig, total / 2, TINY, TINY, (8, 16))
    finally:
        rig.close()
        lab.close()

    d, c = deployed.summary(), cpu_only.summary()
    print()
    print(f"phase 1 — as deployed ({hw}x{hh} headset frame + {a.headless_operator_size[0]}x{a.headless_operator_size[1]} operator view, llvmpipe)")
    print(f"  frames {d['frames']}, missed {d['missed']}, within the {BUDGET_MS:.1f} ms budget: {100 * d['within_budget']:.1f} %")
    print(f"  frame wall time median {d['wall']['median']:.1f} ms (p95 {d['wall']['p95']:.1f})")
    print(f"  capture-to-display latency median {d['latency']['median']:.1f} ms (p95 {d['latency']['p95']:.1f}) over {len(deployed.latency_ms)} frames")
    print()
    print("phase 2 — CPU only (16x16 targets: no rasterisation to speak of)")
    print(f"  {'stage':<10} {'median ms':>10} {'p95 ms':>8}")
    for stage, v in c["stages"].items():
        print(f"  {stage:<10} {v['median']:>10.3f} {v['p95']:>8.3f}")
    cpu = c["cpu"]["median"]
    print(f"  {'total':<10} {cpu:>10.3f} {c['cpu']['p95']:>8.3f}   (target <= {CPU_TARGET_MS:.1f} ms median: "
          f"{'met' if cpu <= CPU_TARGET_MS else 'NOT met'})")
    print(f"  frames {c['frames']}, within the {BUDGET_MS:.1f} ms budget: {100 * c['within_budget']:.1f} %, "
          f"capture-to-display latency median {c['latency']['median']:.1f} ms")
    # Ingest, fusion updates and IMU decoding grow with the time between frames: at a slow frame rate each frame has
    # more sensor frames and IMU reports to handle than at 75 Hz.  Scale those stages to what a 75 Hz frame would carry.
    period_s = 1.0 / config.headset.refresh_hz
    imu_75 = period_s * 1000.0 / max(config.headset.sim_samples_per_report, 1)   # DK2 reports per display frame
    sensors_75 = period_s * 30.0 * len(lab.calibration.cameras)                 # sensor frames per display frame
    rpf, spf = cpu_only.reports_per_frame, cpu_only.sensor_frames_per_frame
    stages = c["stages"]
    head_75 = stages["head_pose"]["median"] * min(1.0, imu_75 / rpf) if rpf > 0 else stages["head_pose"]["median"]
    ingest_75 = stages["ingest"]["median"] * min(1.0, sensors_75 / spf) if spf > 0 else stages["ingest"]["median"]
    scaled = cpu - stages["head_pose"]["median"] - stages["ingest"]["median"] + head_75 + ingest_75
    print(f"  per frame here: {rpf:.0f} IMU reports and {spf:.1f} sensor frames (at 75 Hz: {imu_75:.0f} and {sensors_75:.1f})")
    print(f"  scaled to a 75 Hz frame: head_pose {head_75:.3f} ms, ingest {ingest_75:.3f} ms, total {scaled:.3f} ms "
          f"(target <= {CPU_TARGET_MS:.1f} ms: {'met' if scaled <= CPU_TARGET_MS else 'NOT met'}; fusion not scaled: one step per frame)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
