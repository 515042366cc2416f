"""``rehabvr bones``: calibrate the subject's bone lengths from a still pose in a recording (thesis §2.3.2)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bones", help="measure the subject's bone lengths from a 2-3 s still pose and write bones.toml",
        description="Fuse the window [start, start + duration] of a recording (seconds from its first sample) and average "
                    "the fused segment lengths; a take in which the subject moved is rejected. The bones.toml it writes "
                    "feeds the bone-length constraint of `rehabvr fuse --bones` and of real-time fusion.")
    p.add_argument("recording", metavar="RECORDING.xdf", help="recording holding the still pose")
    p.add_argument("--calibration", required=True, metavar="FILE", help="calibration.toml of the lab")
    p.add_argument("--start", type=float, default=0.0, metavar="S", help="start of the still pose, seconds from the first sample (default 0)")
    p.add_argument("--duration", type=float, default=3.0, metavar="D", help="length of the still pose, seconds (default 3)")
    p.add_argument("--output", required=True, metavar="FILE", help="bones.toml to write")
    p.add_argument("--max-motion", type=float, default=None, metavar="M",
                   help="reject the take when a joint moves more than this, metres (default 0.05)")
    p.add_argument("--particles", type=int, metavar="N", help="particles per joint (default: [fusion] offline_particles)")
    p.add_argument("--rate", type=float, metavar="HZ", help="fusion rate (default: [fusion] offline_rate)")
    p.add_argument("--config", metavar="FILE", help="rehabvr.toml to use (default: built-in defaults)")
    from app.commands.fuse import add_resync_option

    add_resync_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from app.commands.fuse import fuse_file
    from tracking.errors import ConfigError
    from tracking.fusion.bones import DEFAULT_MAX_MOTION_M, estimate_bones, save_bones
    from tracking.skeleton import BONE_NAMES

    if not args.duration > 0 or args.start < 0:
        raise ConfigError("--start must be ≥ 0 and --duration positive, in seconds")
    console = Console(stderr=True)
    margin = 1.0  # fuse a little around the window so the filter has settled when it starts
    traj, t_first = fuse_file(args, console, start=max(0.0, args.start - margin), end=args.start + args.duration + margin)
    bones = estimate_bones(traj.positions, traj.times - t_first, args.start, args.duration, traj.coasting,
                           args.max_motion if args.max_motion is not None else DEFAULT_MAX_MOTION_M)
    meta = dict(bones.metadata, recording=str(args.recording))
    from tracking.fusion.bones import BoneLengths

    path = save_bones(BoneLengths(bones.lengths, bones.spread, meta), args.output)
    for name, length, spread in zip(BONE_NAMES, bones.lengths, bones.spread):
        print(f"{name:<28} {100 * length:6.1f} cm  ± {100 * spread:.1f}")
    print(f"wrote {path} ({bones.metadata['poses']} poses)")
    return 0
