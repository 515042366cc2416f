"""``[simulation]`` section of rehabvr.toml: the simulated patient, sensor layout and sensor effects."""

from __future__ import annotations

from dataclasses import dataclass, field

from tracking.sim.effects import SensorEffects


@dataclass(frozen=True)
class SimulationSettings:
    """The simulated patient and Kinect v2 sensors."""

    #: Exercise played by the simulated patient (fixed_pose, walking, marching, flexion, lifting, lifting_floor,
    #: rotation_right, rotation_left, squat, deep_squat).
    exercise: str = "lifting"
    #: Subject height, metres (segment lengths scale with it).
    subject_height: float = 1.75
    #: Seeds every random effect of the sensor model.
    seed: int = 0
    #: Take length, seconds; 0 plays the exercise's natural length (foot raises + repetitions).
    duration: float = 0.0
    #: Tempo factor of the motion (2 = twice as fast).
    speed: float = 1.0
    #: Repetitions (laps when walking); 0 uses the exercise's default.
    repetitions: int = 0
    #: Sensor positions [x, y, z] in world metres, all facing the centre; empty = the thesis layout
    #: (four sensors on the corners of a 3 m square, 1.85 m high).
    sensor_positions: tuple[tuple[float, float, float], ...] = ()
    #: Downward pitch of custom sensors, degrees; negative = half the vertical FOV (top of view level).
    sensor_pitch_deg: float = -1.0
    #: A calibration.toml whose cameras are the layout (overrides sensor_positions when set).
    layout_file: str = ""
    #: Simulated extrinsic calibration error: σ of rotation (degrees) and of camera position (metres).
    calibration_error_deg: float = 0.5
    calibration_error_m: float = 0.01
    #: What the simulated sensors get wrong (every effect can be switched off).
    effects: SensorEffects = field(default_factory=SensorEffects)
