"""Which bright blob is which marker, decided in 3-D: ray-consistent candidates matched to the marker drawing.

Every camera's blobs (``calibration.markers``) become world rays through the
calibrated cameras.  A marker is a point that rays of at least two cameras pass
near (within ``max_gap``); a blob seen by one camera only — a glint, a lamp, a
reflection — never meets another camera's ray and is left out.  Candidates
are grown from every pair of rays that meet, each collecting the nearest blob
of every other camera, and are kept greedily, most cameras first, each blob
used once.  Points that sit on a camera (its IR emitter seen by the others) are
dropped.

The candidates are then matched to the marker drawing (the markers' positions
in the robot frame) by rigid registration over correspondences: the marker set
is small, so every injective assignment whose pairwise distances agree within
``tolerance`` is enumerated (depth-first, pruned by those distances) and
scored by a Kabsch fit.  The assignment matching the most markers wins, then
the lowest RMS; a second assignment that fits as well means the drawing is
symmetric and the labels cannot be told apart, which is an error.  Any layout
works: markers at similar heights, more than three markers, one hidden from
every camera but one.  World metres; pixels (u, v).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations

import numpy as np

from calibration.camera import CameraCalibration
from calibration.markers import MarkerBlob, nearest_point, ray_distances, world_rays
from calibration.rigid import RigidFit, fit_rigid
from tracking.errors import CalibrationError

#: A candidate closer than this to a camera centre is that camera's IR emitter, metres.
EMITTER_RADIUS = 0.25
#: A ray that misses the point the other rays meet at by more than this (reprojected, pixels) is not that marker's.
OUTLIER_PX = 1.0
#: A second labelling fitting within max(AMBIGUITY_RATIO × the best RMS, AMBIGUITY_FLOOR) makes the layout ambiguous.
AMBIGUITY_RATIO = 3.0
AMBIGUITY_FLOOR = 0.002
#: Fewest markers a registration needs.
MIN_MATCHED = 3


@dataclass(frozen=True, eq=False)
class Candidate:
    """A 3-D point that rays of several cameras meet at.

    point : (3,) world metres
    observations : camera name → index of its blob
    distances : camera name → distance of the point to that camera's ray, metres
    """

    point: np.ndarray
    observations: dict[str, int]
    distances: dict[str, float]

    @property
    def rms_gap(self) -> float:
        return float(np.sqrt(np.mean(np.square(list(self.distances.values())))))


@dataclass(frozen=True, eq=False)
class CandidateSet:
    """The candidates, the rays they were built from, and the points left out as camera emitters."""

    candidates: tuple[Candidate, ...]
    rays: dict[str, tuple[np.ndarray, np.ndarray]]
    emitters: tuple[str, ...] = ()
    #: every other consistent point the rays meet at, its blobs claimed by a kept candidate (the greedy choice can be
    #: wrong: a glint and a merged blob meeting a marker's ray take that ray from the marker; ``match_layout`` then
    #: lets the drawing choose among them all)
    alternatives: tuple[Candidate, ...] = ()


def _grow(point: np.ndarray, rays: dict[str, tuple[np.ndarray, np.ndarray]], max_gap: float) -> tuple[np.ndarray, dict, dict]:
    """Collect, for every camera, its blob whose ray passes nearest ``point`` (within ``max_gap``); re-intersect; twice."""
    obs: dict[str, int] = {}
    for _ in range(2):
        obs = {}
        for name, (origin, dirs) in rays.items():
            if len(dirs) == 0:
                continue
            d = ray_distances(point, np.broadcast_to(origin, dirs.shape), dirs)
            k = int(np.argmin(d))
            if d[k] <= max_gap:
                obs[name] = k
        if len(obs) < 2:
            break
        point = nearest_point(np.array([rays[n][0] for n in obs]), np.array([rays[n][1][k] for n, k in obs.items()]))
    dist = {n: float(ray_distances(point, rays[n][0][None], rays[n][1][k][None])[0]) for n, k in obs.items()}
    return point, obs, dist


def _consistent(obs: dict[str, int], rays: dict[str, tuple[np.ndarray, np.ndarray]], focal: dict[str, float]) -> tuple[np.ndarray, dict, dict]:
    """Intersect the observations' rays, first dropping rays that miss the point the others meet at by more than
    OUTLIER_PX (two markers merged into one blob, a glint on a marker's rim): leave-one-out, three rays or more."""
    obs = dict(obs)
    while len(obs) >= 3:
        names = list(obs)
        o = np.array([rays[n][0] for n in names])
        d = np.array([rays[n][1][obs[n]] for n in names])
        off = np.zeros(len(names))
        for i in range(len(names)):
            rest = np.arange(len(names)) != i
            p = nearest_point(o[rest], d[rest])
            # a distance δ at range ρ reprojects to f · δ / ρ pixels
            off[i] = focal[names[i]] * ray_distances(p, o[i][None], d[i][None])[0] / np.linalg.norm(p - o[i])
        worst = int(np.argmax(off))
        if off[worst] <= OUTLIER_PX:
            break
        del obs[names[worst]]
    o = np.array([rays[n][0] for n in obs])
    d = np.array([rays[n][1][k] for n, k in obs.items()])
    point = nearest_point(o, d)
    return point, obs, {n: float(v) for n, v in zip(obs, ray_distances(point, o, d))}


def triangulate_candidates(cameras: list[CameraCalibration], blobs: dict[str, list[MarkerBlob]], max_gap: float) -> CandidateSet:
    """Every point at least two cameras' blob rays meet at (within ``max_gap`` metres), each blob used once."""
    by_name = {c.name: c for c in cameras}
    rays: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name, bl in blobs.items():
        uv = np.array([b.centre for b in bl], dtype=np.float64).reshape(-1, 2)
        origin, dirs = world_rays(by_name[name], uv) if len(uv) else (by_name[name].position, np.zeros((0, 3)))
        rays[name] = (origin, dirs)
    focal = {n: float(np.sqrt(by_name[n].matrix[0, 0] * by_name[n].matrix[1, 1])) for n in rays}
    hypotheses, pairs = [], []
    names = list(rays)
    for a, b in combinations(names, 2):
        (oa, da), (ob, db) = rays[a], rays[b]
        for i in range(len(da)):
            for j in range(len(db)):
                p = nearest_point(np.array([oa, ob]), np.array([da[i], db[j]]))
                gaps = ray_distances(p, np.array([oa, ob]), np.array([da[i], db[j]]))
                if np.all(gaps <= max_gap / 2):
                    hypotheses.append(_grow(p, rays, max_gap))
                    pairs.append(Candidate(p, {a: i, b: j}, {a: float(gaps[0]), b: float(gaps[1])}))
    centres = np.array([c.position for c in cameras])
    used: set[tuple[str, int]] = set()
    kept, emitters, others, seen = [], [], [], set()

    def other(candidate: Candidate) -> None:
        """Keep a point whose blobs a kept candidate claimed, once per set of blobs, unless it sits on a camera."""
        if len(candidate.observations) >= 2 and np.linalg.norm(centres - candidate.point, axis=1).min() >= EMITTER_RADIUS:
            others.append(candidate)

    for _, obs, dist in sorted(hypotheses, key=lambda h: (-len(h[1]), np.mean(list(h[2].values())) if h[2] else 0.0)):
        free = {n: k for n, k in obs.items() if (n, k) not in used}
        if len(free) < 2:
            if len(obs) >= 2 and frozenset(obs.items()) not in seen:
                seen.add(frozenset(obs.items()))
                other(Candidate(*_consistent(obs, rays, focal)))
            continue
        point, free, dist = _consistent(free, rays, focal)
        if len(free) < 2:
            continue
        keys = set(free.items())
        near = np.linalg.norm(centres - point, axis=1)
        used |= keys
        if near.min() < EMITTER_RADIUS:
            emitters.append(cameras[int(np.argmin(near))].name)
            continue
        kept.append(Candidate(point, free, dist))
        seen.add(frozenset(free.items()))
    # the pairs themselves too: growing a pair can bring in the rays that meet it by chance and then drop its own
    for pair in pairs:
        if frozenset(pair.observations.items()) not in seen:
            seen.add(frozenset(pair.observations.items()))
            other(pair)
    return CandidateSet(tuple(kept), rays, tuple(sorted(set(emitters))), tuple(others))


@dataclass(frozen=True, eq=False)
class LayoutMatch:
    """Markers of the drawing matched to candidates.

    assignment : marker index → candidate index (markers not found are absent)
    fit : RigidFit drawing (robot frame) → world over the matched markers
    runner_up_rms : RMS of the best assignment that labels the markers differently, metres (inf when none fits)
    """

    assignment: dict[int, int]
    fit: RigidFit
    runner_up_rms: float = float("inf")
    missing: tuple[int, ...] = field(default_factory=tuple)


def _assignments(drawing: np.ndarray, points: np.ndarray, tolerance: float, minimum: int, blobs: list[frozenset] | None = None):
    """Every injective partial map marker → point (≥ ``minimum`` markers) whose pairwise distances agree within
    ``tolerance``; with ``blobs`` (each point's (camera, blob) keys), no two chosen points share a blob."""
    m, k = len(drawing), len(points)
    dm = np.linalg.norm(drawing[:, None] - drawing[None], axis=2)
    dp = np.linalg.norm(points[:, None] - points[None], axis=2)
    out: list[tuple[int, ...]] = []

    def extend(chosen: list[int]) -> None:
        i = len(chosen)
        if i == m:
            if sum(c >= 0 for c in chosen) >= minimum:
                out.append(tuple(chosen))
            return
        # markers left to place cannot bring the count up to the minimum: prune
        if sum(c >= 0 for c in chosen) + (m - i) < minimum:
            return
        for c in range(k):
            if c in chosen:
                continue
            if all(abs(dm[i, j] - dp[c, cj]) <= tolerance for j, cj in enumerate(chosen) if cj >= 0) and (
                    blobs is None or not any(blobs[c] & blobs[cj] for cj in chosen if cj >= 0)):
                extend(chosen + [c])
        extend(chosen + [-1])  # marker i not seen

    extend([])
    return out


def match_layout(drawing: np.ndarray, points: np.ndarray, tolerance: float, what: str = "robot markers",
                 blobs: list[frozenset] | None = None) -> LayoutMatch:
    """Match the drawing's (M ≥ 3, 3) marker positions to (K, 3) candidate points by rigid registration.

    tolerance : how far a distance between two markers may differ from the drawing's, and how far a matched
        marker may sit from the fitted drawing, metres
    blobs : each point's (camera, blob index) keys, when points may share blobs (kept candidates and their
        alternatives): an assignment never uses one blob for two markers
    Raises CalibrationError naming ``what`` when fewer than three markers can be matched or when two labellings fit.
    """
    drawing = np.asarray(drawing, dtype=np.float64).reshape(-1, 3)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(drawing) < MIN_MATCHED:
        raise CalibrationError(f"{what}: the marker drawing has {len(drawing)} markers, need at least {MIN_MATCHED}")
    if len(points) < MIN_MATCHED:
        raise CalibrationError(f"{what}: only {len(points)} point(s) are seen by two or more cameras, need at least {MIN_MATCHED} markers")
    scored = []
    for a in _assignments(drawing, points, tolerance, MIN_MATCHED, blobs):
        idx = [i for i, c in enumerate(a) if c >= 0]
        try:
            fit = fit_rigid(drawing[idx], points[[a[i] for i in idx]], what=what)
        except CalibrationError:
            continue  # a mirrored or collinear assignment
        if fit.max_residual <= tolerance:
            scored.append((-len(idx), fit.rms, a, fit))
    if not scored:
        raise CalibrationError(f"{what}: no {MIN_MATCHED} of the {len(points)} points seen by two or more cameras have the marker "
                               f"drawing's shape (within {tolerance * 1000:.0f} mm): check marker_positions, or the markers are hidden")
    scored.sort(key=lambda s: (s[0], s[1]))
    best = scored[0]
    labels = {i: c for i, c in enumerate(best[2]) if c >= 0}
    # Another labelling of the same points that fits as well: the layout is symmetric, the labels are a guess.
    rivals = [s for s in scored[1:] if s[0] == best[0] and set(s[2]) - {-1} == set(best[2]) - {-1} and s[2] != best[2]]
    runner_up = rivals[0][1] if rivals else float("inf")
    if rivals and runner_up < max(AMBIGUITY_RATIO * best[1], AMBIGUITY_FLOOR):
        raise CalibrationError(f"{what}: the marker drawing is symmetric — two labellings fit ({best[1] * 1000:.1f} and "
                               f"{runner_up * 1000:.1f} mm RMS); move one marker so that all inter-marker distances differ")
    missing = tuple(i for i, c in enumerate(best[2]) if c < 0)
    return LayoutMatch(labels, best[3], runner_up, missing)


def match_candidates(drawing: np.ndarray, cand: CandidateSet, tolerance: float,
                     what: str = "robot markers") -> tuple[LayoutMatch, tuple[Candidate, ...]]:
    """``match_layout`` of the drawing to the kept candidates; when they do not fit it, to every consistent point
    (kept and alternatives, no blob used for two markers): the greedy choice, most cameras first, can be wrong — a
    glint and a merged blob whose rays meet one marker's ray take that ray from the marker.  Returns the match and
    the candidates its assignment indexes."""
    points = np.array([c.point for c in cand.candidates]).reshape(-1, 3)
    try:
        return match_layout(drawing, points, tolerance, what), cand.candidates
    except CalibrationError as exc:
        if not cand.alternatives:
            raise
        first = exc
    everything = cand.candidates + cand.alternatives
    keys = [frozenset(c.observations.items()) for c in everything]
    try:
        return match_layout(drawing, np.array([c.point for c in everything]), tolerance, what, keys), everything
    except CalibrationError:
        raise first from None
