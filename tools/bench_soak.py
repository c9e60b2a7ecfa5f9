"""Long recordings in bounded memory (issue #12): a MINUTES-long 32-channel recording through
`soundmap run`'s streaming route, against the in-memory route measured in the same run.

The recording is the paper-mapping scene (60 s, simulated) played MINUTES times in a row, with
its true poses repeated in step (the robot drives the tour again every minute), written as one
16-bit RF64 WAV. Each route runs in a child process that reports its own peak RSS (VmHWM):
- stream: `soundmap run`'s path (AudioStream blocks, rows written as they are made);
- memory: the whole recording in memory and every row kept (the route before this change),
  on the first PEER_MINUTES only (60 min of float32 audio alone would be 7.4 GB).
Printed: peak RSS of both, the wall time per audio minute of the first and last 10 minutes of
the streamed run and their ratio, and the RSS growth of hop-by-hop Pipeline.push.

--bag: the same recording as a ROS 2 MCAP bag (S16LE AudioDataStamped chunks of 512 samples,
AudioInfo, /tf map -> base_link at 10 Hz from the true poses, /tf_static base_link ->
mic_array), run by `soundmap run --bag` against the streamed file route above on the WAV,
each a child process reporting its own peak RSS, the same MINUTES each: the bag route streams
too (a bag longer than 8.7 min of 32 channels was refused before, read whole).

    .venv/bin/python tools/bench_soak.py [--minutes 60] [--peer-minutes 10] [--work DIR]
    .venv/bin/python tools/bench_soak.py --bag [--minutes 10]
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def make_recording(work: Path, minutes: int) -> tuple[Path, Path]:
    """long.wav and long_poses.csv in work: the 60-s demo scene repeated `minutes` times."""
    import soundfile as sf

    from soundmap.sim import Scenario, render

    wav, poses = work / "long.wav", work / "long_poses.csv"
    if wav.is_file() and poses.is_file() and sf.info(str(wav)).duration >= minutes * 60 - 1:
        return wav, poses
    sim = render(Scenario.load("paper-mapping"), out_dir=work / "scene", duration=60.0,
                 show_progress=False)
    one = sim.audio.shape[1]
    part = wav.with_suffix(".part")
    with sf.SoundFile(str(part), "w", 16000, sim.audio.shape[0], subtype="PCM_16",
                      format="RF64") as f:
        for _ in range(minutes):
            f.write(sim.audio.T)
    part.replace(wav)  # only a complete recording is reused
    p = sim.poses
    period = one / sim.sample_rate
    with poses.open("w") as f:
        f.write("t,x,y,theta\n")
        for k in range(minutes):
            for t, x, y, th in zip(p.t, p.x, p.y, p.theta, strict=True):
                # the last pose of a minute and the first of the next are 1/rate apart
                tt = t + k * period if k == 0 or t > p.t[0] else t + k * period + 1e-3
                f.write(f"{tt:.4f},{x:.5f},{y:.5f},{th:.6f}\n")
    return wav, poses


def child(mode: str, wav: Path, poses_csv: Path, out: Path, minutes: float) -> None:
    """One route; prints a JSON line with per-minute wall times."""
    from soundmap.config import Config
    from soundmap.io.arrays import ArrayGeometry
    from soundmap.io.audio import AudioStream
    from soundmap.io.poses import read_poses
    from soundmap.pipeline import GivenPoses, Pipeline
    from soundmap.runner import load_models, write_outputs

    cfg = Config()
    geo = ArrayGeometry.load("soundmap32")
    models = load_models(None, cfg)
    poses = GivenPoses(read_poses(poses_csv))
    pipe = Pipeline(geo, models, poses, cfg)
    per_minute = 16000 * 60 // cfg.frontend.hop_length
    marks: list[tuple[float, float]] = []
    t0, c0 = time.perf_counter(), time.process_time()

    def tick(done: int, _total: int) -> None:
        if done % per_minute == 0:
            marks.append((time.perf_counter() - t0, time.process_time() - c0))

    if mode == "stream":
        from soundmap.results import RecordWriter

        out.mkdir(parents=True, exist_ok=True)
        pipe.record.writer = RecordWriter(out)
        import itertools

        stream = AudioStream([wav], geo.size, 16000)
        block = 16384
        n_blocks = -(-int(minutes * 60 * 16000) // block)  # the first `minutes` of the file
        rec = pipe.run_blocks(itertools.islice(stream.blocks(block), n_blocks), 0, tick)
    else:
        import soundfile as sf

        # the first `minutes` of the file, whole in memory (as read_audio holds a recording)
        data, _ = sf.read(str(wav), frames=int(minutes * 60 * 16000), dtype="float32",
                          always_2d=True)
        samples = np.ascontiguousarray(data.T)
        del data
        rec = pipe.run(samples, tick)
    write_outputs(rec, out)
    walls = np.diff([0.0, *[m[0] for m in marks]]).tolist()
    cpus = np.diff([0.0, *[m[1] for m in marks]]).tolist()
    # VmHWM: this process's own peak (getrusage's ru_maxrss keeps the parent's across exec)
    with open("/proc/self/status") as f:
        peak_mb = next(int(x.split()[1]) for x in f if x.startswith("VmHWM:")) / 1024
    print(json.dumps({"minute_walls": walls, "minute_cpus": cpus,
                      "sources": len(rec.final_map["sources"]), "peak_rss_mb": peak_mb}))


def make_bag(work: Path, wav: Path, poses_csv: Path) -> Path:
    """long.mcap in work: the WAV's audio and the poses as a ROS 2 bag (written chunk by chunk)."""
    import soundfile as sf

    from soundmap.io.poses import read_poses
    from soundmap.io.rosbag import (
        AUDIO_DATA,
        AUDIO_INFO,
        AUDIO_STAMPED,
        TF,
        BagWriter,
        Transform,
        encode_pcm,
    )

    bag = work / "long.mcap"
    if bag.is_file():
        return bag
    t0 = 1_700_000_000 * 1_000_000_000
    own = Path(tempfile.mkdtemp(prefix="bag.partial-", dir=work))  # ours alone to remove
    stage = own / "bag"
    w = BagWriter(stage, ros=2, storage="mcap")
    w.add("/tf_static", TF, latched=True)
    w.write("/tf_static", t0, w.msg(TF, transforms=[
        w.transform(t0, "base_link", "mic_array", Transform.planar(0.0, 0.0, 0.0), "/tf_static")]))
    w.add("/audio_info", AUDIO_INFO, latched=True)
    with sf.SoundFile(str(wav)) as f:
        w.write("/audio_info", t0, w.msg(AUDIO_INFO, channels=f.channels, sample_rate=16000,
                                         sample_format="S16LE", bitrate=0, coding_format="wave"))
        w.add("/audio", AUDIO_STAMPED)
        a = 0
        for block in f.blocks(512, dtype="float32", always_2d=True):
            st = t0 + a * 1_000_000_000 // 16000
            data = np.frombuffer(encode_pcm(np.ascontiguousarray(block.T), "S16LE"), np.uint8)
            w.write("/audio", st, w.msg(AUDIO_STAMPED, header=w.header(st, "mic_array", "/audio"),
                                        audio=w.msg(AUDIO_DATA, data=data)))
            a += len(block)
    p = read_poses(poses_csv)
    w.add("/tf", TF)
    for t, x, y, th in zip(p.t, p.x, p.y, p.theta, strict=True):
        st = t0 + int(round(t * 1e9))
        w.write("/tf", st, w.msg(TF, transforms=[
            w.transform(st, "map", "base_link", Transform.planar(x, y, th), "/tf")]))
    w.close()
    (mcap,) = stage.glob("*.mcap")
    mcap.replace(bag)
    shutil.rmtree(own, ignore_errors=True)
    return bag


def cli_child(args: list[str]) -> None:
    """`soundmap ARGS` in this process, then a JSON line with its wall time and peak RSS."""
    from soundmap.cli import main

    t = time.perf_counter()
    code = main(args)
    with open("/proc/self/status") as f:
        peak_mb = next(int(x.split()[1]) for x in f if x.startswith("VmHWM:")) / 1024
    print(json.dumps({"code": code, "wall_s": time.perf_counter() - t, "peak_rss_mb": peak_mb}))


def run_cli(args: list[str]) -> dict:
    r = subprocess.run([sys.executable, __file__, "--cli", *args], capture_output=True,
                       text=True, check=False)
    out = json.loads(r.stdout.strip().splitlines()[-1]) if r.returncode == 0 else {"code": -1}
    if out["code"] != 0:
        raise SystemExit(f"soundmap {' '.join(args)} failed:\n{r.stderr[-2000:]}")
    return out


def bag_soak(work: Path, minutes: int) -> None:
    """--bag: run --bag against run --audio --poses on the same MINUTES-long recording."""
    wav, poses = make_recording(work, minutes)
    print("writing it as a ROS 2 bag ...", flush=True)
    bag = make_bag(work, wav, poses)
    print(f"  {bag.stat().st_size / 2**30:.2f} GiB", flush=True)
    # The file route as the streamed child above runs it (`soundmap run`'s path; the CLI itself
    # refuses these poses: the robot jumps back to the start of the tour every minute).
    f = run_child("stream", wav, poses, work / "out-file", minutes)
    f["wall_s"] = float(sum(f["minute_walls"]))
    b = run_cli(["run", "--bag", str(bag), "--array", "soundmap32", "--out",
                 str(work / "out-bag"), "--force"])
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bag_roundtrip import json_difference

    worst, bad = json_difference(*(json.loads((work / d / "map.json").read_text())
                                   for d in ("out-file", "out-bag")))
    print(f"\n{'route':34s} {'audio':>8s} {'peak RSS':>10s} {'wall':>8s}")
    print(f"{'run --audio (streamed WAV)':34s} {minutes:6d} m {peak(f):>10s} "
          f"{f['wall_s']:7.0f}s")
    print(f"{'run --bag (streamed bag)':34s} {minutes:6d} m {peak(b):>10s} {b['wall_s']:7.0f}s")
    print(f"peak RSS ratio bag / file: {b['peak_rss_mb'] / f['peak_rss_mb']:.2f}; map.json of "
          f"the two routes: largest difference {worst:.2g}"
          + (f", structure differs at {bad[:3]}" if bad else ", same structure"))


def run_child(mode: str, wav: Path, poses: Path, out: Path, minutes: float) -> dict:
    r = subprocess.run([sys.executable, __file__, "--child", mode, str(wav), str(poses),
                        str(out), str(minutes)], capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise SystemExit(f"{mode} route failed:\n{r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def push_growth(wav: Path, poses_csv: Path, minutes: int) -> tuple[float, float]:
    """RSS (MB) after the first and the last minute of hop-by-hop push over the recording."""
    from soundmap.config import Config
    from soundmap.io.arrays import ArrayGeometry
    from soundmap.io.audio import AudioStream
    from soundmap.io.poses import read_poses
    from soundmap.pipeline import GivenPoses, Pipeline
    from soundmap.results import RecordWriter
    from soundmap.runner import load_models

    def rss_mb() -> float:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize() / 2**20

    cfg = Config()
    geo = ArrayGeometry.load("soundmap32")
    pipe = Pipeline(geo, load_models(None, cfg), GivenPoses(read_poses(poses_csv)), cfg)
    tmp = Path(tempfile.mkdtemp(prefix="soundmap-soak-push-"))
    pipe.record.writer = RecordWriter(tmp)
    hop = cfg.frontend.hop_length
    per_minute = 16000 * 60 // hop
    first = last = 0.0
    hops = 0
    try:
        for block in AudioStream([wav], geo.size, 16000).blocks():
            for k in range(block.shape[1] // hop):
                pipe.push(block[:, k * hop:(k + 1) * hop])
                hops += 1
                if hops == per_minute:
                    first = rss_mb()
            if hops >= minutes * per_minute:
                break
        last = rss_mb()
    finally:
        pipe.record.writer.close()
        shutil.rmtree(tmp, ignore_errors=True)
    return first, last


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--cli":
        cli_child(sys.argv[2:])
        return 0
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        _, _, mode, wav, poses, out, minutes = sys.argv
        child(mode, Path(wav), Path(poses), Path(out), float(minutes))
        return 0
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=int, default=60)
    ap.add_argument("--peer-minutes", type=int, default=10)
    ap.add_argument("--work", type=Path, help="keep the recording here (default: a temp dir)")
    ap.add_argument("--skip-push", action="store_true", help="skip the push growth check")
    ap.add_argument("--bag", action="store_true",
                    help="run --bag against run --audio on the recording (see above)")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="soundmap-soak-"))
    work.mkdir(parents=True, exist_ok=True)
    if args.bag:
        try:
            bag_soak(work, args.minutes)
        finally:
            if args.work is None:
                shutil.rmtree(work, ignore_errors=True)
        return 0
    try:
        print(f"making a {args.minutes}-min 32-channel recording in {work} ...", flush=True)
        wav, poses = make_recording(work, args.minutes)
        print(f"  {wav.stat().st_size / 2**30:.2f} GiB", flush=True)
        peer = run_child("memory", wav, poses, work / "out-memory", args.peer_minutes)
        soak = run_child("stream", wav, poses, work / "out-stream", args.minutes)
        w = soak["minute_walls"]
        k = max(1, min(10, len(w) // 2))
        first, last = float(np.mean(w[:k])), float(np.mean(w[-k:]))
        print(f"\n{'route':28s} {'audio':>8s} {'peak RSS':>10s}")
        print(f"{'in memory (before)':28s} {args.peer_minutes:6d} m {peak(peer):>10s}")
        print(f"{'streamed (soundmap run)':28s} {args.minutes:6d} m {peak(soak):>10s}   "
              f"target <= 300 MB")
        print(f"streamed wall per audio minute: first {k} min {first:.2f} s, last {k} min "
              f"{last:.2f} s, ratio {last / first:.2f} (target <= 1.25)")
        c = soak["minute_cpus"]
        c1, c2 = float(np.mean(c[:k])), float(np.mean(c[-k:]))
        print(f"streamed CPU per audio minute: first {k} min {c1:.2f} s, last {k} min "
              f"{c2:.2f} s, ratio {c2 / c1:.2f} (CPU time does not depend on what else the "
              "machine runs)")
        if not args.skip_push:
            a, b = push_growth(wav, poses, args.minutes)
            print(f"hop-by-hop push over {args.minutes} min: RSS {a:.0f} MB after the first "
                  f"minute, {b:.0f} MB at the end, growth {b - a:.1f} MB (target <= 20 MB)")
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


def peak(r: dict) -> str:
    return f"{r['peak_rss_mb']:.0f} MB"


if __name__ == "__main__":
    raise SystemExit(main())
