"""The work on one session, step by step: fuse, measures, validate, kinematics, report.

Each step is a pure function of its input files and settings that writes into its own folder
``<output>/sessions/<session>/<step>/`` and returns a small JSON-able dict.  A step's cache key
(``step_key``) is a content hash of its inputs, its settings, its upstream steps' keys and the
code's version, and is computed *before* anything runs, so a warm study run decides what to redo
without starting a cluster.  A step's folder is written beside the old one and swapped in whole
(``cache.commit``), so an interrupted step leaves the previous result or none, never half of one.
``run_step`` never raises: a failure becomes ``{"status": "failed", "error": …}`` and the
session's later steps are skipped, so one bad session cannot stop the others.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
import traceback
from pathlib import Path

import numpy as np

from app.study import cache
from app.study.discover import SessionSpec
from tracking.childcall import children_cpu

#: Steps in dependency order, and what each needs.
STEPS = ("fuse", "measures", "validate", "kinematics", "report")
UPSTREAM = {"fuse": (), "measures": ("fuse",), "validate": ("fuse",), "kinematics": ("fuse",),
            "report": ("fuse", "measures", "validate", "kinematics")}
#: Upstream steps a step does without (the report shows validation and OpenSim angles when there are some).
OPTIONAL = {"report": ("validate", "kinematics")}
#: ``--only`` stages → steps.  The table's measures come with the fusion.
STAGES = {"fuse": ("fuse", "measures"), "validate": ("validate",), "kinematics": ("kinematics",), "report": ("report",)}
#: Dask priority of each step (higher first among the ready tasks): every fusion first, as each unblocks its session,
#: then the short measures and validation, which with OpenSim's kinematics are what the study report's figures draw
#: from, then the long steps, longest first (OpenSim ~2 s of CPU per 6 s take, the session report ~1.8 s), and last
#: the study report's per-subject figures (~2 s each, ``figure``: not a step, drawn by the pipeline on a cluster), so
#: that the run ends on those shorter tasks rather than on one worker finishing a long one while the other waits.
PRIORITY = {"fuse": 40, "measures": 35, "validate": 35, "kinematics": 30, "report": 20, "figure": 15}
#: Bump a step's version when its code changes what it writes: the cache then redoes it.
STEP_VERSION = {"fuse": 1, "measures": 1, "validate": 1, "kinematics": 1, "report": 1}

FUSED = "fused.trc"


def _config(spec: SessionSpec):
    """The session's rehabvr.toml, parsed once per process and content: a study's plan computes ~5 keys per session
    and every step reads the settings again, ~10 ms of parsing each time (0.7 s of a 20-session plan)."""
    path = spec.config or None
    try:
        data = Path(path).read_bytes() if path else b""
    except OSError:  # missing, a folder, unreadable: load_config says so in its own sentence
        data = None
    return _parsed_config(path, data) if data is not None else _load_config(path)


def _load_config(path: str | None):
    from app.config import load_config

    return load_config(path)


@functools.lru_cache(maxsize=32)
def _parsed_config(path: str | None, data: bytes):
    # keyed by the file's bytes as well as its name, so an edited file is parsed again (a worker outlives a study run)
    return _load_config(path)


def _fusion_settings(spec: SessionSpec):
    settings = _config(spec).fusion
    return dataclasses.replace(settings, joint_model=spec.joint_model) if spec.joint_model else settings


def _model(spec: SessionSpec) -> str:
    from app.study.kinematics import DEFAULT_MODEL

    return spec.model or str(DEFAULT_MODEL)


def applies(step: str, spec: SessionSpec) -> bool:
    """Whether the step runs on this session at all (validation needs a reference capture)."""
    return step != "validate" or bool(spec.reference)


def step_key(step: str, spec: SessionSpec, upstream_keys: dict[str, str], digests: cache.Digests) -> str:
    """The content hash deciding whether ``step`` must be redone for ``spec``."""
    settings: dict = {}
    files: dict[str, str] = {}
    if step == "fuse":
        fusion = _fusion_settings(spec)
        settings = dataclasses.asdict(fusion)
        files = {"recording": spec.recording, "calibration": spec.calibration, "bones": spec.bones,
                 "joint_model": fusion.joint_model}
    elif step in ("measures", "validate", "report"):
        settings = dataclasses.asdict(_config(spec).analysis)
        if step == "validate":
            files = {"reference": spec.reference, "mapping": spec.mapping}
        if step == "report":
            files = {"recording": spec.recording, "calibration": spec.calibration, "reference": spec.reference, "mapping": spec.mapping}
    elif step == "kinematics":
        files = {"model": _model(spec), "bones": spec.bones}
    settings["exercise"] = spec.exercise
    return cache.key(step, STEP_VERSION[step], {k: digests.of(v) for k, v in files.items()}, settings, upstream_keys)


def _fuse(spec: SessionSpec, out: Path, upstream: dict) -> dict:
    from calibration.files import load_calibration
    from tracking.analysis.session import segments_of
    from tracking.fusion.bones import load_bones
    from tracking.fusion.files import load_recording, write_fused
    from tracking.fusion.offline import fuse_recording

    settings = _fusion_settings(spec)
    calibration = load_calibration(spec.calibration)
    recording, offsets = load_recording(spec.recording, calibration)
    bones = load_bones(spec.bones) if spec.bones else None
    traj = fuse_recording(recording, calibration, settings, bones, rng=np.random.default_rng(settings.seed), offsets=offsets)
    if len(traj) < 3:
        from tracking.errors import FormatError

        raise FormatError(f"{spec.recording}: fewer than three fused frames")
    write_fused(out / FUSED, traj.times, traj.positions)
    seen = np.isfinite(traj.positions).all(axis=-1)
    segments = segments_of(recording, float(traj.times[0]), float(traj.times[-1]))
    return {"frames": int(len(traj)), "t0": float(traj.times[0]), "duration_s": float(traj.times[-1] - traj.times[0]),
            "fused_pct": float(100 * seen.mean()), "coasting_pct": float(100 * np.mean(traj.coasting)),
            "median_spread_cm": float(100 * np.median(traj.sigma[seen])) if seen.any() else float("nan"),
            "resynced": {k: float(v) for k, v in offsets.items()}, "segments": [list(s) for s in segments]}


def fused_trajectory(out_root: Path, spec: SessionSpec, fuse_result: dict):
    """(the cached fused take as a Trajectory on the recording's clock, seconds to add to the TRC's times to get there)."""
    from tracking.analysis.reference import Trajectory
    from tracking.io.trc import read_trc

    trc = read_trc(cache.step_dir(out_root, spec, "fuse") / FUSED)
    shift = fuse_result["t0"] - float(trc.times[0])  # whatever time origin the TRC writer uses
    return Trajectory(trc.times + shift, trc.positions, "Fusion"), shift


def _measures(spec: SessionSpec, out: Path, upstream: dict, out_root: Path) -> dict:
    from app.study.measures import session_measures

    fused, _ = fused_trajectory(out_root, spec, upstream["fuse"])
    return session_measures(fused, upstream["fuse"]["segments"], _config(spec).analysis, spec.exercise)


def _validate(spec: SessionSpec, out: Path, upstream: dict, out_root: Path) -> dict:
    from app.study.measures import validation_measures
    from tracking.analysis.reference import load_reference
    from tracking.analysis.validate import validate_all

    fused, _ = fused_trajectory(out_root, spec, upstream["fuse"])
    results = validate_all(fused, [], load_reference(spec.reference, spec.mapping or None), _config(spec).analysis)
    return validation_measures(results[0])


def _kinematics(spec: SessionSpec, out: Path, upstream: dict, out_root: Path) -> dict:
    from tracking.analysis.kinematics import CLINICAL_COORDINATES, run_kinematics
    from tracking.analysis.phases import angle_range
    from tracking.fusion.bones import load_bones

    result = run_kinematics(cache.step_dir(out_root, spec, "fuse") / FUSED, _model(spec), out,
                            load_bones(spec.bones) if spec.bones else None)
    out_data = {"mot": result.mot.name, "model": result.model.name, "scaled_from": result.scaled_from,
                "marker_rms_mm": float(1000 * np.nanmedian(result.marker_rms))}
    for name in CLINICAL_COORDINATES:
        r = angle_range(result.motion.column(name))
        out_data[f"{name}_min"], out_data[f"{name}_max"] = r.minimum, r.maximum
    return out_data


def _report(spec: SessionSpec, out: Path, upstream: dict, out_root: Path) -> dict:
    from calibration.files import load_calibration
    from tracking.analysis.report import build_html
    from tracking.analysis.session import report_data
    from tracking.io.mot import read_mot
    from tracking.io.xdf import read_mocap_xdf

    calibration = load_calibration(spec.calibration)
    recording = read_mocap_xdf(spec.recording, calibration)
    fused, shift = fused_trajectory(out_root, spec, upstream["fuse"])
    notes = [f"session: {spec.name} (subject {spec.subject}{', ' + spec.date if spec.date else ''})",
             f"recording: {Path(spec.recording).name}", "fused offline by the study (cached)"]
    data, curves = report_data(f"rehabvr session report — {spec.name}", recording, calibration, fused, _config(spec).analysis,
                               spec.reference or None, spec.mapping or None, notes)
    kin = upstream.get("kinematics")
    if kin and kin.get("status") == "ok":
        motion = read_mot(cache.step_dir(out_root, spec, "kinematics") / kin["mot"])  # times of the fused TRC
        data.kinematics = dataclasses.replace(motion, times=motion.times + shift)
        data.notes.append(f"OpenSim model scaled from {kin['scaled_from']}; marker RMS error median {kin['marker_rms_mm']:.1f} mm")
    (out / "report.html").write_text(build_html(data, curves), encoding="utf-8")
    return {"html": "report.html"}


_WORK = {"fuse": _fuse, "measures": _measures, "validate": _validate, "kinematics": _kinematics, "report": _report}


def run_step(step: str, spec: SessionSpec, out_root: str, key: str, *upstream: dict) -> dict:
    """Do one step of one session (on a worker or in-process) and cache it; never raises.

    upstream : the results of ``UPSTREAM[step]``, in that order (a failed or skipped one skips this step)
    """
    root = Path(out_root)
    named = dict(zip(UPSTREAM[step], upstream))
    bad = [u for u in UPSTREAM[step] if u not in OPTIONAL.get(step, ()) and named.get(u, {}).get("status") != "ok"]
    if bad:
        return {"step": step, "session": spec.name, "key": key, "status": "skipped", "error": f"{bad[0]} did not succeed"}
    # CPU of this process and of the child processes it waited for (OpenSim, the C3D reader); a worker runs one task at a
    # time, and the step's own thread's share tells the step's work from a Dask worker's other threads meanwhile
    started, cpu, cpu_children, cpu_thread = time.perf_counter(), time.process_time(), children_cpu(), time.thread_time()
    tmp = cache.begin(root, spec, step)
    try:
        work = _WORK[step]
        data = work(spec, tmp, named) if step == "fuse" else work(spec, tmp, named, root)
    except Exception as exc:  # isolate the session: any failure is reported with the session and step, not raised
        cache.abandon(tmp)
        from tracking.errors import RehabvrError

        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        error = detail if isinstance(exc, RehabvrError) else f"{type(exc).__name__}: {detail}"
        return {"step": step, "session": spec.name, "key": key, "status": "failed", "error": error,
                "traceback": "" if isinstance(exc, RehabvrError) else traceback.format_exc(limit=6)}
    result = {"step": step, "session": spec.name, "key": key, "status": "ok", "wall_s": time.perf_counter() - started,
              "cpu_s": time.process_time() - cpu, "thread_cpu_s": time.thread_time() - cpu_thread,
              "child_cpu_s": children_cpu() - cpu_children, **data}
    result = json.loads(json.dumps(result, default=float))  # plain floats, as a later run reads them from the cache
    cache.commit(root, spec, step, tmp, result)
    return result
