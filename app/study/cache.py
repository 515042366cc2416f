"""The study's result cache: content-hash keys, and step folders swapped in whole.

A step's results live in ``<output>/sessions/<session>/<step>/`` with a ``result.json`` holding the
key they were made with.  A step is current when that key equals the one computed now from the
step's inputs (file contents by SHA-256), settings, upstream keys and code version.  New results
are written into a fresh sibling folder and renamed over the old one only when complete, so a
step interrupted by Ctrl-C or a killed worker leaves the previous result (or none) and is redone
by the next run.  Paths are local or on shared storage mounted on every worker.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import uuid
from pathlib import Path


RESULT = "result.json"
#: Read size when hashing files, bytes.
CHUNK = 1 << 20


class Digests:
    """SHA-256 of files, each read once per run ("" and missing files hash to fixed words)."""

    def __init__(self) -> None:
        self._memo: dict[str, str] = {}

    def of(self, path: str) -> str:
        if not path:
            return "none"
        if path not in self._memo:
            p = Path(path)
            if not p.is_file():
                self._memo[path] = f"missing:{path}"
            else:
                h = hashlib.sha256()
                with p.open("rb") as f:
                    while chunk := f.read(CHUNK):
                        h.update(chunk)
                self._memo[path] = h.hexdigest()
        return self._memo[path]


@functools.lru_cache(maxsize=1)
def package_version() -> str:
    """The installed rehabvr version (part of every key: a new release redoes the study); read once per process, as
    the process runs the code it imported (importlib.metadata costs ~2.5 ms a call, ~100 calls a plan)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("rehabvr")
    except PackageNotFoundError:
        return "unknown"


def key(step: str, version: int, files: dict[str, str], settings: dict, upstream: dict[str, str]) -> str:
    """sha256 over the step, its version, the package version, input digests, settings and upstream keys."""
    doc = {"step": step, "version": version, "rehabvr": package_version(), "files": files, "settings": settings,
           "upstream": upstream}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode("utf-8")).hexdigest()


def session_dir(out_root: Path, spec) -> Path:
    return Path(out_root) / "sessions" / spec.slug


def step_dir(out_root: Path, spec, step: str) -> Path:
    return session_dir(out_root, spec) / step


def load(out_root: Path, spec, step: str) -> dict | None:
    """The cached result of a step, or None when there is none (or it is unreadable)."""
    path = step_dir(out_root, spec, step) / RESULT
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
        return None


def begin(out_root: Path, spec, step: str) -> Path:
    """A new, empty folder beside the step's folder to write its results into."""
    tmp = session_dir(out_root, spec) / f".{step}.{uuid.uuid4().hex[:12]}.tmp"
    tmp.mkdir(parents=True)
    return tmp


def abandon(tmp: Path) -> None:
    shutil.rmtree(tmp, ignore_errors=True)


def commit(out_root: Path, spec, step: str, tmp: Path, result: dict) -> Path:
    """Write ``result.json`` into ``tmp`` and swap it in for the step's folder."""
    (tmp / RESULT).write_text(json.dumps(result, indent=1, sort_keys=True), encoding="utf-8")
    final = step_dir(out_root, spec, step)
    old = final.with_name(f".{step}.{uuid.uuid4().hex[:12]}.old")
    if final.exists():
        os.replace(final, old)
    os.replace(tmp, final)
    shutil.rmtree(old, ignore_errors=True)
    return final


def sweep(out_root: Path) -> int:
    """Remove the half-written folders an interrupted run left; returns how many."""
    n = 0
    for p in Path(out_root).glob("sessions/*/.*.tmp"):
        shutil.rmtree(p, ignore_errors=True)
        n += 1
    for p in Path(out_root).glob("sessions/*/.*.old"):
        shutil.rmtree(p, ignore_errors=True)
        n += 1
    return n
