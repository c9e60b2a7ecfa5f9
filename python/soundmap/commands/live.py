"""``soundmap live``: the sound map from a live microphone array, or a file replayed live."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

DESCRIPTION = """\
Map and identify sound sources live, hop by hop, from a microphone array.

Input (one of)
  --device N|NAME   capture through PortAudio (the sounddevice package; Debian libportaudio2):
                    the array's mic count of channels at 16 kHz, float32, blocks of --block
                    samples (default 512 = one 32-ms hop). `python -m sounddevice` lists devices.
  --replay REC.wav  feed a recording through the same capture callback at real-time pace
                    (or --speed K times faster): needs no device and no PortAudio.
Poses (t counts from the first captured sample)
  --poses POSES.csv        t,x,y,theta of the array (as `soundmap run`)
  --bag-poses BAG          the poses of a ROS bag (/tf, or --poses-from filter: /odom + /scan
                           + /map through the particle filter; the array mounting from
                           /tf_static), t from the bag's first audio sample
  neither                  the array stands still at --pose X,Y,TH (default 0,0,0): sounds are
                           mapped as directions until the robot moves
Captured blocks go to a ring buffer of --buffer seconds (default 4); a block that does not fit
is dropped, counted as an overrun (never silently) and mapped as that much silence, so later
audio keeps its times. Every --refresh seconds (default 2) the
terminal shows the map's sources (label, position or bearing, last heard) and PREVIEW (default
DIR.live.png) is redrawn. At the end it prints the per-hop capture -> map latency (median, p99,
in ms and hops), the overruns and whether it kept up, and writes DIR: map.json,
estimates.csv, observations.csv, poses.csv, map.png, tracks.png (formats of `soundmap run`)
and live.json (the measurements). Ctrl-C ends a device capture and keeps what was mapped.
"""

OUTPUTS = ("map.json", "estimates.csv", "observations.csv", "poses.csv", "map.png", "tracks.png",
           "live.json")


def register(sub: argparse._SubParsersAction) -> None:
    from soundmap.commands.run import allow_negative_values
    from soundmap.outputs import add_output_arguments

    p = sub.add_parser("live", help="map sound sources live from a microphone array",
                       description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--array", required=True, help="array file or shipped name (soundmap32)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--device", help="PortAudio input device (index or name)")
    src.add_argument("--replay", type=Path, metavar="REC.wav",
                     help="replay a recording through the capture path")
    p.add_argument("--speed", type=float, default=1.0, metavar="K",
                   help="replay K times faster than real time (default 1)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S s of audio")
    p.add_argument("--poses", type=Path, help="POSES.csv (t,x,y,theta of the array)")
    p.add_argument("--bag-poses", type=Path, metavar="BAG", help="poses from a ROS bag")
    p.add_argument("--poses-from", choices=("tf", "filter"), help="with --bag-poses (default tf "
                   "when the bag has map -> base_link)")
    p.add_argument("--array-frame", metavar="FRAME", help="with --bag-poses: the array file's "
                   "frame (default: the bag audio's frame_id)")
    p.add_argument("--pose", default="0,0,0", metavar="X,Y,TH",
                   help="fixed pose without --poses/--bag-poses (default 0,0,0)")
    p.add_argument("--block", type=int, default=512, help="samples per capture block (512)")
    p.add_argument("--buffer", type=float, default=4.0, metavar="S",
                   help="ring buffer length in seconds (default 4)")
    p.add_argument("--refresh", type=float, default=2.0, metavar="S",
                   help="seconds of audio between table / map.png refreshes (default 2)")
    p.add_argument("--preview", type=Path, metavar="PNG",
                   help="the live map picture (default DIR.live.png next to DIR)")
    p.add_argument("--quiet", action="store_true", help="no live table")
    p.add_argument("--models", type=Path)
    p.add_argument("--config", type=Path, help="TOML/YAML/JSON overriding the paper defaults")
    add_output_arguments(p)
    allow_negative_values(p)
    p.set_defaults(func=run)


class _FixedPose:
    def __init__(self, pose):
        self.pose = pose

    def pose_at(self, t: float):
        return self.pose


def run(args: argparse.Namespace) -> int:
    from soundmap.data import array_path
    from soundmap.errors import InputError
    from soundmap.outputs import OutputFolder

    if args.poses and args.bag_poses:
        raise InputError("give either --poses or --bag-poses, not both")
    if args.block < 1 or args.buffer <= 0 or args.refresh <= 0:
        raise InputError("--block, --buffer and --refresh must be positive")
    preview = args.preview or args.out.parent / f"{args.out.name}.live.png"
    if preview.exists():
        raise InputError(f"preview {preview} exists: remove it or give --preview PNG")
    inputs = [array_path(str(args.array)), args.replay, args.poses, args.bag_poses, args.models,
              args.config]
    folder = OutputFolder(args.out, force=args.force, inputs=inputs, will_write=OUTPUTS,
                          command="soundmap live")
    try:
        _live(args, folder, preview)
    finally:
        if preview.exists():
            preview.unlink()  # written by this run (refused above if it was there before)
    print(f"wrote {args.out}/ ({', '.join(folder.written)})")
    return 0


def _live(args: argparse.Namespace, folder, preview: Path) -> None:
    import json
    import os

    from soundmap.commands.run import _start_pose
    from soundmap.config import Config
    from soundmap.io.arrays import ArrayGeometry
    from soundmap.live import Replay, RingBuffer, open_device, run_live, source_table
    from soundmap.pipeline import GivenPoses, Pipeline, map_source_json
    from soundmap.runner import load_models, write_outputs

    with folder as tmp:
        cfg = Config.load(args.config) if args.config else Config()
        fe = cfg.frontend
        geo = ArrayGeometry.load(args.array)
        models = load_models(args.models, cfg)
        occupancy = None
        if args.poses:
            from soundmap.io.poses import read_poses

            poses = GivenPoses(read_poses(args.poses))
        elif args.bag_poses:
            from soundmap.bag_run import open_bag_run
            from soundmap.io.rosbag import BagOptions

            # Only the poses are used: the bag is closed once they are read (its audio was
            # scanned, not read).
            with open_bag_run(args.bag_poses, geo, cfg, BagOptions(
                    poses_from=args.poses_from, array_frame=args.array_frame)) as br:
                poses, geo, occupancy = br.poses, br.geometry, br.occupancy
            for line in br.plan.lines():
                print(f"bag: {line}")
        else:
            poses = _FixedPose(_start_pose(args.pose))
        pipe = Pipeline(geo, models, poses, cfg)
        ring = RingBuffer(geo.size, int(args.buffer * fe.sample_rate))
        device_overflows = [0]
        stream = replay = None
        if args.replay:
            from soundmap.io.audio import read_audio

            audio = read_audio(args.replay, channels=geo.size, sample_rate=fe.sample_rate,
                               resample=False)
            replay = Replay(audio.samples, fe.sample_rate, ring.write, block=args.block,
                            speed=args.speed)
        interactive = sys.stdout.isatty() and not args.quiet

        import threading

        import soundmap.viz  # noqa: F401  (matplotlib loads before the capture starts)

        drawing = threading.Lock()

        def draw(rec, t: float) -> None:
            from soundmap.viz import plot_map

            try:
                part = preview.with_name(f".{preview.name}.part.png")
                plot_map(rec, part, occupancy=occupancy, title=f"soundmap live, t = {t:.0f} s")
                os.replace(part, preview)
            finally:
                drawing.release()

        def refresh(t: float) -> None:
            """The table now; map.png in a background thread (skipped while one is drawn), so
            the hops keep flowing."""
            from soundmap.results import RunRecord

            sources = [map_source_json(s) for s in pipe.mapper.map_sources()]
            if not args.quiet:
                table = source_table(sources, t)
                print(("\x1b[H\x1b[J" if interactive else "") + table, flush=True)
            if drawing.acquire(blocking=False):
                r = pipe.record
                snap = RunRecord()
                snap.frame_times, snap.frame_poses = list(r.frame_times), list(r.frame_poses)
                snap.observations, snap.estimates = list(r.observations), list(r.estimates)
                snap.final_map = {"sources": sources, "history": [], "streams": []}
                threading.Thread(target=draw, args=(snap, t), daemon=True).start()

        if replay is not None:
            replay.start()
            done = replay.done.is_set
        else:
            stream = open_device(args.device, geo.size, fe.sample_rate, args.block, ring.write,
                                 device_overflows)
            done = lambda: False  # noqa: E731  (a device runs until Ctrl-C or --duration)
        try:
            stats = run_live(pipe, ring, fs=fe.sample_rate, hop=fe.hop_length, speed=args.speed,
                             producer_done=lambda: done() and ring.backlog < fe.hop_length,
                             on_refresh=refresh, refresh_s=args.refresh,
                             max_seconds=args.duration, stop_on_interrupt=stream is not None)
        finally:
            if stream is not None:
                stream.stop()
                stream.close()
            ring.close()
            if replay is not None:
                replay.stop()
        if stats.interrupted:
            print("stopped (Ctrl-C): writing what was mapped")
        if replay is not None:
            replay.stop()
            replay.join()
            stats.replay_late_s = replay.late_s
        with drawing:  # the last preview is written
            pass
        stats.device_overflows = device_overflows[0]
        rec = pipe.record
        pipe.finish()
        write_outputs(rec, tmp, occupancy=occupancy)
        (tmp / "live.json").write_text(json.dumps(stats.json(), indent=1) + "\n")
        print(source_table(rec.final_map["sources"], stats.audio_s))
        for line in stats.lines():
            print(line)
