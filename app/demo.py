"""The embedded demo: a simulated lab (four sensor nodes on LSL loopback, headset, robot, patient).

``SimulatedLab`` starts the four sensor nodes as separate processes streaming
over LSL on 127.0.0.1, the simulated headset and the robot simulator, all
driven by one simulated patient performing an exercise; it can also inject
faults (kill a node, stop the robot, unplug the headset) and undo them.
``run_demo`` runs the main loop over it — in windows when there is a display,
offscreen through EGL otherwise — then re-fuses the recording offline and
writes the report, all into one new session folder.

The caller must have called ``app.lslconfig.use_loopback()`` before pylsl is imported.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from collections.abc import Callable

import numpy as np

from app import parts
from app.rig import Rig

log = logging.getLogger(__name__)

#: Seconds given to the node processes to start streaming before the loop starts.
NODE_START_TIMEOUT = 20.0


class SimulatedLab:
    """The simulated devices of the demo, started and stopped together.

    exercise : name of the simulated patient's exercise
    calibration : Calibration of the simulated sensors (their true layout)
    seed : seeds every simulated effect
    """

    def __init__(self, exercise: str, calibration: Any, seed: int = 0, duration: float = 600.0) -> None:
        import pylsl

        self.exercise, self.calibration, self.seed, self.duration = exercise, calibration, seed, duration
        self._mp = multiprocessing.get_context("spawn")
        self._stop = self._mp.Event()
        self.t0 = pylsl.local_clock() + 1.0
        self.nodes: dict[int, Any] = {}
        self.motion = parts.load("make_motion")(exercise)
        self.headset: Any = None
        self.robot: Any = None

    # -- sensor nodes ----------------------------------------------------------------------------
    def start_node(self, index: int) -> None:
        from app.standins.network import node_main

        proc = self._mp.Process(target=node_main, args=(index, self.exercise, self.t0, self.duration, self.seed, self._stop),
                                name=f"sensor-node-{index + 1}", daemon=True)
        proc.start()
        self.nodes[index] = proc

    def kill_node(self, index: int) -> None:
        """Fault: the node's process dies (as if its PC crashed)."""
        proc = self.nodes.pop(index, None)
        if proc is not None:
            proc.kill()
            proc.join(5.0)

    def start(self) -> None:
        for i in range(len(self.calibration.cameras)):
            self.start_node(i)
        from app.standins.devices import SimHeadset, SimRobot

        self.headset = SimHeadset(self.motion, self.t0)
        self.robot = SimRobot(self.motion, self.t0)

    # -- headset and robot faults ----------------------------------------------------------------
    def unplug_headset(self) -> None:
        self.headset.plugged = False

    def plug_headset(self) -> None:
        self.headset.plugged = True

    def stop_robot(self) -> None:
        self.robot.running = False

    def start_robot(self) -> None:
        self.robot.running = True

    def close(self) -> None:
        self._stop.set()
        for proc in self.nodes.values():
            proc.join(3.0)
            if proc.is_alive():
                proc.kill()
                proc.join(2.0)
        self.nodes.clear()


def build_rig(lab: SimulatedLab, config: Any) -> Rig:
    """The rig of the demo: live LSL ingest of the lab's nodes, real-time fusion, simulated headset and robot."""
    import pylsl

    calibration = lab.calibration
    ingest = parts.load("ingest")(calibration, config.network)
    fusion = parts.load("fusion")(calibration, config.fusion, np.random.default_rng(config.fusion.seed))
    head_pose = parts.load("head_pose")(calibration.headset.head_to_eye)
    rig = Rig(calibration, ingest, fusion, lab.headset, head_pose, lab.robot, pylsl.local_clock)
    rig.closers.append(ingest.close)
    return rig


def wait_for_sensors(rig: Rig, count: int, timeout: float = NODE_START_TIMEOUT) -> int:
    """Poll the ingest until ``count`` sensors deliver frames (or ``timeout`` s); returns how many did."""
    seen: set[str] = set()
    end = time.monotonic() + timeout
    while time.monotonic() < end and len(seen) < count:
        for frame in rig.ingest.poll():
            seen.add(frame.sensor)
        time.sleep(0.05)
    return len(seen)


@dataclass
class DemoResult:
    """What a demo run produced."""

    folder: Path
    files: list[Path]
    summary: dict
    standins: dict[str, str]
    notes: list[str] = field(default_factory=list)


def has_display() -> bool:
    """True when an X11 or Wayland display is available for windows."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def run_demo(config: Any, duration: float, exercise: str, output: str | Path, headless: bool,
             progress: Callable[[str], None] | None = None, seed: int = 0) -> DemoResult:
    """Run the whole demo and return the session folder and what is in it."""
    from app.session import SessionFolder
    from app.session_run import SessionRunner

    say = progress or (lambda text: None)
    calibration = parts.load("layout")()
    folder = SessionFolder.create(output, "demo")
    folder.start_log()
    try:
        folder.save_calibration(calibration)
        folder.save_config(config)
        say(f"session folder {folder.path}")
        lab = SimulatedLab(exercise, calibration, seed=seed, duration=duration + 60.0)
        lab.start()
        rig = build_rig(lab, config)
        try:
            say("waiting for the four simulated sensor nodes")
            n = wait_for_sensors(rig, len(calibration.cameras))
            say(f"{n} of {len(calibration.cameras)} sensors streaming")
            runner = SessionRunner(config, rig, folder, exercise=exercise)
            summary = runner.run(duration, headless=headless or not has_display(), progress=say)
        finally:
            rig.close()
            lab.close()
        say("offline re-fusion and report")
        notes = runner.finish(progress=say)
    finally:
        folder.stop_log()
    return DemoResult(folder.path, folder.contents(), summary, dict(parts.STANDINS), notes)
