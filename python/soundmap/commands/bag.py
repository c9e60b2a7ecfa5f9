"""``soundmap bag info``: what a ROS bag holds and what ``soundmap run --bag`` would use of it."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

DESCRIPTION = """\
Describe a ROS 1 .bag or ROS 2 bag folder (.db3 or .mcap storage), read with the pure-Python
rosbags library (no ROS install):

  topics     name, message type, count, rate (Hz, from record times), duration, latched
  audio      for the audio topic: channels, sample rate, sample format, coding, frame_id, and
             the check of its header stamps (chunks, jitter, drift, gaps, duplicates)
  tf         static links (/tf_static: parent -> child, x y z m, yaw and tilt deg) and dynamic
             links (/tf: parent -> child, count, rate)
  run --bag  what `soundmap run --bag` would use: audio topic, array frame and mounting, pose
             source (/tf chain or /odom + /scan + /map), or the error it would stop with
             (exit status 1)

Message types soundmap reads: audio_common_msgs/AudioDataStamped, AudioData, AudioInfo;
audio_utils/AudioFrame; nav_msgs/Odometry, OccupancyGrid; sensor_msgs/LaserScan;
tf2_msgs/TFMessage. The options are those of `soundmap run --bag` (see its --help).
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bag", help="ROS bags: what a bag holds and what run --bag uses",
                       description="ROS bag tools; see `soundmap bag info --help`.")
    ss = p.add_subparsers(dest="bag_command", metavar="ACTION")
    i = ss.add_parser("info", help="topics, rates, audio format, tf frames and what run --bag "
                      "would use", description=DESCRIPTION,
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    i.add_argument("bag", type=Path, metavar="BAG", help="ROS 1 .bag file or ROS 2 bag folder")
    i.add_argument("--array", help="array file or shipped name: also check its mic count "
                   "against the audio's channels")
    i.add_argument("--poses-from", choices=("tf", "filter"))
    i.add_argument("--audio-topic")
    i.add_argument("--odom-topic")
    i.add_argument("--scan-topic")
    i.add_argument("--map-topic")
    i.add_argument("--array-frame", metavar="FRAME")
    i.add_argument("--base-frame", default="base_link")
    i.add_argument("--map-frame", default="map")
    i.add_argument("--audio-stamp", choices=("first", "last"), default="first")
    i.set_defaults(func=run_info)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])


def _rate(top) -> str:
    r = top.rate_hz
    return f"{r:8.2f}" if r is not None else "       -"


def run_info(args: argparse.Namespace) -> int:
    from soundmap.errors import InputError
    from soundmap.io.rosbag import AUDIO_TYPES, Bag, BagOptions, plan_bag

    opts = BagOptions(audio_topic=args.audio_topic, odom_topic=args.odom_topic,
                      scan_topic=args.scan_topic, map_topic=args.map_topic,
                      array_frame=args.array_frame, base_frame=args.base_frame,
                      map_frame=args.map_frame, poses_from=args.poses_from,
                      audio_stamp=args.audio_stamp)
    channels = None
    if args.array:
        from soundmap.io.arrays import ArrayGeometry

        channels = ArrayGeometry.load(args.array).size
    with Bag(args.bag) as bag:
        for name in bag.topics:
            bag.record_span(name)
        tops = bag.topics.values()
        firsts = [t.first_ns for t in tops if t.first_ns is not None]
        lasts = [t.last_ns for t in tops if t.last_ns is not None]
        span = (max(lasts) - min(firsts)) / 1e9 if firsts else 0.0
        print(f"{args.bag}: ROS {bag.ros} bag, {sum(t.count for t in tops)} messages, "
              f"{span:.3f} s (record times)")
        w = max([len(n) for n in bag.topics] + [5])
        tw = max([len(t.msgtype) for t in tops] + [4])
        print(f"  {'topic':{w}s}  {'type':{tw}s}  {'count':>6s}  {'rate Hz':>8s}  "
              f"{'duration':>9s}")
        for name, t in sorted(bag.topics.items()):
            print(f"  {name:{w}s}  {t.msgtype:{tw}s}  {t.count:6d}  {_rate(t)}  "
                  f"{t.duration:8.3f}s{'  latched' if t.latched else ''}")
        problems: list[str] = []
        for name in bag.of_type(*AUDIO_TYPES):
            try:
                fmt = bag.audio_format(name)
                print(f"audio {name}: {fmt.text()}")
            except InputError as e:
                problems.append(str(e))
                print(f"audio {name}: not usable: {e}")
        try:
            tree = bag.tf_tree()
        except InputError as e:
            problems.append(str(e))
            tree = None
        if tree is not None:
            for child, (parent, tr) in sorted(tree.static.items()):
                x, y, z = tr.translation
                print(f"tf static  {parent} -> {child}: ({x:.3f}, {y:.3f}, {z:.3f}) m, yaw "
                      f"{math.degrees(tr.yaw):.2f} deg, tilt {math.degrees(tr.tilt):.2f} deg")
            for child, link in sorted(tree.dynamic.items()):
                n = len(link.stamps)
                d = (link.stamps[-1] - link.stamps[0]) / 1e9 if n > 1 else 0.0
                rate = f"{(n - 1) / d:.1f} Hz" if d > 0 else "-"
                print(f"tf dynamic {link.parent} -> {child}: {n} stamps, {rate}, {d:.3f} s")
        try:
            plan = plan_bag(bag, opts, channels=channels)
            _t0, _frames, rep = bag.scan_audio(plan.audio, opts.audio_stamp)
        except InputError as e:
            print(f"run --bag would stop: {e}")
            return 1
        print("run --bag would use:")
        for line in plan.lines() + rep.lines():
            print(f"  {line}")
        if rep.gaps or rep.duplicates:
            print("  (--strict refuses this recording)")
    return 0
