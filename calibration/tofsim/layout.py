"""Where the operator puts things in the independent generator's lab, and the world frame that follows.

Sphere positions are drawn as docs/calibration.md §2 asks (1–3 on the
standard stand, 2 about 1 m along +X, 3 about 1 m to its left, 4+ anywhere
shared and at other heights); the world frame is then computed from them by
that page's definition.  Also drawn here: the hard scene's occluding board,
the robot's start-up frame and the effector's reported pose, the reference
system's frame and ball positions, and the headset's orientation samples.
Room frame unless a name says ``world``; metres, radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from calibration.settings import CalibrationSettings
from calibration.tofsim.geometry import Box, Primitive
from calibration.tofsim.lab import ROBOT_FRAME, Lab, yaw
from calibration.tofsim.targets import ball_on_stand, rotation_about, visible_fraction

#: Stand heights (ball centre above the floor, metres) of positions 4, 5, …
OTHER_STAND_HEIGHTS = (0.70, 1.32, 0.85, 1.20, 0.95)
#: Reference-system marker noise (Vicon-class), metres.
REFERENCE_MARKER_NOISE = 0.00015
#: Fraction of the ball the hard scene's board hides in its camera.
BOARD_COVER = 0.62


def pose(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r, t
    return out


def world_from_positions(p1: np.ndarray, p2: np.ndarray, p3: np.ndarray) -> np.ndarray:
    """(4, 4) T_room_world: origin on the floor under p1, X toward p2, Y toward p3 orthogonalised, Z = X × Y."""
    x = (p2 - p1) / np.linalg.norm(p2 - p1)
    y = (p3 - p1) - ((p3 - p1) @ x) * x
    y /= np.linalg.norm(y)
    return pose(np.column_stack([x, y, np.cross(x, y)]), [p1[0], p1[1], 0.0])


@dataclass(eq=False)
class Layout:
    """Everything placed in one generated lab (room frame, metres)."""

    positions: np.ndarray
    T_room_world: np.ndarray
    static_extra: list[Primitive] = field(default_factory=list)
    board: dict = field(default_factory=dict)


def _clear_of_frame(p: np.ndarray, margin: float) -> bool:
    """The point is inside the robot frame's footprint with ``margin`` to its posts."""
    hx, hy, _, _, angle = ROBOT_FRAME
    local = yaw(-angle) @ p
    return abs(local[0]) < hx - margin and abs(local[1]) < hy - margin


def sample_positions(lab: Lab, settings: CalibrationSettings, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) ball centres, every one fully in view of every camera (room frame)."""
    scene = lab.scene()
    r, h0 = settings.sphere_radius, settings.sphere_centre_height
    for _ in range(2000):
        p1 = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), h0])
        a = rng.uniform(-np.pi, np.pi)
        b = a + np.pi / 2 + np.radians(rng.uniform(-10, 10))
        pts = [p1, p1 + rng.uniform(0.9, 1.1) * np.array([np.cos(a), np.sin(a), 0]),
               p1 + rng.uniform(0.9, 1.1) * np.array([np.cos(b), np.sin(b), 0])]
        for i in range(n - 3):
            ang, rad = rng.uniform(-np.pi, np.pi), rng.uniform(0.3, 0.9)
            pts.append(np.array([rad * np.cos(ang), rad * np.sin(ang), OTHER_STAND_HEIGHTS[i % len(OTHER_STAND_HEIGHTS)]]))
        pts = np.array(pts[:n])
        if not all(_clear_of_frame(p, 0.35) for p in pts):
            continue
        if n > 1 and min(np.linalg.norm(pts[i] - pts[j]) for i in range(n) for j in range(i)) < 0.55:
            continue
        if all(visible_fraction(k, scene, p, r) > 0.995 for k in lab.kinects for p in pts):
            return pts
    raise RuntimeError("no set of sphere positions visible from every camera")


def occluding_board(lab: Lab, positions: np.ndarray, radius: float, rng: np.random.Generator) -> tuple[list[Primitive], dict]:
    """A board standing on the floor between one camera and one position, hiding BOARD_COVER of the ball there.

    The board's vertical edge crosses the ball's silhouette where a chord leaves BOARD_COVER of the disc
    behind it (segment area ρ²(acos x − x√(1 − x²)), x = 0.19 for 62 %).  Positions 4+ are tried first
    (1–3 define the world); the board must leave every other ball in every camera in view.
    """
    order = list(range(len(positions) - 1, 2, -1)) + [2, 1, 0]
    for j in order:
        for cam in rng.permutation(len(lab.kinects)):
            k = lab.kinects[cam]
            ball = positions[j]
            span = k.centre - ball
            dist = float(np.linalg.norm(span))
            q = ball + 0.45 * span
            normal = np.array([span[0], span[1], 0.0])
            normal /= np.linalg.norm(normal)
            side = np.cross([0, 0, 1.0], normal)
            rho = radius * (dist - 0.45 * dist) / dist
            edge = 0.19 * rho * (1 if rng.random() < 0.5 else -1)
            top = q[2] + 0.35
            centre = q + side * (edge - np.sign(edge) * 0.25)
            centre[2] = top / 2
            board = Box(centre, np.column_stack([side, [0, 0, 1.0], normal]), [0.25, top / 2, 0.009], materials=("wood",), tag="board")
            scene = lab.scene([board])
            hidden = visible_fraction(k, scene, positions[j], radius)
            if not 0.2 < hidden < 0.6:
                continue
            if all(visible_fraction(kk, scene, positions[p], radius) > 0.98 for c, kk in enumerate(lab.kinects)
                   for p in range(len(positions)) if (c, p) != (cam, j)):
                return [board], {"camera": k.name, "position": j + 1, "visible_fraction": hidden}
    raise RuntimeError("hard scene: no place for the occluding board that hides one ball in one camera only")


def robot_poses(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """T_room_robot (the effector's pose at robot start-up) and T_robot_effector (the pose it reports at capture)."""
    t_room_robot = pose(yaw(rng.uniform(-np.pi, np.pi)), [rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.95, 1.1)])
    tilt = rotation_about([np.cos(a := rng.uniform(0, 2 * np.pi)), np.sin(a), 0], np.radians(rng.uniform(0, 4)))
    t_robot_eff = pose(tilt @ yaw(np.radians(rng.uniform(-30, 30))), [rng.uniform(-0.25, 0.25), rng.uniform(-0.25, 0.25), rng.uniform(-0.1, 0.15)])
    return t_room_robot, t_robot_eff


def reference_layout(lab: Lab, n: int, radius: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference-ball centres (n, 3) room, marker directions (n, 5, 3) unit, and T_world_reference's draw (4, 4)."""
    scene = lab.scene()
    heights = (0.85, 1.30, 1.05, 1.18, 0.92, 1.4)
    # a crowded lab can need many draws (the first 2000 are those of earlier versions: same seed, same lab)
    for _ in range(20000):
        pts = []
        for i in range(n):
            ang, rad = rng.uniform(-np.pi, np.pi), rng.uniform(0.0, 0.9)
            pts.append([rad * np.cos(ang), rad * np.sin(ang), heights[i % len(heights)]])
        pts = np.array(pts)
        if not all(_clear_of_frame(p, 0.4) for p in pts):
            continue
        if min(np.linalg.norm(pts[i] - pts[j]) for i in range(n) for j in range(i)) < 0.5:
            continue
        if all(visible_fraction(k, scene, p, radius) > 0.995 for k in lab.kinects for p in pts):
            break
    else:
        raise RuntimeError("no set of reference-ball positions visible from every camera")
    dirs = []
    for _ in range(n):
        d = []
        while len(d) < 5:
            z = rng.uniform(0.15, 0.95)
            a = rng.uniform(0, 2 * np.pi)
            c = np.array([np.sqrt(1 - z * z) * np.cos(a), np.sqrt(1 - z * z) * np.sin(a), z])
            if all(c @ e < np.cos(np.radians(35)) for e in d):
                d.append(c)
        dirs.append(d)
    tilt = rotation_about([1.0, 0.0, 0.0], np.radians(rng.normal(0, 0.3)))
    t_world_ref = pose(tilt @ yaw(rng.uniform(-np.pi, np.pi)), [rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-0.3, 0.3)])
    return pts, np.array(dirs), t_world_ref


def headset_samples(rng: np.random.Generator, n: int = 90) -> tuple[np.ndarray, float]:
    """(n, 4) quaternions (w, x, y, z) of R_earth_head while the headset is held level facing world +X, and θ0 (rad).

    The IMU filter's earth frame has z up and an arbitrary heading θ0, so R_earth_head = Rz(θ0) · R_world_head;
    the hand holding the headset wavers by ~0.15° in heading and ~1° in tilt.
    """
    theta0 = rng.uniform(-np.pi, np.pi)
    # facing +X: forward (−z_H) = +X_W, up (+y_H) = +Z_W, right (+x_H) = −Y_W
    facing = np.column_stack([[0, -1.0, 0], [0, 0, 1.0], [-1.0, 0, 0]])
    tremor = Rotation.from_euler("zyx", np.column_stack([rng.normal(0, np.radians(0.15), n),
                                                         np.radians(0.8) * np.sin(np.linspace(0, 3, n)) + rng.normal(0, np.radians(0.1), n),
                                                         rng.normal(0, np.radians(0.5), n)]))
    r_earth_head = Rotation.from_matrix(yaw(theta0)) * tremor * Rotation.from_matrix(facing)
    q = r_earth_head.as_quat()  # x, y, z, w
    return np.column_stack([q[:, 3], q[:, :3]]), theta0


def reference_markers(centres_world: np.ndarray, dirs: np.ndarray, sphere_radius: float, t_world_ref: np.ndarray,
                      rng: np.random.Generator) -> np.ndarray:
    """(n, 5, 3) reference-system marker positions in the reference frame, with the system's noise."""
    world = centres_world[:, None, :] + dirs * sphere_radius
    t_ref_world = np.linalg.inv(t_world_ref)
    ref = world @ t_ref_world[:3, :3].T + t_ref_world[:3, 3]
    return ref + rng.normal(0, REFERENCE_MARKER_NOISE, ref.shape)


def ball_prims(positions: np.ndarray, radius: float, material: str) -> list[list[Primitive]]:
    """The ball on its stand at each position."""
    return [ball_on_stand(p, radius, material) for p in positions]
