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
  or --bag BAG                     a ROS 1 .bag or ROS 2 bag folder (.db3 or .mcap) instead of
                                   --audio and the poses; see "ROS bags" below

ROS bags (--bag; read with the pure-Python rosbags library, no ROS install needed)
  audio     audio_common_msgs/AudioDataStamped (or AudioData) + AudioInfo (channels,
            sample_rate, sample_format S16LE / S32LE / F32LE, coding_format wave), or
            audio_utils/AudioFrame (format signed_16 / signed_32 / float / double).
            Interleaved samples: channel i = mic i. MP3 or other coded audio is refused.
            A chunk's header stamp is its first sample's time (--audio-stamp last: its last).
            A stamp more than half a chunk late is a gap: filled with silence, reported and
            listed in bag.json; a chunk repeated at the same stamp is dropped and reported;
            --strict refuses both.
  time      every output t counts from the first audio sample's header stamp (never the
            recorder's arrival times).
  poses     --poses-from tf: /tf map -> ... -> base_link (the default when the bag has that
            chain); --poses-from filter: /odom (nav_msgs/Odometry of base_link) + /scan
            (sensor_msgs/LaserScan, its frame mounted on /tf_static) + /map (OccupancyGrid)
            through the MRPT particle filter, starting from --start (base_link in the map),
            else from the /tf pose at the first scan, else a uniform prior. --poses POSES.csv
            overrides both.
  mounting  the array file's mic positions are in the audio's header.frame_id (or
            --array-frame FRAME); /tf_static base_link -> that frame mounts it. Without that
            link the run stops, naming the frames, unless --array-frame base_link says the file
            is in the robot frame. poses.csv holds the array frame's poses.
  topics    found by message type; --audio-topic, --odom-topic, --scan-topic, --map-topic
            choose when there are several. Everything is checked before processing.
  `soundmap bag info BAG` shows what a run would use.

Outputs in DIR (written only when the whole run succeeded)
  map.json          the source map: "sources", one entry per sound heard during the run:
                    id, label, kind, x, y, covariance (position) or bearing and from (the
                    vantage point; direction only), probabilities {class: p, "unknown": p},
                    first_seen, last_seen, observations, streams, spans; "history" and
                    "streams": the raw ended and live sound streams (eq. 2-3, Table I)
  estimates.csv     t,stream_id,label,kind,x,y,bearing,source_id   (every time step, per
                    stream (Table I); kind position or direction; bearing in rad, map frame,
                    for direction rows; label and source_id of the stream's map source so far)
  observations.csv  t,azimuth_deg,power,fit_residual,label,distance,stream_id,pose_health
  poses.csv         the pose used at each frame: t,x,y,theta,health (the localization health:
                    tracking, uncertain, lost, ambiguous; detections heard while lost or
                    ambiguous are kept in observations.csv with stream_id -1, not triangulated)
  map.png, tracks.png (+ metrics.json with --truth)
  view.rrd          with --view: a rerun recording written as the run goes (robot, detections,
                    streams, spatial spectrum per frame; the map's sources at the end); the
                    viewer opens when there is a display (needs the view extra)
  health.json       only when a microphone went bad: channel-health events (dead, noisy,
                    delayed, clipped, restored; each also a warning) and the mics left out at
                    the end. Dead, noisy and delayed mics are left out of the front-end (DSBF
                    and MLF rebuilt for the others) until they recover; [health] in --config
                    sets the gates, health.enabled = false turns it off.
  The audio is read in blocks and the CSV rows are written as they are made: memory does not
  grow with the recording's length (--resample reads a recording of another rate whole).
  Warned: clipped audio (> 1 % of samples at full scale), samples far beyond full scale,
  near-silent audio; refused: all-zero audio.
  --config: [pcms] applies pcms.unknown_scale and pcms.min_margin to the models' decision; a
  [pcms] training key (bands, clusters, ...) that differs from the models' is refused (it
  takes effect in `soundmap pcms train --config`).
  bag.json          with --bag: what was read (topics, format, frames, pose source, mounting)
                    and the audio check (chunks, gaps filled with silence, duplicates dropped)
  --bag-out OUT.mcap  also the map as visualization_msgs/MarkerArray over time, one message
                    per second of audio and one at the end on /soundmap/markers (frame map,
                    the bag's clock), as a ROS 2 MCAP file for RViz / Foxglove / Lichtblick:
                    2-sigma covariance ellipses (CYLINDER), source SPHEREs, "label p%" TEXT,
                    direction-only sources as 8-m rays (LINE_STRIP), the array's path and pose
  DIR must be new or empty; --force replaces only soundmap's own files in it (the ones this
  run writes and the ones listed in DIR/.soundmap-output.json) and keeps everything else. The
  inputs are never written over: a run that would replace one is refused before it starts.
"""

OUTPUTS = ("map.json", "estimates.csv", "observations.csv", "poses.csv", "map.png", "tracks.png",
           "health.json")
BAG_OUTPUTS = ("bag.json",)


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
    p.add_argument("--audio", nargs="+", type=Path)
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
    p.add_argument("--view", action="store_true",
                   help="record DIR/view.rrd (rerun) while the run goes, and open the viewer "
                        "when there is a display (the view extra: rerun-sdk)")
    b = p.add_argument_group("ROS bags (see above)")
    b.add_argument("--bag", type=Path, metavar="BAG",
                   help="ROS 1 .bag or ROS 2 bag folder: audio, poses and mounting from it")
    b.add_argument("--poses-from", choices=("tf", "filter"),
                   help="tf: /tf map -> base_link; filter: /odom + /scan + /map through the "
                   "particle filter (default: tf when the bag has that chain, else filter)")
    b.add_argument("--audio-topic", help="audio topic (default: the one audio topic)")
    b.add_argument("--odom-topic", help="nav_msgs/Odometry topic (default: the one, or /odom)")
    b.add_argument("--scan-topic", help="sensor_msgs/LaserScan topic (default: the one, or /scan)")
    b.add_argument("--map-topic", help="nav_msgs/OccupancyGrid topic (default: the one, or /map)")
    b.add_argument("--array-frame", metavar="FRAME",
                   help="the frame of the array file's mic positions (default: the audio's "
                   "header.frame_id); base_link = the file is in the robot frame")
    b.add_argument("--base-frame", default="base_link", help="robot frame (default base_link)")
    b.add_argument("--map-frame", default="map", help="map frame (default map)")
    b.add_argument("--audio-stamp", choices=("first", "last"), default="first",
                   help="whose time a chunk's header stamp is: its first sample (default) or "
                   "its last")
    b.add_argument("--strict", action="store_true",
                   help="refuse audio with gaps or duplicated chunks instead of filling gaps "
                   "with silence and dropping duplicates")
    b.add_argument("--bag-out", type=Path, metavar="OUT.mcap",
                   help="also write the map as visualization_msgs/MarkerArray over time "
                   "(ROS 2 MCAP file; must not exist)")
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
    if args.bag is not None or args.bag_out is not None:
        return run_bag(args)
    return run_files(args)


def run_files(args: argparse.Namespace) -> int:
    from soundmap.config import Config
    from soundmap.data import array_path
    from soundmap.errors import InputError
    from soundmap.io.arrays import ArrayGeometry
    from soundmap.io.audio import open_audio
    from soundmap.outputs import OutputFolder, map_inputs
    from soundmap.runner import load_models, localized_poses, run_pipeline, write_outputs

    # The arguments first, then the output folder: both before any processing.
    if not args.audio:
        raise InputError("give the recording: --audio REC.wav [...], or --bag BAG")
    for flag in ("poses_from", "audio_topic", "odom_topic", "scan_topic", "map_topic",
                 "array_frame"):
        if getattr(args, flag):
            raise InputError(f"--{flag.replace('_', '-')} needs --bag")
    if args.strict:
        raise InputError("--strict needs --bag")
    if args.poses:
        if args.odometry or args.scans:
            raise InputError("give either --poses or --odometry/--scans/--map, not both")
    elif not (args.odometry and args.scans and args.map):
        raise InputError("give the robot's poses: --poses POSES.csv, or --odometry, --scans "
                         "and --map for the particle filter")
    start = None if args.poses else _start_pose(args.start)
    inputs = [*args.audio, array_path(str(args.array)), args.poses, args.odometry, args.scans,
              *map_inputs(args.map), args.models, args.config, args.truth]
    will_write = [*OUTPUTS, *(["metrics.json"] if args.truth else []),
                  *(["view.rrd"] if args.view else [])]
    if args.view:
        from soundmap.view import need_rerun

        need_rerun()  # before any processing: says which extra to install
    folder = OutputFolder(args.out, force=args.force, inputs=inputs, will_write=will_write,
                          command="soundmap run")
    with folder as tmp:
        cfg = Config.load(args.config) if args.config else Config()
        geo = ArrayGeometry.load(args.array)
        # Read in blocks as the chain goes (memory does not grow with the recording's length;
        # --resample of another rate reads it whole).
        audio = open_audio(args.audio, channels=geo.size, sample_rate=cfg.frontend.sample_rate,
                           resample=args.resample)
        if audio.frames < cfg.frontend.frame_length:
            raise InputError(f"the recording is {audio.duration:.3f} s long; one frame needs "
                             f"{cfg.frontend.frame_length / cfg.frontend.sample_rate:.3f} s")
        models = load_models(args.models, cfg)
        if args.poses:
            from soundmap.io.poses import read_poses
            from soundmap.pipeline import GivenPoses

            poses = read_poses(args.poses)
            try:
                poses.check_plausible(audio.duration)
            except InputError as e:
                raise InputError(f"{args.poses}: {e}") from e
            first = cfg.frontend.frame_length / 2 / audio.sample_rate
            last = (audio.frames - cfg.frontend.frame_length / 2) / audio.sample_rate
            if poses.t[0] > first or poses.t[-1] < last:
                raise InputError(
                    f"{args.poses} covers t = {poses.t[0]:.3f}..{poses.t[-1]:.3f} s but the "
                    f"recording's frames need t = {first:.3f}..{last:.3f} s (the audio is "
                    f"{audio.duration:.3f} s long; t counts from the first audio sample)")
            provider = GivenPoses(poses)
        else:
            provider = localized_poses(args.map, args.odometry, args.scans, cfg, start)
        live = None
        if args.view:
            from soundmap.view import LiveRecording

            live = LiveRecording(tmp / "view.rrd", list(models.labels), Path(args.out).name)
        occupancy = None
        if args.map:  # its walls: the source map's reflection test
            from soundmap.robot import OccupancyMap

            occupancy = OccupancyMap.load(args.map)
        rec = run_pipeline(geo, models, provider, audio, cfg, out=tmp,
                           on_frame=live.frame if live else None, occupancy=occupancy)
        write_outputs(rec, tmp, truth=args.truth)
        if live is not None:
            info = live.close(rec.final_map)
            print(f"view.rrd: {info['frames']} frames, {info['sources']} map source(s)")
    print(f"wrote {args.out}/ ({', '.join(folder.written)})")
    if args.view:
        from soundmap.view import display_available, open_viewer

        rrd = Path(args.out) / "view.rrd"
        if display_available() and open_viewer(rrd):
            print("opened the rerun viewer")
        else:
            print(f"no display: open it with `rerun {rrd}` where there is one")
    return 0


def run_bag(args: argparse.Namespace) -> int:
    """``run --bag``: the same chain on a ROS bag's audio and poses (soundmap.bag_run)."""
    if args.view:
        from soundmap.errors import InputError

        raise InputError("--view records runs of --audio files; for a bag run, record the "
                         "finished folder with `soundmap view DIR`")
    import json
    from contextlib import ExitStack

    from soundmap.bag_run import open_bag_run
    from soundmap.config import Config
    from soundmap.data import array_path
    from soundmap.errors import InputError
    from soundmap.io.arrays import ArrayGeometry
    from soundmap.io.rosbag import BagOptions, staged_bag
    from soundmap.outputs import OutputFolder
    from soundmap.runner import load_models, run_pipeline, write_outputs

    if args.bag is None:
        raise InputError("--bag-out needs --bag (the map of a bag's recording)")
    if args.audio or args.odometry or args.scans or args.map:
        raise InputError("--bag brings the audio and the robot's sensors: give no --audio, "
                         "--odometry, --scans or --map with it (--poses POSES.csv may replace "
                         "the bag's poses)")
    if args.poses and args.poses_from:
        raise InputError("give either --poses or --poses-from, not both")
    start = _start_pose(args.start)
    opts = BagOptions(audio_topic=args.audio_topic, odom_topic=args.odom_topic,
                      scan_topic=args.scan_topic, map_topic=args.map_topic,
                      array_frame=args.array_frame, base_frame=args.base_frame,
                      map_frame=args.map_frame, poses_from=args.poses_from,
                      audio_stamp=args.audio_stamp, strict=args.strict)
    bag_files = [args.bag] if args.bag.is_file() else sorted(args.bag.glob("*"))
    inputs = [*bag_files, array_path(str(args.array)), args.poses, args.models, args.config,
              args.truth]
    will_write = [*OUTPUTS, *BAG_OUTPUTS, *(["metrics.json"] if args.truth else [])]
    with ExitStack() as stack:
        out_bag = stack.enter_context(staged_bag(args.bag_out)) if args.bag_out else None
        folder = OutputFolder(args.out, force=args.force, inputs=inputs, will_write=will_write,
                              command="soundmap run")
        with folder as tmp:
            cfg = Config.load(args.config) if args.config else Config()
            geo = ArrayGeometry.load(args.array)
            models = load_models(args.models, cfg)  # first, as the file route (same filter run)
            br = stack.enter_context(open_bag_run(args.bag, geo, cfg, opts,
                                                  resample=args.resample, start=start,
                                                  poses_file=args.poses))
            for line in br.plan.lines() + br.input.report.lines():
                print(f"bag: {line}")
            # Streamed from the bag, rows written as they are made: memory does not grow with
            # the recording's length (as for --audio).
            if out_bag is None:
                rec = run_pipeline(br.geometry, models, br.poses, br.audio, cfg, out=tmp,
                                   occupancy=br.occupancy)
            else:
                from soundmap.bag_run import run_with_snapshots
                from soundmap.io.markers import MarkerBagWriter

                with MarkerBagWriter(out_bag, t0_ns=br.input.t0_ns) as markers:
                    rec = run_with_snapshots(br.geometry, models, br.poses, br.audio, cfg,
                                             markers, out=tmp, occupancy=br.occupancy)
                n = markers.count
            write_outputs(rec, tmp, truth=args.truth, occupancy=br.occupancy)
            (tmp / "bag.json").write_text(json.dumps(br.input.json(), indent=1) + "\n")
        print(f"wrote {args.out}/ ({', '.join(folder.written)})")
    if args.bag_out is not None:
        print(f"wrote {args.bag_out} ({n} MarkerArray messages on /soundmap/markers)")
    return 0
