"""``soundmap sim``: render the paper's scenes (or your own) with a moving robot."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

DESCRIPTION = """\
Simulate a moving robot's microphone array in a reverberant room with loudspeakers.

SCENARIO is a built-in name (see `soundmap sim list`) or a TOML file:
  [room] size/origin (shoebox, map frame), rt20 (calibrated on the simulator's own RIRs)
  [[speakers]] position = [x, y, z], label = "<sound-library class>" or sound = "file.wav",
               active = [[t_on, t_off], ...], gain_db
  [trajectory] kind = "polyline" (waypoints, speed) | "timed" (poses or csv) | "planned"
  [array] name (shipped array or JSON), height (0.8 m)
  [noise] snr_db (diffuse background), sensor_snr_db, color; seed; duration
`soundmap sim format` prints the full, commented format.

Output folder: audio.wav (M-channel float WAV, 16 kHz), poses.csv (t,x,y,theta of the array,
map frame, 50 Hz) and truth.json (room, measured rt20_s, snr_db, speakers with id, label, x, y,
z, sound, active intervals); DIR must be new or empty, --force replaces only soundmap's own
files in it (the ones render writes and the ones listed in DIR/.soundmap-output.json) and keeps
the rest; the scenario's own files are never written over. Results are cached by content hash
in $SOUNDMAP_SIM_CACHE (default ~/.cache/soundmap/sim; set it to "off" to disable), so reruns
are instant.
"""


RENDERED = ("audio.wav", "poses.csv", "truth.json")
#: With --bag, the sensor log in the bag is also written to DIR in run's file formats.
SENSOR_LOG = ("odometry.csv", "scans.npz", "map.yaml", "map.pgm")

BAG_HELP = """\
also write the scene as a ROS bag: OUT ending in .bag is a ROS 1 bag, anything else a ROS 2 bag
folder (--bag-storage mcap, the default, or sqlite3 = .db3). Topics: /audio
(audio_common_msgs/AudioDataStamped, --bag-chunk samples per message, interleaved
--bag-format PCM; or audio_utils/AudioFrame with --bag-audio-type frame) with a latched
/audio_info (AudioInfo), /odom (nav_msgs/Odometry of base_link in odom, 10 Hz, the simulated
noisy odometry), /scan (sensor_msgs/LaserScan, 181 rays over 180 deg, frame laser), /tf (map ->
odom -> base_link at the pose rate; the chain is the true pose), /tf_static (base_link ->
mic_array = --mount, and base_link -> laser at the same place: the simulated laser scans from
the array's pose), /map (nav_msgs/OccupancyGrid, latched). Header stamps start at 1.7e9 s (the
first audio sample); chunk stamps are their first sample's time. The array file's mic
positions are in the mic_array frame. DIR then also gets odometry.csv, scans.npz and map.yaml
(+ map.pgm): the simulated sensor log in the bag, in the formats of `soundmap run
--odometry/--scans/--map` (ranges rounded to float32 as LaserScan holds them; the filter's
start pose is the first row of poses.csv).
OUT must not exist."""


def scenario_inputs(scn) -> list[Path]:
    """The files a scenario (a soundmap.sim.Scenario) reads: its TOML, its speakers' sound
    files, a timed trajectory's CSV, an array or map file (names of shipped ones resolve into
    the package)."""
    from soundmap.outputs import map_inputs

    files = [Path(scn.source)] if scn.source else []
    files += [Path(sp.sound) for sp in scn.speakers if sp.sound is not None]
    traj = scn.raw.get("trajectory") if isinstance(scn.raw, dict) else None
    if isinstance(traj, dict) and isinstance(traj.get("csv"), str):
        files.append(Path(scn.base_dir) / traj["csv"])
    if Path(scn.array).is_file():
        files.append(Path(scn.array))
    files += map_inputs(scn.map) if scn.map else []
    return files


def register(sub: argparse._SubParsersAction) -> None:
    from soundmap.outputs import RULE, add_output_arguments

    p = sub.add_parser("sim", help="simulate a moving robot in a room with loudspeakers",
                       description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    ss = p.add_subparsers(dest="sim_command", metavar="ACTION")
    r = ss.add_parser("render", help="render a scenario to a folder",
                      description="Render SCENARIO to DIR (audio.wav, poses.csv, truth.json). "
                      f"{RULE}.")
    r.add_argument("scenario", metavar="SCENARIO", help="built-in name or TOML file")
    add_output_arguments(r)
    r.add_argument("--duration", type=float, metavar="S",
                   help="seconds to render (default: the scenario's duration)")
    r.add_argument("--no-cache", action="store_true", help="render even if cached")
    r.add_argument("--bag", type=Path, metavar="OUT", help=BAG_HELP)
    r.add_argument("--bag-storage", choices=("mcap", "sqlite3"), default="mcap",
                   help="ROS 2 bag storage (default mcap)")
    r.add_argument("--bag-format", choices=("F32LE", "S16LE", "S32LE"), default="F32LE",
                   help="audio sample format in the bag (default F32LE: the simulator's samples "
                   "exactly; S16LE/S32LE are rounded to integers)")
    r.add_argument("--bag-audio-type", choices=("stamped", "frame"), default="stamped",
                   help="stamped: audio_common_msgs/AudioDataStamped + AudioInfo (default); "
                   "frame: audio_utils/AudioFrame (ODAS)")
    r.add_argument("--bag-chunk", type=int, default=512, metavar="N",
                   help="samples per audio message (default 512 = 32 ms)")
    r.add_argument("--mount", default="0.1,0.05,30", metavar="X,Y,YAW_DEG",
                   help="the array's mounting on the robot, base_link -> mic_array: metres "
                   "forward, metres left, degrees anticlockwise (default 0.1,0.05,30)")
    r.set_defaults(func=run_render)
    i = ss.add_parser("info", help="describe a scenario and its calibrated reverberation",
                      description="Print the room, speakers, path and the RT20 measured on the "
                      "simulator's own RIRs (Schroeder integration, -5..-25 dB fit).")
    i.add_argument("scenario", metavar="SCENARIO", help="built-in name or TOML file")
    i.add_argument("--duration", type=float, metavar="S", help="override the duration")
    i.set_defaults(func=run_info)
    ls = ss.add_parser("list", help="list the built-in scenarios")
    ls.set_defaults(func=run_list)
    fm = ss.add_parser("format", help="print the scenario file format (commented TOML)")
    fm.set_defaults(func=run_format)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])


def run_format(args: argparse.Namespace) -> int:
    from soundmap.sim import scenario

    print((scenario.__doc__ or "").strip())
    return 0


def run_list(args: argparse.Namespace) -> int:
    from soundmap.sim import Scenario, builtin_names

    for name in builtin_names():
        s = Scenario.load(name)
        print(f"{name:22s} {len(s.speakers):2d} speakers, {s.duration:5.1f} s  "
              f"{' '.join(s.description.split())[:70]}")
    return 0


def run_info(args: argparse.Namespace) -> int:
    import numpy as np

    from soundmap.io import ArrayGeometry
    from soundmap.sim import Scenario, reverb_model
    from soundmap.sim.render import build_trajectory, key_times

    s = Scenario.load(args.scenario).with_duration(args.duration)
    r = s.room
    print(f"scenario {s.name}: {s.duration:g} s, seed {s.seed}")
    print(f"room: shoebox {r.size[0]:g} x {r.size[1]:g} x {r.size[2]:g} m, {r.bounds_text()}")
    t0 = time.perf_counter()
    m = reverb_model(s)
    dt = time.perf_counter() - t0
    if m.tail_t60 is not None:
        print(f"reverb: hybrid, image sources up to {m.early_distance:g} m (order {m.max_order}, "
              f"absorption {m.absorption:.3f}) + diffuse tail T = {m.tail_t60 * 1000:.1f} ms")
    else:
        print(f"reverb: image sources, order {m.max_order}, absorption {m.absorption:.3f}")
    target = f" (target {r.rt20 * 1000:.0f} ms)" if r.rt20 else ""
    print(f"RT20 measured: {m.rt20_s * 1000:.1f} ms{target}, range "
          f"{m.rt20_range[0] * 1000:.1f}-{m.rt20_range[1] * 1000:.1f} ms over speakers x 5 "
          f"probe points [{dt:.1f} s]")
    snr = "none" if not math.isfinite(s.snr_db) else f"{s.snr_db:g} dB"
    print(f"noise: diffuse {s.noise_color} SNR {snr}, sensor SNR {s.sensor_snr_db:g} dB")
    from soundmap.errors import InputError

    try:
        geo: ArrayGeometry | None = ArrayGeometry.load(s.array)
        print(f"array: {geo.name}, {geo.size} mics at z = {s.array_height:g} m")
    except InputError as e:
        geo = None
        print(f"array: {s.array} not available ({e}); rendering needs it")
    for sp in s.speakers:
        src = str(sp.sound) if sp.sound else f"library:{sp.label}"
        act = sp.active or [(0.0, s.duration)]
        print(f"  speaker {sp.id:2d} {sp.label:16s} ({sp.position[0]:6.2f}, {sp.position[1]:6.2f},"
              f" {sp.position[2]:4.2f})  {src}  on {act}")
    traj = build_trajectory(s)
    p = traj.at(np.linspace(0, s.duration, 2001))
    length = float(np.sum(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)))
    keys = f", {len(key_times(traj, geo, s, s.duration, 16000))} key poses for RIRs" if geo else ""
    print(f"trajectory: {s.trajectory['kind']}, {length:.1f} m driven in {s.duration:g} s "
          f"(mean {length / s.duration:.2f} m/s){keys}")
    return 0


def _mount(text: str):
    from soundmap.errors import InputError
    from soundmap.io.rosbag import Transform

    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError as e:
        raise InputError(f"--mount must be X,Y,YAW_DEG, got {text!r}") from e
    return Transform.planar(x, y, math.radians(yaw))


def run_render(args: argparse.Namespace) -> int:
    from soundmap.outputs import OutputFolder
    from soundmap.sim import Scenario, render

    t0 = time.perf_counter()
    scn = Scenario.load(args.scenario)
    from contextlib import ExitStack

    if args.bag is not None:
        mount = _mount(args.mount)
        if args.bag_chunk < 1:
            from soundmap.errors import InputError

            raise InputError(f"--bag-chunk must be at least 1 sample, got {args.bag_chunk}")
    will = RENDERED + (SENSOR_LOG if args.bag is not None else ())
    with ExitStack() as stack:
        # the bag is moved into place last, only when DIR was written
        bag_path = None
        if args.bag is not None:
            from soundmap.io.rosbag import staged_bag

            bag_path = stack.enter_context(staged_bag(args.bag))
        with OutputFolder(args.out, force=args.force, inputs=scenario_inputs(scn),
                          will_write=will, command="soundmap sim render") as tmp:
            res = render(scn, out_dir=tmp, duration=args.duration, cache=not args.no_cache)
            if bag_path is not None:
                counts = _write_bag(args, scn, res, tmp, bag_path, mount)
    tr = res.truth
    rt = f"{tr['rt20_s'] * 1000:.1f} ms" if tr.get("rt20_s") is not None else "n/a (no decay)"
    print(f"{args.out}: {res.audio.shape[0]} channels x {res.audio.shape[1] / res.sample_rate:g}"
          f" s, RT20 {rt}, {tr['key_poses']} key poses, "
          f"{len(tr['speakers'])} speakers [{time.perf_counter() - t0:.1f} s]")
    if args.bag is not None:
        kind = "ROS 1 bag" if args.bag.suffix == ".bag" else f"ROS 2 bag ({args.bag_storage})"
        print(f"{args.bag}: {kind}, " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    return 0


def _write_bag(args: argparse.Namespace, scn, res, tmp: Path, bag_path: Path, mount):
    """The sensor log (odometry.csv, scans.npz, map.yaml) into DIR and the bag to bag_path."""
    import numpy as np

    from soundmap.config import Config
    from soundmap.io import read_audio, read_poses
    from soundmap.io.rosbag import SceneBag, write_scene_bag
    from soundmap.robot import OccupancyMap, simulate_sensors

    cfg = Config()
    poses = read_poses(tmp / "poses.csv")  # exactly what the file route reads
    audio = read_audio(tmp / "audio.wav", sample_rate=None)
    occ = OccupancyMap.load(scn.map or "paper_room")
    data = simulate_sensors(occ, poses, cfg.localization, seed=scn.seed)
    data.t = np.round(data.t * 1e9) / 1e9  # nanosecond stamps, the same in files and bag
    ranges = np.asarray(data.scans, np.float32).astype(np.float64)  # LaserScan holds float32
    data.scans = ranges
    with (tmp / "odometry.csv").open("w") as f:
        f.write("t,dx,dy,dtheta\n")
        for t, (dx, dy, dth) in zip(data.t, data.odometry, strict=True):
            f.write(f"{float(t)!r},{float(dx)!r},{float(dy)!r},{float(dth)!r}\n")
    np.savez(tmp / "scans.npz", t=data.t, ranges=ranges)
    occ.save(tmp / "map.yaml")
    scene = SceneBag(mount=mount, audio_format=args.bag_format, audio_type=args.bag_audio_type,
                     chunk=args.bag_chunk)
    if args.bag_audio_type == "frame":
        scene.audio_format = {"F32LE": "float", "S16LE": "signed_16",
                              "S32LE": "signed_32"}[args.bag_format]
    counts = write_scene_bag(bag_path, audio=audio.samples, sample_rate=audio.sample_rate,
                             poses=poses, sensors=data, occupancy=occ, scene=scene,
                             storage=args.bag_storage)
    return counts
