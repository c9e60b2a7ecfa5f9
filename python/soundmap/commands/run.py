"""``soundmap run``: the labelled sound map from a user's own recording."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

DESCRIPTION = """\
Map and identify the sound sources of your own recording.

Inputs (every time t, in all files, counts in seconds from the first audio sample)
  --audio REC.wav [REC2.flac ...]  multichannel WAV or FLAC; channel i = mic i of the array
                                   file (FLAC holds <= 8 channels: give several files, their
                                   channels are stacked in order). 16 kHz; other rates are
                                   refused unless --resample.
  --array ARRAY.json               {"name": ..., "mics": [[x, y, z], ...]} metres, robot frame
                                   (x forward, y left, z up); or a shipped name (soundmap32)
  --poses POSES.csv                header t,x,y,theta: seconds from the first audio sample,
                                   metres and radians in the map frame, strictly increasing,
                                   covering the whole recording
  or --odometry ODOM.csv --scans SCANS.npz --map MAP.yaml [--start X,Y,TH]
                                   run the MRPT particle filter instead. ODOM.csv: header
                                   t,dx,dy,dtheta (robot-frame increment since the previous
                                   row; the first row's increment is ignored: the filter
                                   starts at that row's time, which must not be later than the
                                   first audio frame, from --start or a uniform prior);
                                   SCANS.npz: arrays t (= the odometry times) and ranges
                                   (N x rays, metres, NaN = no return). Ray i points at
                                   -fov/2 + i * fov / (rays - 1) in the robot frame: ray 0 at
                                   -fov/2 (right), anticlockwise, both ends included; the
                                   [localization] config's laser_rays / laser_fov_deg, by
                                   default 181 rays over 180 deg (1 deg apart). MAP.yaml: ROS
                                   map_server format. --start -1,2,0 and --start=-1,2,0 both
                                   work.
  --models MODELS                  PCMs models (default: the built-in room-condition models)

Outputs in DIR (written only when the whole run succeeded)
  map.json          the source map: "sources", one entry per sound heard during the run:
                    id, label, kind, x, y, covariance (position) or bearing and from (the
                    vantage point; direction only), probabilities {class: p, "unknown": p},
                    first_seen, last_seen, observations, streams, spans; "history" and
                    "streams": the raw ended and live sound streams (eq. 2-3, Table I)
  estimates.csv     t,stream_id,label,kind,x,y,bearing,source_id   (every time step, per
                    stream (Table I); kind position or direction; bearing in rad, map frame,
                    for direction rows; label and source_id of the stream's map source so far)
  observations.csv  t,azimuth_deg,power,fit_residual,label,distance,stream_id
  poses.csv         the pose used at each frame
  map.png, tracks.png (+ metrics.json with --truth)
  DIR must be new or empty; --force replaces only soundmap's own files in it (the ones this
  run writes and the ones listed in DIR/.soundmap-output.json) and keeps everything else. The
  inputs are never written over: a run that would replace one is refused before it starts.
"""

OUTPUTS = ("map.json", "estimates.csv", "observations.csv", "poses.csv", "map.png", "tracks.png")


def allow_negative_values(parser: argparse.ArgumentParser) -> None:
    """Let option values such as ``-1,2,0`` or ``-.5`` follow their option without ``=``.

    argparse takes any argument that starts with '-' and is not a plain number for an option;
    this parser has no options that look like numbers, so an argument that starts with '-' and
    a digit (or '-.' and a digit) is a value. (Python 3.13's argparse does the same by itself.)
    """
    parser._negative_number_matcher = re.compile(r"^-\.?\d")


def register(sub: argparse._SubParsersAction) -> None:
    from soundmap.outputs import add_output_arguments

    p = sub.add_parser("run", help="map the sound sources of your own recording",
                       description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--audio", nargs="+", required=True, type=Path)
    p.add_argument("--array", required=True)
    p.add_argument("--poses", type=Path)
    p.add_argument("--odometry", type=Path)
    p.add_argument("--scans", type=Path)
    p.add_argument("--map", type=Path, help="occupancy map YAML for the particle filter")
    p.add_argument("--start", metavar="X,Y,TH",
                   help="start pose for the particle filter, map frame, m, m, rad (default: "
                   "global localization from a uniform prior)")
    p.add_argument("--models", type=Path)
    p.add_argument("--config", type=Path, help="TOML/YAML/JSON overriding the paper defaults")
    add_output_arguments(p)
    p.add_argument("--resample", action="store_true",
                   help="resample audio that is not at 16 kHz instead of refusing it")
    p.add_argument("--truth", type=Path, help="also score the run against this truth.json")
    allow_negative_values(p)
    p.set_defaults(func=run)


def _start_pose(text: str | None) -> tuple[float, float, float] | None:
    from soundmap.errors import InputError

    if not text:
        return None
    try:
        start = tuple(float(v) for v in text.split(","))
    except ValueError as e:
        raise InputError(f"--start must be x,y,theta, got {text!r}") from e
    if len(start) != 3:
        raise InputError(f"--start must be x,y,theta, got {text!r}")
    return start  # type: ignore[return-value]


def run(args: argparse.Namespace) -> int:
    from soundmap.config import Config
    from soundmap.data import array_path
    from soundmap.errors import InputError
    from soundmap.io.arrays import ArrayGeometry
    from soundmap.io.audio import read_audio
    from soundmap.outputs import OutputFolder, map_inputs
    from soundmap.runner import load_models, localized_poses, run_pipeline, write_outputs

    # The arguments first, then the output folder: both before any processing.
    if args.poses:
        if args.odometry or args.scans:
            raise InputError("give either --poses or --odometry/--scans/--map, not both")
    elif not (args.odometry and args.scans and args.map):
        raise InputError("give the robot's poses: --poses POSES.csv, or --odometry, --scans "
                         "and --map for the particle filter")
    start = None if args.poses else _start_pose(args.start)
    inputs = [*args.audio, array_path(str(args.array)), args.poses, args.odometry, args.scans,
              *map_inputs(args.map), args.models, args.config, args.truth]
    will_write = [*OUTPUTS, *(["metrics.json"] if args.truth else [])]
    folder = OutputFolder(args.out, force=args.force, inputs=inputs, will_write=will_write,
                          command="soundmap run")
    with folder as tmp:
        cfg = Config.load(args.config) if args.config else Config()
        geo = ArrayGeometry.load(args.array)
        audio = read_audio(args.audio, channels=geo.size, sample_rate=cfg.frontend.sample_rate,
                           resample=args.resample)
        if audio.samples.shape[1] < cfg.frontend.frame_length:
            raise InputError(f"the recording is {audio.duration:.3f} s long; one frame needs "
                             f"{cfg.frontend.frame_length / cfg.frontend.sample_rate:.3f} s")
        models = load_models(args.models, cfg)
        if args.poses:
            from soundmap.io.poses import read_poses
            from soundmap.pipeline import GivenPoses

            poses = read_poses(args.poses)
            first = cfg.frontend.frame_length / 2 / audio.sample_rate
            last = (audio.samples.shape[1] - cfg.frontend.frame_length / 2) / audio.sample_rate
            if poses.t[0] > first or poses.t[-1] < last:
                raise InputError(
                    f"{args.poses} covers t = {poses.t[0]:.3f}..{poses.t[-1]:.3f} s but the "
                    f"recording's frames need t = {first:.3f}..{last:.3f} s (the audio is "
                    f"{audio.duration:.3f} s long; t counts from the first audio sample)")
            provider = GivenPoses(poses)
        else:
            provider = localized_poses(args.map, args.odometry, args.scans, cfg, start)
        rec = run_pipeline(geo, models, provider, audio, cfg)
        write_outputs(rec, tmp, truth=args.truth)
    print(f"wrote {args.out}/ ({', '.join(folder.written)})")
    return 0
