"""Reading the project's TOML files (config, calibration, bones, mappings, capture manifests, scenes).

Every reader wants the same two failures turned into one sentence that names
the file: the file is missing, or it is not TOML.  Each caller passes its own
error type and how to describe the file, so the messages stay specific.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

from tracking.errors import RehabvrError


def read_toml(path: str | os.PathLike, error: type[RehabvrError], what: str, hint: str = "") -> dict:
    """Parse the TOML file at ``path``.

    error : the RehabvrError subclass to raise
    what : how to name the file in a message, e.g. "calibration file"
    hint : appended to the missing-file message, e.g. "(run `rehabvr bones` to make one)"
    """
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(f"{what} {path} does not exist{' ' + hint if hint else ''}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{what} {path} is not valid TOML ({exc})") from None
