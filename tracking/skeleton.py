"""The Kinect v2 body model: 25 joints, their tree, bones, mirror map and frames.

Joint indices follow the Kinect SDK ``JointType`` enumeration, so a row of a
``(25, 3)`` array is the joint of the same SDK number.  The parent tree is
rooted at SpineBase; fusion walks it from the root so each joint's bone-length
constraint can use its already-fused parent (thesis §2.3.2, figure 2.14).
A ``SkeletonFrame`` says which frame its positions are in:

- ``"kinect"``: Kinect camera space K (x to the sensor's left, y up, z forward), metres;
- ``"camera"``: OpenCV camera axes C (x right, y down, z forward), metres;
- ``"world"``: lab world W (Z up), metres;
- ``"depth"``: depth-image space, columns ``(u px, v px, depth m)``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from tracking.errors import FormatError


class Joint(enum.IntEnum):
    """Kinect v2 SDK ``JointType`` order."""

    SpineBase = 0
    SpineMid = 1
    Neck = 2
    Head = 3
    ShoulderLeft = 4
    ElbowLeft = 5
    WristLeft = 6
    HandLeft = 7
    ShoulderRight = 8
    ElbowRight = 9
    WristRight = 10
    HandRight = 11
    HipLeft = 12
    KneeLeft = 13
    AnkleLeft = 14
    FootLeft = 15
    HipRight = 16
    KneeRight = 17
    AnkleRight = 18
    FootRight = 19
    SpineShoulder = 20
    HandTipLeft = 21
    ThumbLeft = 22
    HandTipRight = 23
    ThumbRight = 24


N_JOINTS = 25
JOINT_NAMES: tuple[str, ...] = tuple(j.name for j in Joint)
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}

J = Joint
_PARENT_OF = {
    J.SpineMid: J.SpineBase,
    J.SpineShoulder: J.SpineMid,
    J.Neck: J.SpineShoulder,
    J.Head: J.Neck,
    J.ShoulderLeft: J.SpineShoulder,
    J.ElbowLeft: J.ShoulderLeft,
    J.WristLeft: J.ElbowLeft,
    J.HandLeft: J.WristLeft,
    J.HandTipLeft: J.HandLeft,
    J.ThumbLeft: J.WristLeft,
    J.ShoulderRight: J.SpineShoulder,
    J.ElbowRight: J.ShoulderRight,
    J.WristRight: J.ElbowRight,
    J.HandRight: J.WristRight,
    J.HandTipRight: J.HandRight,
    J.ThumbRight: J.WristRight,
    J.HipLeft: J.SpineBase,
    J.KneeLeft: J.HipLeft,
    J.AnkleLeft: J.KneeLeft,
    J.FootLeft: J.AnkleLeft,
    J.HipRight: J.SpineBase,
    J.KneeRight: J.HipRight,
    J.AnkleRight: J.KneeRight,
    J.FootRight: J.AnkleRight,
}

ROOT = int(J.SpineBase)
#: PARENT[j] is the parent joint of j; -1 for the root (SpineBase).
PARENT: np.ndarray = np.array([int(_PARENT_OF.get(j, -1)) for j in Joint], dtype=np.int64)
PARENT.setflags(write=False)

#: Bones as (parent, child) joint-index pairs, one per non-root joint, in JointType order of the child.
BONES: tuple[tuple[int, int], ...] = tuple((int(PARENT[c]), c) for c in range(N_JOINTS) if PARENT[c] >= 0)
BONE_NAMES: tuple[str, ...] = tuple(f"{JOINT_NAMES[p]}-{JOINT_NAMES[c]}" for p, c in BONES)
#: (24,) int64 — parent and child joint of each bone in ``BONES`` order, for vectorised indexing.
BONE_PARENTS: np.ndarray = np.array([p for p, _ in BONES], dtype=np.int64)
BONE_CHILDREN: np.ndarray = np.array([c for _, c in BONES], dtype=np.int64)
BONE_PARENTS.setflags(write=False)
BONE_CHILDREN.setflags(write=False)


def _breadth_first_order() -> tuple[int, ...]:
    order, frontier = [ROOT], [ROOT]
    while frontier:
        frontier = [c for p in frontier for c in range(N_JOINTS) if PARENT[c] == p]
        order.extend(frontier)
    return tuple(order)


#: Joints ordered so every parent comes before its children (root first).
TREE_ORDER: tuple[int, ...] = _breadth_first_order()


def _mirror_map() -> np.ndarray:
    mirror = np.arange(N_JOINTS)
    for name, i in JOINT_INDEX.items():
        for a, b in (("Left", "Right"), ("Right", "Left")):
            if name.endswith(a):
                mirror[i] = JOINT_INDEX[name[: -len(a)] + b]
    return mirror


#: MIRROR[j] is j's left↔right counterpart (itself for midline joints).
MIRROR: np.ndarray = _mirror_map()
MIRROR.setflags(write=False)

LEFT_JOINTS: tuple[int, ...] = tuple(i for i, n in enumerate(JOINT_NAMES) if n.endswith("Left"))
RIGHT_JOINTS: tuple[int, ...] = tuple(i for i, n in enumerate(JOINT_NAMES) if n.endswith("Right"))


class TrackingState(float, enum.Enum):
    """Kinect per-joint tracking state, as the confidence value streamed for it."""

    NOT_TRACKED = 0.0
    INFERRED = 0.5
    TRACKED = 1.0


NOT_TRACKED = TrackingState.NOT_TRACKED.value
INFERRED = TrackingState.INFERRED.value
TRACKED = TrackingState.TRACKED.value

FRAMES = ("kinect", "camera", "world", "depth")


@dataclass(frozen=True, eq=False)
class SkeletonFrame:
    """One body seen by one sensor at one instant.

    time : float — capture time, seconds on the LSL clock
    sensor : str — name of the sensor (the ``name`` of its ``[cam_N]`` table)
    body_id : int — the sensor's tracking id for this body (0 when unknown)
    positions : (25, 3) float64 — joint positions in ``frame`` (metres, or u/v px + depth m);
        NaN rows are joints the sensor did not report
    states : (25,) float64 — tracking state per joint: 0 not tracked, 0.5 inferred, 1 tracked
    frame : str — one of ``FRAMES``
    """

    time: float
    sensor: str
    body_id: int
    positions: np.ndarray
    states: np.ndarray
    frame: str = "kinect"
    extras: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        pos = np.asarray(self.positions, dtype=np.float64)
        st = np.asarray(self.states, dtype=np.float64)
        if pos.shape != (N_JOINTS, 3):
            raise FormatError(f"skeleton frame from {self.sensor!r} has positions of shape {pos.shape}, expected (25, 3)")
        if st.shape != (N_JOINTS,):
            raise FormatError(f"skeleton frame from {self.sensor!r} has states of shape {st.shape}, expected (25,)")
        if self.frame not in FRAMES:
            raise FormatError(f"skeleton frame from {self.sensor!r} names unknown frame {self.frame!r}")
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "states", st)

    @property
    def valid(self) -> np.ndarray:
        """(25,) bool — joints with finite coordinates and a state above not-tracked."""
        return np.isfinite(self.positions).all(axis=1) & (self.states > NOT_TRACKED)

    def mirrored(self) -> SkeletonFrame:
        """The same frame with left and right joints swapped (positions and states)."""
        return SkeletonFrame(self.time, self.sensor, self.body_id, self.positions[MIRROR], self.states[MIRROR], self.frame, dict(self.extras))

    def with_positions(self, positions: np.ndarray, frame: str) -> SkeletonFrame:
        """A copy whose positions are replaced (e.g. after a change of frame)."""
        return SkeletonFrame(self.time, self.sensor, self.body_id, positions, self.states, frame, dict(self.extras))


def bone_lengths(positions: np.ndarray) -> np.ndarray:
    """Segment lengths of one or many poses.

    positions : (..., 25, 3) float — joint positions, metres
    returns : (..., 24) float — length of each bone in ``BONES`` order, metres (NaN if a joint is missing)
    """
    pos = np.asarray(positions, dtype=np.float64)
    return np.linalg.norm(pos[..., BONE_CHILDREN, :] - pos[..., BONE_PARENTS, :], axis=-1)
