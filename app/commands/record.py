"""``rehabvr record``: record every skeleton stream on the lab network to XDF, with no calibration and no fusion.

What a lab without a calibration sphere records for its first calibration (``rehabvr calibrate skeleton REC.xdf
--all``), and a quick way to capture the sensors for later (``fuse``, ``sensor-node --source xdf``): every MoCap
stream found, matched to no sensor, recorded as it arrives with its header and clock offsets, as LabRecorder does
(``tracking.sources.ingest.LiveIngest`` with an empty calibration and a ``SessionRecorder``).  Streams that appear
later are recorded from then on; one that stops is named in the summary, and the others go on.  Ctrl-C ends the
recording cleanly: the file is complete up to then.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

#: Seconds between two status lines while recording.
STATUS_EVERY_S = 5.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "record", help="record every skeleton stream on the network to XDF (no calibration needed: for calibrate skeleton --all)",
        description="Find the lab's MoCap streams over LSL and record them as they arrive, with their headers and clock "
                    "offsets, until --duration seconds have passed or Ctrl-C. No calibration is used: record the "
                    "subject walking around the room, then `rehabvr calibrate skeleton REC.xdf --all`.")
    p.add_argument("output", metavar="OUT.xdf", help="the recording to write (never overwritten)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: at Ctrl-C)")
    p.add_argument("--streams", type=int, default=1, help="wait for at least this many streams before recording (default 1)")
    p.add_argument("--wait", type=float, default=10.0, help="how long to wait for them, seconds (default 10)")
    p.add_argument("--config", metavar="FILE", help="rehabvr.toml: its [network] section (default: built-in defaults)")
    p.add_argument("--lsl-config", metavar="FILE", help="liblsl configuration of the lab network (sets LSLAPICFG; without it "
                                                        "and without LSLAPICFG, only this machine's streams: 127.0.0.1)")
    p.set_defaults(func=run)


def _check(args: argparse.Namespace) -> Path:
    import math

    from tracking.errors import ConfigError, FormatError
    from tracking.io.exports import check_output_path

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ConfigError(f"--duration must be a positive number of seconds, got {args.duration}")
    if args.streams < 1:
        raise ConfigError(f"--streams must be at least 1, got {args.streams}")
    if not (math.isfinite(args.wait) and args.wait >= 0):
        raise ConfigError(f"--wait must be a number of seconds, got {args.wait}")
    out = check_output_path(args.output, "recording", (".xdf",))
    if out.exists():
        raise FormatError(f"recording {out} exists: a recording is never overwritten (choose another name)")
    return out


def run(args: argparse.Namespace) -> int:
    from app import lslconfig

    if args.lsl_config:
        os.environ["LSLAPICFG"] = str(Path(args.lsl_config).resolve())
    lslconfig.use_loopback()     # as the sensor nodes: 127.0.0.1 only unless a lab configuration is named
    import time

    from app.config import load_config
    from calibration.files import Calibration
    from tracking.errors import DeviceError
    from tracking.sources.ingest import LiveIngest
    from tracking.sources.recorder import SessionRecorder

    out = _check(args)
    config = load_config(args.config)
    network = config.network
    # the recorder is there from the first connection: a stream's samples pulled while waiting for the others are kept
    recorder = SessionRecorder(out, config.recording, header={"recorded_by": "rehabvr record"})
    # The duration counts from when the --streams wanted have each delivered a sample: a node may still be starting
    # its source, and a stream found is not yet a stream that delivers (its inlet's feed starts after open_stream
    # returns, sccn/liblsl#176).  If they have not all delivered --wait s after recording began, the duration starts
    # from what has, and the summary names the silent ones.
    start = None
    stopped = "the duration was reached"
    with LiveIngest(Calibration(), network, recorder=recorder) as ingest:
        try:
            found = ingest.wait_for_streams(args.streams, timeout=args.wait, matched_only=False)
            if found < args.streams:
                ingest.attach_recorder(None)
                recorder.close()
                out.unlink(missing_ok=True)
                raise DeviceError(f"found {found} {network.stream_type} stream{'s' if found != 1 else ''} on the network in "
                                  f"{args.wait:g} s, {args.streams} wanted (are the sensor nodes running, on this LSL "
                                  f"network?); {out} not written")
            print(f"rehabvr record: recording {found} stream{'s' if found != 1 else ''} to {out}"
                  + (f" for {args.duration:g} s, counted once {args.streams} deliver{'s' if args.streams == 1 else ''}"
                     if args.duration else " until Ctrl-C"), flush=True)
            attached = last_status = time.monotonic()
            while True:
                ingest.poll()              # (hands out decoded frames, which nothing here needs: the raw samples are kept)
                now = time.monotonic()
                if recorder.error is not None:
                    stopped = f"writing failed: {recorder.error}"
                    break
                if start is None:
                    delivering = sum(1 for s in ingest.stats().values() if s.samples)
                    if delivering >= args.streams or (delivering and now - attached > args.wait):
                        start = now
                    elif now - attached > args.wait:
                        stopped = f"no sample came in {args.wait:g} s"
                        break
                if start is not None and args.duration is not None and now - start >= args.duration:
                    break
                if now - last_status >= STATUS_EVERY_S:
                    last_status = now
                    print(f"  {now - (start or now):5.0f} s: " + _streams_line(ingest.stats(), network.stale_after), flush=True)
                time.sleep(0.02)
        except KeyboardInterrupt:      # while waiting for the streams or recording: the file is closed either way
            stopped = "Ctrl-C"
        finally:
            ingest.attach_recorder(None)
            recorder.close()
        stats = ingest.stats()
    elapsed = 0.0 if start is None else time.monotonic() - start
    print(f"rehabvr record: stopped after {elapsed:.1f} s ({stopped}); wrote {out}: {_streams_line(stats, network.stale_after)}")
    for key, s in sorted(stats.items()):
        reasons = _problems(s)
        if reasons:
            print(f"  {key}: {'; '.join(reasons)}")
    return 1 if recorder.error is not None or start is None else 0


def _problems(s) -> list[str]:
    """What went wrong with one stream (``SensorStats.reasons``), less the "matches no calibrated sensor" every
    stream has here (no calibration is used)."""
    return [r for r in s.reasons if "matches no calibrated sensor" not in r]


def _streams_line(stats: dict, stale_after: float) -> str:
    """One clause per stream: its name, the samples received, and "silent" when nothing came for ``stale_after`` s
    (the ingest's own rule for a lost stream; every stream here matches no sensor, so its state stays "unknown")."""
    if not stats:
        return "no stream"
    import pylsl

    now = pylsl.local_clock()          # the clock of SensorStats.last_arrival
    return ", ".join(f"{s.stream} {s.samples} samples" + (" (refused)" if s.state == "refused" else "")
                     + (" (silent)" if now - s.last_arrival > stale_after else "")
                     for _, s in sorted(stats.items()))
