"""Real motion as a simulator source: BVH files and C3D captures (joint centres or markers mapped to joints).

Both end up as a ``Motion``: the 25 Kinect v2 joints in the lab world frame W
(Z up, metres).  Which file channel feeds which joint is given by a mapping
file (TOML)::

    [mapping]
    scale = 0.01         # BVH/TRC units → metres (default: BVH centimetres guessed; C3D POINT:UNITS always honoured, then × scale)
    up = "z"             # the file's vertical axis: "z" (Vicon, C3D) or "y" (BVH)
    [joints]
    HipLeft = "LHJC"                 # one point …
    SpineBase = ["LASI", "RASI", "LPSI", "RPSI"]   # … or the mean of several markers

Without a mapping file, names are matched case-insensitively against the
Kinect joint names and common aliases (Plug-in Gait joint centres, CMU and
Mixamo BVH skeletons).  Kinect joints the file does not give are filled from
their neighbours where anatomy allows (``complete_skeleton``) and stay NaN
otherwise.

The BVH reader is hand-written (about a hundred lines): the maintained BVH
packages on PyPI either parse without forward kinematics or pull in a
graphics stack, and the format is small.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracking.tomlfile import read_text, read_toml
from tracking.errors import FormatError
from tracking.sim.body import rot_x, rot_y, rot_z
from tracking.sim.motion import Motion
from tracking.skeleton import JOINT_INDEX, JOINT_NAMES, N_JOINTS, Joint

J = Joint

#: Joint → alternative names found in C3D joint-centre outputs and BVH skeletons (compared case-insensitively).
ALIASES: dict[str, tuple[str, ...]] = {
    "SpineBase": ("Hips", "Pelvis", "PELO", "Root", "mixamorig:Hips"),
    "SpineMid": ("Spine", "Spine1", "Chest", "mixamorig:Spine1"),
    "SpineShoulder": ("Spine2", "Chest2", "UpperChest", "Neck1", "mixamorig:Spine2"),
    "Neck": ("Neck", "mixamorig:Neck"),
    "Head": ("Head", "mixamorig:Head"),
    "ShoulderLeft": ("LeftArm", "LSJC", "LShoulderJC", "LSHO", "mixamorig:LeftArm"),
    "ElbowLeft": ("LeftForeArm", "LEJC", "LElbowJC", "LELB", "mixamorig:LeftForeArm"),
    "WristLeft": ("LeftHand", "LWJC", "LWristJC", "mixamorig:LeftHand"),
    "HandLeft": ("LHND", "LFIN"),
    "ShoulderRight": ("RightArm", "RSJC", "RShoulderJC", "RSHO", "mixamorig:RightArm"),
    "ElbowRight": ("RightForeArm", "REJC", "RElbowJC", "RELB", "mixamorig:RightForeArm"),
    "WristRight": ("RightHand", "RWJC", "RWristJC", "mixamorig:RightHand"),
    "HandRight": ("RHND", "RFIN"),
    "HipLeft": ("LeftUpLeg", "LHJC", "LHipJC", "LFEP", "mixamorig:LeftUpLeg"),
    "KneeLeft": ("LeftLeg", "LKJC", "LKneeJC", "LFEO", "mixamorig:LeftLeg"),
    "AnkleLeft": ("LeftFoot", "LAJC", "LAnkleJC", "LTIO", "mixamorig:LeftFoot"),
    "FootLeft": ("LeftToeBase", "LeftToe", "LTOE", "LFOO", "mixamorig:LeftToeBase"),
    "HipRight": ("RightUpLeg", "RHJC", "RHipJC", "RFEP", "mixamorig:RightUpLeg"),
    "KneeRight": ("RightLeg", "RKJC", "RKneeJC", "RFEO", "mixamorig:RightLeg"),
    "AnkleRight": ("RightFoot", "RAJC", "RAnkleJC", "RTIO", "mixamorig:RightFoot"),
    "FootRight": ("RightToeBase", "RightToe", "RTOE", "RFOO", "mixamorig:RightToeBase"),
}


@dataclass(frozen=True)
class JointMapping:
    """Which file points make each Kinect joint (the mean of the listed points), and the file's units and axes."""

    joints: dict[int, tuple[str, ...]]
    scale: float | None = None
    up: str | None = None


def load_mapping(path: str | os.PathLike) -> JointMapping:
    """Read a mapping TOML (format in the module docstring); FormatError names the bad key."""
    path = Path(path)
    doc = read_toml(path, FormatError, "mapping file")
    head = doc.get("mapping", {})
    joints: dict[int, tuple[str, ...]] = {}
    for name, value in doc.get("joints", {}).items():
        if name not in JOINT_INDEX:
            raise FormatError(f"{path}: [joints] {name!r} is not a Kinect joint (known: {', '.join(JOINT_NAMES)})")
        names = (value,) if isinstance(value, str) else tuple(value)
        if not names or not all(isinstance(n, str) and n for n in names):
            raise FormatError(f"{path}: [joints] {name} must be a point name or a list of point names")
        joints[JOINT_INDEX[name]] = names
    up = head.get("up")
    if up not in (None, "y", "z"):
        raise FormatError(f"{path}: [mapping] up must be \"y\" or \"z\", not {up!r}")
    scale = head.get("scale")
    if scale is not None and (not isinstance(scale, (int, float)) or scale <= 0):
        raise FormatError(f"{path}: [mapping] scale must be a positive number")
    if not joints:
        raise FormatError(f"{path}: [joints] maps no Kinect joint")
    return JointMapping(joints, None if scale is None else float(scale), up)


def default_mapping(labels: list[str]) -> JointMapping:
    """Match ``labels`` to joints by Kinect name, then by ``ALIASES`` (case-insensitive)."""
    lower = {lab.strip().lower(): lab for lab in labels}
    for lab in labels:
        lower.setdefault(lab.strip().split(":")[-1].lower(), lab)
    joints = {}
    for name in JOINT_NAMES:
        for cand in (name, *ALIASES.get(name, ())):
            if cand.lower() in lower:
                joints[JOINT_INDEX[name]] = (lower[cand.lower()],)
                break
    return JointMapping(joints)


def apply_mapping(labels: list[str], points: np.ndarray, mapping: JointMapping, where: str) -> np.ndarray:
    """(T, M, 3) file points named ``labels`` → (T, 25, 3) joints (NaN where unmapped), file units and axes."""
    index = {lab.strip(): i for i, lab in enumerate(labels)}
    lower = {lab.strip().lower(): i for i, lab in enumerate(labels)}
    for i, lab in enumerate(labels):  # Vicon prefixes labels with the subject ("Subject:LKNE")
        lower.setdefault(lab.strip().split(":")[-1].lower(), i)
    out = np.full((points.shape[0], N_JOINTS, 3), np.nan)
    for j, names in mapping.joints.items():
        cols = []
        for n in names:
            i = index.get(n, lower.get(n.lower()))
            if i is None:
                raise FormatError(f"{where}: point {n!r} mapped to {JOINT_NAMES[j]} is not in the file")
            cols.append(i)
        out[:, j] = np.nanmean(points[:, cols], axis=1) if len(cols) > 1 else points[:, cols[0]]
    if not np.isfinite(out).any():
        raise FormatError(f"{where}: no point of the file maps to a Kinect joint (give a mapping file)")
    return out


def to_z_up(points: np.ndarray, up: str) -> np.ndarray:
    """Points of a Y-up file → Z-up world: (x, y, z) → (x, −z, y); Z-up files unchanged."""
    if up == "y":
        return np.stack([points[..., 0], -points[..., 2], points[..., 1]], axis=-1)
    return points


def complete_skeleton(positions: np.ndarray) -> np.ndarray:
    """Fill Kinect joints a capture lacks from their neighbours where anatomy allows; (T, 25, 3) → (T, 25, 3)."""
    p = positions.copy()

    def fill(j: int, value: np.ndarray) -> None:
        gap = ~np.isfinite(p[:, j]).all(axis=1)
        p[gap, j] = value[gap]

    fill(J.SpineBase, 0.5 * (p[:, J.HipLeft] + p[:, J.HipRight]))
    fill(J.SpineShoulder, 0.5 * (p[:, J.ShoulderLeft] + p[:, J.ShoulderRight]))
    fill(J.SpineMid, 0.5 * (p[:, J.SpineBase] + p[:, J.SpineShoulder]))
    fill(J.Neck, p[:, J.SpineShoulder] + 0.35 * (p[:, J.Head] - p[:, J.SpineShoulder]))
    for s in ("Left", "Right"):
        wrist, hand = J["Wrist" + s], J["Hand" + s]
        fill(hand, p[:, wrist] + 0.25 * (p[:, wrist] - p[:, J["Elbow" + s]]))
        fill(J["HandTip" + s], p[:, hand] + 1.2 * (p[:, hand] - p[:, wrist]))
        fill(J["Thumb" + s], p[:, hand])
    return p


# --- BVH ------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class BvhData:
    """A parsed BVH file: joint tree, offsets and channel data (file units, degrees)."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray  # (J, 3)
    channels: tuple[tuple[str, ...], ...]
    motion: np.ndarray  # (F, C)
    frame_time: float
    end_sites: tuple[tuple[int, np.ndarray], ...] = ()


def parse_bvh(text: str, where: str = "BVH") -> BvhData:
    """Parse BVH text: HIERARCHY (ROOT/JOINT/End Site, OFFSET, CHANNELS) and MOTION (Frames, Frame Time)."""
    tokens = text.replace("{", " { ").replace("}", " } ").split()
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    stack: list[int] = []
    i = 0

    def need(k: int) -> list[str]:
        if i + k > len(tokens):
            raise FormatError(f"{where}: file ends inside the hierarchy")
        return tokens[i:i + k]

    try:
        if not tokens or tokens[0].upper() != "HIERARCHY":
            raise FormatError(f"{where}: does not start with HIERARCHY")
        i = 1
        pending_end = False
        while i < len(tokens) and tokens[i].upper() != "MOTION":
            tok = tokens[i].upper()
            if tok in ("ROOT", "JOINT"):
                names.append(need(2)[1])
                parents.append(stack[-1] if stack else -1)
                offsets.append([0.0, 0.0, 0.0])
                channels.append(())
                i += 2
            elif tok == "END":
                pending_end = True
                i += 2
            elif tok == "{":
                stack.append(-2 if pending_end else len(names) - 1)
                i += 1
            elif tok == "}":
                if pending_end:
                    pending_end = False
                stack.pop()
                i += 1
            elif tok == "OFFSET":
                vals = [float(v) for v in need(4)[1:]]
                if stack and stack[-1] != -2:
                    offsets[stack[-1]] = vals
                i += 4
            elif tok == "CHANNELS":
                n = int(need(2)[1])
                channels[stack[-1]] = tuple(c.lower() for c in need(2 + n)[2:])
                i += 2 + n
            else:
                raise FormatError(f"{where}: unexpected token {tokens[i]!r} in the hierarchy")
        if not names:
            raise FormatError(f"{where}: no ROOT joint")
        frames_at = [k for k in range(i, min(i + 8, len(tokens))) if tokens[k].lower().startswith("frames")]
        if not frames_at:
            raise FormatError(f"{where}: no MOTION section with a Frames count")
        k = frames_at[0]
        n_frames = int(tokens[k + 1])
        if tokens[k + 2].lower() != "frame" or not tokens[k + 3].lower().startswith("time"):
            raise FormatError(f"{where}: missing 'Frame Time'")
        frame_time = float(tokens[k + 4])
        values = np.array(tokens[k + 5:], dtype=np.float64)
    except (ValueError, IndexError) as exc:
        raise FormatError(f"{where}: malformed BVH ({exc})") from None
    n_ch = sum(len(c) for c in channels)
    if n_frames < 1 or frame_time <= 0 or values.size < n_frames * n_ch:
        raise FormatError(f"{where}: MOTION holds {values.size} values, expected {n_frames} frames × {n_ch} channels")
    return BvhData(tuple(names), tuple(parents), np.array(offsets), tuple(channels), values[: n_frames * n_ch].reshape(n_frames, n_ch), frame_time)


_AXIS_ROT = {"xrotation": rot_x, "yrotation": rot_y, "zrotation": rot_z}
_AXIS_POS = {"xposition": 0, "yposition": 1, "zposition": 2}


def bvh_positions(bvh: BvhData) -> np.ndarray:
    """Forward kinematics of a BVH: (F, J, 3) global joint positions, file units and axes.

    Each joint: p = p_parent + G_parent · offset (+ translation channels); G = G_parent · Π R_axis(θ) in channel order.
    """
    f = bvh.motion.shape[0]
    n = len(bvh.names)
    pos = np.zeros((f, n, 3))
    rot = np.zeros((f, n, 3, 3))
    col = 0
    for j in range(n):
        p = bvh.parents[j]
        g = np.broadcast_to(np.eye(3), (f, 3, 3)) if p < 0 else rot[:, p]
        local = np.broadcast_to(np.eye(3), (f, 3, 3)).copy()
        trans = np.broadcast_to(bvh.offsets[j], (f, 3)).copy()
        for ch in bvh.channels[j]:
            values = bvh.motion[:, col]
            col += 1
            if ch in _AXIS_ROT:
                local = local @ _AXIS_ROT[ch](np.radians(values))
            elif ch in _AXIS_POS:
                trans[:, _AXIS_POS[ch]] += values
        base = np.zeros((f, 3)) if p < 0 else pos[:, p]
        pos[:, j] = base + np.einsum("fij,fj->fi", g, trans)
        rot[:, j] = g @ local
    return pos


def load_bvh(path: str | os.PathLike, mapping: str | os.PathLike | None = None, rate: float | None = None) -> Motion:
    """A BVH file as a ``Motion`` (world Z up, metres).  ``rate`` resamples (default: the file's)."""
    path = Path(path)
    bvh = parse_bvh(read_text(path, FormatError, "BVH file", errors="replace"), str(path))
    points = bvh_positions(bvh)
    m = load_mapping(mapping) if mapping else default_mapping(list(bvh.names))
    joints = apply_mapping(list(bvh.names), points, m, str(path))
    up = m.up or "y"
    joints = to_z_up(joints, up)
    scale = m.scale
    if scale is None:
        # BVH files are usually centimetres (CMU, Mixamo): a standing hip higher than 5 units is not metres
        hip_h = np.nanmedian(joints[:, J.SpineBase, 2] - np.nanmin(joints[..., 2], axis=1))
        scale = 0.01 if np.isfinite(hip_h) and hip_h > 5.0 else 1.0
    joints = complete_skeleton(joints * scale)
    times = np.arange(points.shape[0]) * bvh.frame_time
    return _finish(times, joints, 1.0 / bvh.frame_time, path.name, rate)


def load_c3d(path: str | os.PathLike, mapping: str | os.PathLike | None = None, rate: float | None = None) -> Motion:
    """A C3D capture (``tracking.io.c3d``) as a ``Motion``: joint-centre points, or markers averaged per the mapping (world Z up, metres)."""
    labels, points, file_rate, _ = read_c3d_points(path)
    m = load_mapping(mapping) if mapping else default_mapping(labels)
    joints = apply_mapping(labels, points, m, str(path))
    joints = to_z_up(joints, m.up or "z") * (m.scale if m.scale is not None else 1.0)
    times = np.arange(points.shape[0]) / file_rate
    return _finish(times, complete_skeleton(joints), file_rate, Path(path).name, rate)


def read_c3d_points(path: str | os.PathLike) -> tuple[list[str], np.ndarray, float, float | None]:
    """(labels, points (T, M, 3) metres with NaN gaps, rate Hz, time origin s or None) of a C3D file, through
    ``tracking.io.c3d.read_c3d`` (py-c3d streaming the frames behind a size check; POINT:UNITS honoured; the origin is the clock time
    of the first frame when the file keeps one, ``REHABVR:TIME_ORIGIN``)."""
    from tracking.io.c3d import read_c3d

    data = read_c3d(path)
    if data.positions.ndim != 3 or data.positions.shape[1] == 0:
        raise FormatError(f"{path} holds no 3D points")
    positions = data.positions.copy()
    positions[np.all(positions == 0, axis=-1)] = np.nan  # some exporters write unseen markers as zeros
    return list(data.names), positions, float(data.rate), data.time_origin


def _finish(times: np.ndarray, joints: np.ndarray, file_rate: float, name: str, rate: float | None) -> Motion:
    """Build the Motion, resampling to ``rate`` when asked; height estimated from the head."""
    if rate is not None and abs(rate - file_rate) > 1e-9:
        new_t = np.arange(0.0, times[-1] + 1e-9, 1.0 / rate)
        flat = joints.reshape(joints.shape[0], -1)
        joints = np.stack([np.interp(new_t, times, flat[:, i]) for i in range(flat.shape[1])], axis=1).reshape(-1, N_JOINTS, 3)
        times, file_rate = new_t, rate
    head = np.nanmedian(joints[:, J.Head, 2]) if np.isfinite(joints[:, J.Head, 2]).any() else np.nan
    height = float(head / 0.92) if np.isfinite(head) and head > 0.5 else 1.75
    return Motion(times, joints, float(file_rate), name, height)
