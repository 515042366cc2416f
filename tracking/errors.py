"""Error types shared by every rehabvr package.

``RehabvrError`` marks an error a user can cause (a bad file, a missing
calibration, an unplugged device): the CLI prints its message as one sentence
and exits non-zero instead of showing a traceback.  Subsystems subclass it.
"""

from __future__ import annotations


class RehabvrError(Exception):
    """An error the user can cause and fix; its message is one clear sentence."""


class FormatError(RehabvrError, ValueError):
    """A file or packet that is truncated, corrupted or mislabelled."""


class ConfigError(RehabvrError, ValueError):
    """A configuration file with an unknown key, a wrong type or a bad value."""


class CalibrationError(RehabvrError, ValueError):
    """A calibration file or calibration step that is missing, inconsistent or failed."""


class DeviceError(RehabvrError, RuntimeError):
    """A device that is missing, unplugged or not answering."""
