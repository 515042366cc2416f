"""Anatomical body model of the simulated patient: segment lengths and forward kinematics.

Segment lengths are fractions of standing height H (Drillis & Contini 1966 as
tabulated by Winter, *Biomechanics and Motor Control of Human Movement*):
hip joint 0.530 H above the floor, knee 0.285 H, ankle 0.039 H, shoulder 0.818 H,
upper arm 0.186 H, forearm 0.146 H, hand 0.108 H, foot 0.152 H.  The 25
joints are the Kinect v2 joints placed at *anatomical* joint centres; the
Kinect's own joint definition is a bias added by the sensor model.

Forward kinematics works in the body frame (x forward, y to the subject's
left, z up) and in the lab world frame W (Z up, metres).  Every bone
``(parent, child)`` carries a local rotation ``L_child`` relative to its parent's
frame; the child frame is ``G_child = G_parent · L_child`` and the child joint
is ``p_child = p_parent + G_child · offset_child``, so bone lengths are exact
whatever the angles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracking.skeleton import N_JOINTS, PARENT, TREE_ORDER, Joint

J = Joint

#: Height fractions (Drillis–Contini / Winter) of the levels used below.
HIP_HEIGHT = 0.530
ANKLE_HEIGHT = 0.039
SHOULDER_HEIGHT = 0.818
THIGH = 0.245
SHANK = 0.246
UPPER_ARM = 0.186
FOREARM = 0.146
HAND = 0.108
FOOT = 0.152
#: Half the distance between the hip joint centres (≈ 0.19 H pelvis width, joints inset).
HIP_HALF_WIDTH = 0.050
#: Half the distance between the shoulder joint centres (bi-acromial 0.259 H, joints inset).
SHOULDER_HALF_WIDTH = 0.100
SPINE_BASE_ABOVE_HIPS = 0.020
SPINE_MID_HEIGHT = 0.650
SPINE_SHOULDER_HEIGHT = 0.815
NECK_HEIGHT = 0.850
HEAD_HEIGHT = 0.920


def rest_offsets(height: float) -> np.ndarray:
    """(25, 3) float — offset of each joint from its parent in the rest pose, body frame, metres.

    Rest pose: standing upright, legs straight, arms hanging at the sides,
    palms facing the thighs.  The root (SpineBase) has a zero offset.
    """
    h = float(height)
    o = np.zeros((N_JOINTS, 3))
    base = HIP_HEIGHT + SPINE_BASE_ABOVE_HIPS
    o[J.SpineMid] = (0.0, 0.0, SPINE_MID_HEIGHT - base)
    o[J.SpineShoulder] = (0.0, 0.0, SPINE_SHOULDER_HEIGHT - SPINE_MID_HEIGHT)
    o[J.Neck] = (0.0, 0.0, NECK_HEIGHT - SPINE_SHOULDER_HEIGHT)
    o[J.Head] = (0.01, 0.0, HEAD_HEIGHT - NECK_HEIGHT)
    for side, s in (("Left", 1.0), ("Right", -1.0)):
        j = {n: J[n + side] for n in ("Shoulder", "Elbow", "Wrist", "Hand", "HandTip", "Thumb", "Hip", "Knee", "Ankle", "Foot")}
        o[j["Shoulder"]] = (0.0, s * SHOULDER_HALF_WIDTH, SHOULDER_HEIGHT - SPINE_SHOULDER_HEIGHT)
        o[j["Elbow"]] = (0.0, 0.0, -UPPER_ARM)
        o[j["Wrist"]] = (0.0, 0.0, -FOREARM)
        o[j["Hand"]] = (0.0, 0.0, -0.45 * HAND)
        o[j["HandTip"]] = (0.0, 0.0, -0.55 * HAND)
        o[j["Thumb"]] = (0.025, 0.0, -0.035)
        o[j["Hip"]] = (0.0, s * HIP_HALF_WIDTH, -SPINE_BASE_ABOVE_HIPS)
        o[j["Knee"]] = (0.0, 0.0, -THIGH)
        o[j["Ankle"]] = (0.0, 0.0, -SHANK)
        o[j["Foot"]] = (0.55 * FOOT, 0.0, -0.8 * ANKLE_HEIGHT)
    return o * h


def rest_root_height(height: float) -> float:
    """Height of SpineBase above the floor in the rest pose, metres."""
    return (HIP_HEIGHT + SPINE_BASE_ABOVE_HIPS) * float(height)


def rot_x(a: np.ndarray) -> np.ndarray:
    """(...,) angles, radians → (..., 3, 3) rotations about x."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def rot_y(a: np.ndarray) -> np.ndarray:
    """(...,) angles, radians → (..., 3, 3) rotations about y."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def rot_z(a: np.ndarray) -> np.ndarray:
    """(...,) angles, radians → (..., 3, 3) rotations about z."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


@dataclass(frozen=True, eq=False)
class Kinematics:
    """Result of forward kinematics.

    positions : (T, 25, 3) float — joint centres, world, metres
    frames : (T, 25, 3, 3) float — R_world_segment of the bone ending at each joint (root: pelvis)
    """

    positions: np.ndarray
    frames: np.ndarray


def forward_kinematics(offsets: np.ndarray, root_position: np.ndarray, root_rotation: np.ndarray, local: np.ndarray) -> Kinematics:
    """Walk the joint tree from the root.

    offsets : (25, 3) float — rest offsets, metres (``rest_offsets``)
    root_position : (T, 3) float — SpineBase, world, metres
    root_rotation : (T, 3, 3) float — R_world_pelvis
    local : (T, 25, 3, 3) float — local rotation of the bone ending at each joint (root entry ignored)
    """
    t = root_position.shape[0]
    pos = np.zeros((t, N_JOINTS, 3))
    frames = np.zeros((t, N_JOINTS, 3, 3))
    root = TREE_ORDER[0]
    pos[:, root] = root_position
    frames[:, root] = root_rotation
    for j in TREE_ORDER[1:]:
        p = PARENT[j]
        frames[:, j] = frames[:, p] @ local[:, j]
        # p_child = p_parent + G_child · offset_child
        pos[:, j] = pos[:, p] + frames[:, j] @ offsets[j]
    return Kinematics(pos, frames)


def arm_ik(target_local: np.ndarray, upper: float, lower: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two-link arm inverse kinematics in the shoulder's parent frame (x forward, y left, z up).

    target_local : (T, 3) float — hand target relative to the shoulder joint, metres
    upper, lower : float — shoulder→elbow and elbow→hand lengths, metres
    returns : (flexion, abduction, elbow) each (T,) radians, for ``L_elbow = Ry(-flexion) Rx(abduction)``
        and ``L_wrist = Ry(-elbow)``; unreachable targets give the nearest reachable pose on the same ray.
    """
    d = np.asarray(target_local, dtype=np.float64)
    dist = np.clip(np.linalg.norm(d, axis=-1), abs(upper - lower) + 1e-6, upper + lower - 1e-6)
    # law of cosines for the elbow's interior angle; flexion = π − interior
    cos_int = (upper**2 + lower**2 - dist**2) / (2 * upper * lower)
    elbow = np.pi - np.arccos(np.clip(cos_int, -1.0, 1.0))
    # arm vector after elbow flexion, before shoulder rotation: a·(0,0,−1) + b·(sin e, 0, −cos e)
    h0x, h0z = lower * np.sin(elbow), -upper - lower * np.cos(elbow)
    scale = dist / np.maximum(np.linalg.norm(d, axis=-1), 1e-9)
    dx, dy, dz = (d * scale[:, None]).T
    abduction = np.arcsin(np.clip(dy / np.abs(h0z), -1.0, 1.0))
    cz = np.cos(abduction) * h0z
    flexion = np.arctan2(dx, -dz) - np.arctan2(h0x, -cz)
    return flexion, abduction, elbow
