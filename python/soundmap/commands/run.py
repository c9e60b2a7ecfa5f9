"""``soundmap run``: the labelled sound map from a user's own recording."""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

DESCRIPTION = """\
Map and identify the sound sources of your own recording.

Inputs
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
                                   row); SCANS.npz: arrays t (= the odometry times) and ranges
                                   (N x rays, metres, NaN = no return; rays as in the
                                   [localization] config); MAP.yaml: ROS map_server format
  --models MODELS                  PCMs models (default: the built-in room-condition models)

Outputs in DIR (written only when the whole run succeeded)
  map.json          final map: sources with id, label, kind, x, y, covariance, or bearing
  estimates.csv     t,stream_id,label,kind,x,y,bearing   (every time step; kind position or
                    direction; bearing in rad, map frame, for direction rows)
  observations.csv  t,azimuth_deg,power,fit_residual,label,distance,stream_id
  poses.csv         the pose used at each frame
  map.png, tracks.png
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="map the sound sources of your own recording",
                       description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--audio", nargs="+", required=True, type=Path)
    p.add_argument("--array", required=True)
    p.add_argument("--poses", type=Path)
    p.add_argument("--odometry", type=Path)
    p.add_argument("--scans", type=Path)
    p.add_argument("--map", type=Path, help="occupancy map YAML for the particle filter")
    p.add_argument("--start", help="x,y,theta start pose for the particle filter (default: "
                   "global localization from a uniform prior)")
    p.add_argument("--models", type=Path)
    p.add_argument("--config", type=Path, help="TOML/YAML/JSON overriding the paper defaults")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--resample", action="store_true",
                   help="resample audio that is not at 16 kHz instead of refusing it")
    p.add_argument("--truth", type=Path, help="also score the run against this truth.json")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from soundmap.config import Config
    from soundmap.errors import InputError
    from soundmap.io.arrays import ArrayGeometry
    from soundmap.io.audio import read_audio
    from soundmap.runner import load_models, localized_poses, run_pipeline, write_outputs

    cfg = Config.load(args.config) if args.config else Config()
    geo = ArrayGeometry.load(args.array)
    audio = read_audio(args.audio, channels=geo.size, sample_rate=cfg.frontend.sample_rate,
                       resample=args.resample)
    if audio.samples.shape[1] < cfg.frontend.frame_length:
        raise InputError(f"the recording is {audio.duration:.3f} s long; one frame needs "
                         f"{cfg.frontend.frame_length / cfg.frontend.sample_rate:.3f} s")
    models = load_models(args.models, cfg)
    if args.poses:
        if args.odometry or args.scans:
            raise InputError("give either --poses or --odometry/--scans/--map, not both")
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
    elif args.odometry and args.scans and args.map:
        start = None
        if args.start:
            try:
                start = tuple(float(v) for v in args.start.split(","))
            except ValueError as e:
                raise InputError(f"--start must be x,y,theta, got {args.start!r}") from e
            if len(start) != 3:
                raise InputError(f"--start must be x,y,theta, got {args.start!r}")
        provider = localized_poses(args.map, args.odometry, args.scans, cfg, start)
    else:
        raise InputError("give the robot's poses: --poses POSES.csv, or --odometry, --scans "
                         "and --map for the particle filter")
    rec = run_pipeline(geo, models, provider, audio, cfg)
    # Write into a temporary folder first, so a failure leaves nothing half-done.
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".soundmap-run-", dir=args.out.parent))
    try:
        write_outputs(rec, tmp, truth=args.truth)
        if args.out.exists():
            shutil.rmtree(args.out)
        tmp.rename(args.out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    print(f"wrote {args.out}/ (map.json, estimates.csv, observations.csv, map.png, tracks.png)")
    return 0
