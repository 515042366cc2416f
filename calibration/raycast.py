"""A tiny analytic ray caster for synthetic calibration captures (world frame, metres).

Scenes are a handful of primitives — planes, spheres, oriented boxes and the
holed calibration plate — so the exact intersection of every pixel ray is a
few vectorised numpy lines; no mesh ray-tracer is needed (trimesh's pure-numpy
ray tracer would be far slower on 870 k rays).  Used only by ``calibration.synth``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Material codes returned with each hit (used for infrared rendering).
MAT_NONE, MAT_DIFFUSE, MAT_MARKER, MAT_BRIGHT = 0, 1, 2, 3
_EPS = 1e-9


def rowmul(v: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``v @ m`` for (N, 3) rows and a (3, 3) matrix — written out, as numpy's matmul is slow for skinny arrays."""
    return v[:, 0:1] * m[0] + v[:, 1:2] * m[1] + v[:, 2:3] * m[2]


def _rays_near(origin: np.ndarray, dirs: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """(N,) bool: unit rays passing within ``radius`` of ``centre`` (bounding-sphere culling)."""
    oc = np.asarray(centre, dtype=np.float64) - origin
    along = dirs @ oc
    # distance² from the centre to the ray's line = |oc|² − (d·oc)²
    return (oc @ oc - along**2 < radius**2) & (along > -radius)


def _culled(origin: np.ndarray, dirs: np.ndarray, centre: np.ndarray, radius: float, exact) -> np.ndarray:
    """(N,) hit distances: ``exact(origin, dirs)`` run only on the rays within the bounding sphere, inf elsewhere."""
    out = np.full(len(dirs), np.inf)
    near_rays = _rays_near(origin, dirs, centre, radius)
    out[near_rays] = exact(origin, dirs[near_rays])
    return out


@dataclass(frozen=True, eq=False)
class Plane:
    """Infinite plane through ``point`` with unit ``normal`` (world, metres)."""

    point: np.ndarray
    normal: np.ndarray
    material: int = MAT_DIFFUSE

    def intersect(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        n = np.asarray(self.normal, dtype=np.float64)
        denom = dirs @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((np.asarray(self.point) - origin) @ n) / denom
        return np.where((np.abs(denom) > _EPS) & (t > 0), t, np.inf)


@dataclass(frozen=True, eq=False)
class Sphere:
    """Sphere of ``radius`` at ``centre`` (world, metres)."""

    centre: np.ndarray
    radius: float
    material: int = MAT_DIFFUSE

    def intersect(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        return _culled(origin, dirs, np.asarray(self.centre), self.radius, self._intersect)

    def _intersect(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        oc = origin - np.asarray(self.centre)
        # |o + t d − c|² = r²  with |d| = 1:  t² + 2 (d·oc) t + |oc|² − r² = 0
        b = dirs @ oc
        disc = b * b - (oc @ oc - self.radius**2)
        root = np.sqrt(np.where(disc >= 0, disc, 0.0))
        t0, t1 = -b - root, -b + root
        t = np.where(t0 > 0, t0, t1)
        return np.where((disc >= 0) & (t > 0), t, np.inf)


@dataclass(frozen=True, eq=False)
class Box:
    """Oriented box: ``pose`` (4, 4) T_world_box, ``half`` (3,) half extents, metres."""

    pose: np.ndarray
    half: np.ndarray
    material: int = MAT_DIFFUSE

    def intersect(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        return _culled(origin, dirs, self.pose[:3, 3], float(np.linalg.norm(self.half)), self._intersect)

    def _intersect(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        r, p = self.pose[:3, :3], self.pose[:3, 3]
        o = r.T @ (origin - p)
        d = rowmul(dirs, r)
        half = np.asarray(self.half, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / np.where(np.abs(d) > _EPS, d, _EPS)
        # slab method: t_near = max_k min(t_k±), t_far = min_k max(t_k±)
        ta, tb = (-half - o) * inv, (half - o) * inv
        near = np.minimum(ta, tb).max(axis=1)
        far = np.maximum(ta, tb).min(axis=1)
        hit = (far >= near) & (far > 0)
        t = np.where(near > 0, near, far)
        return np.where(hit, t, np.inf)


@dataclass(frozen=True, eq=False)
class HoledPlate:
    """Flat plate pierced by a grid of circular holes (thesis fig. 2.3).

    pose : (4, 4) T_world_plate — plate frame: x along a row of holes, y along a column, z the plate
        normal pointing away from the front face; z = 0 is the mid-plane, hole (0, 0) at the origin
    cols, rows, spacing, hole_radius, thickness : grid and plate geometry, metres
    margin : plate border beyond the outer hole centres, metres
    """

    pose: np.ndarray
    cols: int
    rows: int
    spacing: float
    hole_radius: float
    thickness: float
    margin: float = 0.06
    material: int = MAT_DIFFUSE

    def _in_hole(self, xy: np.ndarray) -> np.ndarray:
        idx = np.round(xy / self.spacing)
        idx[:, 0] = np.clip(idx[:, 0], 0, self.cols - 1)
        idx[:, 1] = np.clip(idx[:, 1], 0, self.rows - 1)
        return np.linalg.norm(xy - idx * self.spacing, axis=1) < self.hole_radius

    def intersect(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        half = np.array([(self.cols - 1) * self.spacing / 2 + self.margin, (self.rows - 1) * self.spacing / 2 + self.margin, self.thickness])
        centre = self.pose[:3, :3] @ [(self.cols - 1) * self.spacing / 2, (self.rows - 1) * self.spacing / 2, 0.0] + self.pose[:3, 3]
        return _culled(origin, dirs, centre, float(np.linalg.norm(half)), self._intersect)

    def _intersect(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        r, p = self.pose[:3, :3], self.pose[:3, 3]
        o = r.T @ (origin - p)
        d = rowmul(dirs, r)
        out = np.full(len(dirs), np.inf)
        half_t = self.thickness / 2.0
        with np.errstate(divide="ignore", invalid="ignore"):
            t_front = (-half_t - o[2]) / d[:, 2]
            t_back = (half_t - o[2]) / d[:, 2]
        front = o + t_front[:, None] * d
        back = o + t_back[:, None] * d
        lo = np.array([-self.margin, -self.margin])
        hi = np.array([(self.cols - 1) * self.spacing + self.margin, (self.rows - 1) * self.spacing + self.margin])
        on_plate = (t_front > 0) & np.all((front[:, :2] >= lo) & (front[:, :2] <= hi), axis=1)
        # Through a hole only when the ray also leaves through the hole on the back face (the opening
        # seen obliquely is the intersection of the front and back circles); otherwise it hits the
        # hole's wall, approximated by the front-face depth (at most a plate thickness off).
        through = self._in_hole(front[:, :2]) & self._in_hole(back[:, :2])
        hit = on_plate & ~through
        out[hit] = t_front[hit]
        return out


def cast(primitives: list, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hit of unit rays from ``origin`` (3,) along ``dirs`` (N, 3), world metres.

    returns : t (N,) distance along the ray (inf = nothing), material (N,) int, index (N,) of the primitive hit (-1 none)
    """
    t = np.full(len(dirs), np.inf)
    which = np.full(len(dirs), -1)
    for i, prim in enumerate(primitives):
        ti = prim.intersect(origin, dirs)
        closer = ti < t
        t[closer] = ti[closer]
        which[closer] = i
    mats = np.array([p.material for p in primitives] + [MAT_NONE])
    return t, mats[which], which
