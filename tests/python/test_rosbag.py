"""ROS bags in and out (issue #17): fixture bags written here with rosbags (no ROS install), each
with its documented behaviour and message; a short simulated scene through ROS 1 and ROS 2 bags
gives the map of the file route."""

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from soundmap import InputError
from soundmap.cli import main
from soundmap.io.rosbag import (
    AUDIO_DATA,
    AUDIO_FRAME,
    AUDIO_INFO,
    AUDIO_STAMPED,
    TF,
    Bag,
    BagOptions,
    BagWriter,
    Transform,
    encode_pcm,
    load_bag_input,
    plan_bag,
)

FS = 16000
M = 32
T0 = 1_700_000_000 * 1_000_000_000
MOUNT = Transform.planar(0.1, 0.05, math.radians(30))


def _signal(seconds: float) -> np.ndarray:
    """(M, N) test audio: channel i is a sine of its own frequency plus a DC offset i / 1000, so
    a wrong de-interleaving shows."""
    n = int(seconds * FS)
    t = np.arange(n) / FS
    ch = np.arange(M)[:, None]
    return (0.3 * np.sin(2 * np.pi * (200 + 50 * ch) * t) + ch / 1000).astype(np.float32)


def make_bag(path: Path, *, seconds: float = 2.0, fmt: str = "S16LE", audio: str = "stamped",
             coding: str = "wave", info_channels: int = M, gap_at: float | None = None,
             gap_s: float = 0.5, duplicate_at: float | None = None, mount: bool = True,
             record_lag_ns: int = 40_000_000, chunk: int = 512) -> np.ndarray:
    """A small bag: audio chunks (stamps = first sample; recorded record_lag_ns later), a
    latched AudioInfo, /tf map -> odom -> base_link at 50 Hz (the robot drives along x at 0.4
    m/s), /tf_static base_link -> mic_array (MOUNT). Returns the samples written."""
    x = _signal(seconds)
    w = BagWriter(path)
    w.add("/tf_static", TF, latched=True)
    if mount:
        w.write("/tf_static", T0, w.msg(TF, transforms=[
            w.transform(T0, "base_link", "mic_array", MOUNT, "/tf_static")]))
    if audio in ("stamped", "data"):
        w.add("/audio_info", AUDIO_INFO, latched=True)
        w.write("/audio_info", T0, w.msg(AUDIO_INFO, channels=info_channels, sample_rate=FS,
                                         sample_format=fmt, bitrate=0, coding_format=coding))
        w.add("/audio", AUDIO_STAMPED if audio == "stamped" else AUDIO_DATA)
    else:
        w.add("/audio", AUDIO_FRAME)
    prev = None
    for a in range(0, x.shape[1], chunk):
        t = a / FS
        if gap_at is not None and gap_at <= t < gap_at + gap_s:
            continue  # dropped by the recorder
        stamp = T0 + a * 1_000_000_000 // FS
        data = np.frombuffer(encode_pcm(x[:, a:a + chunk], fmt), np.uint8)
        hdr = w.header(stamp, "mic_array", "/audio")
        if audio == "stamped":
            msg = w.msg(AUDIO_STAMPED, header=hdr, audio=w.msg(AUDIO_DATA, data=data))
        elif audio == "data":
            msg = w.msg(AUDIO_DATA, data=data)
        else:
            msg = w.msg(AUDIO_FRAME, header=hdr, format=fmt, channel_count=M,
                        sampling_frequency=FS, frame_sample_count=min(chunk, x.shape[1] - a),
                        data=data)
        w.write("/audio", stamp + record_lag_ns, msg)
        if duplicate_at is not None and prev is None and t >= duplicate_at:
            w.write("/audio", stamp + record_lag_ns + 1000, msg)  # the same chunk again
            prev = msg
    w.add("/tf", TF)
    for k in range(int(seconds * 50) + 1):
        st = T0 + k * 20_000_000
        w.write("/tf", st + record_lag_ns, w.msg(TF, transforms=[
            w.transform(st, "map", "odom", Transform.planar(1.0, 2.0, 0.5), "/tf"),
            w.transform(st, "odom", "base_link", Transform.planar(0.4 * k / 50, 0.0, 0.0),
                        "/tf")]))
    w.close()
    return x


def _plan(path: Path, **opts):
    """The plan and the bag input, its audio read the way a run reads it (streamed blocks)."""
    with Bag(path) as bag:
        o = BagOptions(**opts)
        plan = plan_bag(bag, o, channels=M, sample_rate=FS)
        bi = load_bag_input(bag, plan, o, frame_length=1024)
        assert bi.samples is None and bi.stream is not None  # scanned, not read
        blocks = list(bi.stream.blocks())
        assert all(b.shape[0] == M and 0 < b.shape[1] <= 16384 for b in blocks)
        bi.samples = np.concatenate(blocks, axis=1)
        assert bi.frames == bi.samples.shape[1]
        return plan, bi


@pytest.mark.parametrize("ros", [".bag", ""])
def test_s16le_and_f32le_are_deinterleaved_to_the_array_order(tmp_path, ros):
    x = make_bag(tmp_path / f"s16{ros}", fmt="S16LE")
    plan, bi = _plan(tmp_path / f"s16{ros}")
    assert plan.audio.sample_format == "S16LE" and plan.audio.channels == M
    assert bi.samples.shape == x.shape
    assert np.max(np.abs(bi.samples - x)) <= 0.5 / 32768 + 1e-7  # 16-bit rounding only
    make_bag(tmp_path / f"f32{ros}", fmt="F32LE")
    _, bf = _plan(tmp_path / f"f32{ros}")
    assert np.array_equal(bf.samples, x)  # float samples exactly
    # times from the header stamps, not the recorder's (40 ms later) arrival times
    assert bf.t0_ns == T0
    assert not bf.report.gaps and not bf.report.duplicates and bf.report.max_jitter_s < 1e-6


def test_s32le_and_audio_frame(tmp_path):
    x = make_bag(tmp_path / "s32.bag", fmt="S32LE")
    _, b = _plan(tmp_path / "s32.bag")
    assert np.max(np.abs(b.samples - x)) < 1e-7
    for fmt, tol in (("signed_16", 0.5 / 32768 + 1e-7), ("float", 0.0)):
        make_bag(tmp_path / f"{fmt}.bag", fmt=fmt, audio="frame")
        plan, b = _plan(tmp_path / f"{fmt}.bag")
        assert plan.audio.msgtype == AUDIO_FRAME and plan.audio.info_topic is None
        assert np.max(np.abs(b.samples - x)) <= tol
    # AudioData has no header: the first record time is the only clock (reported)
    make_bag(tmp_path / "data.bag", fmt="F32LE", audio="data")
    with pytest.raises(InputError, match="empty header.frame_id; name the array's frame with "
                       "--array-frame"):
        _plan(tmp_path / "data.bag")
    with Bag(tmp_path / "data.bag") as bag:
        samples, t0, rep = bag.read_audio(bag.audio_format("/audio"))
    assert np.array_equal(samples, x) and t0 == T0 + 40_000_000  # the lagging record time
    assert not rep.stamped and any("record times" in line for line in rep.lines())


def test_gap_is_filled_with_silence_and_reported_strict_refuses(tmp_path, capsys):
    x = make_bag(tmp_path / "gap.bag", fmt="F32LE", gap_at=1.0, gap_s=0.5, chunk=400)
    _, b = _plan(tmp_path / "gap.bag")
    assert b.report.gaps == [(1.0, 0.5)]  # 20 chunks of 25 ms were not recorded
    assert b.samples.shape == x.shape  # same length: the gap is silence
    a, z = int(1.0 * FS), int(1.5 * FS)
    assert not b.samples[:, a:z].any()
    assert np.array_equal(b.samples[:, z:], x[:, z:]) and np.array_equal(b.samples[:, :a],
                                                                          x[:, :a])
    assert "gap: 0.500 s missing at t = 1.000 s (filled with silence)" in b.report.lines()
    with pytest.raises(InputError, match=r"--strict refuses the recording: gap: 0.500 s "
                       r"missing at t = 1.000 s"):
        _plan(tmp_path / "gap.bag", strict=True)
    # the whole run: silence in, the gap listed in bag.json, times from the first sample
    out = tmp_path / "run"
    assert main(["run", "--bag", str(tmp_path / "gap.bag"), "--array", "soundmap32",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "bag: gap: 0.500 s missing at t = 1.000 s" in printed
    report = json.loads((out / "bag.json").read_text())
    assert report["audio"]["gaps"] == [{"t": 1.0, "seconds": 0.5}]
    assert report["poses_from"] == "tf" and report["array_frame"] == "mic_array"
    rows = list(csv.DictReader((out / "poses.csv").open()))
    assert float(rows[0]["t"]) == pytest.approx(0.032)
    # pose of the array frame = map->odom * odom->base_link * base_link->mic_array at t = 0.032
    base = (1.0 + math.cos(0.5) * 0.4 * 0.032, 2.0 + math.sin(0.5) * 0.4 * 0.032, 0.5)
    c, s = math.cos(0.5), math.sin(0.5)
    want = (base[0] + c * 0.1 - s * 0.05, base[1] + s * 0.1 + c * 0.05, 0.5 + math.radians(30))
    assert [float(rows[0][k]) for k in ("x", "y", "theta")] == pytest.approx(want, abs=1e-5)
    assert main(["run", "--bag", str(tmp_path / "gap.bag"), "--array", "soundmap32", "--out",
                 str(tmp_path / "strict"), "--strict"]) == 1
    assert "--strict refuses the recording" in capsys.readouterr().err
    assert not (tmp_path / "strict").exists()


def test_a_bag_is_streamed_not_read_whole(tmp_path, monkeypatch, capsys):
    """run --bag reads the audio in blocks as the chain goes: a bag longer than a whole read
    may hold (MAX_READ_SAMPLES, lowered here to 1 s of audio) runs to the same files as one
    read whole; a long gap is silence in blocks of at most 16384 samples; a gap past
    MAX_BAG_GAP_S is refused as a wrong stamp."""
    import soundmap.limits as limits

    x = make_bag(tmp_path / "long.bag", fmt="F32LE", seconds=4.0, gap_at=1.0, gap_s=1.5,
                 chunk=400)
    with Bag(tmp_path / "long.bag") as bag:
        whole, t0, rep = bag.read_audio(bag.audio_format("/audio"))
    _, b = _plan(tmp_path / "long.bag")  # streamed (blocks <= 16384: asserted there)
    assert np.array_equal(b.samples, whole) and b.samples.shape == x.shape and b.t0_ns == t0
    assert b.report.gaps == rep.gaps == [(1.0, 1.5)]
    ref = tmp_path / "ref"
    assert main(["run", "--bag", str(tmp_path / "long.bag"), "--array", "soundmap32",
                 "--out", str(ref)]) == 0
    monkeypatch.setattr(limits, "MAX_READ_SAMPLES", FS * M)
    with Bag(tmp_path / "long.bag") as bag, pytest.raises(InputError, match="read whole"):
        bag.read_audio(bag.audio_format("/audio"))
    out = tmp_path / "streamed"
    assert main(["run", "--bag", str(tmp_path / "long.bag"), "--array", "soundmap32",
                 "--out", str(out)]) == 0
    for name in ("estimates.csv", "observations.csv", "poses.csv", "map.json", "bag.json"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
    monkeypatch.setattr(limits, "MAX_BAG_GAP_S", 1.0)
    with pytest.raises(InputError, match=r"more than the 1 s of silence a gap may be filled "
                       r"with \(a wrong stamp"):
        _plan(tmp_path / "long.bag")
    capsys.readouterr()


def test_tf_is_read_one_message_at_a_time(tmp_path):
    """/tf is as long as the recording: its messages are decoded one at a time and only the
    planar poses stay (a 20-min bag held its 12,000 decoded /tf messages, about 120 MB, before:
    tools/bench_soak.py --bag, peak 360 -> 270 MB)."""
    make_bag(tmp_path / "b.bag", seconds=2.0)
    with Bag(tmp_path / "b.bag") as bag:
        tree = bag.tf_tree()
        assert "base_link" in tree.dynamic or "odom" in tree.dynamic
        assert not any(t in bag._cache for t in ("/tf", "/audio"))
        assert not tree._dyn  # the per-message lists went into the LinkSeries arrays


def test_the_marker_path_is_thinned_on_long_runs():
    """--bag-out's path in bounded size: every pose while short, then evenly thinned with the
    latest pose always last."""
    from soundmap.io.markers import PathTrace

    short = PathTrace(max_points=100)
    for k in range(80):
        short.add((float(k), 0.0, 0.0))
    assert np.array_equal(short.points()[:, 0], np.arange(80.0))
    long = PathTrace(max_points=100)
    for k in range(10_000):
        long.add((float(k), 0.0, 0.0))
        if k % 997 == 0:
            pts = long.points()[:, 0]
            assert len(pts) <= 101 and pts[0] == 0.0 and pts[-1] == k
            assert np.all(np.diff(pts) > 0)
            steps = np.diff(pts[:-1])
            assert len(steps) == 0 or steps.min() == steps.max()  # evenly spaced
    assert len(long.points()) <= 101


def test_duplicated_chunk_is_dropped_and_reported(tmp_path):
    x = make_bag(tmp_path / "dup.bag", fmt="F32LE", duplicate_at=0.5)
    _, b = _plan(tmp_path / "dup.bag")
    assert b.report.duplicates == [0.512]
    assert "duplicate chunk at t = 0.512 s (dropped)" in b.report.lines()
    assert np.array_equal(b.samples, x)
    with pytest.raises(InputError, match="--strict refuses the recording: duplicate chunk"):
        _plan(tmp_path / "dup.bag", strict=True)


def test_mp3_audio_is_refused_saying_how_to_record_pcm(tmp_path):
    make_bag(tmp_path / "mp3.bag", coding="mp3")
    with pytest.raises(InputError) as e:
        _plan(tmp_path / "mp3.bag")
    msg = str(e.value)
    assert "'mp3'-coded audio" in msg and "/audio_info coding_format = 'mp3'" in msg
    assert "record raw PCM instead" in msg and "format:=wave sample_format:=S16LE" in msg


def test_missing_tf_link_names_the_frames(tmp_path):
    make_bag(tmp_path / "notf.bag", mount=False)
    with pytest.raises(InputError) as e:
        _plan(tmp_path / "notf.bag")
    msg = str(e.value)
    assert "no /tf link from base_link to mic_array" in msg
    assert "/tf_static (base_link -> mic_array)" in msg and "--array-frame base_link" in msg
    plan, b = _plan(tmp_path / "notf.bag", array_frame="base_link")
    assert plan.mount is None and b.poses is not None
    # the poses are then base_link's: map -> odom -> base_link at t = 0
    assert (b.poses.x[0], b.poses.y[0], b.poses.theta[0]) == pytest.approx((1.0, 2.0, 0.5))


def test_audio_info_channels_disagreeing_with_the_array(tmp_path):
    make_bag(tmp_path / "ch.bag", info_channels=16)
    with pytest.raises(InputError, match=r"/audio_info channels = 16 but the array has 32 "
                       r"mics; channel i must be mic i"):
        _plan(tmp_path / "ch.bag")


def test_bag_info_lists_what_run_uses_on_each_fixture(tmp_path, capsys):
    make_bag(tmp_path / "ok.bag")
    make_bag(tmp_path / "frame.bag", audio="frame", fmt="float")
    make_bag(tmp_path / "gap.bag", gap_at=1.0, chunk=400)
    make_bag(tmp_path / "dup.bag", duplicate_at=0.5)
    make_bag(tmp_path / "mp3.bag", coding="mp3")
    make_bag(tmp_path / "notf.bag", mount=False)
    make_bag(tmp_path / "ch.bag", info_channels=16)
    make_bag(tmp_path / "ros2", fmt="F32LE")
    expect = {
        "ok.bag": ["S16LE", "base_link -> mic_array: (0.100, 0.050, 0.000) m, yaw 30.00",
                   "poses: /tf map -> odom -> base_link", "run --bag would use:"],
        "frame.bag": ["audio_utils/msg/AudioFrame", "float"],
        "gap.bag": ["gap: 0.500 s missing at t = 1.000 s", "--strict refuses this recording"],
        "dup.bag": ["duplicate chunk at t = 0.512 s (dropped)"],
        "mp3.bag": ["run --bag would stop:", "'mp3'-coded audio"],
        "notf.bag": ["run --bag would stop: no /tf link from base_link to mic_array"],
        "ch.bag": ["would stop:", "channels = 16 but the array has 32 mics"],
        "ros2": ["ROS 2 bag", "/tf_static", "latched", "F32LE"],
    }
    for name, needles in expect.items():
        rc = main(["bag", "info", str(tmp_path / name), "--array", "soundmap32"])
        out = capsys.readouterr().out
        assert rc == (1 if "would stop:" in " ".join(needles) else 0), name
        assert "/audio" in out and "tf dynamic map -> odom: 101 stamps, 50.0 Hz" in out, name
        for n in needles:
            assert n in out, (name, n)


def _soundmap(*args) -> None:
    r = subprocess.run([sys.executable, "-m", "soundmap", *map(str, args)], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr


def test_short_scene_through_ros1_and_ros2_bags_gives_the_file_route_map(tmp_path):
    """Acceptance 1 on 2 s of the demo scene (tools/bag_roundtrip.py runs the full 60 s): /tf
    poses and the particle filter on /odom + /scan + /map, array mounted at (0.1, 0.05, 30 deg).
    Each run is its own process (the MRPT filter's random generator is process-wide)."""
    sim = tmp_path / "sim"
    _soundmap("sim", "render", "paper-mapping", "--duration", 2, "--out", sim,
              "--bag", tmp_path / "scene.bag")
    # the same scene again (from the simulator's cache), to a ROS 2 bag; in this process, as
    # the command's round trip through a subprocess is the render above
    assert main(["sim", "render", "paper-mapping", "--duration", "2", "--out", str(sim),
                 "--force", "--bag", str(tmp_path / "scene2"), "--bag-storage", "mcap"]) == 0
    # the bag's odometry, back in the laser frame, is the simulator's to rounding
    from soundmap.runner import read_sensor_log

    with Bag(tmp_path / "scene.bag") as bag:
        opts = BagOptions(poses_from="filter")
        plan = plan_bag(bag, opts, channels=M, sample_rate=FS)
        bi = load_bag_input(bag, plan, opts, frame_length=1024)
    steps = read_sensor_log(sim / "odometry.csv", sim / "scans.npz")
    assert plan.laser_frame == "laser" and bi.laser_to_array == (0.0, 0.0, 0.0)
    inc = np.array([s[1] for s in bi.steps])
    assert np.max(np.abs(inc - np.array([s.odometry for s in steps]))) < 1e-12
    assert all(np.array_equal(a[2], b.ranges, equal_nan=True)
               for a, b in zip(bi.steps, steps, strict=True))
    row = list(csv.reader((sim / "poses.csv").open()))[1]
    start = ",".join(repr(float(v)) for v in row[1:4])
    file_tf, file_pf = tmp_path / "file_tf", tmp_path / "file_pf"
    # /tf poses: no random generator involved, so these two run in this process
    assert main(["run", "--audio", str(sim / "audio.wav"), "--array", "soundmap32", "--poses",
                 str(sim / "poses.csv"), "--out", str(file_tf)]) == 0
    _soundmap("run", "--audio", sim / "audio.wav", "--array", "soundmap32", "--odometry",
              sim / "odometry.csv", "--scans", sim / "scans.npz", "--map", sim / "map.yaml",
              f"--start={start}", "--out", file_pf)
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))
    from bag_roundtrip import json_difference

    for bag_path, args, ref in ((tmp_path / "scene.bag", [], file_tf),
                                (tmp_path / "scene2", ["--poses-from", "filter"], file_pf)):
        out = tmp_path / f"{bag_path.name}_{ref.name}"
        if args:
            _soundmap("run", "--bag", bag_path, "--array", "soundmap32", *args, "--out", out)
        else:  # with the map over time as MarkerArray (the map must not change)
            assert main(["run", "--bag", str(bag_path), "--array", "soundmap32", "--out",
                         str(out), "--bag-out", str(tmp_path / "markers.mcap")]) == 0
        a, b = (json.loads((d / "map.json").read_text()) for d in (ref, out))
        worst, differ = json_difference(a, b)
        assert not differ and worst <= 1e-9, (bag_path, worst)
        assert (ref / "observations.csv").read_bytes() == (out / "observations.csv").read_bytes()
        assert a["history"] or a["streams"]  # the scene maps something
    _check_markers(tmp_path / "markers.mcap", tmp_path / "scene.bag_file_tf")


def _check_markers(mcap: Path, run: Path) -> None:
    """--bag-out: one MarkerArray per second and one at the end; the last one shows map.json's
    sources: 2-sigma ellipses (CYLINDER, diameters 4 sigma), labels, rays, the path."""
    final = json.loads((run / "map.json").read_text())["sources"]
    poses = list(csv.DictReader((run / "poses.csv").open()))
    with Bag(mcap) as bag:
        assert bag.ros == 2 and bag.topics["/soundmap/markers"].msgtype.endswith("MarkerArray")
        msgs = bag.messages("/soundmap/markers")
    assert len(msgs) == 2  # t = 1 s and the end (2 s of audio: frames to 1.984 s)
    last = msgs[-1][1].markers
    assert last[0].action == 3  # DELETEALL: each array replaces the previous
    by = {(m.ns, m.id): m for m in last}
    assert len(by[("path", 0)].points) == len(poses)
    assert by[("path", 0)].points[-1].x == pytest.approx(float(poses[-1]["x"]), abs=1e-5)
    assert final
    for s in final:
        if s["kind"] == "position":
            e = by[("ellipse", s["id"])]
            assert e.type == 3 and (e.pose.position.x, e.pose.position.y) == (s["x"], s["y"])
            vals = np.linalg.eigvalsh(np.asarray(s["covariance"]))
            assert (e.scale.x, e.scale.y) == pytest.approx(4 * np.sqrt(vals[::-1]))
        else:
            r = by[("ray", s["id"])]
            assert r.type == 4 and (r.points[0].x, r.points[0].y) == tuple(s["from"])
            b = math.atan2(r.points[1].y - r.points[0].y, r.points[1].x - r.points[0].x)
            assert b == pytest.approx(math.remainder(s["bearing"], 2 * math.pi))
        assert by[("label", s["id"])].text.startswith(s["label"])


def test_live_replay_goes_through_the_capture_path_and_gives_the_run_map(tmp_path, capsys):
    """soundmap live --replay: the file's blocks go through the ring buffer at (here 8x)
    real-time pace; the map equals `run` on the same file (no device needed)."""
    from soundmap.live import RingBuffer
    from soundmap.sim import Scenario, render

    sim = render(Scenario.load("paper-exp5"), out_dir=tmp_path / "sim", duration=3.0)
    wav, poses = sim.out_dir / "audio.wav", sim.out_dir / "poses.csv"
    assert main(["run", "--audio", str(wav), "--array", "soundmap32", "--poses", str(poses),
                 "--out", str(tmp_path / "run")]) == 0
    out = tmp_path / "live"
    assert main(["live", "--array", "soundmap32", "--replay", str(wav), "--poses", str(poses),
                 "--speed", "8", "--block", "300", "--refresh", "1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert (out / "map.json").read_bytes() == (tmp_path / "run" / "map.json").read_bytes()
    stats = json.loads((out / "live.json").read_text())
    assert stats["hops"] == 3 * FS // 512 and stats["overruns"] == 0
    assert stats["latency_median_ms"] > 0 and stats["latency_p99_ms"] >= stats[
        "latency_median_ms"]
    assert "capture -> map latency per hop: median" in printed and "p99" in printed
    assert "label" in printed and "last heard" in printed  # the live table
    assert not (tmp_path / "live.live.png").exists()  # the preview is replaced by map.png
    # a full ring drops the block and counts it: nothing is lost silently, and the dropped
    # samples come out as silence so later audio keeps its times
    ring = RingBuffer(2, 1000)
    assert ring.write(np.ones((2, 600), np.float32), 1.0)
    assert not ring.write(np.full((2, 600), 2.0, np.float32), 2.0)
    assert (ring.overruns, ring.dropped_samples, ring.gaps) == (1, 600, [(600, 600)])
    assert ring.write(np.full((2, 300), 3.0, np.float32), 3.0)
    got = ring.read(512)
    assert got is not None and got[1] == 1.0 and ring.backlog == 988
    got = ring.read(988)
    assert got is not None and got[1] == 3.0
    assert np.array_equal(got[0][0], np.r_[np.ones(88), np.zeros(600), np.full(300, 3.0)])


def test_live_without_portaudio_says_what_to_install(tmp_path, capsys, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_sounddevice(name, *a, **k):
        if name == "sounddevice":
            raise OSError("PortAudio library not found")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_sounddevice)
    assert main(["live", "--array", "soundmap32", "--device", "0", "--out",
                 str(tmp_path / "dev")]) == 1
    err = capsys.readouterr().err
    assert "sudo apt-get install libportaudio2" in err and "pip install sounddevice" in err
    assert "--replay REC.wav` works without them" in err
    assert not (tmp_path / "dev").exists()
