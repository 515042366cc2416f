"""The drift monitor in the application: alarms to the banner and the recording, and the operator's two answers.

``attach(rig)`` gives the rig's real-time fusion a ``tracking.fusion.drift.LiveDrift``
(fed by every fusion step on its own thread).  Each frame ``DriftWatch.poll``
turns new alarms into a marker in the recording (``drift: <sensor> moved …``,
which ``rehabvr calibrate skeleton`` reads to pick the sensor and the windows)
and keeps the banner lines.  The operator then either dismisses the alarm (the
sensor did not move: its present disagreement becomes the baseline) or asks for
a re-calibration from the skeleton: the shared step
(``app.skeletoncal.skeleton_step``, the one the CLI runs) on the monitor's
kept instants — the window since the alarm, with the ``BASELINE_S`` seconds
before it as the baseline — and, when it passes, the fusion uses the corrected
pose at once, the session folder gets ``calibration_refined.toml`` and the
monitor learns the sensor anew.
"""

from __future__ import annotations

import logging
from typing import Any

log = logging.getLogger(__name__)

#: Seconds before the alarm used as the baseline window of a live re-calibration (the pose was still right then).
BASELINE_S = 30.0
#: Least seconds after the alarm before a live re-calibration is tried (the issue's 20 s of movement).
MIN_AFTER_S = 20.0
#: The demo's scripted operator tries again this many seconds after a refused re-calibration, while the alarm stands
#: and the monitor still keeps the baseline.  From 20 s of walking the step's 95 % bound is usually above its 10 mm
#: limit (14-19 mm on the held-out labs 516, 517); from 40-60 s it is 7-11 mm (docs/drift.md, "Known limits").
RETRY_S = 10.0


def attach(rig: Any) -> Any:
    """Give ``rig.fusion`` a live drift monitor over every calibrated sensor; returns it (None without a fusion)."""
    from tracking.fusion.drift import LiveDrift

    fusion = getattr(rig, "fusion", None)
    if fusion is None or not hasattr(fusion, "drift"):
        return None
    cameras = rig.calibration.cameras
    # the sensors' positions let the monitor fit and remove their view bias (tracking.fusion.drift.DriftMonitor)
    fusion.drift = LiveDrift([c.name for c in cameras], positions=[c.position for c in cameras])
    rig.closers.append(fusion.drift.close)
    return fusion.drift


class DriftWatch:
    """What the operator model needs of the monitor: banner lines, markers, dismiss and re-calibrate."""

    def __init__(self, rig: Any, add_marker, save_calibration=None) -> None:
        self.rig = rig
        self.add_marker = add_marker
        self.save_calibration = save_calibration
        self.last_report = None
        #: the demo answers its own alarms (``rehabvr demo --bump``): re-calibrate once MIN_AFTER_S of data came in
        self.auto_recalibrate = False
        #: (sensor, alarm start) → when the demo last tried it
        self._tried: dict[tuple[str, float], float] = {}

    def due(self, now: float) -> list[str]:
        """Alarmed sensors the demo should re-calibrate now: MIN_AFTER_S + 2 s after the alarm began, then again every
        RETRY_S while the alarm stands (the step refused: the window was too short), as long as the monitor still keeps
        the baseline before the alarm (its ``history_s``)."""
        live = self.live
        if live is None or not self.auto_recalibrate:
            return []
        last_chance = getattr(live, "history_s", BASELINE_S + MIN_AFTER_S + 2.0) - BASELINE_S
        out = []
        for alarm in live.alarms:
            key = (alarm.sensor, alarm.since)
            after = now - alarm.since
            if after < MIN_AFTER_S + 2.0 or after > last_chance:
                continue
            if key not in self._tried or now - self._tried[key] >= RETRY_S:
                self._tried[key] = now
                out.append(alarm.sensor)
        return out

    @property
    def live(self) -> Any:
        return getattr(getattr(self.rig, "fusion", None), "drift", None)

    def poll(self, now: float) -> None:
        """New alarms → one marker each (and a log line).  The marker says how long before it the change began."""
        live = self.live
        if live is None:
            return
        for alarm in live.take_new_alarms():
            self.add_marker(f"drift: {alarm.sensor} moved {max(now - alarm.since, 0.0):.1f} s before this marker (subject "
                            f"{alarm.shift_m * 100:.1f} cm off in its view, turned {alarm.turn_deg:.1f}°)")
            log.warning("drift monitor: %s", alarm.message)

    def banner(self) -> list[str]:
        live = self.live
        return [] if live is None else [a.message for a in live.alarms]

    def alarmed(self) -> list[str]:
        live = self.live
        return [] if live is None else [a.sensor for a in live.alarms]

    def dismiss(self, sensor: str) -> None:
        live = self.live
        if live is not None:
            live.dismiss(sensor)
            self.add_marker(f"drift alarm dismissed: {sensor}")

    def recalibrate(self, sensor: str, now: float):
        """The skeleton step on the kept instants; applied when it passes.  Returns the StepReport (or raises CalibrationError)."""
        from dataclasses import replace

        from app.skeletoncal import skeleton_step
        from tracking.errors import CalibrationError

        live = self.live
        alarm = next((a for a in (live.alarms if live is not None else []) if a.sensor == sensor), None)
        if alarm is None:
            raise CalibrationError(f"no drift alarm for {sensor}: nothing to re-calibrate")
        if now - alarm.since < MIN_AFTER_S:
            raise CalibrationError(f"{sensor}: {MIN_AFTER_S - (now - alarm.since):.0f} s more of movement needed since the alarm "
                                   "(walking or lifting in view of every sensor)")
        times, obs, q = live.window(alarm.since + 1.0, now)
        b_times, b_obs, b_q = live.window(alarm.since - BASELINE_S, alarm.since - 1.0)
        baseline = (b_times, b_obs, b_q) if len(b_times) > 30 * 10 else None
        names = live.monitor.names
        report = skeleton_step(self.rig.calibration, names, (times, obs, q), sensor, baseline,
                               where=f"the {times[-1] - times[0]:.0f} s since the alarm, live")
        self.last_report = report
        if report.passed:
            cam = report.calibration.camera(sensor)
            self.rig.fusion.replace_camera(cam)
            self.rig.calibration = replace(self.rig.calibration, cameras=tuple(cam if c.name == sensor else c
                                                                               for c in self.rig.calibration.cameras))
            live.recalibrated(sensor)
            if self.save_calibration is not None:
                self.save_calibration(report.calibration)
            self.add_marker(f"calibration skeleton ok: {report.outcome}")
        else:
            self.add_marker(f"calibration skeleton failed: {report.summary}")
        return report
