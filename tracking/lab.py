"""The thesis lab as data: the one place that says where the furniture, the crate, the subject and the robot are.

World frame W: Z up, metres, origin on the floor at the centre of the capture
square (thesis §3.1: four Kinect v2 on the corners of a 3 m square, 1.85 m
high).  The subject starts at ``SUBJECT_START`` facing ``SUBJECT_FACING``
(+X), so for the default start spot the subject frame of ``tracking.sim`` and
the world coincide.  The lifting exercises (§3.3.1) take the crate from a
75 cm table or the floor and put it on a 1.30 m shelf in front of the
subject: ``SHELF`` stands in front, one table on each side (``TABLE_LEFT``,
``TABLE_RIGHT``), leaving the front-right floor free for the floor lift, and
no place the crate is taken from lies under the shelf board.

The crate (the cable robot's effector, a milk crate; §2.4.3) has its frame at
the midpoint of its two handle bars — the robot's effector point — with the
bars along the crate's ±y axis (left/right hands of a subject facing the
crate's +x), ``HANDLE_HEIGHT`` above the crate's bottom.  A crate resting on
a surface of height h therefore has its handle midpoint at h + HANDLE_HEIGHT.

Pure data and tiny helpers (numpy only); the simulator, the asset builder,
the scene and the robot simulator all read these numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# --- capture square and room (thesis §3.1) -----------------------------------------------------
#: Side of the square the four sensors stand on, metres.
SENSOR_SQUARE_SIDE = 3.0
#: Sensor (lens) height above the floor, metres.
SENSOR_HEIGHT = 1.85

# --- the subject --------------------------------------------------------------------------------
#: Where the subject stands at the start of every exercise (world x, y, metres): the centre of the square.
SUBJECT_START = (0.0, 0.0)
#: World yaw the subject faces at the start, radians (0 = +X, toward the shelf).
SUBJECT_FACING = 0.0

# --- the crate (milk crate, the robot's effector) -------------------------------------------------
#: Outer size of the crate body: x (depth, toward the subject's front), y (between the handle faces), z (height), metres.
CRATE_SIZE = (0.36, 0.30, 0.28)
#: The handle bars stand this far out of the ±y faces, metres.
HANDLE_OFFSET = 0.02
#: Half the distance between the handle bars, metres (the hands are 2 × this apart).
HANDLE_HALF_SPACING = CRATE_SIZE[1] / 2 + HANDLE_OFFSET
#: The handle bars are this far below the rim (where a milk crate's hand slots are), metres.
CRATE_HANDLE_DROP = 0.06
#: Height of the handle midpoint (the effector point, the crate frame's origin) above the crate's bottom, metres.
HANDLE_HEIGHT = CRATE_SIZE[2] - CRATE_HANDLE_DROP

# --- furniture (thesis §3.3.1: a 75 cm table, a 1.30 m shelf, the floor) ------------------------------
TABLE_HEIGHT = 0.75
SHELF_HEIGHT = 1.30
FLOOR_HEIGHT = 0.0


@dataclass(frozen=True)
class Support:
    """A horizontal surface the crate can rest on: a table top or a shelf board (world, metres).

    height : top of the surface above the floor
    x_min, x_max, y_min, y_max : axis-aligned footprint of the surface
    """

    name: str
    height: float
    x_min: float
    x_max: float
    y_min: float
    y_max: float

    @property
    def centre(self) -> tuple[float, float]:
        """(x, y) centre of the footprint, metres."""
        return ((self.x_min + self.x_max) / 2, (self.y_min + self.y_max) / 2)

    @property
    def size(self) -> tuple[float, float]:
        """(x, y) extent of the footprint, metres."""
        return (self.x_max - self.x_min, self.y_max - self.y_min)

    def contains(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(..., 2) world points → (...,) bool: inside the footprint shrunk by ``margin`` metres."""
        xy = np.asarray(xy, dtype=np.float64)
        return ((xy[..., 0] >= self.x_min + margin) & (xy[..., 0] <= self.x_max - margin)
                & (xy[..., 1] >= self.y_min + margin) & (xy[..., 1] <= self.y_max - margin))

    def as_shelf(self) -> tuple[float, float, float, float, float]:
        """The robot's virtual-shelf tuple (height, x_min, x_max, y_min, y_max), metres."""
        return (self.height, self.x_min, self.x_max, self.y_min, self.y_max)


#: The 1.30 m shelf in front of the subject: a narrow stand whose single board takes one crate.
SHELF = Support("shelf", SHELF_HEIGHT, 0.42, 0.80, -0.16, 0.16)
#: The 75 cm tables on the subject's left (front-left to left) and right (beside and behind the right hand).
TABLE_LEFT = Support("table_left", TABLE_HEIGHT, -0.15, 0.80, 0.26, 0.95)
TABLE_RIGHT = Support("table_right", TABLE_HEIGHT, -0.75, 0.08, -0.98, -0.41)
TABLES = (TABLE_LEFT, TABLE_RIGHT)
#: Every raised surface, as the robot renders them (virtual shelves).
SUPPORTS = (TABLE_LEFT, TABLE_RIGHT, SHELF)
#: Thickness of the table tops and shelf board, metres (their top face is at the support's height).
BOARD_THICKNESS = 0.03


@dataclass(frozen=True)
class CrateSpot:
    """Where the crate rests for a task: handle midpoint (x, y) world m, crate yaw degrees, the surface under it."""

    name: str
    x: float
    y: float
    yaw_deg: float
    surface: str  # a Support name, or "floor"

    @property
    def height(self) -> float:
        """Height of the supporting surface, metres."""
        return FLOOR_HEIGHT if self.surface == "floor" else support(self.surface).height

    @property
    def handle_point(self) -> tuple[float, float, float]:
        """World handle midpoint of the crate resting here: (x, y, surface height + HANDLE_HEIGHT), metres."""
        return (self.x, self.y, self.height + HANDLE_HEIGHT)


#: Crate places of the lifting exercises (thesis §3.3.1), for a subject at SUBJECT_START facing SUBJECT_FACING.
CRATE_SPOTS: dict[str, CrateSpot] = {
    "shelf": CrateSpot("shelf", 0.61, 0.0, 0.0, "shelf"),                    # on the 1.30 m shelf, straight ahead
    "table_front": CrateSpot("table_front", 0.32, 0.54, 40.0, "table_left"),  # 75 cm, ahead and a little to the left
    "floor_front": CrateSpot("floor_front", 0.38, -0.50, -45.0, "floor"),     # the floor, ahead and a little to the right
    "table_left": CrateSpot("table_left", 0.14, 0.62, 70.0, "table_left"),    # 75 cm, at the subject's left
    "table_right": CrateSpot("table_right", -0.10, -0.63, -80.0, "table_right"),  # 75 cm, at the subject's right
}

# --- the cable robot's frame ----------------------------------------------------------------------
#: Side of the robot's aluminium cube (centred on the capture square, standing on the floor), metres.
ROBOT_FRAME_SIDE = 2.4
#: Heights of the two winch rows (lower and upper corners of the cube), metres.
WINCH_HEIGHTS = (0.25, ROBOT_FRAME_SIDE - 0.25)
#: The winches' cable exits sit this far in from the frame's vertical corner posts, along the diagonal, metres.
WINCH_INSET = 0.19


def support(name: str) -> Support:
    """The support called ``name`` (``KeyError`` if none)."""
    for s in SUPPORTS:
        if s.name == name:
            return s
    raise KeyError(name)


def winch_exits() -> np.ndarray:
    """(8, 3) cable exits of the robot's winches, world m: for z in WINCH_HEIGHTS, y in (−, +), x in (−, +)."""
    h = ROBOT_FRAME_SIDE / 2 - WINCH_INSET / math.sqrt(2.0)
    return np.array([[x, y, z] for z in WINCH_HEIGHTS for y in (-h, h) for x in (-h, h)], dtype=np.float64)


def crate_corners(x: float, y: float, yaw_deg: float) -> np.ndarray:
    """(4, 2) world x, y of the crate body's footprint corners for a handle midpoint at (x, y), yawed ``yaw_deg``."""
    hx, hy = CRATE_SIZE[0] / 2, CRATE_SIZE[1] / 2
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    # p_W = R_z(yaw) · p_crate + (x, y)
    return local @ np.array([[c, s], [-s, c]]) + (x, y)


def crate_anchors() -> np.ndarray:
    """(8, 3) corners of the crate body in the crate frame (handle midpoint origin), metres: cable attachment points."""
    hx, hy = CRATE_SIZE[0] / 2, CRATE_SIZE[1] / 2
    z0, z1 = -HANDLE_HEIGHT, CRATE_HANDLE_DROP
    return np.array([[x, y, z] for z in (z0, z1) for y in (-hy, hy) for x in (-hx, hx)], dtype=np.float64)
