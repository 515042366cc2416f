"""One motion model: every implementation of the filter step takes it from ``tracking.fusion.motion``, and each compiled
path gives its numpy reference's result (bit for bit where the arithmetic order is the same, else to a stated tolerance),
with coasting, bone constraints and resampling exercised."""

from dataclasses import dataclass, replace

import numpy as np
import pytest

from tests.tolerances import TOL
from tests.tracking.fusion.simple_sim import simulate
from tracking.fusion import kernels, motion, offline
from tracking.fusion.bones import BoneLengths
from tracking.fusion.motion import MotionModel
from tracking.fusion.offline import fuse_recording
from tracking.fusion.realtime import RealtimeFusion
from tracking.fusion.settings import FusionSettings
from tracking.skeleton import BONES, JOINT_INDEX

S = replace(FusionSettings(), particles=256, reference_particles=64)
needs_numba = pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")

#: Joints every sensor loses between 1.2 and 2.0 s (both sides: a mirrored sensor swaps them), so they coast.
HANDS = [JOINT_INDEX[n] for n in ("WristLeft", "WristRight", "HandLeft", "HandRight", "HandTipLeft", "HandTipRight",
                                  "ThumbLeft", "ThumbRight")]


@pytest.fixture(scope="module")
def take():
    """A 3 s marching take whose hands no sensor sees from 1.2 to 2.0 s."""
    rec = simulate("marching", duration=3.0, seed=11)
    tracks = []
    for tr in rec.tracks:
        pos = tr.positions.copy()
        gone = (tr.times > 1.2) & (tr.times < 2.0)
        pos[np.ix_(gone, np.arange(pos.shape[1]), HANDS)] = np.nan
        tracks.append(replace(tr, positions=pos))
    return replace(rec, tracks=tracks)


@dataclass
class _Recording:
    tracks: list
    path: str = "<simulated>"


def _realtime(take, settings, compiled: bool, model: MotionModel | None = None, bones=None):
    """Per step (positions, sigma, coasting, velocity) and the final particles of one real-time run."""
    fusion = RealtimeFusion(take.calibration, settings, np.random.default_rng(5), bones=bones, motion=model)
    fusion._compiled = compiled and fusion._compiled
    steps = []
    frames, i = take.merged_frames(), 0
    for t in np.arange(0.05, 3.0, 1 / 30):
        while i < len(frames) and frames[i].time <= t:
            fusion.update(frames[i])
            i += 1
        out = fusion.step(float(t))
        steps.append((out.positions, out.sigma, out.coasting, fusion.velocity.copy()))
    return [np.array(v) for v in zip(*steps)], fusion


def test_motion_model_reads_the_settings_and_the_three_sigma_rule():
    rt, off = MotionModel.realtime(S), MotionModel.offline(S, sequences=2)
    head, hand = JOINT_INDEX["Head"], JOINT_INDEX["HandLeft"]
    assert rt.v_max[head] == S.max_speed_trunk and rt.v_max[hand] == S.max_speed_extremity
    np.testing.assert_allclose(rt.sigma(0.03), rt.v_max * 0.03 / 3)           # three sigmas = the largest move
    assert off.v_max.shape == (50,)
    assert off.v_max[25 + head] == S.max_speed_trunk * S.offline_trunk_speed_scale
    assert off.v_max[hand] == S.max_speed_extremity * S.offline_speed_scale
    np.testing.assert_allclose(off.sigma_per_second() * 0.03, off.v_max * 0.03 / 3)
    params = dict(zip(motion.KERNEL_PARAMS, rt.kernel_params()))
    assert params == {"coast_after": S.coast_after, "velocity_drift": S.velocity_drift, "smoothing": motion.VELOCITY_SMOOTHING,
                      "coast_decay": motion.COAST_DECAY, "bone_precision": 1 / (2 * S.bone_sigma ** 2), "min_step": motion.MIN_STEP_S,
                      "sigmas_per_max_move": motion.SIGMAS_PER_MAX_MOVE, "adaptive": float(S.adaptive_noise),
                      "adaptive_gain": S.adaptive_gain}
    floor = rt.speed_floor                                                # the trunk and head are never slowed
    assert floor[head] == S.max_speed_trunk and floor[hand] == S.min_speed
    speed = np.zeros(25)
    np.testing.assert_allclose(rt.sigma(0.03, speed)[[head, hand]], np.array([S.max_speed_trunk, S.min_speed]) * 0.01)
    velocity = np.ones((25, 3))
    coasting = np.zeros(25, dtype=bool)
    coasting[hand] = True
    drift = rt.drift(velocity, 0.1, coasting)
    assert (drift[hand] == 0).all() and drift[head] == pytest.approx(np.full(3, S.velocity_drift * 0.1))
    rt.decay(velocity, coasting)
    assert velocity[hand] == pytest.approx(np.full(3, motion.COAST_DECAY)) and (velocity[head] == 1).all()
    rt.update_velocity(velocity, np.full((25, 3), 0.3), np.zeros((25, 3)), 0.1)
    assert velocity[head] == pytest.approx(np.full(3, 0.5 * 3.0 + 0.5 * 1.0))


@needs_numba
@pytest.mark.parametrize("case", ["online bones", "bones file", "max weight", "no bone term", "other motion constants",
                                  "fixed transition noise", "other adaptive noise"])
def test_compiled_realtime_step_is_the_numpy_step_bit_for_bit(take, case):
    settings, model, bones = S, None, None
    if case == "bones file":
        bones = BoneLengths(np.full(len(BONES), 0.25))
    elif case == "max weight":
        settings = replace(S, estimate="max_weight")
    elif case == "no bone term":
        settings = replace(S, bone_constraint=False)
    elif case == "fixed transition noise":
        settings = replace(S, adaptive_noise=False)
    elif case == "other adaptive noise":
        settings = replace(S, adaptive_noise=True, adaptive_gain=2.0, min_speed=0.3)
    elif case == "other motion constants":   # the kernels read the model's numbers, not copies of their own
        model = replace(MotionModel.realtime(S), smoothing=0.3, coast_decay=0.8, velocity_drift=0.4, coast_after=0.1, bone_sigma=0.04,
                        sigmas_per_max_move=2.5)
    (pos_c, sig_c, coast_c, vel_c), fc = _realtime(take, settings, True, model, bones)
    (pos_n, sig_n, coast_n, vel_n), fn = _realtime(take, settings, False, model, bones)
    assert coast_c[:, HANDS].any() and not coast_c[-1, HANDS].any()        # the hands coasted, then came back
    assert fc.bank.resample_count > 20
    np.testing.assert_array_equal(pos_c, pos_n)
    np.testing.assert_array_equal(sig_c, sig_n)
    np.testing.assert_array_equal(coast_c, coast_n)
    np.testing.assert_array_equal(vel_c, vel_n)
    np.testing.assert_array_equal(fc.bank.x, fn.bank.x)
    if case in ("other motion constants", "fixed transition noise", "other adaptive noise"):
        (pos_d, *_), _ = _realtime(take, S, True)
        assert np.nanmax(np.abs(pos_d - pos_c)) > 1e-3                   # and those numbers matter


class _Lockstep:
    """Stands in for ``kernels.fused_step``: runs the numba kernel and, on copies of the same inputs, its numpy twin
    (``kernels.fused_step_numpy``), records how far apart they land, and lets the run go on with the kernel's result."""

    def __init__(self):
        self.kernel = kernels.fused_step
        self.calls = []

    def __call__(self, x, logw, pool, offsets, sig, drift, mean, a, parent, length, b, live, ess_min, uniforms, use_max, est, spread,
                 resampled):
        twin = [x.copy(), logw.copy(), est.copy(), spread.copy(), resampled.copy()]
        kernels.fused_step_numpy(twin[0], twin[1], pool, offsets, sig, drift, mean, a, parent, length, b, live, ess_min, uniforms, use_max,
                                 *twin[2:])
        self.kernel(x, logw, pool, offsets, sig, drift, mean, a, parent, length, b, live, ess_min, uniforms, use_max, est, spread, resampled)
        moved = np.abs(x - twin[0]).max(axis=0) > TOL.float32                    # (J, P) particles that landed elsewhere
        self.calls.append({"est": np.abs(est - twin[2])[live].max(initial=0.0), "spread": np.abs(spread - twin[3])[live].max(initial=0.0),
                           "resampled": (resampled != twin[4]).sum(), "moved": moved[live].mean() if live.any() else 0.0,
                           "any_resampled": resampled[live].any(), "bone": (b[live] > 0).any(), "coasting": (a[live] == 0).any()})


@needs_numba
@pytest.mark.parametrize("mode", ["realtime", "offline"])
def test_compiled_particle_kernel_is_its_numpy_twin_at_every_step(take, monkeypatch, mode):
    """Every fused step of a run (transition, observation and bone terms, weights, estimate, systematic resampling),
    numba kernel against its numpy twin from the same state and random draws: the kernel sums in float32 with fastmath
    where the twin sums in float64, so estimates and spreads agree to 1e-5 m and a resampling position that ties a
    cumulative weight within rounding may pick the neighbouring particle."""
    lockstep = _Lockstep()
    monkeypatch.setattr(kernels, "fused_step", lockstep)
    if mode == "realtime":
        _realtime(take, S, False)   # (the numpy book-keeping calls the particle kernel through kernels.fused_step)
    else:
        monkeypatch.setattr(kernels, "wavefront_step", None)
        fuse_recording(_Recording(take.tracks), take.calibration, S, particles=256, rng=np.random.default_rng(3))
    calls = lockstep.calls
    assert len(calls) > 80
    assert sum(c["any_resampled"] for c in calls) > 20 and sum(c["bone"] for c in calls) > len(calls) / 2
    assert sum(c["coasting"] for c in calls) > 10
    assert max(c["est"] for c in calls) < TOL.float32
    assert max(c["spread"] for c in calls) < TOL.float32
    assert sum(c["resampled"] for c in calls) <= 2               # an ESS right at the threshold may decide either way
    assert np.mean([c["moved"] for c in calls]) < 0.01


@needs_numba
@pytest.mark.parametrize("case", ["default", "backward particle pass", "other motion constants"])
def test_compiled_offline_wavefront_is_the_numpy_wavefront_bit_for_bit(take, monkeypatch, case):
    settings = replace(S, smoother="particle") if case == "backward particle pass" else S
    if case == "other motion constants":
        make = MotionModel.offline
        monkeypatch.setattr(MotionModel, "offline", classmethod(
            lambda cls, s, sequences=1: replace(make(s, sequences), smoothing=0.3, coast_decay=0.8, velocity_drift=0.4, bone_sigma=0.04,
                                                sigmas_per_max_move=2.5)))
    out = []
    for wavefront in (kernels.wavefront_step, None):
        monkeypatch.setattr(kernels, "wavefront_step", wavefront)
        out.append(fuse_recording(_Recording(take.tracks), take.calibration, settings, particles=128, rng=np.random.default_rng(3)))
    compiled, numpy_loop = out
    assert compiled.coasting[:, HANDS].any()
    np.testing.assert_array_equal(compiled.positions, numpy_loop.positions)
    np.testing.assert_array_equal(compiled.sigma, numpy_loop.sigma)
    np.testing.assert_array_equal(compiled.coasting, numpy_loop.coasting)
    if case == "other motion constants":
        monkeypatch.undo()
        default = fuse_recording(_Recording(take.tracks), take.calibration, settings, particles=128, rng=np.random.default_rng(3))
        assert np.nanmax(np.abs(default.positions - compiled.positions)) > 1e-3


def test_offline_filter_takes_its_motion_from_the_motion_model():
    assert not hasattr(offline, "VELOCITY_SMOOTHING")
    assert MotionModel.offline(S).coast_decay == motion.COAST_DECAY


@pytest.mark.parametrize("exercise", ["standing", "marching"])
def test_adaptive_noise_steadies_a_still_leg_without_losing_a_moving_one(exercise):
    """With the transition noise at the maximum speed every 13 ms step widens a limb's prior by centimetres, so each new
    frame drags the estimate toward its own sensor; following the recent speed, a still knee trembles far less and a
    marching one is followed as closely (the second, simpler simulator: its sensors have their own drifting biases)."""
    rec = simulate(exercise, duration=5.0, seed=23)
    fixed = RealtimeFusion(rec.calibration, replace(S, adaptive_noise=False), np.random.default_rng(2))
    adaptive = RealtimeFusion(rec.calibration, replace(S, adaptive_noise=True), np.random.default_rng(2))
    ticks, (out_f, out_a) = rec.run_realtime(fixed, adaptive, rate=75.0)
    keep = ticks > 1.0
    truth = rec.truth_at(ticks[keep])
    knees = [JOINT_INDEX["KneeLeft"], JOINT_INDEX["KneeRight"]]
    result = {}
    for name, outs in (("fixed", out_f), ("adaptive", out_a)):
        pos = np.array([o.positions for o in outs])[keep]
        error = np.nanmean(np.linalg.norm(pos - truth, axis=-1))
        # the knees' move between consecutive outputs beyond the truth's own move
        excess = np.linalg.norm(np.diff(pos[:, knees] - truth[:, knees], axis=0), axis=-1)
        result[name] = (error, np.nanmedian(excess))
    assert result["adaptive"][1] < 0.6 * result["fixed"][1], result
    assert result["adaptive"][0] < 1.05 * result["fixed"][0], result
