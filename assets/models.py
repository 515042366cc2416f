"""Geometry of the lab, the milk crate and the avatar, built from primitives (lab frame: Z up, metres).

Used only by ``assets/build_assets.py``.  Every number of the lab's layout
comes from ``tracking.lab`` (the one description of the lab): the four
sensors stand at the corners of a 3 m square, 1.85 m high, looking at its
centre (thesis §3.1, figure 3.1); the cable robot's frame (2.4 m cube, a
winch at each of its eight corners) stands inside it; the 1.30 m shelf in
front of the subject and the two 75 cm tables beside them (§3.3.1) are built
on the footprints of ``tracking.lab.SUPPORTS``, their top faces at the
supports' heights.  Parts are grouped by material so the whole room draws in
a handful of calls.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scene.primitives import Geometry, box, cylinder, merge, segment_pose, sphere
from tracking import lab
from tracking.skeleton import JOINT_INDEX, N_JOINTS

ROOM = (7.0, 6.0, 2.8)            # x, y, height, metres; centred on the capture square
WALL_T = 0.12
SENSOR_SQUARE = lab.SENSOR_SQUARE_SIDE   # side of the square the sensors stand on, metres (thesis §3.1)
SENSOR_HEIGHT = lab.SENSOR_HEIGHT        # lens height, metres
ROBOT_FRAME = lab.ROBOT_FRAME_SIDE       # cable-robot frame: cube side, metres
SHELF_HEIGHTS = tuple(sorted({s.height for s in lab.SUPPORTS}))   # exercise surface heights, metres (0.75, 1.30)
CRATE_SIZE = lab.CRATE_SIZE              # milk crate outer size x (depth), y (between the handle faces), z, metres
HANDLE_OFFSET = lab.HANDLE_OFFSET        # handle bars stand this far out of the ±y faces, metres
CRATE_HANDLE_DROP = lab.CRATE_HANDLE_DROP  # handle bars are this far below the rim, metres
LEG = 0.04                               # table and shelf legs: square section, metres
LEG_INSET = 0.05                         # legs stand this far inside the footprint's corners, metres


@dataclass
class Parts:
    """Geometry grouped by material name."""

    groups: dict[str, list[Geometry]] = field(default_factory=dict)

    def add(self, material: str, g: Geometry) -> None:
        self.groups.setdefault(material, []).append(g)

    def merged(self) -> dict[str, Geometry]:
        return {k: merge(v) for k, v in self.groups.items()}


def _pose(t=(0, 0, 0), yaw: float = 0.0) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    p = np.eye(4)
    p[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    p[:3, 3] = t
    return p


def wall(length: float, height: float, openings: list[tuple[float, float, float, float]], uv_scale: float) -> list[Geometry]:
    """A wall along +x from 0 to length (thickness along y, centred), minus rectangular openings (u0, u1, z0, z1)."""
    cuts = sorted({0.0, length, *[o[0] for o in openings], *[o[1] for o in openings]})
    parts = []
    for u0, u1 in zip(cuts[:-1], cuts[1:]):
        spans = [(0.0, height)]
        for o in openings:
            if o[0] <= u0 and u1 <= o[1]:
                spans = [s for a, b in spans for s in ((a, min(b, o[2])), (max(a, o[3]), b)) if s[1] - s[0] > 1e-6]
        for z0, z1 in spans:
            parts.append(box((u1 - u0, WALL_T, z1 - z0), ((u0 + u1) / 2, 0, (z0 + z1) / 2), uv_scale=uv_scale))
    return parts


def build_lab() -> dict[str, Geometry]:
    """The rehabilitation lab, grouped by material: floor, wall, ceiling, wood, metal, glass, dark, panel."""
    P = Parts()
    rx, ry, rh = ROOM
    P.add("floor", box((rx, ry, 0.02), (0, 0, -0.01), uv_scale=1 / 1.2))
    P.add("ceiling", box((rx, ry, 0.02), (0, 0, rh + 0.01), uv_scale=0.5))
    windows = [(1.0, 2.2, 0.9, 2.1), (3.4, 4.6, 0.9, 2.1), (5.0, 6.2, 0.9, 2.1)]
    door = (2.2, 3.1, 0.0, 2.1)
    walls = [  # (pose of the wall's start, length, openings)
        (_pose((-rx / 2, -ry / 2 - WALL_T / 2, 0)), rx, windows),
        (_pose((rx / 2, ry / 2 + WALL_T / 2, 0), np.pi), rx, []),
        (_pose((rx / 2 + WALL_T / 2, -ry / 2, 0), np.pi / 2), ry, [door]),
        (_pose((-rx / 2 - WALL_T / 2, ry / 2, 0), -np.pi / 2), ry, [(1.8, 3.0, 0.9, 2.1)]),
    ]
    for pose, length, openings in walls:
        for g in wall(length, rh, openings, uv_scale=0.5):
            P.add("wall", g.transformed(pose))
        for u0, u1, z0, z1 in openings:
            if z0 > 0:  # window: glass pane and a frame
                P.add("glass", box((u1 - u0, 0.01, z1 - z0), ((u0 + u1) / 2, 0, (z0 + z1) / 2)).transformed(pose))
                for g in (box((u1 - u0, WALL_T + 0.02, 0.05), ((u0 + u1) / 2, 0, z0)), box((u1 - u0, WALL_T + 0.02, 0.05), ((u0 + u1) / 2, 0, z1)),
                          box((0.05, WALL_T + 0.02, z1 - z0), (u0, 0, (z0 + z1) / 2)), box((0.05, WALL_T + 0.02, z1 - z0), (u1, 0, (z0 + z1) / 2)),
                          box((0.03, 0.03, z1 - z0), ((u0 + u1) / 2, 0, (z0 + z1) / 2))):
                    P.add("metal", g.transformed(pose))
            else:  # door: a wooden leaf slightly open-looking inset, and a handle
                P.add("wood", box((u1 - u0 - 0.02, 0.04, z1 - 0.01), ((u0 + u1) / 2, 0.03, (z1 - 0.01) / 2), uv_scale=1.0).transformed(pose))
                P.add("metal", box((0.14, 0.05, 0.025), (u1 - 0.12, 0.08, 1.0)).transformed(pose))
    # ceiling light panels
    for x in (-1.8, 0.0, 1.8):
        for y in (-1.5, 1.5):
            P.add("panel", box((1.2, 0.3, 0.02), (x, y, rh - 0.01)))
    # the exercise furniture (tracking.lab): tables and the shelf, their top faces at the supports' heights
    for support in lab.SUPPORTS:
        _support(P, support, shelf=support in (lab.SHELF,))
    _robot_frame(P)
    for k, (x, y) in enumerate([(1, 1), (-1, 1), (-1, -1), (1, -1)]):
        _sensor_stand(P, np.array([x, y]) * SENSOR_SQUARE / 2, k)
    return P.merged()


def _support(P: Parts, s: lab.Support, shelf: bool) -> None:
    """A table (top and four legs) or the shelf stand (a board on four posts, a storage board low down) on ``s``'s footprint."""
    (cx, cy), (sx, sy) = s.centre, s.size
    t = lab.BOARD_THICKNESS
    P.add("wood", box((sx, sy, t), (cx, cy, s.height - t / 2), uv_scale=1.0))
    post = s.height - t
    for x in (s.x_min + LEG_INSET, s.x_max - LEG_INSET):
        for y in (s.y_min + LEG_INSET, s.y_max - LEG_INSET):
            P.add("metal", box((LEG, LEG, post), (x, y, post / 2)))
    if shelf:  # a low storage board ties the posts together (nothing is lifted from it)
        P.add("wood", box((sx - 0.02, sy - 0.02, 0.02), (cx, cy, 0.15), uv_scale=1.0))


def _robot_frame(P: Parts) -> None:
    """Aluminium-profile cube with a winch (motor box + cable drum) at each of its eight corners."""
    h = ROBOT_FRAME / 2
    s, t = ROBOT_FRAME, 0.08
    for x in (-h, h):
        for y in (-h, h):
            P.add("metal", box((t, t, s), (x, y, s / 2)))
    for z in (t / 2, s - t / 2):
        for y in (-h, h):
            P.add("metal", box((s, t, t), (0, y, z)))
        for x in (-h, h):
            P.add("metal", box((t, s, t), (x, 0, z)))
    for x in (-h, h):
        for y in (-h, h):
            for z in (0.25, s - 0.25):
                inward = np.array([-np.sign(x), -np.sign(y), 0.0]) / np.sqrt(2)
                c = np.array([x, y, z]) + inward * 0.12
                P.add("dark", box((0.14, 0.14, 0.12), tuple(c)))
                drum = cylinder(0.05, 0.1, segments=16)
                P.add("metal", drum.transformed(segment_pose(c + inward * 0.07 - [0, 0, 0.05], c + inward * 0.07 + [0, 0, 0.05])))


def _sensor_stand(P: Parts, xy: np.ndarray, k: int) -> None:
    """A tripod stand with a Kinect-like sensor at ``SENSOR_HEIGHT``, looking at the square's centre."""
    yaw = float(np.arctan2(-xy[1], -xy[0]))
    pose = _pose((xy[0], xy[1], 0), yaw)
    P.add("dark", cylinder(0.015, SENSOR_HEIGHT - 0.04, segments=10).transformed(pose))
    for a in (0, 2 * np.pi / 3, 4 * np.pi / 3):
        foot = np.array([0.35 * np.cos(a), 0.35 * np.sin(a), 0.0])
        P.add("dark", cylinder(0.01, 0.1, segments=8, caps=False).transformed(pose @ segment_pose((0, 0, 0.55), foot)
                                                                              @ np.diag([1, 1, np.linalg.norm(foot - [0, 0, 0.55]) / 0.1, 1])))
    # sensor body: 25 cm wide, facing +x of the stand frame (toward the centre)
    P.add("dark", box((0.066, 0.25, 0.045), (0, 0, SENSOR_HEIGHT)).transformed(pose))
    P.add("glass", box((0.004, 0.18, 0.02), (0.034, 0, SENSOR_HEIGHT)).transformed(pose))


def build_crate() -> dict[str, Geometry]:
    """Milk crate with two handle bars; origin = the midpoint between the handles = the robot's effector point.

    The handle bars run along x on the ±y faces, y = ±(size_y/2 + HANDLE_OFFSET) = ±0.17 m, at z = 0,
    CRATE_HANDLE_DROP below the rim (where a milk crate's hand slots are): the body spans
    z = −HANDLE_HEIGHT … +CRATE_HANDLE_DROP (``tracking.lab``).  tracking.sim puts the hands at ±0.17 m along
    the crate's y axis about the same point, so the avatar's hands close on the bars.
    """
    sx, sy, sz = CRATE_SIZE
    t = 0.012
    zc = CRATE_HANDLE_DROP - sz / 2  # centre of the body
    P = Parts()
    P.add("crate", box((sx, sy, t), (0, 0, zc - sz / 2 + t / 2)))
    P.add("crate", box((sx, t, sz), (0, -sy / 2 + t / 2, zc)))
    P.add("crate", box((sx, t, sz), (0, sy / 2 - t / 2, zc)))
    P.add("crate", box((t, sy, sz), (-sx / 2 + t / 2, 0, zc)))
    P.add("crate", box((t, sy, sz), (sx / 2 - t / 2, 0, zc)))
    top = zc + sz / 2
    for y in (-sy / 2 + 0.015, sy / 2 - 0.015):
        P.add("crate_rim", box((sx, 0.03, 0.03), (0, y, top - 0.015)))
    for x in (-sx / 2 + 0.015, sx / 2 - 0.015):
        P.add("crate_rim", box((0.03, sy, 0.03), (x, 0, top - 0.015)))
    for y in (-1, 1):
        bar = cylinder(0.014, sx * 0.6, segments=14)
        hy = y * (sy / 2 + HANDLE_OFFSET)
        P.add("handle", bar.transformed(segment_pose((-sx * 0.3, hy, 0.0), (sx * 0.3, hy, 0.0))))
        for x in (-sx * 0.3, sx * 0.3):
            P.add("handle", box((0.02, HANDLE_OFFSET + 0.01, 0.02), (x, y * (sy / 2 + HANDLE_OFFSET / 2), 0.0)))
    return P.merged()


# --- avatar -------------------------------------------------------------------------------------------------

def _j(name: str) -> int:
    return JOINT_INDEX[name]


def avatar_rest() -> np.ndarray:
    """(25, 3) rest pose of a 1.75 m subject: T-pose facing +Y, the subject's left at −X, feet on the floor."""
    r = np.zeros((N_JOINTS, 3))
    mid = {"SpineBase": (0, 0, 0.98), "SpineMid": (0, -0.01, 1.22), "SpineShoulder": (0, -0.02, 1.45),
           "Neck": (0, -0.01, 1.53), "Head": (0, 0.0, 1.66)}
    for k, v in mid.items():
        r[_j(k)] = v
    for side, sgn in (("Left", -1), ("Right", 1)):
        r[_j("Shoulder" + side)] = (sgn * 0.18, -0.02, 1.43)
        r[_j("Elbow" + side)] = (sgn * 0.46, -0.02, 1.43)
        r[_j("Wrist" + side)] = (sgn * 0.71, -0.02, 1.43)
        r[_j("Hand" + side)] = (sgn * 0.78, -0.02, 1.43)
        r[_j("HandTip" + side)] = (sgn * 0.87, -0.02, 1.43)
        r[_j("Thumb" + side)] = (sgn * 0.76, 0.04, 1.42)
        r[_j("Hip" + side)] = (sgn * 0.09, 0.0, 0.93)
        r[_j("Knee" + side)] = (sgn * 0.10, 0.01, 0.50)
        r[_j("Ankle" + side)] = (sgn * 0.10, -0.02, 0.09)
        r[_j("Foot" + side)] = (sgn * 0.11, 0.12, 0.03)
    return r


#: Atlas quadrants of the avatar texture (u0, v0): shirt, trousers, skin, shoes; each 0.5 × 0.5.
ATLAS = {"shirt": (0.0, 0.5), "trousers": (0.5, 0.5), "skin": (0.0, 0.0), "shoes": (0.5, 0.0)}


def _loft(a, b, radii: np.ndarray, segments: int, ref, atlas: str, extend=(0.0, 0.0)) -> Geometry:
    """Tube from a to b through elliptical rings; radii (k, 2) along the tube (across ``ref``, across the other axis)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    length = np.linalg.norm(axis)
    z = axis / length
    x = np.asarray(ref, float) - z * (np.asarray(ref, float) @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    k = len(radii)
    ts = np.linspace(-extend[0] / length, 1 + extend[1] / length, k)
    ang = np.linspace(0, 2 * np.pi, segments + 1)
    pos, nrm, uvs = [], [], []
    u0, v0 = ATLAS[atlas]
    for i, t in enumerate(ts):
        rx, ry = radii[i]
        c = a + axis * t
        for th in ang:
            d = np.cos(th) * x * rx + np.sin(th) * y * ry
            n = np.cos(th) * x / max(rx, 1e-6) + np.sin(th) * y / max(ry, 1e-6)
            pos.append(c + d)
            nrm.append(n / np.linalg.norm(n))
            uvs.append((u0 + 0.02 + 0.46 * th / (2 * np.pi), v0 + 0.02 + 0.46 * i / (k - 1)))
    cols = segments + 1
    idx = []
    for i in range(k - 1):
        for s in range(segments):
            p = i * cols + s
            idx += [(p, p + 1, p + cols + 1), (p, p + cols + 1, p + cols)]
    from scene.primitives import _fix_winding

    return _fix_winding(Geometry(np.array(pos), np.array(nrm), np.array(uvs), np.array(idx)))


def _ellipsoid(centre, radii, atlas: str, rings: int = 12, segments: int = 16) -> Geometry:
    g = sphere(1.0, rings, segments)
    u0, v0 = ATLAS[atlas]
    pos = g.positions * radii + centre
    nrm = g.normals / np.asarray(radii)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    uv = np.asarray(ATLAS[atlas]) + 0.02 + 0.46 * g.uvs
    del u0, v0
    return Geometry(pos, nrm, uv, g.indices)


def build_avatar() -> tuple[np.ndarray, Geometry, np.ndarray]:
    """The avatar in its rest pose: (rest (25, 3), geometry, owner (N,) joint of each vertex)."""
    rest = avatar_rest()
    parts: list[tuple[Geometry, np.ndarray]] = []

    def add(g: Geometry, owner) -> None:
        parts.append((g, np.broadcast_to(np.asarray(owner), (len(g.positions),)).copy()))

    def tube(j0: str, j1: str, radii, atlas: str, owner: str | None = None, ref=(0, 1, 0), extend=(0.03, 0.03), segments=14):
        add(_loft(rest[_j(j0)], rest[_j(j1)], np.asarray(radii, float), segments, ref, atlas, extend), _j(owner or j0))

    # torso: two lofts owned by SpineBase and SpineMid so the back bends at SpineMid
    tube("SpineBase", "SpineMid", [(0.17, 0.11), (0.165, 0.105), (0.15, 0.10), (0.14, 0.095), (0.14, 0.095)], "trousers",
         ref=(1, 0, 0), extend=(0.1, 0.0), segments=18)
    tube("SpineMid", "SpineShoulder", [(0.14, 0.095), (0.155, 0.105), (0.17, 0.11), (0.18, 0.105), (0.15, 0.09), (0.06, 0.05)], "shirt",
         ref=(1, 0, 0), extend=(0.0, 0.04), segments=18)
    tube("SpineShoulder", "Neck", [(0.055, 0.055)] * 3, "skin", ref=(1, 0, 0), extend=(0.0, 0.03))
    add(_ellipsoid(rest[_j("Head")] + [0, 0.01, 0.0], (0.082, 0.095, 0.115), "skin"), _j("Neck"))
    for side in ("Left", "Right"):
        tube("Shoulder" + side, "Elbow" + side, [(0.055, 0.055), (0.05, 0.05), (0.045, 0.045), (0.04, 0.04), (0.04, 0.04)], "shirt", extend=(0.05, 0.02))
        tube("Elbow" + side, "Wrist" + side, [(0.04, 0.04), (0.038, 0.036), (0.032, 0.03), (0.027, 0.024)], "skin", extend=(0.02, 0.01))
        tube("Wrist" + side, "Hand" + side, [(0.025, 0.018), (0.04, 0.015), (0.045, 0.014)], "skin", ref=(0, 1, 0), extend=(0.01, 0.0))
        tube("Hand" + side, "HandTip" + side, [(0.045, 0.014), (0.042, 0.012), (0.03, 0.01), (0.01, 0.006)], "skin", ref=(0, 1, 0), extend=(0.0, 0.0))
        tube("Wrist" + side, "Thumb" + side, [(0.012, 0.012), (0.01, 0.01), (0.005, 0.005)], "skin", owner="Wrist" + side,
             ref=(0, 0, 1), extend=(-0.02, 0.0), segments=8)
        tube("Hip" + side, "Knee" + side, [(0.085, 0.085), (0.075, 0.075), (0.062, 0.062), (0.052, 0.052)], "trousers", extend=(0.06, 0.03))
        tube("Knee" + side, "Ankle" + side, [(0.052, 0.052), (0.05, 0.05), (0.038, 0.038), (0.032, 0.032)], "trousers", extend=(0.02, 0.0))
        ankle, foot = rest[_j("Ankle" + side)], rest[_j("Foot" + side)]
        heel = np.array([foot[0], ankle[1] - 0.06, 0.045])
        toe = np.array([foot[0], foot[1] + 0.08, 0.03])
        add(_loft(heel, toe, np.array([(0.045, 0.04), (0.05, 0.045), (0.05, 0.035), (0.04, 0.025), (0.01, 0.01)]), 12, (1, 0, 0), "shoes"),
            _j("Ankle" + side))
        add(_loft(ankle + [0, 0, 0.03], heel + [0, 0.04, 0], np.array([(0.034, 0.034), (0.045, 0.045)]), 12, (1, 0, 0), "shoes"), _j("Ankle" + side))
    geo = merge([g for g, _ in parts])
    owner = np.concatenate([o for _, o in parts])
    return rest, geo, owner
