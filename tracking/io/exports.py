"""Write (or read) trajectories in the format the file extension names: .trc (OpenSim), .c3d, .csv.

Arrays are world W metres (Z up) on our side; each writer converts to its
format's conventions (TRC Y up, C3D millimetres).  The CSV layout is
``time_s,<name>_x,<name>_y,<name>_z,…`` in world metres, NaN as empty fields.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from tracking.errors import FormatError
from tracking.io.c3d import read_c3d, write_c3d
from tracking.io.trc import read_trc, write_trc

EXTENSIONS = (".trc", ".c3d", ".csv")


def _write_csv(path: Path, times: np.ndarray, positions: np.ndarray, names: list[str]) -> Path:
    header = ["time_s"] + [f"{n}_{axis}" for n in names for axis in "xyz"]
    table = np.column_stack([times, positions.reshape(times.size, -1)])
    text = np.char.mod("%.6f", table)
    text[~np.isfinite(table)] = ""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8", newline="") as f:
        f.write(",".join(header) + "\n")
        for row in text:
            f.write(",".join(row) + "\n")
    return path


def _read_csv(path: Path) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    try:
        with open(path, encoding="utf-8", newline="") as f:
            rows = list(csv.reader(f))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise FormatError(f"{path} is not a readable CSV file ({exc})") from None
    header = rows[0] if rows else []
    if not header or header[0] != "time_s" or (len(header) - 1) % 3:
        raise FormatError(f"{path}: expected columns time_s then <name>_x,_y,_z triples")
    names = tuple(h[:-2] for h in header[1::3])
    try:
        data = np.array([[float(v) if v.strip() else np.nan for v in r] for r in rows[1:] if r], dtype=np.float64)
    except ValueError:
        raise FormatError(f"{path}: a value is not a number") from None
    if data.size and data.shape[1] != len(header):
        raise FormatError(f"{path}: rows do not have {len(header)} fields")
    data = data.reshape(-1, len(header))
    return data[:, 0], data[:, 1:].reshape(-1, len(names), 3), names


def _extension(path: Path) -> str:
    ext = path.suffix.lower()
    if ext not in EXTENSIONS:
        raise FormatError(f"{path}: unknown trajectory format {ext or '(no extension)'!r} (use {', '.join(EXTENSIONS)})")
    return ext


def write_trajectories(path: str | os.PathLike, times: np.ndarray, positions: np.ndarray, names, units: str | None = None) -> Path:
    """Write (T,) times and (T, M, 3) world-metre positions of M named points, format by extension.

    units : for .trc/.c3d ("mm" or "m"; default mm); CSV is always metres
    """
    path = Path(path)
    ext = _extension(path)
    times = np.asarray(times, dtype=np.float64).reshape(-1)
    positions = np.asarray(positions, dtype=np.float64)
    names = [str(n) for n in names]
    if positions.shape != (times.size, len(names), 3):
        raise FormatError(f"{path}: positions {positions.shape} do not match {times.size} times and {len(names)} names")
    if ext == ".trc":
        return write_trc(path, times, positions, names, units=units or "mm")
    if ext == ".c3d":
        return write_c3d(path, times, positions, names, units=units or "mm")
    return _write_csv(path, times, positions, names)


def read_trajectories(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """(times (T,), positions (T, M, 3) world metres, names) from a .trc, .c3d or .csv file."""
    path = Path(path)
    ext = _extension(path)
    if not path.is_file():
        raise FormatError(f"trajectory file {path} does not exist")
    if ext == ".trc":
        d = read_trc(path)
        return d.times, d.positions, d.names
    if ext == ".c3d":
        d = read_c3d(path)
        return d.times, d.positions, d.names
    return _read_csv(path)
