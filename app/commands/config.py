"""``rehabvr config``: validate a rehabvr.toml or print the shipped example."""

from __future__ import annotations

import argparse
import dataclasses

from app.config import EXAMPLE_CONFIG, load_config


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="check a rehabvr.toml or print the commented example",
                       description="Validate a configuration file, or print the commented example with every default.")
    p.add_argument("--check", metavar="FILE", help="validate FILE: unknown keys and wrong types are reported")
    p.add_argument("--dump", action="store_true", help="print every section's effective values")
    p.add_argument("--example", action="store_true", help="print the commented example rehabvr.toml")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.example or not (args.check or args.dump):
        print(EXAMPLE_CONFIG.read_text(encoding="utf-8"), end="")
        return 0
    cfg = load_config(args.check)
    if args.check:
        print(f"{args.check}: ok")
    if args.dump:
        for name, section in cfg.sections.items():
            print(f"[{name}]")
            for f in dataclasses.fields(section):
                print(f"  {f.name} = {getattr(section, f.name)!r}")
    return 0
