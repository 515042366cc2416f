"""Client-stamped (LSL-KinectV2) versus LSL-stamped recordings of the same takes, fused offline (issue 15).

Each take is simulated once (``tracking.sim.session``: every sensor effect on, realistic calibration error), then
written as LabRecorder would have recorded it from four sensor PCs with their own clocks (booted hours apart, ±20
ppm drift; ``tracking.sim.lsl_clients``), several ways:

- ``lsl``       — each sender stamps the sensor's capture time on its PC's LSL clock;
- ``client``    — the public LSL-KinectV2 client: stamps relative to its clock origin, ``created_at`` in the header;
- ``lsl push``  — a sender stamping on its LSL clock at ``push_sample`` (pylsl's default), in the same frame handler
  as the client, so with the same delay: what the client's stamps would be if its placement cost nothing;
- ``no header`` — the client file with ``created_at = 0``: what a reader ignoring the header must do
  (correlate joint speeds over the whole take — the path before this issue; ``--cases`` only);
- ``client hdr`` — the client file read with the header placement alone (``read_mocap_xdf(timing="offsets")``:
  no bounded correlation), to show what that correlation's refinements cost (``--cases`` only; no command line
  option reads this way).

Every file goes through the application's reader (``tracking.io.xdf.read_mocap_xdf``: clock offsets, header,
pieces, bounded correlation), is fused offline (``tracking.fusion.offline.fuse_recording``) and compared with the
truth on the recorder clock on a 30 Hz grid (first second left out): mean joint error raw, and after removing the
one global lag that minimises it (what a validation against a marker system does before comparing).  The client's
frame handler runs after the sensor's own timestamp; ``handler_delay`` (uniform range per PC, s, plus jitter) sets
by how much — 0 isolates the placement, the realistic range adds what the client's file cannot tell.

**The lab's latency calibration.**  One lab is simulated throughout: the same four sensors (their capture-to-stamp
latencies, surface pull and depth offsets: bias draw ``LAB``) on the same four PCs (each PC's handler delay drawn
once from ``LAB``; a handler's delay is the PC's, not the take's), with a new subject, motion and seed per take and
the clocks of a new day (boot times, drift, client start and outlet-creation delay drawn per take).  As a clinic
does with a marker system, each sender's latency is measured once on the *fitting takes* ``FITTING_TAKES``
(recorded the same way, read by the same reader, each sensor's trunk and head against the reference with
``viewbias.estimate_lag`` — what ``rehabvr fuse --fit-view-bias --latency-reference`` does; the benchmark's truth
stands in for the marker system; median over the fitting takes) and taken off the stamps of the *held-out takes*
(seeds ``HELD_OUT_SEEDS``; ``ViewBias.latency`` through ``fuse_recording``).  Each stamping gets its own
calibration (a lab calibrates what it records).  Three comparisons are printed:

(a) client / LSL, neither calibrated;  (b) client / LSL, both with the latencies calibrated on the fitting takes;
(c) client / ``lsl push``, neither calibrated (same handler delay, LSL-clock stamps).

Used by ``benchmarks/fusion_accuracy.py --clock client``; also runnable alone:

    .venv/bin/python benchmarks/_client_timing.py [--seeds 21 22] [--exercises walking lifting deep_squat] [--particles N]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

#: Seeds never used to choose a timing parameter: MIN_REFINEMENT_S and MAX_REFINE_SPREAD_S came from seeds 1-10;
#: seeds 11-15 were looked at with a first version (a single reference, 0.1 s) and are no longer held out.  Seed 22's
#: walk was the one false refinement of the reader's correlation before MAX_REFINE_SPREAD_S (diagnosed, not tuned on:
#: the spread limit comes from seeds 1-10); 26-30 were first run after that change.
HELD_OUT_SEEDS = (21, 22, 23, 24, 25, 26, 27, 28, 29, 30)
#: The issue's takes; the simulator has no sit-to-stand, so the deep squat (hips to chair height and back) stands in.
EXERCISES = ("walking", "lifting", "deep_squat")
#: The lab: bias draw of its four sensors and of its four PCs' handler delays (the same in every take).
LAB = 601
#: The lab's latency calibration takes (exercise, subject/seed): never evaluated, not among the held-out seeds.
FITTING_TAKES = (("walking", 101), ("lifting", 102), ("deep_squat", 103))
#: Client handler delay after the sensor's stamp: none (placement only), and a plausible range per PC, s.
HANDLER_DELAYS = {"no handler delay": ((0.0, 0.0), 0.0), "handler 30-60 ms": ((0.03, 0.06), 0.004)}
EVAL_RATE = 30.0
WARMUP_S = 1.0
#: Global lags tried when removing the fused output's overall delay against the truth, s.
LAGS = np.arange(-0.20, 0.2001, 0.005)
#: (case, latency calibrated) fused per take by default; "no header" and "client hdr" are added by ``--cases``.
RUNS = (("lsl", False), ("lsl", True), ("client", False), ("client", True), ("lsl push", False))
EXTRA_RUNS = (("no header", False), ("client hdr", True))
CASES = ("lsl", "client", "lsl push", "no header", "client hdr")
#: How each case's file is stamped (``tracking.sim.lsl_clients.STAMPINGS``).
STAMPING = {"lsl": "lsl", "client": "client", "lsl push": "lsl-push", "no header": "client", "client hdr": "client"}
#: What a run not made shows.
_SKIPPED = {"raw": float("nan"), "aligned": float("nan"), "lag": float("nan"), "placement": []}


def _errors(times: np.ndarray, positions: np.ndarray, truth_times: np.ndarray, truth_pos: np.ndarray) -> tuple[float, float, float]:
    """(mean joint error raw cm, after the best global lag cm, that lag s) of a fused trajectory against the truth."""
    from tracking.analysis.resample import resample_cubic

    grid = np.arange(truth_times[0] + WARMUP_S, truth_times[-1] - 0.1, 1.0 / EVAL_RATE)
    est = resample_cubic(times, positions, grid)

    def cost(lag: float) -> float:
        truth = resample_cubic(truth_times, truth_pos, grid - lag)
        with np.errstate(invalid="ignore"):
            return 100.0 * float(np.nanmean(np.linalg.norm(est - truth, axis=-1)))

    costs = np.array([cost(lag) for lag in LAGS])
    k = int(np.nanargmin(costs))
    return cost(0.0), float(costs[k]), float(LAGS[k])


def lab_take(exercise: str, seed: int, handler: tuple[tuple[float, float], float], duration: float):
    """(simulated session, its four senders) of one take in the lab: the lab's sensors (bias draw ``LAB``) and PCs
    (each PC's handler delay drawn once from ``LAB``), this take's subject/motion/seed and its day's clocks."""
    from tracking.sim.lsl_clients import draw_senders
    from tracking.sim.session import simulate_session

    session = simulate_session(exercise, duration=duration, seed=seed, calibration_error=True, subject=seed, bias_seed=LAB)
    n = len(session.tracks)
    delays = np.random.default_rng(LAB).uniform(*handler[0], n)                 # the PCs' own frame-handler delays
    senders = draw_senders(n, np.random.default_rng(1000 + seed), handler_jitter=handler[1])
    return session, [replace(s, handler_delay=float(d)) for s, d in zip(senders, delays)]


def _record(path: Path, session, senders, case: str, seed: int):
    """The take recorded as ``case`` and read back through the application's reader."""
    from tracking.io.xdf import read_mocap_xdf
    from tracking.sim.lsl_clients import write_lab_recording

    write_lab_recording(path, session.tracks, senders, STAMPING[case], np.random.default_rng(seed),
                        header_created_at=case != "no header", overwrite=True)
    return read_mocap_xdf(path, session.calibration_used, timing="offsets" if case == "client hdr" else "auto")


def fit_latencies(case: str, handler: tuple[tuple[float, float], float], duration: float, folder: Path) -> dict[str, float]:
    """{sensor: latency s} of the lab's senders recorded as ``case``, measured on ``FITTING_TAKES`` against their truth
    the way ``rehabvr fuse --fit-view-bias --latency-reference`` does (trunk and head, ``estimate_lag``; median)."""
    from tracking.analysis.reference import sensor_trajectories
    from tracking.fusion.viewbias import CENTRE_JOINTS, estimate_lag
    from tracking.sim.lsl_clients import RECORDER_START

    lags: dict[str, list[float]] = {}
    for exercise, seed in FITTING_TAKES:
        session, senders = lab_take(exercise, seed, handler, duration)
        recording = _record(folder / f"fit_{exercise}_{seed}_{case.replace(' ', '_')}.xdf", session, senders, case, seed)
        for t in sensor_trajectories(recording, session.calibration_used):
            lag = estimate_lag(t.times, t.positions, RECORDER_START + session.truth.times, session.truth.positions,
                               joints=CENTRE_JOINTS)
            lags.setdefault(t.name, []).append(lag)
    return {name: float(np.nanmedian(v)) for name, v in lags.items() if np.isfinite(v).any()}


def compare_take(exercise: str, seed: int, handler: tuple[tuple[float, float], float], duration: float, particles: int,
                 folder: Path, runs=RUNS, latencies: dict[str, dict[str, float]] | None = None) -> dict[tuple[str, bool], dict]:
    """Per (case, calibrated): raw/lag-removed error (cm), the lag, and the placement lines of the reader."""
    from tracking.fusion.offline import fuse_recording
    from tracking.fusion.settings import FusionSettings
    from tracking.fusion.viewbias import ViewBias
    from tracking.sim.lsl_clients import RECORDER_START

    session, senders = lab_take(exercise, seed, handler, duration)
    settings = FusionSettings()
    out, read = {}, {}
    for case, calibrated in runs:
        if case not in read:
            read[case] = _record(folder / f"{exercise}_{seed}_{case.replace(' ', '_')}.xdf", session, senders, case, seed)
        recording = read[case]
        view = None
        if calibrated:
            lat = (latencies or {})[case]
            view = ViewBias.zero(tuple(lat)).with_latency(lat)   # the take's own pull terms are fitted as without it
        fused = fuse_recording(recording, session.calibration_used, settings, rate=EVAL_RATE, particles=particles,
                               rng=np.random.default_rng(settings.seed), view_bias=view)
        shift = 0.0
        if case == "no header":
            # nothing in this file is on the recorder clock: the output is on the clock of the stream the others were
            # correlated against; put that stream's first sample where the truth has it (favours this case)
            ref = next((t for t in recording.tracks if "correlated against it" in t.info["placement"].note), None)
            if ref is not None:
                k = [t.source_id for t in session.tracks].index(ref.source_id)
                shift = float(ref.times[0] - (RECORDER_START + session.tracks[k].times[0]))
        raw, aligned, lag = _errors(fused.times - shift, fused.positions, RECORDER_START + session.truth.times,
                                    session.truth.positions)
        out[case, calibrated] = {"raw": raw, "aligned": aligned, "lag": lag,
                                 "placement": [t.info["placement"].describe() for t in recording.tracks if "placement" in t.info]}
    return out


def _getter(r: dict):
    """g(case, calibrated, what="raw") of one take's results (NaN for a run not made)."""
    return lambda case, cal, what="raw": r.get((case, cal), _SKIPPED)[what]


def _ratio(r: dict, a: tuple[str, bool], b: tuple[str, bool], what: str = "raw") -> float:
    return r.get(a, _SKIPPED)[what] / r.get(b, _SKIPPED)[what]


#: The comparisons printed: label → (numerator run, denominator run).
COMPARISONS = {"(a) client / LSL, no calibration": (("client", False), ("lsl", False)),
               "(b) client / LSL, both calibrated": (("client", True), ("lsl", True)),
               "(c) client / LSL push, no calib.": (("client", False), ("lsl push", False)),
               "(b') client hdr / LSL, both cal.": (("client hdr", True), ("lsl", True))}


def run(exercises=EXERCISES, seeds=HELD_OUT_SEEDS, duration: float = 20.0, particles: int | None = None,
        delays: dict = HANDLER_DELAYS, verbose: bool = False, runs=RUNS) -> dict:
    """{delay label: {exercise: {seed: compare_take(...)}}}, printing the calibration and one line per take."""
    from tracking.fusion.settings import FusionSettings

    particles = particles or FusionSettings().offline_particles
    results: dict = {}
    with tempfile.TemporaryDirectory(prefix="rehabvr-client-timing-") as tmp:
        for label, handler in delays.items():
            print(f"\n== client timing, {label} (lab {LAB}; {_seed_set(seeds)}; {duration:.0f} s takes, "
                  f"{particles} particles offline)")
            latencies = {}
            for case in sorted({c for c, cal in runs if cal}):
                t0 = time.perf_counter()
                latencies[case] = fit_latencies(case, handler, duration, Path(tmp))
                lat = ", ".join(f"{n} {1e3 * v:.0f}" for n, v in latencies[case].items())
                print(f"  latency calibration, {case} stamps, on fitting takes "
                      f"{', '.join(f'{e} {s}' for e, s in FITTING_TAKES)}: {lat} ms   ({time.perf_counter() - t0:.0f} s)", flush=True)
            print(f"  {'take':<12} {'seed':>4}  {'LSL cm':>7} {'client':>7} {'(a)':>6}  {'lag-removed (a)':>15}  "
                  f"{'LSL cal':>7} {'client cal':>10} {'(b)':>6}  {'LSL push':>8} {'(c)':>6}  {'lag ms client (LSL, cal: client, LSL)':>38}")
            for seed in seeds:          # every exercise of a seed before the next seed: a cut-short run stays balanced
                for ex in exercises:
                    t0 = time.perf_counter()
                    r = compare_take(ex, seed, handler, duration, particles, Path(tmp), runs, latencies)
                    results.setdefault(label, {}).setdefault(ex, {})[seed] = r
                    g = _getter(r)
                    print(f"  {ex:<12} {seed:>4}  {g('lsl', False):7.2f} {g('client', False):7.2f} "
                          f"{_ratio(r, *COMPARISONS['(a) client / LSL, no calibration']):6.3f}  "
                          f"{_ratio(r, ('client', False), ('lsl', False), 'aligned'):15.3f}  "
                          f"{g('lsl', True):7.2f} {g('client', True):10.2f} {_ratio(r, *COMPARISONS['(b) client / LSL, both calibrated']):6.3f}  "
                          f"{g('lsl push', False):8.2f} {_ratio(r, *COMPARISONS['(c) client / LSL push, no calib.']):6.3f}  "
                          f"{1e3 * g('client', False, 'lag'):13.0f} ({1e3 * g('lsl', False, 'lag'):.0f}, cal: "
                          f"{1e3 * g('client', True, 'lag'):.0f}, {1e3 * g('lsl', True, 'lag'):.0f})"
                          f"   ({time.perf_counter() - t0:.0f} s)", flush=True)
                    if verbose:
                        for (case, cal), v in r.items():
                            if not cal and case != "lsl":
                                for line in v["placement"]:
                                    print(f"      {case}: {line}")
                    if ("client hdr", True) in r:
                        print(f"      client hdr, calibrated: {g('client hdr', True):.2f} cm, "
                              f"{_ratio(r, ('client hdr', True), ('lsl', True)):.3f} × LSL calibrated, lag {1e3 * g('client hdr', True, 'lag'):.0f} ms")
                    if ("no header", False) in r:
                        print(f"      no header: {g('no header', False):.2f} cm, {_ratio(r, ('no header', False), ('lsl', False)):.3f} × LSL")
    summarize(results)
    return results


def _seed_set(seeds) -> str:
    """'held-out seeds 21, 22' — or says that some of them are not held out."""
    names = ", ".join(map(str, seeds))
    return f"held-out seeds {names}" if set(seeds) <= set(HELD_OUT_SEEDS) else f"seeds {names}, NOT all held out"


def _span(values: list[float]) -> str:
    v = [x for x in values if np.isfinite(x)]
    return f"{min(v):.3f}-{max(v):.3f}" if v else "  (not run)"


def summarize(results: dict) -> None:
    """Per delay setting and exercise: the range over seeds of each comparison, raw (and (a) lag-removed), vs 5 %."""
    seeds = sorted({seed for by_ex in results.values() for by_seed in by_ex.values() for seed in by_seed})
    print(f"\nmean joint error ratios, range over {_seed_set(seeds)} (target <= 1.05; latencies calibrated on "
          f"{', '.join(f'{e} {s}' for e, s in FITTING_TAKES)}):")
    for label, by_ex in results.items():
        for ex, by_seed in by_ex.items():
            cells = []
            for name, (a, b) in COMPARISONS.items():
                values = [_ratio(r, a, b) for r in by_seed.values()]
                ok = [v for v in values if np.isfinite(v)]
                verdict = "" if not ok else (" PASS" if max(ok) <= 1.05 else " FAIL")
                cells.append(f"{name.split(' ')[0]} {_span(values)}{verdict}")
            aligned = [_ratio(r, ("client", False), ("lsl", False), "aligned") for r in by_seed.values()]
            old = [_ratio(r, ("no header", False), ("lsl", False)) for r in by_seed.values()]
            extra = f"  (no header {_span(old)})" if np.isfinite(old).any() else ""
            print(f"  {label:<18} {ex:<12} " + "  ".join(cells) + f"  [(a) lag-removed {_span(aligned)}]" + extra)
    print("  " + "; ".join(f"{k.split(' ')[0]} = {k[4:].strip()}" for k in COMPARISONS))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--exercises", nargs="+", default=list(EXERCISES))
    parser.add_argument("--seeds", type=int, nargs="+", default=list(HELD_OUT_SEEDS))
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--particles", type=int, default=None)
    parser.add_argument("--delays", nargs="+", choices=("none", "handler"), default=["handler"],
                        help="client handler delays to run: none (placement only) and/or handler (30-60 ms per PC, default)")
    parser.add_argument("--cases", nargs="+", choices=CASES[1:], default=["client", "lsl push"],
                        help="what to compare with the LSL-stamped file (default client and lsl push; 'no header' is the old path)")
    parser.add_argument("--verbose", action="store_true", help="print the reader's placement line of every stream")
    args = parser.parse_args(argv)
    delays = {label: d for key, (label, d) in zip(("none", "handler"), HANDLER_DELAYS.items()) if key in args.delays}
    uncalibrated = bool(set(args.cases) & {"client", "lsl push", "no header"})   # compared with the uncalibrated LSL file
    runs = tuple((c, cal) for c, cal in RUNS + EXTRA_RUNS if c in args.cases or (c == "lsl" and (cal or uncalibrated)))
    run(tuple(args.exercises), tuple(args.seeds), args.duration, args.particles, delays, args.verbose, runs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
