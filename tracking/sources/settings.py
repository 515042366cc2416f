"""``[network]`` and ``[recording]`` sections of rehabvr.toml."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class NetworkSettings:
    """Live sensor streams over LSL (tracking.sources.ingest and the sensor node)."""

    #: LSL stream type to resolve.
    stream_type: str = "MoCap"
    #: Seconds to wait for streams when resolving at start-up.
    resolve_timeout: float = 2.0
    #: A stream silent for this long is reported lost, seconds.
    stale_after: float = 0.5
    #: How often the ingest asks the resolver for new streams, seconds.
    rescan_interval: float = 0.5
    #: Seconds of samples liblsl buffers per inlet (also how long a network drop can last without loss).
    max_buffer: int = 30
    #: Pull samples on a receiver thread per stream (lowest latency); false pulls only inside poll().
    receiver_thread: bool = True
    #: Apply liblsl's clock-offset correction (proc_clocksync) to every sample time.
    clock_sync: bool = True
    #: A corrected sample time further than this from its arrival time means the sender's
    #: timestamps are not on its LSL clock: the stream is re-stamped on arrival, seconds.
    retime_threshold: float = 0.5
    #: Window over which a re-timed stream's offset is estimated (minimum of arrival − sent), seconds.
    retime_window: float = 2.0
    #: Transport delay assumed for re-timed streams until one is measured, seconds.
    transport_delay: float = 0.001
    #: A stream delivering faster than this multiple of its nominal rate is reported as flooding.
    flood_factor: float = 1.5
    #: How often the clock offset of each inlet is read (for stats and the recording), seconds.
    clock_interval: float = 5.0
    #: Sensor node: publish a capture-time-stamped stream at this rate when the source has none, Hz.
    node_rate: float = 30.0


@dataclass(frozen=True)
class RecordingSettings:
    """Session recording to XDF."""

    #: Folder under which each session gets its own sub-folder.
    sessions_dir: str = "sessions"
    #: Chunks are flushed to disk at least this often, seconds.
    flush_interval: float = 1.0
    #: Record every stream's samples as they arrived (with their own header), as LabRecorder does.
    raw_streams: bool = True
