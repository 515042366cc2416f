"""The thesis's ten exercises (§3.3.1) as smooth joint-angle schedules of the body model.

Each builder returns a ``Plan``: named angle channels (degrees) sampled on a
time grid, a root path in the *subject frame* (origin on the floor at the
subject's start position, x the direction the subject faces, z up, metres),
optional hand targets for the lifting tasks (the crate's handles) and phase
labels.  ``tracking.sim.motion`` turns a plan into joint positions.

Every take starts standing still, then lifts and lowers the right foot three
times (the thesis's time-alignment cue), then performs the exercise.
Trajectories are built from quintic smooth steps, so angles, velocities and
accelerations are continuous.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tracking import lab

#: Exercise names, in the thesis's order (§3.3.1).
EXERCISES: tuple[str, ...] = (
    "fixed_pose", "walking", "marching", "flexion", "lifting", "lifting_floor",
    "rotation_right", "rotation_left", "squat", "deep_squat",
)
#: Thesis (French) names, for tables.
THESIS_NAMES: dict[str, str] = {
    "fixed_pose": "Pose fixe", "walking": "Marche", "marching": "Marche statique", "flexion": "Flexion",
    "lifting": "Manutention", "lifting_floor": "Manutention +", "rotation_right": "Rotation D",
    "rotation_left": "Rotation G", "squat": "Squat", "deep_squat": "Squat +",
}

CHANNELS = (
    "yaw", "pelvis_yaw", "pelvis_pitch", "trunk_flex", "trunk_twist", "trunk_lat", "neck_flex",
    "hip_flex_L", "hip_flex_R", "hip_abd_L", "hip_abd_R", "knee_L", "knee_R", "ankle_L", "ankle_R",
    "sh_flex_L", "sh_flex_R", "sh_abd_L", "sh_abd_R", "elbow_L", "elbow_R",
)

#: Phase labels (``Plan.phase`` holds indices into this tuple).
PHASES: tuple[str, ...] = ("stand", "foot_raise", "reach", "grasp", "carry", "release", "return", "hold", "move")

#: Milk-crate handle half-spacing, metres (hands on the handles are 2 × this apart); see ``tracking.lab``.
HANDLE_HALF_SPACING = lab.HANDLE_HALF_SPACING
#: Heights of the lifting targets' surfaces, metres (thesis §3.3.1: 75 cm table, floor, 1.30 m shelf).
TABLE_HEIGHT = lab.TABLE_HEIGHT
SHELF_HEIGHT = lab.SHELF_HEIGHT
#: Handle-midpoint height of the crate resting on the floor, metres.
FLOOR_HANDLE_HEIGHT = lab.FLOOR_HEIGHT + lab.HANDLE_HEIGHT

PREAMBLE_START = 1.0
FOOT_RAISE_PERIOD = 1.6
PREAMBLE_END = PREAMBLE_START + 3 * FOOT_RAISE_PERIOD + 0.8


def smoothstep(x: np.ndarray) -> np.ndarray:
    """Quintic 0→1 step on [0, 1] (zero velocity and acceleration at both ends)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10 - 15 * x + 6 * x * x)


def ramp(t: np.ndarray, t0: float, duration: float) -> np.ndarray:
    """0 before ``t0``, 1 after ``t0 + duration``, smooth in between."""
    return smoothstep((t - t0) / max(duration, 1e-9))


def pulse(t: np.ndarray, t0: float, rise: float, hold: float, fall: float) -> np.ndarray:
    """Smooth 0→1→0 bump: rise from ``t0``, stay ``hold`` s, fall."""
    return ramp(t, t0, rise) - ramp(t, t0 + rise + hold, fall)


@dataclass
class Plan:
    """Angle schedules of one take (mutable while being built)."""

    times: np.ndarray
    channels: dict[str, np.ndarray]
    root_xy: np.ndarray
    plant: bool = True
    #: (T, 3) subject-frame handle midpoint and (T,) yaw of the crate, (T,) hand weight 0..1, (T,) held flag
    crate: np.ndarray | None = None
    crate_yaw: np.ndarray | None = None
    hand_weight: np.ndarray | None = None
    held: np.ndarray | None = None
    phase: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def set_phase(self, name: str, t0: float, t1: float) -> None:
        self.phase[(self.times >= t0) & (self.times < t1)] = PHASES.index(name)


def _new_plan(duration: float, rate: float) -> Plan:
    n = max(int(round(duration * rate)) + 1, 2)
    t = np.arange(n) / rate
    return Plan(t, {c: np.zeros(n) for c in CHANNELS}, np.zeros((n, 2)), phase=np.zeros(n, dtype=np.int64))


def _preamble(p: Plan) -> None:
    """Three raises of the right foot (thesis §3.3.1), then a short pause."""
    t = p.times
    for k in range(3):
        t0 = PREAMBLE_START + k * FOOT_RAISE_PERIOD
        b = pulse(t, t0, 0.45, 0.2, 0.45)
        p.channels["hip_flex_R"] += 35.0 * b
        p.channels["knee_R"] += 60.0 * b
        p.channels["ankle_R"] += -10.0 * b
        p.set_phase("foot_raise", t0, t0 + 1.1)


def _idle(p: Plan, rng: np.random.Generator) -> None:
    """Quiet standing: slow postural sway and relaxed arms (a few mm, a degree)."""
    t = p.times
    f1, f2 = rng.uniform(0.1, 0.3, 2)
    ph = rng.uniform(0, 2 * np.pi, 4)
    p.channels["pelvis_pitch"] += 0.8 * np.sin(2 * np.pi * f1 * t + ph[0])
    p.channels["trunk_lat"] += 0.6 * np.sin(2 * np.pi * f2 * t + ph[1])
    p.channels["elbow_L"] += 8.0 + 1.0 * np.sin(2 * np.pi * 0.25 * t + ph[2])
    p.channels["elbow_R"] += 8.0 + 1.0 * np.sin(2 * np.pi * 0.25 * t + ph[3])
    p.channels["sh_abd_L"] += 4.0
    p.channels["sh_abd_R"] -= 4.0


def _length(core: float, duration: float | None) -> float:
    return PREAMBLE_END + core if duration is None else max(float(duration), 1.0)


def fixed_pose(duration: float | None, rate: float, reps: int, speed: float, rng: np.random.Generator) -> Plan:
    """Standing still at the centre, legs straight, back straight, arms along the body."""
    p = _new_plan(_length(15.0, duration), rate)
    _idle(p, rng)
    _preamble(p)
    p.set_phase("hold", PREAMBLE_END, p.times[-1] + 1)
    return p


def walking(duration: float | None, rate: float, reps: int, speed: float, rng: np.random.Generator, radius: float = 0.8) -> Plan:
    """Slow walk in a circle around the centre (counter-clockwise, ``reps`` laps at ``0.5·speed`` m/s)."""
    v = 0.5 * speed
    lap = 2 * np.pi * radius / v
    start = PREAMBLE_END + 1.0
    p = _new_plan(_length(reps * lap + 3.0, duration), rate)
    _idle(p, rng)
    _preamble(p)
    t = p.times
    go = ramp(t, start, 1.5) - ramp(t, start + reps * lap, 1.5) if duration is None else ramp(t, start, 1.5)
    # arc length s(t) = ∫ v·go dt; the circle is centred on the origin, the walk starts at (0, −radius) facing +x
    s = np.concatenate([[0.0], np.cumsum(0.5 * (go[1:] + go[:-1]) * np.diff(t))]) * v
    theta = s / radius
    p.root_xy = np.stack([radius * np.sin(theta), -radius * np.cos(theta)], axis=1)
    p.channels["yaw"] += np.degrees(theta)
    gait(p, s, go)
    p.plant = False
    p.set_phase("move", start, p.times[-1] + 1)
    return p


def gait(p: Plan, s: np.ndarray, go: np.ndarray) -> None:
    """Add a walking gait driven by the walked distance ``s`` (T,) m, faded in by ``go`` (T,) 0..1."""
    # gait phase: stride length ≈ 0.9 m → one gait cycle per 0.9 m walked
    phi = 2 * np.pi * s / 0.9
    p.channels["hip_flex_L"] += go * 22.0 * np.sin(phi)
    p.channels["hip_flex_R"] += go * 22.0 * np.sin(phi + np.pi)
    p.channels["knee_L"] += go * (5.0 + 55.0 * ((1 + np.cos(phi - 0.3)) / 2) ** 4)
    p.channels["knee_R"] += go * (5.0 + 55.0 * ((1 + np.cos(phi + np.pi - 0.3)) / 2) ** 4)
    p.channels["ankle_L"] += go * 8.0 * np.sin(phi + 0.5)
    p.channels["ankle_R"] += go * 8.0 * np.sin(phi + np.pi + 0.5)
    p.channels["sh_flex_L"] += go * 18.0 * np.sin(phi + np.pi)
    p.channels["sh_flex_R"] += go * 18.0 * np.sin(phi)
    p.channels["elbow_L"] += go * 12.0
    p.channels["elbow_R"] += go * 12.0
    p.channels["trunk_twist"] += go * 4.0 * np.sin(phi)


def passerby(duration: float, rate: float, t_start: float, length: float, speed: float) -> Plan:
    """A person walking a straight line of ``length`` m along +x from the origin, starting at ``t_start`` s."""
    p = _new_plan(duration, rate)
    t = p.times
    s = np.clip((t - t_start) * speed, 0.0, length)
    p.root_xy = np.stack([s, np.zeros_like(s)], axis=1)
    gait(p, s, ((t > t_start) & (s < length)).astype(float))
    p.plant = False
    return p


def marching(duration: float | None, rate: float, reps: int, speed: float, rng: np.random.Generator) -> Plan:
    """Marching in place: alternate hip and knee flexion with opposite arm swing (``reps`` × 10 steps of each leg)."""
    f = 0.7 * speed
    start = PREAMBLE_END + 0.5
    core = reps * 10 / f
    p = _new_plan(_length(core + 2.0, duration), rate)
    _idle(p, rng)
    _preamble(p)
    t = p.times
    end = start + core if duration is None else p.times[-1] + 10
    go = ramp(t, start - 1.0, 1.0) - ramp(t, end - 1.0, 1.0)
    phi = 2 * np.pi * f * np.maximum(t - start, 0.0)
    lift_l = np.maximum(np.sin(phi), 0.0) ** 2
    lift_r = np.maximum(np.sin(phi + np.pi), 0.0) ** 2
    for side, lift in (("L", lift_l), ("R", lift_r)):
        p.channels[f"hip_flex_{side}"] += go * 50.0 * lift
        p.channels[f"knee_{side}"] += go * 75.0 * lift
        p.channels[f"ankle_{side}"] += go * -15.0 * lift
    p.channels["sh_flex_L"] += go * 25.0 * np.sin(phi + np.pi / 2 + np.pi)
    p.channels["sh_flex_R"] += go * 25.0 * np.sin(phi + np.pi / 2)
    p.channels["elbow_L"] += go * 25.0
    p.channels["elbow_R"] += go * 25.0
    p.set_phase("move", start, end)
    return p


def _held_reps(p: Plan, reps: int, cycle: float, down_t: float, hold: float) -> np.ndarray:
    """Amount (T,) 0..1 of a go-down, hold, come-back movement repeated ``reps`` times after the preamble;
    labels the reach / hold / return phases of each repetition."""
    b = np.zeros_like(p.times)
    for k in range(reps):
        t0 = PREAMBLE_END + k * cycle
        b += pulse(p.times, t0, down_t, hold, down_t)
        p.set_phase("reach", t0, t0 + down_t)
        p.set_phase("hold", t0 + down_t, t0 + down_t + hold)
        p.set_phase("return", t0 + down_t + hold, t0 + 2 * down_t + hold)
    return b


def flexion(duration: float | None, rate: float, reps: int, speed: float, rng: np.random.Generator, hold: float = 20.0) -> Plan:
    """Trunk flexion as if taking an object at 75 cm, held ``hold`` s (``reps`` times)."""
    down_t = 2.0 / speed
    cycle = 2 * down_t + hold + 1.5
    p = _new_plan(_length(reps * cycle, duration), rate)
    _idle(p, rng)
    _preamble(p)
    b = _held_reps(p, reps, cycle, down_t, hold)
    _bend(p, b, pelvis=25.0, trunk=35.0, knee=8.0)
    # arms hang toward the object: shoulder flexion follows the trunk
    p.channels["sh_flex_L"] += 55.0 * b
    p.channels["sh_flex_R"] += 55.0 * b
    return p


def _bend(p: Plan, b: np.ndarray, pelvis: float, trunk: float, knee: float) -> None:
    """Hip-hinge bend of amount ``b`` (0..1): pelvis pitch, spine flexion, knee flexion with shank lean."""
    p.channels["pelvis_pitch"] += pelvis * b
    p.channels["trunk_flex"] += trunk * b
    _knees(p, knee * b, lean=0.5)


def _knees(p: Plan, knee_deg: np.ndarray, lean: float) -> None:
    """Bend both knees by ``knee_deg``, a share ``lean`` of it as forward shank lean (feet flat)."""
    beta = lean * knee_deg
    phi = knee_deg - beta
    for side in ("L", "R"):
        # hip flexion relative to the pelvis = thigh angle + pelvis pitch (added in motion.py)
        p.channels[f"hip_flex_{side}"] += phi
        p.channels[f"knee_{side}"] += knee_deg
        p.channels[f"ankle_{side}"] += beta


def squat(duration: float | None, rate: float, reps: int, speed: float, rng: np.random.Generator, knee: float = 70.0) -> Plan:
    """Squat, legs slightly turned out, back straight; the low pose is held (``reps`` times)."""
    down_t = 2.0 / speed
    hold = 8.0 if duration is None else max((float(duration) - PREAMBLE_END) / reps - 2 * down_t - 1.5, 1.0)
    cycle = 2 * down_t + hold + 1.5
    p = _new_plan(_length(reps * cycle, duration), rate)
    _idle(p, rng)
    _preamble(p)
    b = _held_reps(p, reps, cycle, down_t, hold)
    p.channels["pelvis_pitch"] += 0.35 * knee * b
    _knees(p, knee * b, lean=0.45)
    for side, s in (("L", 1.0), ("R", -1.0)):
        p.channels[f"hip_abd_{side}"] += s * 6.0  # feet slightly apart for the whole take
        p.channels[f"sh_flex_{side}"] += 70.0 * b
    return p


def deep_squat(duration: float | None, rate: float, reps: int, speed: float, rng: np.random.Generator) -> Plan:
    """Squat of more than 150 % of the squat's amplitude (thesis 'Squat +')."""
    return squat(duration, rate, reps, speed, rng, knee=110.0)


@dataclass(frozen=True)
class LiftSpec:
    """Where the crate is taken from (a ``tracking.lab.CRATE_SPOTS`` name) and how the subject bends for it."""

    spot: str
    pelvis: float
    trunk: float
    knee: float
    twist: float = 0.0
    pelvis_yaw: float = 0.0


LIFTS: dict[str, LiftSpec] = {
    # the subject turns toward the crate (pelvis yaw and trunk twist, degrees) so the far shoulder and the head
    # pass beside the shelf board, not through it
    "lifting": LiftSpec("table_front", pelvis=25.0, trunk=30.0, knee=15.0, twist=15.0, pelvis_yaw=40.0),
    "lifting_floor": LiftSpec("floor_front", pelvis=62.0, trunk=45.0, knee=70.0, twist=-12.0, pelvis_yaw=-45.0),
    "rotation_right": LiftSpec("table_right", pelvis=22.0, trunk=28.0, knee=12.0, twist=-45.0, pelvis_yaw=-40.0),
    "rotation_left": LiftSpec("table_left", pelvis=22.0, trunk=28.0, knee=12.0, twist=40.0, pelvis_yaw=35.0),
}
#: Where every lift puts the crate: on the 1.30 m shelf in front of the subject.
DEPOSIT = "shelf"
#: Extra height the crate is lifted by at mid-carry, so it clears the board edges, metres.
CARRY_CLEARANCE = 0.06


def _subject_frame(spot: lab.CrateSpot) -> tuple[np.ndarray, float]:
    """A crate spot (world, for the subject at ``lab.SUBJECT_START`` facing ``lab.SUBJECT_FACING``) in the subject frame.

    returns : handle midpoint (3,) metres (on the surface: height + ``lab.HANDLE_HEIGHT``), crate yaw radians
    """
    c, s = np.cos(lab.SUBJECT_FACING), np.sin(lab.SUBJECT_FACING)
    d = np.array(spot.handle_point) - [*lab.SUBJECT_START, 0.0]
    # p_subject = R_z(−facing) · (p_W − start)
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]]), float(np.radians(spot.yaw_deg) - lab.SUBJECT_FACING)


def carry_path(u: np.ndarray, low: np.ndarray, low_yaw: float, high: np.ndarray, high_yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """Crate path for carry progress ``u`` (T,) 0..1 from ``low`` to ``high`` (3,) handle midpoints, subject frame m.

    The crate rises first (u ∈ [0, 0.5]) and then slides over onto the shelf (u ∈ [0.5, 1]), so it never passes
    through a board; it is lifted ``CARRY_CLEARANCE`` more at mid-carry.  returns (T, 3) points and (T,) yaw rad.
    """
    rise, slide = smoothstep(u / 0.5), smoothstep((u - 0.5) / 0.5)
    crate = np.zeros((u.size, 3))
    crate[:, :2] = low[:2] + slide[:, None] * (high[:2] - low[:2])
    crate[:, 2] = low[2] + rise * (high[2] - low[2]) + CARRY_CLEARANCE * np.sin(np.pi * slide)
    return crate, low_yaw + slide * (high_yaw - low_yaw)


def lift(spec: LiftSpec, duration: float | None, rate: float, reps: int, speed: float, rng: np.random.Generator) -> Plan:
    """Take the crate from ``spec.spot``, place it on the 1.30 m shelf in front, then bring it back (one rep)."""
    k = 1.0 / speed
    steps = [("reach", 1.6), ("grasp", 0.5), ("carry", 1.8), ("release", 0.5), ("return", 1.0), ("stand", 1.0),
             ("reach", 1.0), ("grasp", 0.5), ("carry", 1.8), ("release", 0.5), ("return", 1.6), ("stand", 1.0)]
    cycle = sum(d for _, d in steps) * k
    if duration is not None:
        reps = max(1, int((float(duration) - PREAMBLE_END) // cycle))
    p = _new_plan(_length(reps * cycle, duration), rate)
    _idle(p, rng)
    _preamble(p)
    t = p.times
    n = t.size
    u = np.zeros(n)  # 0: crate at the low place, 1: on the shelf
    w = np.zeros(n)  # hands → handles weight
    held = np.zeros(n, dtype=bool)
    t0 = PREAMBLE_END
    for _ in range(reps):
        for i, (name, d) in enumerate(steps):
            d *= k
            p.set_phase(name, t0, t0 + d)
            if name == "reach":
                w += ramp(t, t0, d)
            elif name == "return":
                w -= ramp(t, t0, d)
            elif name == "carry":
                up = i < 6
                u += ramp(t, t0, d) if up else -ramp(t, t0, d)
            if name in ("grasp", "carry", "release"):
                held |= (t >= t0) & (t < t0 + d)
            t0 += d
    low, low_yaw = _subject_frame(lab.CRATE_SPOTS[spec.spot])
    high, high_yaw = _subject_frame(lab.CRATE_SPOTS[DEPOSIT])
    crate, crate_yaw = carry_path(u, low, low_yaw, high, high_yaw)
    # the subject straightens up as the crate rises and turns back to the front as it slides onto the shelf
    down = w * (1 - smoothstep(u / 0.5))
    turned = w * (1 - smoothstep((u - 0.5) / 0.5))
    _bend(p, down, spec.pelvis, spec.trunk, spec.knee)
    p.channels["trunk_twist"] += spec.twist * turned
    p.channels["pelvis_yaw"] += spec.pelvis_yaw * turned
    p.crate, p.crate_yaw, p.hand_weight, p.held = crate, crate_yaw, w, held
    return p


Builder = Callable[[float | None, float, int, float, np.random.Generator], Plan]

BUILDERS: dict[str, Builder] = {
    "fixed_pose": fixed_pose,
    "walking": lambda d, r, n, s, g: walking(d, r, n, s, g),
    "marching": marching,
    "flexion": lambda d, r, n, s, g: flexion(d, r, n, s, g),
    "squat": lambda d, r, n, s, g: squat(d, r, n, s, g),
    "deep_squat": deep_squat,
    **{name: (lambda d, r, n, s, g, spec=spec: lift(spec, d, r, n, s, g)) for name, spec in LIFTS.items()},
}

#: Default repetitions per exercise.
DEFAULT_REPS: dict[str, int] = {
    "fixed_pose": 1, "walking": 1, "marching": 2, "flexion": 1, "lifting": 2, "lifting_floor": 2,
    "rotation_right": 2, "rotation_left": 2, "squat": 1, "deep_squat": 1,
}
