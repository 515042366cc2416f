"""The calibration steps the operator runs from the operator window, on live data.

- ``bones``: segment lengths from a still pose (thesis §2.3.2): the last
  2.5 s of fused skeleton, rejected when a joint moved (std > 3 cm); written to
  ``bones.toml`` in the session folder.
- ``headset_yaw``: with the headset held along world +X, the IMU's yaw is the
  offset θ0 (thesis §2.2.4); tilt comes from gravity and is not offset.
- ``robot_markers``: the stored ``T_world_robot`` residuals and, live, how far
  the effector is from the patient's hands while the crate is held.
- ``check``: every sensor's skeleton in world against the fused skeleton —
  a drifting or bumped sensor shows as a large mean distance.

Each returns a ``StepResult`` with its figures (mm, degrees) and pass/fail.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from app.ui.model import STILL_MOTION_M, STILL_SECONDS, StepResult, still_bone_lengths
from tracking.skeleton import BONE_NAMES, JOINT_INDEX

#: A sensor whose skeleton is farther than this from the fused one fails the check, metres.
CHECK_LIMIT_M = 0.06
#: The headset must be held within this tilt of level for the yaw step, degrees.
MAX_TILT_DEG = 20.0
#: Hands within this distance of the effector count as holding it, metres.
GRASP_DISTANCE_M = 0.25


def _bones(model: Any) -> StepResult:
    times, positions = model.fused_window(STILL_SECONDS)
    if len(times) < 10:
        return StepResult("bones", False, "not enough fused frames yet: stand still in view for 2.5 s")
    lengths, motion = still_bone_lengths(positions)
    if not math.isfinite(motion) or motion > STILL_MOTION_M:
        return StepResult("bones", False, f"the subject moved (joint std {motion * 1e3:.0f} mm > {STILL_MOTION_M * 1e3:.0f} mm): hold still and retry",
                          {"motion_mm": motion * 1e3})
    values = {name: float(v) for name, v in zip(BONE_NAMES, lengths) if np.isfinite(v)}
    path = model.session.new_file("bones.toml")
    import tomli_w

    path.write_text("# bone lengths (m) from a still pose\n" + tomli_w.dumps({"bones": values}), encoding="utf-8")
    return StepResult("bones", True, f"{len(values)} bones, motion {motion * 1e3:.1f} mm, saved {path.name}",
                      {"motion_mm": motion * 1e3, "bones": len(values), "file": str(path)})


def _headset_yaw(model: Any) -> StepResult:
    r = np.asarray(model.last_head_rotation, dtype=np.float64)
    forward = -r[:, 2]  # head z points toward the back of the head
    if np.hypot(forward[0], forward[1]) < 0.3:
        return StepResult("headset_yaw", False, "headset is pointing up or down: hold it level along +X")
    tilt = math.degrees(math.asin(np.clip(forward[2], -1.0, 1.0)))
    if abs(tilt) >= MAX_TILT_DEG:
        return StepResult("headset_yaw", False, f"headset tilted {tilt:.0f}°: hold it level along +X", {"tilt_deg": tilt})
    heading_error = math.degrees(math.atan2(forward[1], forward[0]))  # how far from +X the current θ0 leaves it
    tracker = model.rig.headset
    if hasattr(tracker, "calibrate_yaw"):
        theta0 = math.degrees(tracker.calibrate_yaw(0.0))  # stores θ0 in the head-pose estimator (thesis §2.2.4)
    else:
        theta0 = heading_error
    return StepResult("headset_yaw", True, f"θ0 = {theta0:.1f}° (heading was {heading_error:+.1f}° off +X), tilt {tilt:.1f}°",
                      {"yaw_offset_deg": theta0, "heading_error_deg": heading_error, "tilt_deg": tilt})


def _robot(model: Any) -> StepResult:
    residuals = dict(getattr(model.rig.calibration.robot, "residuals", {}) or {})
    pose, stale = model.rig.robot.effector_pose_world()
    if pose is None or stale:
        return StepResult("robot_markers", False, "robot pose is stale: start the robot, then run `rehabvr calibrate robot`", residuals)
    times, positions = model.fused_window(1.0)
    gap = float("nan")
    if len(times):
        hands = 0.5 * (positions[-1, JOINT_INDEX["HandLeft"]] + positions[-1, JOINT_INDEX["HandRight"]])
        gap = float(np.linalg.norm(hands - pose[:3, 3]))
    values = {**residuals, "hands_to_effector_mm": gap * 1e3}
    held = math.isfinite(gap) and gap < GRASP_DISTANCE_M
    summary = f"hands-effector {gap * 1e3:.0f} mm" + ("" if held else " (crate not held: grasp it to check)")
    return StepResult("robot_markers", held, summary, values)


def _check(model: Any) -> StepResult:
    times, positions = model.fused_window(0.5)
    if not len(times):
        return StepResult("check", False, "no fused skeleton yet")
    fused = positions[-1]
    per_sensor = {}
    for name, raw in model.raw_world.items():
        d = np.linalg.norm(raw - fused, axis=1)
        if np.isfinite(d).any():
            per_sensor[name] = float(np.nanmedian(d))
    if not per_sensor:
        return StepResult("check", False, "no sensor data to check against")
    worst = max(per_sensor, key=per_sensor.get)
    ok = per_sensor[worst] < CHECK_LIMIT_M
    text = ", ".join(f"{k} {v * 1e3:.0f} mm" for k, v in per_sensor.items())
    return StepResult("check", ok, f"median distance to fused: {text}" + ("" if ok else f" — {worst} needs recalibration"),
                      {f"{k}_mm": v * 1e3 for k, v in per_sensor.items()})


STEPS = {"bones": _bones, "headset_yaw": _headset_yaw, "robot_markers": _robot, "check": _check}


def run_step(step: str, model: Any) -> StepResult:
    """Run the named step (one of ``app.ui.model.CALIBRATION_STEPS``)."""
    if step not in STEPS:
        return StepResult(step, False, f"unknown calibration step {step!r}")
    return STEPS[step](model)
