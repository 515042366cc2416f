"""One session's folder: recording, calibration and config used, offline re-fusion, report, log, videos.

A session folder is created once, under a unique name (``<date>-<time>_<subject>``,
with ``-2``, ``-3``… appended if that name exists), and nothing in it is ever
overwritten: a second recording in the same session becomes ``session-2.xdf``.
The subject is named by a pseudonymous ID only (letters, digits, ``-`` and ``_``).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import logging
import re
from pathlib import Path
from typing import Any

import tomli_w

from tracking.errors import ConfigError

log = logging.getLogger(__name__)

#: A subject ID is pseudonymous: short, no spaces, no personal name needed.
SUBJECT_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,39}$")

#: The files a finished session holds (name → what it is).
SESSION_FILES = {
    "recording": "session.xdf",
    "calibration": "calibration.toml",
    "config": "rehabvr.toml",
    "fused_offline": "fused_offline.trc",
    "report": "report.html",
    "log": "session.log",
    "headset_video": "headset.mp4",
    "operator_video": "operator.mp4",
}


def check_subject(subject: str) -> str:
    """Return ``subject`` when it is a valid pseudonymous ID, else raise ConfigError saying why."""
    if not SUBJECT_PATTERN.match(subject or ""):
        raise ConfigError(f"session name {subject!r} must be a pseudonymous ID of 1-40 letters, digits, '-' or '_' (no spaces)")
    return subject


def config_to_dict(config: Any) -> dict:
    """A ``Config`` (app.config) → a TOML-serialisable dict of every section's effective values."""
    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value) if getattr(value, f.name) is not None}
        if isinstance(value, (tuple, list)):
            return [plain(v) for v in value]
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items() if v is not None}
        return value

    return {name: plain(section) for name, section in config.sections.items()}


class SessionFolder:
    """The folder of one session; every path handed out is new (never an existing file).

    root : Path — the folder holding every session folder
    path : Path — this session's folder (created by ``create``)
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._log_handler: logging.Handler | None = None

    @classmethod
    def create(cls, root: str | Path, subject: str = "demo", now: _dt.datetime | None = None) -> SessionFolder:
        """Make a new, uniquely named session folder under ``root``."""
        check_subject(subject)
        root = Path(root)
        root.mkdir(parents=True, exist_ok=True)
        stamp = (now or _dt.datetime.now()).strftime("%Y%m%d-%H%M%S")
        base = f"{stamp}_{subject}"
        for n in range(1, 1000):
            candidate = root / (base if n == 1 else f"{base}-{n}")
            try:
                candidate.mkdir()  # atomic: two processes cannot both get the same folder
            except FileExistsError:
                continue
            return cls(candidate)
        raise ConfigError(f"cannot find a free session folder name under {root}")

    def new_file(self, kind_or_name: str) -> Path:
        """A path in the folder that does not exist yet (``session.xdf``, then ``session-2.xdf``…)."""
        name = SESSION_FILES.get(kind_or_name, kind_or_name)
        stem, dot, ext = name.partition(".")
        for n in range(1, 1000):
            candidate = self.path / (name if n == 1 else f"{stem}-{n}{dot}{ext}")
            if not candidate.exists():
                return candidate
        raise ConfigError(f"too many files named {name} in {self.path}")

    def file(self, kind: str) -> Path:
        """The canonical path of one of ``SESSION_FILES`` (may or may not exist yet)."""
        return self.path / SESSION_FILES[kind]

    def save_calibration(self, calibration: Any) -> Path:
        """Copy the calibration this session uses into the folder."""
        from calibration.files import save_calibration

        return save_calibration(calibration, self.new_file("calibration"))

    def save_config(self, config: Any) -> Path:
        """Write every section's effective values (a valid rehabvr.toml) into the folder."""
        path = self.new_file("config")
        header = "# rehabvr.toml used by this session (every effective value)\n"
        path.write_text(header + tomli_w.dumps(config_to_dict(config)), encoding="utf-8")
        return path

    def start_log(self, level: int = logging.INFO) -> Path:
        """Send this process's log records to ``session.log`` until ``stop_log``."""
        path = self.new_file("log")
        handler = logging.FileHandler(path, encoding="utf-8")
        handler.setLevel(level)
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        root = logging.getLogger()
        # Console handlers keep showing what they showed before; the file gets ``level`` and up.
        for existing in root.handlers:
            if existing.level == logging.NOTSET:
                existing.setLevel(root.level or logging.WARNING)
        root.addHandler(handler)
        if root.level > level or root.level == logging.NOTSET:
            root.setLevel(level)
        self._log_handler = handler
        return path

    def stop_log(self) -> None:
        """Detach and close the session log."""
        if self._log_handler is not None:
            logging.getLogger().removeHandler(self._log_handler)
            self._log_handler.close()
            self._log_handler = None

    def contents(self) -> list[Path]:
        """Every file in the folder, sorted by name."""
        return sorted(p for p in self.path.iterdir() if p.is_file())
