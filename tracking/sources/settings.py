"""``[network]`` and ``[recording]`` sections of rehabvr.toml."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class NetworkSettings:
    """Live sensor streams over LSL."""

    #: LSL stream type to resolve.
    stream_type: str = "MoCap"
    #: Seconds to wait for streams when resolving at start-up.
    resolve_timeout: float = 2.0
    #: A stream silent for this long is reported lost, seconds.
    stale_after: float = 0.5


@dataclass(frozen=True)
class RecordingSettings:
    """Session recording to XDF."""

    #: Folder under which each session gets its own sub-folder.
    sessions_dir: str = "sessions"
    #: Chunks are flushed to disk at least this often, seconds.
    flush_interval: float = 1.0
