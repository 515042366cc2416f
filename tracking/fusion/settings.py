"""``[fusion]`` section of rehabvr.toml: every parameter of alignment, correspondence,
quality weighting and the particle filters (thesis §2.3).  Distances are metres,
speeds metres per second, times seconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class FusionSettings:
    """Real-time and offline particle-filter fusion (thesis §2.3)."""

    # --- particle filter (thesis Algorithm 2, §2.3.4) ---
    #: Particles per joint in real time.
    particles: int = 1024
    #: Particles per joint offline.
    offline_particles: int = 4096
    #: Seeds the filter's random generator.
    seed: int = 0
    #: State estimate: "mean" (weighted mean of the particles) or "max_weight" (the thesis's highest-weight particle).
    estimate: Literal["mean", "max_weight"] = "mean"
    #: Offline state estimate (the smoother then removes its noise): "max_weight" or "mean" (see estimate).
    offline_estimate: Literal["mean", "max_weight"] = "max_weight"
    #: Resampling scheme: "systematic" or "stratified".
    resampling: Literal["systematic", "stratified"] = "systematic"
    #: Resample a joint when its effective sample size falls below this fraction of the particles.
    ess_threshold: float = 0.3
    #: Observation model: "gaussian" (product of quality-weighted Gaussians) or "student" (heavy-tailed, robust to outliers, slower).
    likelihood: Literal["gaussian", "student"] = "gaussian"
    #: Standard deviation of one full-quality sensor observation, metres (a quality q scales its precision by q).
    observation_sigma: float = 0.035
    #: Degrees of freedom of the "student" likelihood.
    student_dof: float = 4.0
    #: Maximum joint speed of trunk and head joints, m/s (three-sigma rule: 3σ = v_max·dt).
    max_speed_trunk: float = 3.0
    #: Maximum joint speed of shoulders, elbows, hips and knees, m/s.
    max_speed_limb: float = 6.0
    #: Maximum joint speed of wrists, hands, ankles and feet, m/s.
    max_speed_extremity: float = 8.0
    #: Real time: adapt the transition noise of the limbs and extremities to each joint's recent speed (never above
    #: the maximum speed; the trunk and head, offline and the offline reference pass keep the maximum).  With the
    #: maximum every 13 ms step widens a limb's prior by ~2.7 cm, so each new frame pulls the estimate toward its own
    #: sensor and a still knee trembles ~15 mm per displayed frame.  Chosen on the tuning takes (lab 401, ten takes,
    #: gain 5, floor 0.8): still knees and ankles 14.7 → 5.2 mm per frame, mean error 4.48 → 4.41 cm, leg
    #: 8.20 → 7.98°, back 3.25 → 3.16°, within 10 cm 96.0 → 95.6 %, head at display 3.70 → 3.71 cm (with the
    #: trunk adaptive too, 0.12–0.15 cm worse on the three takes it was tried on).
    adaptive_noise: bool = True
    #: Adaptive noise: the speed used is this many times the joint's recent speed, m/s per m/s (1.5: 3.0 mm jitter
    #: but marching's leg error 12.0 → 14.8°, the filter lagging; 8: 10.0 mm).
    adaptive_gain: float = 5.0
    #: Adaptive noise: speed floor, m/s, so a still joint keeps exploring (0.5 and 1.5 gave the same errors).
    min_speed: float = 0.8
    #: Fraction of the joint's recent velocity added as a deterministic drift in the transition (0 = pure random walk).
    velocity_drift: float = 0.7
    #: Spread of the particles drawn around the first good observation of a joint, metres.
    init_spread: float = 0.05
    #: Summed observation quality a joint needs before its filter is initialised.
    init_quality: float = 0.5
    #: A joint with no usable observation for longer than this coasts (flagged in the output), seconds.
    coast_after: float = 0.2
    #: Observations of lower quality than this are ignored.
    min_quality: float = 0.05

    # --- bone-length constraint (thesis §2.3.2, eq. 2.10) ---
    #: Weigh particles by their distance |d_j − l| to the sphere around the parent joint.
    bone_constraint: bool = True
    #: Tolerance of the bone constraint (standard deviation around the sphere), metres.
    bone_sigma: float = 0.025
    #: Real time without a bones.toml: learn bone lengths from the fused skeleton as it runs.
    online_bones: bool = True
    #: Online bone lengths are used once this many well-observed poses have been averaged.
    online_bones_after: int = 30

    # --- quality weights (thesis "Mesure de qualité", figure 2.13) ---
    #: Subject distance to the sensor with full image quality, [near, far] metres.
    depth_band: tuple[float, float] = (1.0, 3.5)
    #: Image quality reaches 0 this far outside the depth band (parabolic), metres.
    depth_falloff: float = 1.5
    #: Fraction of tracked joints above which skeleton quality is 1.
    skeleton_full_fraction: float = 0.7
    #: Skeleton quality reaches 0 this far below the full fraction (parabolic).
    skeleton_falloff: float = 0.7
    #: Joint-state factor of an inferred joint (tracked = 1, not tracked = 0).
    inferred_weight: float = 0.3
    #: Distance to the reference joint with full joint quality, metres.
    reference_band: float = 0.08
    #: Joint quality reaches 0 this far beyond the reference band (parabolic), metres.
    reference_falloff: float = 0.25
    #: Quality factor of a skeleton that had to be mirrored: it was seen from behind, where Kinect tracks worse.
    mirrored_weight: float = 0.5
    #: Anti-jitter: a rising quality moves only this fraction of the way up per frame (falls at once).
    quality_rise: float = 0.5

    # --- correspondence (thesis "Correspondance") ---
    #: Start-up reference: "frontal" (the sensor the subject faces most) or "sensor" (the skeleton of reference_sensor).
    reference: Literal["frontal", "sensor"] = "frontal"
    #: At start-up, wait up to this long after the first frame for every calibrated sensor before choosing the reference, s.
    startup_wait: float = 0.5
    #: Camera name used when reference = "sensor".
    reference_sensor: str = ""
    #: A body whose median joint distance to the reference exceeds this is another person, metres.
    max_body_distance: float = 0.5
    #: The mirrored skeleton must be this much closer (mean lateral-joint distance) to be chosen, metres.
    mirror_margin: float = 0.01
    #: After the mirror test, also test the legs alone (legs swapped by the sensor in a side view: swapped back when the
    #: swapped legs are closer to the reference by leg_swap_margin, mean over the eight leg joints, metres).
    leg_swap_check: bool = True
    leg_swap_margin: float = 0.03

    # --- bad input ---
    #: Joints farther than this outside the cameras' bounding box (horizontally) are outside the room, metres.
    room_margin: float = 1.5
    #: Lowest and highest plausible joint height in world, metres.
    height_range: tuple[float, float] = (-0.3, 2.6)
    #: A sensor frame stamped more than this ahead of the newest time seen is a clock jump, seconds.
    clock_jump: float = 1.0

    # --- offline mode (thesis "Fusion des poses en post-traitement") ---
    #: Output rate of offline fusion when --rate is not given, Hz.
    offline_rate: float = 30.0
    #: Gaps in a sensor's joint longer than this stay gaps after spline resampling, seconds.
    max_gap: float = 0.2
    #: Run the filter forward and backward in time and combine both (inverse-variance weighting).
    smoothing: bool = True
    #: Offline smoother when smoothing is on: "rts" (Rauch–Tung–Striebel over the forward pass's per-joint moments with a
    #: constant-velocity model; no backward particle pass), "particle" (a backward particle pass combined with the
    #: forward one by inverse variance), or "particle+rts" (both; the most accurate and the slowest).
    smoother: Literal["rts", "particle", "particle+rts"] = "rts"
    #: RTS smoother: standard deviation of the joints' white acceleration, m/s².
    smoother_accel: float = 10.0
    #: Offline, the maximum joint speeds are scaled by this (the backward pass removes the lag a slower
    #: transition would cause in real time, so it can average more).
    offline_speed_scale: float = 0.3
    #: Offline, the trunk and head joints' maximum speed is scaled by this instead (they move smoothly, so a
    #: stronger smoothing steadies the back angle; limbs keep offline_speed_scale).
    offline_trunk_speed_scale: float = 0.15
    #: Offline, resample a joint when its effective sample size falls below this fraction of the particles (the
    #: offline filter has 4× the particles and slower transitions, so it resamples less often than ess_threshold).
    offline_ess_threshold: float = 0.15
    #: Threads of the offline filter (its joints spread over them; numba only): 1 = one core, 0 = every core.
    #: The real-time filter always runs on one thread.
    offline_threads: int = 1
    #: Offline, each sensor's joint qualities are multiplied by an inverse-variance weight learnt from how well that
    #: sensor's joint agrees with the other sensors over the take (tracking/fusion/consistency.py; 0.25–2).
    consistency_weights: bool = True
    #: Particles per joint of the real-time pass that gives the offline mode its reference skeleton.
    reference_particles: int = 256
    #: Transition noise: > 0 reads it from a pool of Gaussian values (64 one-joint windows, each joint at a random
    #: offset per step, a quarter window redrawn per step); 0 draws all of it fresh every step (slower).
    noise_pool: int = 16

    # --- trunk model (tracking/fusion/trunk.py) ---
    #: Offline: refit the eight pelvis and spine joints together as one shape that bends with the trunk's lean,
    #: learnt from the take's own fused poses (steadies the back angle against slow per-joint errors).
    trunk_model: bool = True
    #: Share of the trunk model in the output trunk joints (0 = fused joints as they are, 1 = the fitted shape).
    trunk_weight: float = 1.0
    #: Real time too: the trunk model learnt from the last 30 s of fused poses (refitted every 2 s; until the first
    #: fit, 1 s after start, the trunk passes unchanged).
    trunk_model_realtime: bool = True

    # --- view bias and latency (tracking/fusion/viewbias.py, tracking/fusion/prediction.py) ---
    #: View-bias TOML (each sensor's pull toward it along its line of sight, and its capture-to-stamp latency),
    #: removed from every sensor's joints before fusing, in real time and offline; fit one with
    #: `rehabvr fuse … --fit-view-bias` (from the recording; add `--latency-reference` for the latencies, against a
    #: reference on the recording's clock).  Empty = none.
    view_bias: str = ""
    #: Offline: also fit the take's own view bias from the disagreement between its sensors (no reference needed)
    #: and remove it (its pull terms replace the file's; the file's latencies stay).
    view_bias_self: bool = True
    #: Real time: the head (``head_at``) and ``predict`` carry the fused joints from the instant their frames were
    #: captured (stamp − calibrated latency) to the asked display time along the line of its recent estimates.
    display_prediction: bool = True
    #: Real time: the prediction follows the least-squares line of the last this-many seconds of estimates, s.
    prediction_window: float = 0.2
    #: Real time, ``predict`` (the avatar's pose at display time): every joint but the Head goes this share of the way
    #: from the last step's estimate to its line's display-time value (1 = the whole line, 0 = the estimate as it is,
    #: late by its latency).  Chosen on the tuning takes (lab 401, ten takes): 1 → 0.5 took the mean error 4.50 →
    #: 4.30 cm, samples within 10 cm 96.0 → 96.9 %, knee 8.7 → 7.8°, back 3.5 → 3.2° (limbs alone at 0.25: 4.40 cm,
    #: at 0: 4.62 cm).
    #: The Head keeps the whole line (``head_at``; with the headset IMU's share for the eyes).
    prediction_gain: float = 0.5

    # --- joint model (thesis §3.4.3, tracking/fusion/jointmodel.py) ---
    #: Joint-model TOML (Kinect joint definition → anatomical joint centre) applied to the fused output in real
    #: time and offline; fit one with `rehabvr validate … --fit-joint-model`.  Empty = off.
    joint_model: str = ""
