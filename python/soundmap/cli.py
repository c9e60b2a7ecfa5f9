"""The ``soundmap`` command. Each sub-command lives in ``soundmap.commands.<name>`` and exposes
``register(subparsers)``; errors the user can fix are printed without a traceback."""

from __future__ import annotations

import argparse
import importlib
import sys

from soundmap.errors import SoundmapError

# Pipeline order: front-end, identification, simulation, robot, the whole chain.
COMMANDS = ("info", "localize", "pcms", "data", "sim", "robot", "map", "demo", "run", "evaluate",
            "explore", "bag", "live", "batch", "view", "config")

EPILOG = """\
Start with `soundmap demo` (simulate the paper's 11-loudspeaker room, map it, score it).
Every sub-command has its own --help with its file formats and defaults.
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="soundmap",
        description="Where does the sound come from, and what is it? Sound-source mapping and "
        "identification from a moving robot's microphone array.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"soundmap.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except SoundmapError as e:
        print(f"soundmap {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (`soundmap evaluate DIR | head`): stop quietly, as Unix tools do.
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
