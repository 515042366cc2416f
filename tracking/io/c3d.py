"""C3D marker files: export fused trajectories (ezc3d), read reference (Vicon-like) captures (py-c3d, streamed).

C3D is Z up like the lab world W, so points are written as world coordinates
(in mm by default, the C3D habit) and read back into world metres honouring
``POINT:UNITS``.  A marker missing in a frame is written the C3D way: residual
−1 (and zero coordinates), which ezc3d and every C3D reader turn into "not
seen".  C3D frames carry no times, only ``POINT:RATE`` from the first frame;
the clock time of that first frame is kept in the parameter
``REHABVR:TIME_ORIGIN`` (a string of seconds, so no float32 rounding of a
clock at 12 000 s) whenever it is not 0.  A Vicon capture's markers can be turned into Kinect joint
centres with a mapping file (TOML)::

    # vicon_to_kinect.toml — each joint is the mean of the listed markers
    [joints]
    SpineBase = ["LASI", "RASI", "LPSI", "RPSI"]
    KneeLeft = ["LKNE", "LKNM"]
    Head = ["LFHD", "RFHD", "LBHD", "RBHD"]

Writing goes through ezc3d.  Reading goes through py-c3d (the ``c3d`` package), which
streams the point block one frame at a time into one preallocated array: ezc3d
materialises the whole file (every point, residual, camera mask and analog
channel, ~13 × the file: 489 MB for a 10-minute, 44-marker take at 100 Hz),
where this holds the positions only (T × M × 3 float64, 63 MB for that take).
py-c3d is pure Python, so a corrupted file cannot crash the process (ezc3d
segfaults on some corrupted parameter sections, found by fuzzing) and every
loop is bounded by the file's size; before a frame is read, the size the
header and parameters promise is checked against the file, so a cut-off or
lying file is one ``FormatError`` sentence, never a hang, a huge allocation or
a half-read take (the fuzzing cases that crashed ezc3d are tests).  So the file
is read in this process; ``read_c3d(..., isolate=True)`` can still run the
reader in a child process with a timeout (``tracking.childcall``).
"""

from __future__ import annotations

import os
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path

import ezc3d
import numpy as np

from tracking.errors import FormatError
from tracking.io.trc import UNIT_SCALE_M, check_trajectories, rate_of
from tracking.tomlfile import read_toml
from tracking.skeleton import JOINT_INDEX, JOINT_NAMES, N_JOINTS

#: Metres per C3D POINT:UNITS value.
#: Rate written when it cannot be told from the times (a single frame), Hz.
DEFAULT_RATE_HZ = 30.0
C3D_BLOCK = 512
C3D_KEY = 0x50
PROCESSOR_INTEL = 84
#: Seconds a reader in a child process (``isolate=True``) may take before the file is declared unreadable.
PROBE_TIMEOUT_S = 120.0
#: Parameter group and name of the clock time of the first frame (seconds, as a string).
TIME_ORIGIN_GROUP = "REHABVR"
TIME_ORIGIN_PARAMETER = "TIME_ORIGIN"
#: Residual of a marker not seen in a frame (C3D convention).
RESIDUAL_MISSING = -1.0


@dataclass(frozen=True, eq=False)
class C3dData:
    """A C3D file's points.

    times : (T,) float64 — seconds from the first frame
    positions : (T, M, 3) float64 — world W metres (Z up), NaN where a marker was not seen
    names : M labels (joint names when read through a mapping)
    rate : float — POINT:RATE, Hz
    time_origin : clock time of the file's time 0 (its first frame), seconds (``REHABVR:TIME_ORIGIN``), or None if absent
    """

    times: np.ndarray
    positions: np.ndarray
    names: tuple[str, ...]
    rate: float
    time_origin: float | None = None


def write_c3d(path: str | os.PathLike, times: np.ndarray, positions: np.ndarray, names, rate: float | None = None,
              units: str = "mm", time_origin: float | None = None) -> Path:
    """Write trajectories to a C3D file.

    times : (T,) float — seconds (used for the rate when ``rate`` is None)
    positions : (T, M, 3) float — world W metres; NaN → marker absent in that frame (residual −1, coordinates 0)
    names : M labels;  units : "mm" (default) or "m"
    time_origin : clock time of the file's time 0, seconds; ``REHABVR:TIME_ORIGIN`` gets ``time_origin + times[0]``
        (the first frame's clock time), written when it is not 0
    """
    path = Path(path)
    times, pos, names = check_trajectories(path, times, positions, names, units, "C3D")
    if rate is None:
        rate = rate_of(times) or DEFAULT_RATE_HZ
    if time_origin is not None and not np.isfinite(time_origin):
        raise FormatError(f"{path}: the time origin must be a finite number of seconds, not {time_origin!r}")
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(rate)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = names
    c3d["parameters"]["POINT"]["UNITS"]["value"] = [units]
    first_frame = (time_origin or 0.0) + (float(times[0]) if times.size else 0.0)
    if first_frame != 0.0:
        c3d.add_parameter(TIME_ORIGIN_GROUP, TIME_ORIGIN_PARAMETER, [f"{first_frame:.6f}"])
    seen = np.isfinite(pos).all(axis=-1)                                  # (T, M)
    points = np.ones((4, len(names), times.size))
    points[:3] = np.transpose(np.where(seen[..., None], pos, 0.0), (2, 1, 0)) / UNIT_SCALE_M[units]
    c3d["data"]["points"] = points
    # residual 0 = seen (no residual computed), −1 = not seen in that frame
    residuals = np.where(seen.T, 0.0, RESIDUAL_MISSING)[None]             # (1, M, T)
    c3d["data"]["meta_points"] = {"residuals": residuals, "camera_masks": np.zeros((7, len(names), times.size), dtype=bool)}
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        c3d.write(str(path))
    except (RuntimeError, OSError) as exc:
        raise FormatError(f"cannot write C3D file {path} ({exc})") from None
    return path


def _check_header(path: Path) -> None:
    """Refuse a file whose header promises more data than it holds, before any parser sees it."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(C3D_BLOCK)
        if len(head) < C3D_BLOCK or head[1] != C3D_KEY:
            raise FormatError(f"{path} is not a C3D file (bad or missing 512-byte header)")
        param_block = head[0]
        if param_block < 2 or param_block * C3D_BLOCK > size:
            raise FormatError(f"{path} is truncated (its parameter section is missing)")
        f.seek((param_block - 1) * C3D_BLOCK)
        param_head = f.read(4)
    if len(param_head) < 4:
        raise FormatError(f"{path} is truncated (its parameter section is missing)")
    n_param_blocks, processor = param_head[2], param_head[3]
    if (param_block - 1 + n_param_blocks) * C3D_BLOCK > size:
        raise FormatError(f"{path} is truncated inside its parameter section")
    if processor != PROCESSOR_INTEL:
        return  # DEC/MIPS number formats: ``_stream_points`` checks the data size with the reader's decoded header
    n_points, n_analog, first, last = struct.unpack_from("<4H", head, 2)
    scale = struct.unpack_from("<f", head, 12)[0]
    data_block = struct.unpack_from("<H", head, 16)[0]
    frames = max(0, last - first + 1)
    value_bytes = 4 if scale < 0 else 2
    frame_bytes = (n_points * 4 + n_analog) * value_bytes
    expected = (max(data_block, 1) - 1) * C3D_BLOCK + frames * frame_bytes
    if expected > size:
        raise FormatError(f"{path} is truncated: its header promises {frames} frames ({expected} bytes) but the file has {size} bytes")


def _read_isolated(path: Path) -> dict:
    """The arrays of ``_read_file``, read in a child process (``tracking.childcall``, with a timeout)."""
    from tracking.childcall import ChildCallError, run_in_child

    try:
        return run_in_child("c3d", _read_file, str(path), timeout=PROBE_TIMEOUT_S)
    except ChildCallError as exc:
        if exc.timed_out:
            raise FormatError(f"{path} is not a readable C3D file (its reader did not finish in {PROBE_TIMEOUT_S:.0f} s)") from None
        how = f"crashed with signal {exc.signal}" if exc.signal else exc.how
        raise FormatError(f"{path} is not a readable C3D file (its reader {how})") from None


def _read_file(path: str) -> dict:
    """Labels, rate (Hz), positions (T, M, 3) world metres with NaN for unseen markers, and the time origin of the
    file at ``path``, streamed frame by frame by py-c3d.  Any failure of the parser is one FormatError sentence."""
    import c3d

    try:
        with open(path, "rb") as f, warnings.catch_warnings():
            warnings.simplefilter("ignore")   # py-c3d warns about what it tolerates; what matters is checked here
            return _stream_points(c3d.Reader(f), Path(path))
    except FormatError:
        raise
    except OSError as exc:
        raise FormatError(f"cannot read C3D file {path} ({exc.strerror or exc})") from None
    except Exception as exc:  # noqa: BLE001 — a corrupted file can make a pure-Python parser raise anything
        raise FormatError(f"{path} is not a readable C3D file ({type(exc).__name__}: {exc})") from None


def _param_text(reader, key: str) -> str | None:
    """First string of parameter ``GROUP:NAME``, stripped, or None when absent or empty."""
    param = reader.get(key)
    if param is None:
        return None
    values = [str(v).strip() for v in np.ravel(param.string_array)]
    return values[0] if values else None


def _stream_points(reader, path: Path) -> dict:
    """``_read_file`` of an open py-c3d ``Reader``: its frames are read one at a time into one (T, M, 3) array."""
    n_points = int(reader.point_used)
    labels_param = reader.get("POINT:LABELS")
    labels = tuple(str(s).strip() for s in np.ravel(labels_param.string_array)) if labels_param is not None else ()
    if n_points and len(labels) < n_points:
        raise FormatError(f"{path}: {n_points} points but {len(labels)} labels")
    labels = labels[:n_points]
    units = (_param_text(reader, "POINT:UNITS") or "mm").lower()
    if units not in UNIT_SCALE_M:
        raise FormatError(f"{path}: POINT:UNITS {units!r} is not mm, cm or m")
    rate = float(reader.point_rate)
    frames = max(0, int(reader.last_frame) - int(reader.first_frame) + 1)
    # bytes each frame takes in the data section: 4 words per point, the analog samples, 4-byte floats or 2-byte ints
    word = 4 if reader.point_scale < 0 else 2
    frame_bytes = (4 * n_points + int(reader.analog_used) * int(reader.analog_per_frame)) * word
    start = (max(int(reader.header.data_block), 1) - 1) * C3D_BLOCK
    size = path.stat().st_size
    if start + frames * frame_bytes > size:
        raise FormatError(f"{path} is truncated: its header promises {frames} frames ({start + frames * frame_bytes} bytes) "
                          f"but the file has {size} bytes")
    positions = np.full((frames if frame_bytes else 0, n_points, 3), np.nan)
    scale = UNIT_SCALE_M[units]
    read = 0
    if frame_bytes and n_points:
        # points (M, 5): x, y, z in POINT:UNITS, residual (−1: not seen, C3D convention), camera byte
        for i, (_, points, _) in enumerate(reader.read_frames(copy=False, analog_transform=False)):
            seen = points[:, 3] >= 0
            positions[i, seen] = points[seen, :3].astype(np.float64) * scale
            read = i + 1
        if read < frames:
            raise FormatError(f"{path} is truncated: {read} of the {frames} frames its header promises could be read")
    return {"labels": labels, "rate": rate, "positions": positions, "origin": _time_origin(_param_text(reader, f"{TIME_ORIGIN_GROUP}:{TIME_ORIGIN_PARAMETER}"), path)}


def _load_mapping(mapping: str | os.PathLike | dict) -> dict[str, list[str]]:
    if isinstance(mapping, dict):
        doc, where = mapping, "the marker mapping"
    else:
        where = str(mapping)
        doc = read_toml(mapping, FormatError, "marker mapping file")
    joints = doc.get("joints", doc)
    if not isinstance(joints, dict) or not joints:
        raise FormatError(f"{where} has no [joints] table")
    out: dict[str, list[str]] = {}
    for joint, markers in joints.items():
        if joint not in JOINT_INDEX:
            raise FormatError(f"{where}: {joint!r} is not a Kinect v2 joint name")
        markers = [markers] if isinstance(markers, str) else markers
        if not isinstance(markers, list) or not markers or not all(isinstance(m, str) for m in markers):
            raise FormatError(f"{where}: joint {joint} must list one or more marker labels")
        out[joint] = markers
    return out


def read_c3d(path: str | os.PathLike, mapping: str | os.PathLike | dict | None = None, isolate: bool = False) -> C3dData:
    """Read a C3D file's points into world metres.

    mapping : optional TOML file (or dict) ``[joints] Joint = ["MARKER", ...]``; when given the result has the
        25 Kinect joints in ``JointType`` order (each the mean of its markers, NaN when unmapped or unseen)
    isolate : read the file in a child process with a timeout (``PROBE_TIMEOUT_S``); the streaming reader needs it
        for neither crashes nor memory (module docstring), so the default reads in this process
    Raises FormatError naming the file for a missing/truncated/non-C3D file or a mapping naming absent markers.
    """
    path = Path(path)
    if path.is_dir():
        raise FormatError(f"C3D file {path} is a folder, not a file")
    if not path.is_file():
        raise FormatError(f"C3D file {path} does not exist")
    try:
        _check_header(path)
    except OSError as exc:
        raise FormatError(f"cannot read C3D file {path} ({exc.strerror or exc})") from None
    got = _read_isolated(path) if isolate else _read_file(str(path))
    labels, rate, positions, origin = got["labels"], got["rate"], got["positions"], got["origin"]
    times = np.arange(positions.shape[0]) / rate if rate > 0 else np.arange(positions.shape[0], dtype=np.float64)
    if mapping is None:
        return C3dData(times, positions, labels, rate, origin)
    joints = _load_mapping(mapping)
    index = {name: i for i, name in enumerate(labels)}
    # strip a Vicon subject prefix ("Subject:LKNE") when the bare label is unambiguous
    for i, name in enumerate(labels):
        bare = name.split(":")[-1]
        index.setdefault(bare, i)
    out = np.full((positions.shape[0], N_JOINTS, 3), np.nan)
    for joint, markers in joints.items():
        missing = [m for m in markers if m not in index]
        if missing:
            raise FormatError(f"{path}: mapping for {joint} names marker(s) {', '.join(missing)} that the file does not have")
        # joint centre = mean of its markers; NaN when any marker is unseen in a frame
        out[:, JOINT_INDEX[joint]] = positions[:, [index[m] for m in markers]].mean(axis=1)
    return C3dData(times, out, JOINT_NAMES, rate, origin)


def _time_origin(value: str | None, path: Path) -> float | None:
    """``REHABVR:TIME_ORIGIN`` (its text, or None when the file has none) in seconds."""
    if value is None or value == "":
        return None
    try:
        origin = float(value)
    except ValueError:
        origin = float("nan")
    if not np.isfinite(origin):
        raise FormatError(f"{path}: {TIME_ORIGIN_GROUP}:{TIME_ORIGIN_PARAMETER} {value!r} is not a finite number of seconds")
    return origin
