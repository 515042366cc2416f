"""Skinning maths: joint rotations, bone-length-scaled skeleton and skinning matrices from a fused skeleton.

Pure numpy.  Input joint positions are lab world W (Z up, metres), one row
per Kinect v2 joint in SDK order (``tracking.skeleton``).  The avatar's rig
is the same 25 joints in a rest pose (a T-pose standing at the origin, facing
+Y, the subject's left at −X); every rest joint frame is the identity, so a
joint's rotation ``R_j`` is both its world orientation and its change from rest.

Joint ``j`` owns the segment from itself to its *primary child* (e.g. the
elbow owns the forearm).  Its rotation is

- *swing + twist* when both ends are known and a twist reference exists
  (hips for the pelvis, shoulders for the spine and neck, the thumb for the
  wrist): ``R_j = F(d, s) F(d₀, s₀)ᵀ`` where ``F(a, b)`` is the orthonormal
  frame with first axis ``a`` and second axis ``b`` made orthogonal to it,
  ``d`` the measured segment direction and ``s`` the measured twist reference;
- *swing only* otherwise: the shortest rotation taking the rest direction as
  carried by the parent (``R_parent d₀``) onto ``d``, composed with ``R_parent``,
  so the twist is inherited from the parent;
- *fallback* when the segment is unknown (a missing joint): the previous
  frame's rotation when given, else the parent's (the limb keeps its rest
  pose relative to the parent).

Joint positions are then rebuilt from the root by forward kinematics with the
calibrated bone lengths, ``X_j = X_p + R_p (r_j − r_p) · L_j / L⁰_j``, so the
avatar keeps the patient's proportions even when single joints are noisy
(thesis §2.3.2 constrains fusion with the same bone lengths).
Skinning matrices map rest-pose mesh vertices to the posed mesh:
``M_j = [R_j S_j | X_j − R_j S_j r_j]`` with ``S_j`` stretching along the rest
direction of the owned segment by ``L_j / L⁰_j``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from scene.skinning_kernel import solve_kernel
from tracking.errors import FormatError
from tracking.skeleton import BONE_CHILDREN, BONES, JOINT_INDEX, N_JOINTS, PARENT, ROOT, TREE_ORDER, Joint

J = Joint

#: PRIMARY_CHILD[j]: the joint at the far end of the segment j owns (−1 for end joints, which follow their parent).
_PRIMARY = {
    J.SpineBase: J.SpineMid, J.SpineMid: J.SpineShoulder, J.SpineShoulder: J.Neck, J.Neck: J.Head,
    J.ShoulderLeft: J.ElbowLeft, J.ElbowLeft: J.WristLeft, J.WristLeft: J.HandLeft, J.HandLeft: J.HandTipLeft,
    J.ShoulderRight: J.ElbowRight, J.ElbowRight: J.WristRight, J.WristRight: J.HandRight, J.HandRight: J.HandTipRight,
    J.HipLeft: J.KneeLeft, J.KneeLeft: J.AnkleLeft, J.AnkleLeft: J.FootLeft,
    J.HipRight: J.KneeRight, J.KneeRight: J.AnkleRight, J.AnkleRight: J.FootRight,
}
PRIMARY_CHILD = np.array([int(_PRIMARY.get(j, -1)) for j in Joint], dtype=np.int64)

#: TWIST[j] = (a, b): the twist reference of joint j is the vector from joint a to joint b.
TWIST: dict[int, tuple[int, int]] = {
    int(J.SpineBase): (int(J.HipLeft), int(J.HipRight)),
    int(J.SpineMid): (int(J.ShoulderLeft), int(J.ShoulderRight)),
    int(J.SpineShoulder): (int(J.ShoulderLeft), int(J.ShoulderRight)),
    int(J.Neck): (int(J.ShoulderLeft), int(J.ShoulderRight)),
    int(J.WristLeft): (int(J.WristLeft), int(J.ThumbLeft)),
    int(J.WristRight): (int(J.WristRight), int(J.ThumbRight)),
}

#: A twist reference more parallel than this to the segment (|sin| below) is ignored.
MIN_TWIST_SIN = 0.25
_BONE_OF_CHILD = {c: i for i, (_, c) in enumerate(BONES)}
_BONE_CHILDREN = BONE_CHILDREN
_BONE_OF_PRIMARY = np.array([_BONE_OF_CHILD.get(int(c), 0) for c in PRIMARY_CHILD])
_PARENT_L = PARENT.tolist()
_PRIMARY_L = PRIMARY_CHILD.tolist()
_EYE3 = np.eye(3)
# the tree and the twist references as int64 arrays for the compiled kernel (−1 = none)
_ORDER = np.array(TREE_ORDER, dtype=np.int64)
_PARENT_A = np.ascontiguousarray(PARENT, dtype=np.int64)
_PRIMARY_A = PRIMARY_CHILD.copy()
_TWIST_A = np.array([TWIST[j][0] if j in TWIST else -1 for j in range(N_JOINTS)], dtype=np.int64)
_TWIST_B = np.array([TWIST[j][1] if j in TWIST else -1 for j in range(N_JOINTS)], dtype=np.int64)
_BONE_OF_CHILD_A = np.array([_BONE_OF_CHILD.get(j, -1) for j in range(N_JOINTS)], dtype=np.int64)
_BONE_OF_PRIMARY_A = np.array([_BONE_OF_CHILD.get(int(c), -1) if c >= 0 else -1 for c in PRIMARY_CHILD], dtype=np.int64)


@dataclass(frozen=True, eq=False)
class Rig:
    """The avatar's rest skeleton.

    rest : (25, 3) float — rest-pose joint positions, avatar frame = world at rest, metres
    """

    rest: np.ndarray

    @cached_property
    def rest_lengths(self) -> np.ndarray:
        """(24,) float — rest bone lengths in ``BONES`` order, metres."""
        return np.array([np.linalg.norm(self.rest[c] - self.rest[p]) for p, c in BONES])

    @cached_property
    def rest_directions(self) -> np.ndarray:
        """(25, 3) unit rest direction of the segment each joint owns (zeros for end joints)."""
        d = np.zeros((N_JOINTS, 3))
        has = PRIMARY_CHILD >= 0
        v = self.rest[PRIMARY_CHILD[has]] - self.rest[has]
        d[has] = v / np.linalg.norm(v, axis=1, keepdims=True)
        return d

    @cached_property
    def rest_twist_frames(self) -> dict[int, np.ndarray]:
        """F(d₀, s₀) of each joint with a twist reference."""
        return {j: _frame(self.rest_directions[j], self.rest[b] - self.rest[a]) for j, (a, b) in TWIST.items()}

    @cached_property
    def kernel_arrays(self) -> dict[str, np.ndarray]:
        """The rest quantities as the contiguous float64 arrays ``scene.skinning_kernel`` takes."""
        F0 = np.zeros((N_JOINTS, 3, 3))
        has_F0 = np.zeros(N_JOINTS, bool)
        for j, f in self.rest_twist_frames.items():
            if f is not None:
                F0[j], has_F0[j] = f, True
        return {"F0": F0, "has_F0": has_F0, "d0": np.ascontiguousarray(self.rest_directions, dtype=np.float64),
                "rest": np.ascontiguousarray(self.rest, dtype=np.float64), "offsets": np.ascontiguousarray(self.offsets, dtype=np.float64),
                "lengths0": np.ascontiguousarray(self.rest_lengths, dtype=np.float64), "no_lengths": np.full(len(BONES), np.nan),
                "eye": np.tile(np.eye(3), (N_JOINTS, 1, 1))}

    @cached_property
    def offsets(self) -> np.ndarray:
        """(25, 3) rest offset of each joint from its parent (zeros for the root), metres."""
        off = np.zeros((N_JOINTS, 3))
        child = PARENT >= 0
        off[child] = self.rest[child] - self.rest[PARENT[child]]
        return off


@dataclass(frozen=True, eq=False)
class SkeletonPose:
    """The avatar's pose for one frame.

    rotations : (25, 3, 3) float — R_j, world ← rest joint frame
    joints : (25, 3) float — posed joint positions rebuilt with the bone lengths, world, metres
    matrices : (25, 4, 4) float — skinning matrices (rest mesh → world)
    known : (25,) bool — joints whose segment direction came from this frame's data
    """

    rotations: np.ndarray
    joints: np.ndarray
    matrices: np.ndarray
    known: np.ndarray


def rest_pose(rig: Rig) -> SkeletonPose:
    """The pose that leaves the mesh at rest."""
    eye = np.tile(np.eye(3), (N_JOINTS, 1, 1))
    return SkeletonPose(eye, rig.rest.copy(), np.tile(np.eye(4), (N_JOINTS, 1, 1)), np.zeros(N_JOINTS, bool))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross is slow for single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _frame(axis: np.ndarray, ref: np.ndarray) -> np.ndarray | None:
    """(3, 3) columns (axis, ref ⟂ axis, axis × ref) for a unit axis; None when ref is (nearly) parallel to it."""
    r = ref - axis * float(ref @ axis)
    n = math.sqrt(float(r @ r))
    if n < MIN_TWIST_SIN * math.sqrt(float(ref @ ref)) or n < 1e-12:
        return None
    r = r / n
    return np.array([axis, r, _cross(axis, r)]).T


def swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) shortest rotation taking unit vector a onto unit vector b (Rodrigues' formula)."""
    v = _cross(a, b)
    c = float(a @ b)
    if c < -1 + 1e-9:  # opposite: half-turn about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    # R = I + [v]× + [v]×² / (1 + c)
    return np.eye(3) + vx + vx @ vx / (1 + c)


def solve_pose(rig: Rig, positions: np.ndarray, valid: np.ndarray | None = None, *, coasting: np.ndarray | None = None,
               bone_lengths: np.ndarray | None = None, previous: SkeletonPose | None = None) -> SkeletonPose:
    """Avatar pose from one fused skeleton (arguments and result as ``solve_pose_reference``).

    Runs the compiled kernel of ``scene.skinning_kernel`` (≈ 20× faster than the numpy walk over the tree)
    when numba is present, else the numpy reference.
    """
    if solve_kernel is None:
        return solve_pose_reference(rig, positions, valid, coasting=coasting, bone_lengths=bone_lengths, previous=previous)
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    if pos.shape != (N_JOINTS, 3):
        raise FormatError(f"fused positions must be ({N_JOINTS}, 3), got {pos.shape}")
    ok = np.isfinite(pos).all(axis=1)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    firm = ok if coasting is None else ok & ~np.asarray(coasting, dtype=bool)
    k = rig.kernel_arrays
    lengths = k["no_lengths"] if bone_lengths is None else np.ascontiguousarray(bone_lengths, dtype=np.float64)
    if previous is not None:
        has_prev, prev_R, prev_root = True, np.ascontiguousarray(previous.rotations, dtype=np.float64), previous.joints[ROOT]
    else:
        has_prev, prev_R, prev_root = False, k["eye"], k["rest"][ROOT]
    R, X, M, known = solve_kernel(pos, ok, firm, has_prev, prev_R, np.asarray(prev_root, dtype=np.float64), _ORDER, _PARENT_A,
                                  _PRIMARY_A, _TWIST_A, _TWIST_B, k["F0"], k["has_F0"], k["d0"], k["rest"], k["offsets"],
                                  _BONE_OF_CHILD_A, _BONE_OF_PRIMARY_A, lengths, k["lengths0"], MIN_TWIST_SIN)
    return SkeletonPose(R, X, M, known)


def solve_pose_reference(rig: Rig, positions: np.ndarray, valid: np.ndarray | None = None, *, coasting: np.ndarray | None = None,
                         bone_lengths: np.ndarray | None = None, previous: SkeletonPose | None = None) -> SkeletonPose:
    """Avatar pose from one fused skeleton (the numpy reference of the compiled kernel).

    positions : (25, 3) float — fused joint positions, world, metres (NaN = missing)
    valid : (25,) bool or None — joints to use (default: finite rows)
    coasting : (25,) bool or None — joints the filter only predicted: used for directions, not for twist
    bone_lengths : (24,) float or None — calibrated lengths in ``BONES`` order, metres (default: the rig's)
    previous : SkeletonPose or None — last frame's pose, held for joints that are missing now
    returns : SkeletonPose
    """
    pos = np.asarray(positions, dtype=np.float64)
    ok = np.isfinite(pos).all(axis=1)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    firm = ok if coasting is None else ok & ~np.asarray(coasting, dtype=bool)
    ok_l, firm_l = ok.tolist(), firm.tolist()
    lengths0 = rig.rest_lengths
    lengths = lengths0
    if bone_lengths is not None:
        bl = np.asarray(bone_lengths, dtype=np.float64)
        lengths = np.where(np.isfinite(bl) & (bl > 0), bl, lengths0)
    d0_all, F0_all = rig.rest_directions, rig.rest_twist_frames
    # unit measured directions of every owned segment at once
    seg = np.zeros((N_JOINTS, 3))
    has = PRIMARY_CHILD >= 0
    seg[has] = pos[PRIMARY_CHILD[has]] - pos[has]
    seg_len = np.linalg.norm(seg, axis=1)
    seg_dir = seg / np.where(seg_len > 1e-6, seg_len, 1.0)[:, None]
    R = np.zeros((N_JOINTS, 3, 3))
    known = np.zeros(N_JOINTS, bool)
    prev_R = previous.rotations if previous is not None else None
    for j in TREE_ORDER:
        p = _PARENT_L[j]
        Rp = _EYE3 if p < 0 else R[p]
        c = _PRIMARY_L[j]
        if c < 0:
            R[j] = Rp
            continue
        if not (ok_l[j] and ok_l[c]) or seg_len[j] < 1e-6:
            # fallback: hold the last rotation, else keep the rest pose relative to the parent
            R[j] = prev_R[j] if prev_R is not None else Rp
            continue
        known[j] = True
        d = seg_dir[j]
        twist = TWIST.get(j)
        if twist is not None and firm_l[twist[0]] and firm_l[twist[1]] and F0_all[j] is not None:
            F = _frame(d, pos[twist[1]] - pos[twist[0]])
            if F is not None:
                # swing + twist in one: R = F(d, s) F(d0, s0)^T
                R[j] = F @ F0_all[j].T
                continue
        # swing only: shortest arc from the parent-carried rest direction, twist inherited
        R[j] = swing(Rp @ d0_all[j], d) @ Rp
    # root position: measured, else held, else the mean of what is seen
    if ok_l[ROOT]:
        root = pos[ROOT]
    elif previous is not None:
        root = previous.joints[ROOT]
    elif ok.any():
        root = pos[ok].mean(axis=0)
    else:
        root = rig.rest[ROOT]
    # X_j = X_p + R_p (r_j - r_p) L_j / L0_j, parents first
    ratio = lengths / lengths0
    scaled = rig.offsets.copy()
    scaled[_BONE_CHILDREN] *= ratio[:, None]
    X = np.zeros((N_JOINTS, 3))
    X[ROOT] = root
    for j in TREE_ORDER[1:]:
        p = _PARENT_L[j]
        X[j] = X[p] + R[p] @ scaled[j]
    stretch = np.ones(N_JOINTS)
    stretch[has] = ratio[_BONE_OF_PRIMARY[has]]
    return SkeletonPose(R, X, skinning_matrices(rig, R, X, stretch), known)


def skinning_matrices(rig: Rig, rotations: np.ndarray, joints: np.ndarray, stretch: np.ndarray) -> np.ndarray:
    """(25, 4, 4) M_j = [R_j S_j | X_j − R_j S_j r_j] with S_j = I + (s_j − 1) d₀ d₀ᵀ along the owned segment."""
    d0 = rig.rest_directions
    S = np.eye(3) + (stretch - 1.0)[:, None, None] * np.einsum("ja,jb->jab", d0, d0)
    A = rotations @ S
    M = np.zeros((N_JOINTS, 4, 4))
    M[:, :3, :3] = A
    M[:, :3, 3] = joints - np.einsum("jab,jb->ja", A, rig.rest)
    M[:, 3, 3] = 1.0
    return M


def skin_vertices(matrices: np.ndarray, vertices: np.ndarray, joints: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """CPU linear blend skinning (the shader's equation, for tests): v' = Σ_k w_k M_{j_k} v.

    matrices : (J, 4, 4); vertices : (N, 3); joints : (N, 4) int; weights : (N, 4) → (N, 3)
    """
    v = np.concatenate([vertices, np.ones((len(vertices), 1))], axis=1)
    idx = np.asarray(joints).astype(int)
    blended = np.einsum("nk,nkab->nab", weights, matrices[idx])
    return np.einsum("nab,nb->na", blended, v)[:, :3]


def skin_weights(vertices: np.ndarray, owner: np.ndarray, rig: Rig, blend: float = 0.07) -> tuple[np.ndarray, np.ndarray]:
    """Smooth weights (3 influences used of the 4 slots) for rest-pose vertices.

    vertices : (N, 3) rest positions, metres
    owner : (N,) int — the joint whose segment generated each vertex
    blend : metres — half-width of the blending zone around each joint
    returns : joints (N, 4) int, weights (N, 4) float, rows summing to 1

    Along the owner's segment (axial distance s from the owner joint, length L) the weight
    is shared with the parent near the start and the primary child near the end:
    ``w_parent = ½ h(1 − s/b)``, ``w_child = ½ h(1 − (L − s)/b)``, ``w_owner = 1 − w_parent − w_child``
    with h the smoothstep on [0, 1] and b = min(blend, L/3), so both sides of a joint
    hold ½–½ exactly at the joint and the surface bends smoothly.
    """
    v = np.asarray(vertices, dtype=np.float64)
    owner = np.asarray(owner, dtype=np.int64)
    joints = np.zeros((len(v), 4), dtype=np.int64)
    weights = np.zeros((len(v), 4))
    joints[:, 0] = owner
    for j in np.unique(owner):
        sel = np.flatnonzero(owner == j)
        c = int(PRIMARY_CHILD[j])
        p = int(PARENT[j])
        if c < 0:
            joints[sel, 1:] = j
            weights[sel, 0] = 1.0
            continue
        axis = rig.rest[c] - rig.rest[j]
        length = float(np.linalg.norm(axis))
        s = (v[sel] - rig.rest[j]) @ (axis / length)
        b = min(blend, length / 3)
        w_parent = 0.5 * _smoothstep(1 - s / b) if p >= 0 else np.zeros(len(sel))
        w_child = 0.5 * _smoothstep(1 - (length - s) / b)
        joints[sel, 1] = p if p >= 0 else j
        joints[sel, 2] = c
        joints[sel, 3] = j
        weights[sel, 0] = 1 - w_parent - w_child
        weights[sel, 1] = w_parent
        weights[sel, 2] = w_child
    return joints, weights


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def joint_index(name: str) -> int:
    """Index of a joint by its Kinect SDK name (``"ElbowLeft"``)."""
    return JOINT_INDEX[name]
