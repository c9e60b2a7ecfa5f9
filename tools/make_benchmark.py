"""Freeze a new version of the PCMs benchmark (docs/benchmark.md 'A new version').

Writes python/soundmap/data/benchmark/<VERSION>.json: the test split of the prepared library
(which holds every shipped version's clips: they are checked first) plus every clip of each
--hold-out source key (recordings that trained so far). A shipped version is never rewritten.
Afterwards re-run `soundmap data prepare` (the library's recipe now includes the new manifest,
so the held-out recordings move to test and the models retrain without them) and commit the
manifest.

    .venv/bin/python tools/make_benchmark.py v2 --hold-out 'scratch:/usr/share/.../Dog3.wav'
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from soundmap import benchmark, library
from soundmap.errors import InputError


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("version", help="the new version, the next after the newest (v2, v3, ...)")
    ap.add_argument("--hold-out", action="append", default=[], metavar="SOURCE",
                    help="a source key of the library's manifest.json to hold out as well "
                    "(repeatable)")
    ap.add_argument("--root", type=Path, default=None,
                    help=f"the prepared library (default {library.library_root()})")
    args = ap.parse_args(argv)
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                cwd=Path(__file__).parent, check=False).stdout.strip() or None
        m = benchmark.freeze(args.version, root=args.root, hold_out=args.hold_out,
                             commit=commit)
        path = benchmark.write(m)
    except InputError as e:
        print(f"make_benchmark: error: {e}", file=sys.stderr)
        return 1
    n = len({c["class"] for c in m["clips"]})
    print(f"{path}: {len(m['clips'])} clips of {n} classes; now run `soundmap data prepare` "
          "and commit the manifest")
    return 0


if __name__ == "__main__":
    sys.exit(main())
