"""One table of numeric tolerances shared by the tests (like trimesh's ``constants.tol``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Tolerances:
    #: Exact-arithmetic round trips (float64 transforms, file round trips of float64 data).
    exact: float = 1e-9
    #: Values stored as float32 (LSL samples, XDF, C3D).
    float32: float = 1e-5
    #: Positions, metres, where a millimetre is the resolution that matters.
    position_m: float = 1e-3
    #: Angles, degrees.
    angle_deg: float = 0.1
    #: Time, seconds.
    time_s: float = 1e-6


TOL = Tolerances()
