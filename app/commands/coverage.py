"""``rehabvr coverage``: per joint, how often a layout sees it with at least two sensors; where to move one."""

from __future__ import annotations

import argparse

from tracking.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    from tracking.sim.exercises import EXERCISES

    p = sub.add_parser(
        "coverage", help="coverage planner: share of frames each joint is tracked by ≥ 2 sensors, and a sensor move to improve it",
        description="Simulate an exercise in front of a sensor layout (geometry only: field of view, depth range, "
                    "self-occlusion, bottom edge) and report, per joint, how often at least two sensors track it; then try "
                    "moving each sensor to the corners and mid-sides of the work square and suggest the move that most "
                    "improves the worst joint.")
    p.add_argument("--exercise", choices=EXERCISES, default="lifting", help="exercise to simulate (default lifting)")
    p.add_argument("--layout", metavar="CALIBRATION", help="calibration.toml whose cameras are the layout (default: thesis layout)")
    p.add_argument("--positions", metavar="X,Y,Z;…", help="sensor positions in metres, all facing the centre, e.g. '1.5,1.5,1.85;-1.5,1.5,1.85'")
    p.add_argument("--duration", type=float, help="take length, seconds")
    p.add_argument("--height", type=float, default=1.75, help="subject height, metres")
    p.add_argument("--seed", type=int, default=0, help="motion seed")
    p.add_argument("--no-suggest", action="store_true", help="only report coverage")
    p.set_defaults(func=run)


def parse_positions(text: str) -> list[tuple[float, float, float]]:
    """'x,y,z;x,y,z' → list of (x, y, z) metres."""
    out = []
    for part in text.split(";"):
        if not part.strip():
            continue
        try:
            x, y, z = (float(v) for v in part.split(","))
        except ValueError:
            raise ConfigError(f"sensor position {part!r} must be three comma-separated numbers in metres") from None
        out.append((x, y, z))
    if not out:
        raise ConfigError("--positions names no sensor")
    return out


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from calibration.files import load_calibration
    from tracking.analysis.coverage import plan
    from tracking.sim.layout import default_layout, layout_from_positions
    from tracking.skeleton import JOINT_NAMES

    console = Console()
    if args.layout and args.positions:
        raise ConfigError("give --layout or --positions, not both")
    layout = load_calibration(args.layout) if args.layout else (
        layout_from_positions(parse_positions(args.positions)) if args.positions else default_layout())
    with console.status(f"simulating {args.exercise} for {len(layout.cameras)} sensors…"):
        cov, move = plan(layout, args.exercise, args.duration, args.seed, args.height, not args.no_suggest)
    table = Table(title=f"Coverage — {args.exercise}, {len(layout.cameras)} sensors (share of frames)", title_justify="left")
    table.add_column("joint")
    table.add_column("≥ 2 sensors", justify="right")
    table.add_column("≥ 1 sensor", justify="right")
    for name in cov.sensors:
        table.add_column(name, justify="right")
    for j in sorted(range(len(JOINT_NAMES)), key=lambda j: cov.at_least_two[j]):
        table.add_row(JOINT_NAMES[j], f"{100 * cov.at_least_two[j]:.0f} %", f"{100 * cov.at_least_one[j]:.0f} %",
                      *(f"{100 * v:.0f} %" for v in cov.per_sensor[:, j]))
    console.print(table)
    console.print(f"mean over joints: {100 * cov.at_least_two.mean():.1f} % of frames with ≥ 2 sensors; "
                  f"worst: {JOINT_NAMES[cov.worst_joint()]} {100 * cov.at_least_two.min():.0f} %")
    if not args.no_suggest:
        if move is None:
            console.print("no single sensor move to the corners or mid-sides of the square improves the worst joint")
        else:
            fmt = ", ".join
            console.print(f"[bold]suggestion:[/] move {move.sensor} from ({fmt(f'{v:.2f}' for v in move.old)}) to "
                          f"({fmt(f'{v:.2f}' for v in move.new)}) m: {JOINT_NAMES[move.joint]} {100 * move.before:.0f} % → "
                          f"{100 * move.after:.0f} %, mean {100 * move.mean_before:.1f} % → {100 * move.mean_after:.1f} %")
    return 0
