"""``soundmap config``: every parameter with its default and doc, as a config file."""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "config", help="print every parameter with its default and doc (a valid config file)",
        description="soundmap config dump [--config FILE]: every parameter of every stage with "
        "its default (or FILE's value) and doc, as TOML that --config reads back. Edit a copy and "
        "keep only the keys you change. [pcms] is printed as comments: models carry the settings "
        "they were trained with (it configures `soundmap pcms train --config`).",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    s = p.add_subparsers(dest="config_command", metavar="ACTION")
    d = s.add_parser("dump", help="print the configuration as TOML")
    d.add_argument("--config", help="start from this TOML/YAML/JSON instead of the defaults")
    d.set_defaults(func=run_dump)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_dump(args: argparse.Namespace) -> int:
    from soundmap.config import Config, dump_toml

    cfg = Config.load(args.config) if args.config else Config()
    sys.stdout.write(dump_toml(cfg))
    return 0
