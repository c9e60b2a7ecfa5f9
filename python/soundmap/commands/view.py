"""``soundmap view``: a rerun recording of a run folder, opened in the viewer when it can."""

from __future__ import annotations

import argparse
from pathlib import Path

DESCRIPTION = """\
Write a rerun recording (.rrd) of a run folder (`soundmap run` / `demo` output) with every
element on the timeline t (seconds from the first audio sample), map frame:

  world/robot/pose, world/robot/heading, world/robot/path   the robot per frame, its path so far
  world/truth/speakers        the true loudspeakers (with --truth or DIR/sim/truth.json),
                              coloured while they play
  world/detections            each frame's detections as bearing rays, labelled
  world/streams/positions, world/streams/directions   each time step's stream estimates
  world/map/sources/ID        each map source from its first_seen on: label and probability,
                              .../ellipse (2-sigma covariance) or .../ray (direction only)
  spectrum/image              the DSBF spatial spectrum, scrolling (last 8 s x azimuth), when
                              the audio is at hand (DIR/sim/audio.wav of a demo, or --audio)

Opens the rerun viewer on it when a display is available (not with --no-open). Open it later
with `.venv/bin/rerun FILE.rrd` (or the web viewer: `rerun --web-viewer FILE.rrd`).
Needs the view extra: pip install 'soundmap[view]'.
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="a rerun recording (.rrd) of a run folder, in the viewer",
                       description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    p.add_argument("--out", type=Path, metavar="FILE.rrd",
                   help="the recording (default RUN_DIR/view.rrd, replaced and listed in the "
                   "run's manifest); an explicit FILE must not exist unless --force")
    p.add_argument("--force", action="store_true", help="replace an existing --out FILE")
    p.add_argument("--truth", type=Path, help="truth.json (default RUN_DIR/sim/truth.json)")
    p.add_argument("--audio", type=Path, nargs="+",
                   help="the run's recording, for the spatial spectrum (default "
                   "RUN_DIR/sim/audio.wav when there)")
    p.add_argument("--array", default="soundmap32", help="the array of --audio (default "
                   "soundmap32)")
    p.add_argument("--no-spectrum", action="store_true", help="leave the spectrum out")
    p.add_argument("--no-open", action="store_true", help="do not start the viewer")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from soundmap.errors import InputError
    from soundmap.outputs import add_to_manifest
    from soundmap.view import display_available, need_rerun, open_viewer, record

    need_rerun()
    if not args.run_dir.is_dir():
        raise InputError(f"{args.run_dir} is not a folder; give a run folder of `soundmap run` "
                         "or `soundmap demo`")
    default = args.out is None
    out: Path = args.run_dir / "view.rrd" if default else args.out
    if not default and out.exists() and not args.force:
        raise InputError(f"--out {out} exists; choose another file or pass --force")
    if out.suffix != ".rrd":
        raise InputError(f"--out {out}: a rerun recording's name ends in .rrd")
    info = record(args.run_dir, out, truth=args.truth, audio=args.audio, array=args.array,
                  spectrum=not args.no_spectrum)
    if default:
        add_to_manifest(args.run_dir, "view.rrd")
    print(f"wrote {out}: t = {info['t0']:.2f}..{info['t1']:.2f} s, {info['sources']} map "
          f"source(s), {len(info['entities'])} entities"
          + (f", {info['spectrum_images']} spectrum images" if info["spectrum_images"] else ""))
    if not args.no_open:
        if display_available() and open_viewer(out):
            print("opened the rerun viewer")
        else:
            print(f"no display: open it with `rerun {out}` where there is one")
    return 0
