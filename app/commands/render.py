"""``rehabvr render``: a recorded session (XDF) to an MP4, a folder of PNG frames or one PNG, offscreen (EGL)."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 1280x720, got {text!r}") from None
    if w < 16 or h < 16 or w > 8192 or h > 8192:
        raise argparse.ArgumentTypeError("size must be between 16 and 8192 pixels per side")
    return w, h


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="render a recorded session to MP4/PNG: operator view, left eye or distorted headset frame",
                       description="Render a session XDF offscreen through EGL (no display needed). The fused skeleton poses the "
                                   "avatar, the robot stream places the crate, the headset stream (or the fused head) sets the eyes. "
                                   "A sensors-only XDF is fused on load with the calibration.toml beside it.")
    p.add_argument("session", nargs="?", help="session .xdf (omit with --simulate)")
    p.add_argument("--view", choices=("operator", "left-eye", "headset"), default="operator", help="what to render (default: operator)")
    p.add_argument("--output", "-o", required=True, help="out.mp4, a folder for PNG frames, or one .png (with --time)")
    p.add_argument("--time", type=float, default=None, help="render the single frame at this time, s from the start")
    p.add_argument("--start", type=float, default=0.0, help="first second to render")
    p.add_argument("--duration", type=float, default=None, help="seconds to render (default: to the end)")
    p.add_argument("--fps", type=float, default=30.0, help="output frame rate, Hz (default 30)")
    p.add_argument("--size", type=_size, default=None, help="output size WxH, px (default: 1280x720 operator, 960x1080 eye, 1920x1080 headset)")
    p.add_argument("--calibration", default=None, help="calibration.toml for fusing a sensors-only XDF (default: beside the XDF)")
    p.add_argument("--bones", default=None, help="the subject's bones.toml for the avatar's proportions (default: beside the XDF, if any)")
    p.add_argument("--scene", default=None, help="scene description .toml (default: [render] scene)")
    p.add_argument("--config", default=None, help="rehabvr.toml (default: built-in defaults)")
    p.add_argument("--simulate", metavar="EXERCISE", default=None,
                   help="instead of a file, simulate, fuse and record this exercise first (e.g. lifting); the XDF is kept beside the output")
    p.add_argument("--raw", action="store_true",
                   help="operator view: also draw each sensor's raw skeleton in its own colour (default: [render] operator_raw_skeletons)")
    p.add_argument("--backend", choices=("egl", "x11", "default"), default="egl", help="OpenGL context platform (default egl)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rich.progress import Progress

    from app.config import load_config
    from headless_render.session import load_session, render_session
    from tracking.errors import ConfigError

    if (args.session is None) == (args.simulate is None):
        raise ConfigError("give either a session .xdf or --simulate EXERCISE")
    if args.fps <= 0:
        raise ConfigError("--fps must be positive")
    settings = load_config(args.config).render
    out = Path(args.output)
    with Progress(transient=True) as progress:
        if args.simulate:
            from headless_render.simsession import write_simulated_session

            task = progress.add_task(f"simulating {args.simulate}", total=1.0)
            folder = (out.parent if out.suffix else out) / f"simulated_{args.simulate}"
            if not (out.parent if out.suffix else out).exists():
                folder = Path(tempfile.mkdtemp(prefix="rehabvr-render-"))
            session_path = write_simulated_session(folder, args.simulate, progress=lambda f: progress.update(task, completed=f))
            progress.update(task, completed=1.0)
            print(f"simulated session: {session_path}")
        else:
            session_path = Path(args.session)
        task = progress.add_task("loading session", total=1.0)
        raw = args.view == "operator" and (args.raw or settings.operator_raw_skeletons)
        session = load_session(session_path, args.calibration, progress=lambda f: progress.update(task, completed=f), raw=raw)
        progress.update(task, completed=1.0, description="rendering")
        files = render_session(session, args.view, out, size=args.size, fps=args.fps, start=args.start, duration=args.duration,
                               time=args.time, scene_file=args.scene, settings=settings, backend=args.backend, bones=args.bones,
                               progress=lambda f: progress.update(task, completed=f))
    first = files[0] if files else out
    print(f"wrote {first}" + (f" and {len(files) - 1} more frames" if len(files) > 1 else ""))
    return 0
