"""Seeded fuzzing of every reader the CLI uses (issue #12, acceptance 3).

Valid seed files are made in a temporary folder with the project's own writers (the bad-input
table's base run: a 0.5-s 32-channel recording, poses, a sensor log, a map, a run folder, ...),
then mutated byte by byte (bit flips, truncation, insertion, deletion, splices, header integers,
huge numbers, NaN, non-UTF-8 bytes, deep nesting) and structurally (JSON/YAML values, .npz
arrays and .npy headers, audio written at odd rates and formats). Each case calls the reader in
a worker process, exactly as the CLI does, and is classified as

    ok           the reader accepted it
    error        the project's error (soundmap.errors.SoundmapError), or, for a C++ reader
                 called directly (the map loader's load_ros), the C++ API's std::exception
                 (RuntimeError / ValueError) naming the file
    other        any other exception: a FINDING (type, reader, where it was raised; saved)
    crash        the worker died (segfault, abort, the OS killing it): a FINDING (saved)
    hang         no answer within --timeout seconds: a FINDING (saved)

Workers run under an address-space limit (--memory-gb, default 2 GB above the worker's own
start-up size), so an input that makes a reader allocate more than that is a MemoryError, a
finding.

    .venv/bin/python tools/fuzz.py --cases 100000 --jobs 2 --out /tmp/fuzz
    .venv/bin/python tools/fuzz.py --seconds 30 --seed 1 --only poses,config_toml
    .venv/bin/python tools/fuzz.py --list

Exit status 1 when there is any finding. tests/python/test_fuzz.py runs a seeded ~30-s slice.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import random
import re
import shutil
import sys
import tempfile
import time
import traceback
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

OUTCOMES = ("ok", "error", "other", "crash", "hang")


# ---- the readers -----------------------------------------------------------------------------

@dataclass
class Reader:
    name: str
    targets: list[str]  # seed files a case mutates (one of them, picked per case)
    call: Callable[[Path, Path], None]  # (case folder, mutated file) -> reads it like the CLI
    cpp: bool = False  # a C++ reader called directly: RuntimeError / ValueError is its error
    doc: str = ""


def _audio(d: Path, p: Path, channels: int | None) -> None:
    from soundmap.io.audio import AudioStream, open_audio, read_audio

    # `localize`, `pcms identify`, `view` and `run --resample` read whole files (resampling
    # other rates); `run` streams them in blocks.
    read_audio(p, channels=channels, sample_rate=16000, resample=True)
    s = open_audio(p, channels=channels, sample_rate=16000, resample=False)
    assert isinstance(s, AudioStream)
    for _ in s.blocks(4096):
        pass
    s.levels.check(str(p))


def _array(d: Path, p: Path) -> None:
    from soundmap.io import ArrayGeometry

    ArrayGeometry.load(p).to_core()


def _poses(d: Path, p: Path) -> None:
    from soundmap.io import read_poses

    poses = read_poses(p)
    poses.check_plausible(0.5)
    poses.interpolate(np.linspace(0.032, 0.45, 8))


def _sensor_log(d: Path, p: Path) -> None:
    from soundmap.runner import read_sensor_log

    read_sensor_log(d / "odom.csv", d / "scans.npz")


def _map(yaml: str) -> Callable[[Path, Path], None]:
    def call(d: Path, p: Path) -> None:
        from soundmap.robot.maps import load_map

        load_map(d / yaml).to_core()
    return call


def _map_cpp(d: Path, p: Path) -> None:
    from soundmap import _robot

    _robot.OccupancyMap.load_ros(str(d / "room.yaml"))


def _truth(d: Path, p: Path) -> None:
    from soundmap.evaluate import load_truth

    load_truth(p)


def _run_folder(d: Path, p: Path) -> None:
    from soundmap.results import read_run

    read_run(d / "runout")
    read_run(d / "runout", max_frames=5)


def _observations(d: Path, p: Path) -> None:
    from soundmap.commands.map import read_observations

    read_observations(p)


def _config(d: Path, p: Path) -> None:
    """Config.load, then every section through the checks that turn it into C++ parameters
    (as `run` does before it starts)."""
    from soundmap.config import Config, core_params
    from soundmap.frontend import core_params as frontend_params
    from soundmap.mapping import SoundMapper
    from soundmap.robot.localization import core_config

    cfg = Config.load(p)
    frontend_params(cfg.frontend)
    SoundMapper(cfg.tracking, cfg.triangulation, cfg.source_map, ["dog", "cat"])
    core_config(cfg.localization)
    core_params(cfg.source_map, "SourceMapParams")


def _models(d: Path, p: Path) -> None:
    from soundmap.pcms import PcmsModelSet

    PcmsModelSet.load(p)


def _scenario(d: Path, p: Path) -> None:
    from soundmap.sim.scenario import Scenario

    Scenario.load(p)


def _manifest(d: Path, p: Path) -> None:
    from soundmap.batch import load_manifest

    load_manifest(p, d / "batch-out")


def _output_manifest(d: Path, p: Path) -> None:
    from soundmap.outputs import read_manifest

    read_manifest(d / "runout")


def _bag(d: Path, p: Path) -> None:
    """What `soundmap bag info` and `run --bag` read: topics, spans, audio format, tf, the plan
    and the audio."""
    from soundmap.errors import InputError
    from soundmap.io.rosbag import AUDIO_TYPES, Bag, BagOptions, plan_bag

    with Bag(p) as bag:
        for name in bag.topics:
            bag.record_span(name)
        for name in bag.of_type(*AUDIO_TYPES):
            try:
                bag.audio_format(name)
            except InputError:
                pass
        plan = plan_bag(bag, BagOptions(), channels=32)
        bag.read_audio(plan.audio, "first")


READERS = [
    Reader("audio_wav", ["rec.wav"], lambda d, p: _audio(d, p, 32),
           doc="WAV header + samples (read_audio, AudioStream)"),
    Reader("audio_flac", ["rec4.flac"], lambda d, p: _audio(d, p, None),
           doc="FLAC (read_audio, AudioStream)"),
    Reader("array_json", ["array.json"], _array, doc="array JSON (ArrayGeometry)"),
    Reader("poses_csv", ["poses.csv"], _poses, doc="POSES.csv (read_poses)"),
    Reader("odometry_csv", ["odom.csv"], _sensor_log, doc="ODOM.csv (read_sensor_log)"),
    Reader("scans_npz", ["scans.npz"], _sensor_log, doc="SCANS.npz (read_sensor_log)"),
    Reader("map_yaml_pgm", ["room.yaml", "room.pgm"], _map("room.yaml"),
           doc="map YAML + PGM (load_map)"),
    Reader("map_png", ["roompng.yaml", "room.png"], _map("roompng.yaml"),
           doc="map YAML + PNG (load_map)"),
    Reader("map_cpp", ["room.yaml", "room.pgm"], _map_cpp, cpp=True,
           doc="map YAML + PGM, the C++ loader (OccupancyMap::load_ros)"),
    Reader("truth_json", ["truth.json"], _truth, doc="truth JSON (load_truth)"),
    Reader("run_folder", ["runout/map.json", "runout/estimates.csv", "runout/observations.csv",
                          "runout/poses.csv"], _run_folder,
           doc="run folder map.json / estimates / observations / poses (read_run)"),
    Reader("detections_csv", ["obs.csv"], _observations, doc="OBS.csv (map's read_observations)"),
    Reader("config_toml", ["config.toml"], _config, doc="--config TOML (Config.load + checks)"),
    Reader("config_yaml", ["config.yaml"], _config, doc="--config YAML"),
    Reader("config_json", ["config.json"], _config, doc="--config JSON"),
    Reader("pcms_models", ["m.pcms"], _models, doc="PCMs model file (PcmsModelSet.load)"),
    Reader("scenario_toml", ["scene.toml"], _scenario, doc="sim scenario TOML (Scenario.load)"),
    Reader("batch_manifest", ["manifest.toml"], _manifest, doc="batch manifest (load_manifest)"),
    Reader("output_manifest", ["runout/.soundmap-output.json"], _output_manifest,
           doc="--out's .soundmap-output.json (read_manifest)"),
    Reader("bag_ros1", ["scene.bag"], _bag, doc="ROS 1 .bag (Bag, plan_bag, read_audio)"),
    Reader("bag_mcap", ["scene2/scene2.mcap"], _bag, doc="ROS 2 .mcap (Bag, plan_bag, read_audio)"),
]
BY_NAME = {r.name: r for r in READERS}


# ---- seed files ------------------------------------------------------------------------------

CONFIG = {
    "frontend": {"azimuth_step_deg": 1.0, "f_min": 700.0, "f_max": 3000.0, "subbands": 6,
                 "max_sources": 6},
    "tracking": {"window": 2.0, "d_threshold": 600.0, "min_observations": 5},
    "triangulation": {"window": 2.0, "max_bearings": 24, "ransac_starts": 4},
    "localization": {"min_particles": 1000, "max_particles": 3000, "global_particles": 40000,
                     "laser_rays": 181},
    "health": {"window": 2.0, "every": 8},
}


def make_seeds(folder: Path) -> None:
    """Every seed file, made with the project's writers (tools/bad_inputs.py's base run)."""
    import contextlib
    import io

    import soundfile as sf
    import yaml
    from PIL import Image

    from bad_inputs import make_base
    from soundmap.io import read_audio, read_poses

    with contextlib.redirect_stderr(io.StringIO()):
        make_base(folder)
    # short seeds keep a case cheap: 0.2 s of the base recording as 16-bit WAV (and 4 channels
    # of it as FLAC); the run folder above was made from the whole 0.5 s
    short = read_audio(folder / "rec.wav").samples[:, :3200]
    sf.write(str(folder / "rec.wav"), short.T, 16000, subtype="PCM_16")
    sf.write(str(folder / "rec4.flac"), short[:4].T, 16000, subtype="PCM_16")
    toml = "".join(f"[{s}]\n" + "".join(f"{k} = {v!r}\n" for k, v in kv.items()) + "\n"
                   for s, kv in CONFIG.items())
    (folder / "config.toml").write_text(toml)
    (folder / "config.yaml").write_text(yaml.safe_dump(CONFIG))
    (folder / "config.json").write_text(json.dumps(CONFIG, indent=1))
    img = np.asarray(Image.open(folder / "room.pgm"))
    Image.fromarray(img).save(folder / "room.png")
    (folder / "roompng.yaml").write_text((folder / "room.yaml").read_text()
                                         .replace("room.pgm", "room.png"))
    from soundmap.library import room_models_path

    shutil.copy(room_models_path(), folder / "m.pcms")
    (folder / "manifest.toml").write_text(
        '[[job]]\nkind = "run"\nname = "r"\naudio = "rec.wav"\narray = "array.json"\n'
        'poses = "poses.csv"\nconfig = "config.toml"\n\n[[job]]\nkind = "demo"\n'
        'scenario = "paper-exp5"\nseed = [0, 1]\nduration = 5.0\n\n'
        '[sweep]\n"tracking.d_threshold" = [400.0, 600.0]\n"triangulation.window" = [1.5, 2.0]\n')
    _make_bags(folder, short, read_poses(folder / "poses.csv"))


def _make_bags(folder: Path, samples: np.ndarray, poses) -> None:
    from soundmap.io.rosbag import SceneBag, Transform, write_scene_bag
    from soundmap.robot import OccupancyMap, simulate_sensors
    from soundmap.robot.localization import LocalizationConfig

    occ = OccupancyMap.load(folder / "room.yaml")
    sensors = simulate_sensors(occ, poses, LocalizationConfig(laser_rays=31), seed=0)
    scene = SceneBag(mount=Transform.planar(0.0, 0.0, 0.0), audio_format="S16LE", chunk=1600)
    for name, ros in (("scene.bag", 1), ("scene2", 2)):
        write_scene_bag(folder / name, audio=samples, sample_rate=16000, poses=poses,
                        sensors=sensors, occupancy=occ, scene=scene, ros=ros)
    mcap = next((folder / "scene2").glob("*.mcap"))
    mcap.rename(folder / "scene2" / "scene2.mcap")  # read as a single .mcap file


# ---- mutations -------------------------------------------------------------------------------

NUMBERS = ["nan", "NaN", "inf", "-inf", "Infinity", "1e308", "-1e308", "1e309", "1e-320", "0",
           "-0", "-1", "1e9", "1e12", "99999999999999999999999", "4294967296", "2147483648",
           "-2147483649", "0x1F", "1_000", "", " ", "true", "null", "[]", "{}", '"x"', "1e5",
           "100000", "-1e9", "0.0", "1e-9", "18446744073709551616", "2e9", "3.5", "-0.001"]
BAD_UTF8 = [b"\xff", b"\xfe\xff", b"\xc3\x28", b"\xed\xa0\x80", b"\x80", b"\xe2\x82",
            b"\xf0\x28\x8c\xbc", b"\xc0\xaf"]
INTS = [0, 1, 2, 3, 7, 8, 15, 16, 31, 32, 33, 127, 128, 255, 256, 0x7FFF, 0x8000, 0xFFFF,
        0x10000, 44100, 48000, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF, 1 << 24]
NUM_RE = re.compile(rb"-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?")


def _bitflip(rng: random.Random, b: bytearray) -> bytearray:
    for _ in range(rng.randint(1, 8)):
        if b:
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    return b


def _byteset(rng: random.Random, b: bytearray) -> bytearray:
    for _ in range(rng.randint(1, 4)):
        if b:
            b[rng.randrange(len(b))] = rng.choice([0, 0xFF, 0x7F, 0x80, rng.randrange(256)])
    return b


def _truncate(rng: random.Random, b: bytearray) -> bytearray:
    return b[:rng.randrange(len(b) + 1)] if rng.random() < 0.5 else \
        b[:int(len(b) * rng.random() ** 3)]


def _delete(rng: random.Random, b: bytearray) -> bytearray:
    if len(b) < 2:
        return b
    i = rng.randrange(len(b))
    j = min(len(b), i + rng.choice([1, 2, 4, 16, 64, 512]))
    return b[:i] + b[j:]


def _insert(rng: random.Random, b: bytearray) -> bytearray:
    i = rng.randrange(len(b) + 1)
    junk = bytes(rng.randrange(256) for _ in range(rng.choice([1, 2, 4, 16, 64])))
    return b[:i] + junk + b[i:]


def _repeat(rng: random.Random, b: bytearray) -> bytearray:
    if not b:
        return b
    i = rng.randrange(len(b))
    chunk = b[i:i + rng.choice([1, 8, 64, 512])]
    return b[:i] + chunk * rng.choice([2, 10, 100, 1000]) + b[i:]


def _splice(rng: random.Random, b: bytearray, others: list[bytes]) -> bytearray:
    o = rng.choice(others)
    i, j = rng.randrange(len(b) + 1), rng.randrange(len(o) + 1)
    return b[:i] + o[j:]


def _number(rng: random.Random, b: bytearray) -> bytearray:
    spans = [m.span() for m in NUM_RE.finditer(b, 0, 4096)]
    if not spans:
        return _insert(rng, b)
    for _ in range(rng.choice([1, 1, 1, 2, 5])):
        i, j = rng.choice(spans)
        new = rng.choice(NUMBERS).encode()
        b = b[:i] + new + b[j:]
        spans = [m.span() for m in NUM_RE.finditer(b, 0, 4096)]
        if not spans:
            break
    return b


def _non_utf8(rng: random.Random, b: bytearray) -> bytearray:
    i = rng.randrange(len(b) + 1)
    return b[:i] + rng.choice(BAD_UTF8) + b[i:]


def _header_int(rng: random.Random, b: bytearray) -> bytearray:
    """A little-endian 16- or 32-bit integer in the first 64 bytes set to an odd value."""
    if len(b) < 4:
        return b
    width = rng.choice([2, 4])
    i = rng.randrange(0, max(1, min(64, len(b) - width)))
    v = rng.choice(INTS) & ((1 << (8 * width)) - 1)
    b[i:i + width] = v.to_bytes(width, "little")
    return b


def _lines(rng: random.Random, b: bytearray) -> bytearray:
    lines = bytes(b).split(b"\n")
    if len(lines) < 2:
        return b
    k = rng.randrange(len(lines))
    op = rng.randrange(5)
    if op == 0:
        del lines[k]
    elif op == 1:
        lines.insert(k, lines[rng.randrange(len(lines))])
    elif op == 2:
        j = rng.randrange(len(lines))
        lines[k], lines[j] = lines[j], lines[k]
    elif op == 3:
        lines[k:k + 1] = [lines[k]] * rng.choice([10, 1000])
    else:
        lines.insert(k, b"9" * rng.choice([100, 10000]) + b"," + lines[k])
    return bytearray(b"\n".join(lines))


def _nest(rng: random.Random, b: bytearray, suffix: str) -> bytearray:
    """Deep nesting where the format has nesting: a JSON / YAML / TOML value of depth N."""
    n = rng.choice([50, 1000, 5000])
    if suffix == ".json":
        deep = b"[" * n + b"1" + b"]" * n
        m = list(re.finditer(rb":\s*", b))
        if m:
            at = rng.choice(m).end()
            end = re.search(rb"[,}\]\n]", b[at:])
            j = at + (end.start() if end else 0)
            return b[:at] + deep + b[j:]
        return bytearray(deep)
    if suffix in (".yaml", ".yml"):
        return b + b"\nzz: " + b"[" * n + b"]" * n + b"\n"
    if suffix == ".toml":
        return b + b"\nzz = " + b"[" * n + b"]" * n + b"\n"
    return b + b"[" * n


def _json_value(rng: random.Random, data: bytes) -> bytes:
    """Parse, replace one node by an odd value, dump again."""
    try:
        obj = json.loads(data)
    except Exception:  # noqa: BLE001 - not JSON any more (an earlier mutation): leave it
        return data
    odd: list[Any] = [None, True, -1, 0, 1e308, float("nan"), float("inf"), 10 ** 40, "",
                      "x" * 1000, [], {}, [[[]]], {"a": 1}, [1.0] * 3, -1e9, 2 ** 31, 1e-320]
    nodes: list[tuple[Any, Any]] = []

    def walk(o: Any) -> None:
        if isinstance(o, dict):
            for k in list(o):
                nodes.append((o, k))
                walk(o[k])
        elif isinstance(o, list):
            for i in range(len(o)):
                nodes.append((o, i))
                walk(o[i])
    walk(obj)
    if not nodes:
        return json.dumps(rng.choice(odd)).encode()
    parent, key = rng.choice(nodes)
    if rng.random() < 0.15 and isinstance(parent, dict):
        del parent[key]
    elif rng.random() < 0.1 and isinstance(parent, list):
        parent.extend([parent[key]] * rng.choice([10, 1000]))
    else:
        parent[key] = rng.choice(odd)
    return json.dumps(obj).encode()


def _yaml_value(rng: random.Random, data: bytes) -> bytes:
    import yaml

    try:
        obj = yaml.safe_load(data)
        as_json = _json_value(rng, json.dumps(obj).encode())
        return yaml.safe_dump(json.loads(as_json)).encode()
    except Exception:  # noqa: BLE001 - not YAML any more, or not JSON-able: leave it
        return data


def _npz(rng: random.Random, data: bytes) -> bytes:
    """Rewrite the archive with one array changed (dtype, shape, values, missing, extra)."""
    import io

    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception:
        return data
    if not arrays:
        return data
    k = rng.choice(sorted(arrays))
    a = arrays[k]
    op = rng.randrange(10)
    if op == 0:
        del arrays[k]
    elif op == 1:
        arrays[k] = a.astype(rng.choice([np.int8, np.int64, np.complex64, np.bool_, np.float16,
                                         "U3", "S2"]))
    elif op == 2:
        arrays[k] = a.reshape(-1)[:rng.choice([0, 1, 2])]
    elif op == 3:
        arrays[k] = a.reshape((1,) + a.shape) if a.size < 100000 else a
    elif op == 4 and a.dtype.kind == "f" and a.size:
        b = a.copy()
        b.reshape(-1)[rng.randrange(a.size)] = rng.choice([np.nan, np.inf, -np.inf, -1.0,
                                                           1e308, -1e38, 1e38])
        arrays[k] = b
    elif op == 5:
        arrays[k] = np.array(rng.choice([0, 1.5, "x", True, np.nan]))
    elif op == 6:
        arrays["extra"] = np.zeros(3)
    elif op == 7 and a.ndim >= 1 and a.shape[0] > 1:
        arrays[k] = a[::-1].copy() if rng.random() < 0.5 else np.repeat(a, 2, axis=0)
    elif op == 8 and a.ndim >= 1:
        arrays[k] = a.T.copy() if a.ndim == 2 else a[..., None]
    else:
        arrays[k] = np.asarray(rng.choice([np.zeros((0, 3)), np.zeros((2, 0)), np.ones(5),
                                           np.array(["a", "b"])]))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _npy_header(rng: random.Random, data: bytes) -> bytes:
    """Rewrite the shape (or dtype) in one member's .npy header (uncompressed archive): a
    header claiming far more data than the member holds, or another element type."""
    import io

    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception:
        return data
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    raw = bytearray(buf.getvalue())
    heads = [m for m in re.finditer(rb"'shape': \(([^)]*)\)", raw)]
    if not heads:
        return bytes(raw)
    m = rng.choice(heads)
    new = rng.choice([b"10000000000,", b"100000, 100000", b"0,", b"-1,", b"3, 4, 5",
                      b"1099511627776, 181", b"", b"4294967297,"])
    if rng.random() < 0.2:
        d = re.search(rb"'descr': '([^']*)'", raw[m.start() - 60:m.start()])
        if d:
            s = m.start() - 60 + d.start(1)
            raw[s:s + len(d.group(1))] = rng.choice([b"<c16", b"|O", b"<U9", b"|b1", b">f8"])
            return bytes(raw)
    # keep the header length: pad or cut the dict's trailing spaces (headers are padded)
    out = raw[:m.start(1)] + new + raw[m.end(1):]
    delta = len(new) - len(m.group(1))
    end = out.find(b"\n", m.start())
    if delta > 0:
        cut = out[:end].rstrip(b" ")
        spaces = end - len(cut)
        if spaces >= delta:
            out = out[:end - delta] + out[end:]
    elif delta < 0:
        out = out[:end] + b" " * (-delta) + out[end:]
    return bytes(out)


def _audio_variant(rng: random.Random, seed_path: Path, out: Path) -> None:
    """The seed's samples rewritten: another rate, sample format, channel count or length."""
    import soundfile as sf

    x, fs = sf.read(str(seed_path), dtype="float32", always_2d=True)
    op = rng.randrange(6)
    if op == 0:
        fs = rng.choice([1, 8, 100, 7999, 8000, 11025, 22050, 44100, 48000, 96000, 192000,
                         655350])
    elif op == 1:
        x = x[:, :rng.choice([1, 2, 3, 31, 33])] if rng.random() < 0.5 else \
            np.repeat(x, 2, axis=1)[:, :rng.choice([33, 64])]
    elif op == 2:
        x = x[:rng.choice([0, 1, 100, 1023, 1024, 1025])]
    elif op == 3:
        x = x * rng.choice([0.0, 1e-9, 1e3, -1.0, 1e38])
    elif op == 4 and x.size:
        x = x.copy()
        x.reshape(-1)[rng.randrange(x.size)] = rng.choice([np.nan, np.inf, -np.inf])
    fmt = "FLAC" if seed_path.suffix == ".flac" else "WAV"
    sub = {"WAV": ["FLOAT", "DOUBLE", "PCM_16", "PCM_24", "PCM_32", "PCM_U8", "ULAW"],
           "FLAC": ["PCM_16", "PCM_24", "PCM_S8"]}[fmt]
    subtype = rng.choice(sub)
    if subtype not in ("FLOAT", "DOUBLE"):
        # libsndfile's integer and u-law encoders index tables with the sample value: far out
        # of range it segfaults (a writer's crash, not the readers'); floats keep any value
        x = np.clip(np.nan_to_num(x), -1.0, 1.0)
    try:
        sf.write(str(out), x, fs, subtype=subtype, format=fmt)
    except Exception:
        sf.write(str(out), np.zeros((1, 1), np.float32), 16000, format="WAV")


@dataclass
class CaseData:
    data: bytes | None  # None: the file was written directly (audio variants)
    how: str


def make_case(reader: Reader, index: int, seed: int, seeds: Path, target: Path) -> CaseData:
    """The mutated bytes of case `index` of `reader` (deterministic in seed, reader, index);
    writes them to `target`."""
    rng = random.Random(f"{seed}/{reader.name}/{index}")
    rel = rng.choice(reader.targets)
    src = seeds / rel
    base = src.read_bytes()
    suffix = src.suffix
    binary = suffix in (".wav", ".flac", ".npz", ".pcms", ".pgm", ".png", ".bag", ".mcap")
    ops: list[tuple[str, Callable[[random.Random, bytearray], bytearray]]] = [
        ("bitflip", _bitflip), ("byteset", _byteset), ("truncate", _truncate),
        ("delete", _delete), ("insert", _insert), ("repeat", _repeat),
        ("splice", lambda r, b: _splice(r, b, [base, bytes(reversed(base[:256]))])),
        ("number", _number), ("non-utf8", _non_utf8)]
    if binary:
        ops += [("header-int", _header_int)] * 3
    else:
        ops += [("lines", _lines), ("nest", lambda r, b: _nest(r, b, suffix))]
        ops += [("number", _number)] * 3
    structured: list[tuple[str, Callable[[random.Random, bytes], bytes]]] = []
    if suffix == ".json":
        structured = [("json-value", _json_value)] * 4
    elif suffix in (".yaml", ".yml"):
        structured = [("yaml-value", _yaml_value)] * 3
    elif suffix in (".npz", ".pcms"):
        structured = [("npz-array", _npz)] * 4 + [("npy-header", _npy_header)] * 2
    if suffix in (".wav", ".flac") and rng.random() < 0.3:
        try:
            _audio_variant(rng, src, target)
        except Exception:  # noqa: BLE001 - soundfile cannot write that combination
            target.write_bytes(base)
        if rng.random() < 0.3:
            b = bytearray(target.read_bytes())
            name, op = rng.choice(ops)
            target.write_bytes(bytes(op(rng, b)))
            return CaseData(None, f"{rel}: audio variant + {name}")
        return CaseData(None, f"{rel}: audio variant")
    names = []
    data = base
    for _ in range(rng.choice([1, 1, 1, 2, 3])):
        if structured and rng.random() < 0.4:
            name, sop = rng.choice(structured)
            try:
                data = sop(rng, data)
            except Exception:  # noqa: BLE001 - a change the data cannot take: leave it
                name += "(skipped)"
        else:
            name, op = rng.choice(ops)
            data = bytes(op(rng, bytearray(data)))
        names.append(name)
    target.write_bytes(data)
    return CaseData(data, f"{rel}: {' + '.join(names)}")


# ---- the worker ------------------------------------------------------------------------------

def case_folder(seeds: Path, d: Path, reader: Reader) -> Path:
    """A folder like the seeds' where the reader's targets are copies (the cases overwrite
    them) and every other file links to its seed."""
    for src in seeds.rglob("*"):
        rel = src.relative_to(seeds)
        dst = d / rel
        if src.is_dir():
            dst.mkdir(parents=True, exist_ok=True)
            continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        if rel.as_posix() in reader.targets:
            shutil.copyfile(src, dst)
        else:
            dst.symlink_to(src)
    return d


def _where(tb: Any) -> str:
    """The innermost frame in soundmap's code (else the innermost frame) as file:line."""
    frames = traceback.extract_tb(tb)
    mine = [f for f in frames if "/soundmap/" in f.filename or "/tools/" in f.filename]
    f = (mine or frames)[-1] if frames else None
    inner = frames[-1] if frames else None
    if f is None:
        return "?"
    s = f"{Path(f.filename).name}:{f.lineno} ({f.name})"
    if inner is not None and inner is not f:
        s += f" -> {Path(inner.filename).name}:{inner.lineno}"
    return s


def classify(reader: Reader, case_dir: Path, target: Path) -> tuple[str, str, str, str]:
    """(outcome, exception type, where, traceback text) of one call."""
    from soundmap.errors import SoundmapError

    try:
        reader.call(case_dir, target)
        return "ok", "", "", ""
    except SoundmapError:
        return "error", "", "", ""
    except (RuntimeError, ValueError) as e:
        if reader.cpp and type(e) in (RuntimeError, ValueError):
            return "error", "", "", ""
        return "other", type(e).__name__, _where(e.__traceback__), traceback.format_exc()
    except BaseException as e:  # noqa: BLE001 - every other exception is a finding
        return "other", type(e).__name__, _where(e.__traceback__), traceback.format_exc()


def _limit_memory(gb: float) -> None:
    import resource

    if gb <= 0:
        return
    with open("/proc/self/status") as f:
        vm = next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmSize"))
    lim = int(vm + gb * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (lim, lim))


def worker_main(conn: Connection, seeds: Path, work: Path, seed: int, memory_gb: float) -> None:
    import warnings

    warnings.simplefilter("ignore")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    devnull = open(os.devnull, "w")  # noqa: SIM115 - the worker's whole life
    sys.stdout = sys.stderr = devnull
    os.dup2(devnull.fileno(), 1)
    os.dup2(devnull.fileno(), 2)
    # every reader's modules loaded before the memory limit and the first case's deadline
    import importlib

    for mod in ("soundmap._core", "soundmap._robot", "soundmap.io.rosbag", "soundmap.mapping",
                "soundmap.runner", "soundmap.sim.scenario", "soundmap.sim.families",
                "soundmap.batch", "soundmap.evaluate", "soundmap.results", "soundmap.commands.map",
                "soundmap.pcms", "soundmap.robot.maps", "soundmap.robot.localization",
                "soundmap.frontend", "soundmap.outputs", "yaml", "PIL.Image", "scipy.signal",
                "rosbags.highlevel", "rosbags.rosbag1", "rosbags.rosbag2"):
        importlib.import_module(mod)
    _limit_memory(memory_gb)
    dirs: dict[str, Path] = {}
    while True:
        msg = conn.recv()
        if msg is None:
            return
        name, index = msg
        reader = BY_NAME[name]
        d = dirs.get(name)
        if d is None:
            d = dirs[name] = case_folder(seeds, work / name, reader)
        rel = random.Random(f"{seed}/{name}/{index}").choice(reader.targets)
        target = d / rel
        make_case(reader, index, seed, seeds, target)
        conn.send("begin")  # the case is made: the reader's deadline starts now
        outcome = classify(reader, d, target)
        shutil.copyfile(seeds / rel, target)  # the next case starts from the seed again
        conn.send(outcome)


# ---- the parent ------------------------------------------------------------------------------

@dataclass
class Finding:
    reader: str
    index: int
    outcome: str
    etype: str
    where: str
    how: str
    text: str


@dataclass
class Stats:
    counts: dict[str, Counter] = field(default_factory=dict)
    findings: list[Finding] = field(default_factory=list)
    seconds: float = 0.0

    def add(self, reader: str, outcome: str) -> None:
        self.counts.setdefault(reader, Counter())[outcome] += 1

    def total(self, outcome: str | None = None) -> int:
        return sum(c[outcome] if outcome else sum(c.values()) for c in self.counts.values())

    def table(self) -> str:
        head = f"{'reader':18s} {'cases':>8s} {'ok':>8s} {'project':>8s} {'other':>6s} " \
               f"{'crash':>6s} {'hang':>5s}"
        rows = [head, "-" * len(head)]
        for r in READERS:
            c = self.counts.get(r.name)
            if c is None:
                continue
            rows.append(f"{r.name:18s} {sum(c.values()):8d} {c['ok']:8d} {c['error']:8d} "
                        f"{c['other']:6d} {c['crash']:6d} {c['hang']:5d}")
        rows.append("-" * len(head))
        rows.append(f"{'total':18s} {self.total():8d} {self.total('ok'):8d} "
                    f"{self.total('error'):8d} {self.total('other'):6d} "
                    f"{self.total('crash'):6d} {self.total('hang'):5d}")
        return "\n".join(rows)


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (from /proc)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


class Pool:
    def __init__(self, jobs: int, seeds: Path, work: Path, seed: int, memory_gb: float):
        self.ctx = mp.get_context("fork")
        self.seeds, self.work, self.seed, self.memory_gb = seeds, work, seed, memory_gb
        self.slots: list[dict[str, Any]] = [self._spawn(k) for k in range(jobs)]

    def _spawn(self, k: int) -> dict[str, Any]:
        parent, child = self.ctx.Pipe()
        wdir = self.work / f"w{k}-{time.monotonic_ns()}"
        wdir.mkdir(parents=True)
        p = self.ctx.Process(target=worker_main,
                             args=(child, self.seeds, wdir, self.seed, self.memory_gb),
                             daemon=True)
        p.start()
        child.close()
        return {"k": k, "proc": p, "conn": parent, "case": None, "deadline": 0.0, "dir": wdir}

    def restart(self, slot: dict[str, Any]) -> None:
        if slot["proc"].is_alive():
            slot["proc"].kill()
        slot["proc"].join(5)
        slot["conn"].close()
        shutil.rmtree(slot["dir"], ignore_errors=True)
        self.slots[slot["k"]] = self._spawn(slot["k"])

    def close(self) -> None:
        for s in self.slots:
            try:
                s["conn"].send(None)
            except OSError:
                pass
        for s in self.slots:
            s["proc"].join(5)
            if s["proc"].is_alive():
                s["proc"].kill()
            shutil.rmtree(s["dir"], ignore_errors=True)


def run_fuzz(readers: list[Reader], *, cases: int, seconds: float | None, seed: int, jobs: int,
             timeout: float, memory_gb: float, seeds: Path, work: Path,
             progress: bool = False) -> Stats:
    """Cases round-robin over the readers until `cases` are done or `seconds` have passed."""
    stats = Stats()
    pool = Pool(jobs, seeds, work, seed, memory_gb)
    t0 = time.monotonic()
    issued = 0
    next_index = {r.name: 0 for r in readers}
    last_print = t0

    def finish(slot: dict[str, Any], outcome: str, etype: str = "", where: str = "",
               text: str = "") -> None:
        name, index = slot["case"]
        stats.add(name, outcome)
        if outcome in ("other", "crash", "hang"):
            how = random.Random(f"{seed}/{name}/{index}").choice(BY_NAME[name].targets)
            stats.findings.append(Finding(name, index, outcome, etype, where, how, text))
        slot["case"] = None

    try:
        while True:
            now = time.monotonic()
            stop = issued >= cases or (seconds is not None and now - t0 >= seconds)
            for slot in pool.slots:
                if slot["case"] is None and not stop:
                    r = readers[issued % len(readers)]
                    slot["case"] = (r.name, next_index[r.name])
                    next_index[r.name] += 1
                    issued += 1
                    # making the case (some mutations parse and re-dump deep YAML) gets its own
                    # allowance; the reader's deadline starts at the worker's "begin"
                    slot["deadline"] = time.monotonic() + 4 * timeout
                    slot["begun"] = False
                    try:
                        slot["conn"].send(slot["case"])
                    except OSError:
                        finish(slot, "crash", "worker died", "", "")
                        pool.restart(slot)
                    stop = issued >= cases or (seconds is not None and
                                               time.monotonic() - t0 >= seconds)
            busy = [s for s in pool.slots if s["case"] is not None]
            if not busy:
                break
            wait_for = max(0.0, min(s["deadline"] for s in busy) - time.monotonic())
            ready = wait([s["conn"] for s in busy], timeout=wait_for)
            for slot in busy:
                if slot["conn"] in ready:
                    try:
                        msg = slot["conn"].recv()
                        if msg == "begin":
                            slot["begun"] = True
                            slot["cpu0"] = _cpu_seconds(slot["proc"].pid)
                            slot["deadline"] = time.monotonic() + timeout
                            slot["hard"] = time.monotonic() + 4 * timeout
                            continue
                        outcome, etype, where, text = msg
                        finish(slot, outcome, etype, where, text)
                    except (EOFError, OSError):
                        slot["proc"].join(5)
                        code = slot["proc"].exitcode
                        finish(slot, "crash", f"exit {code}", "", "")
                        pool.restart(slot)
                elif time.monotonic() >= slot["deadline"]:
                    # a busy machine slows a worker without it hanging: past the deadline a
                    # case is a hang when the worker used `timeout` CPU seconds on it, or after
                    # 4 x timeout of wall time whatever it used
                    used = _cpu_seconds(slot["proc"].pid) - slot.get("cpu0", 0.0)
                    if (slot["begun"] and used < timeout
                            and time.monotonic() < slot["hard"]):
                        slot["deadline"] = time.monotonic() + timeout / 4
                        continue
                    finish(slot, "hang", f"> {timeout:g} s ({used:.0f} CPU s)", "", "")
                    pool.restart(slot)
            if progress and time.monotonic() - last_print > 10:
                last_print = time.monotonic()
                print(f"  {stats.total()} cases, {time.monotonic() - t0:.0f} s, "
                      f"{len(stats.findings)} findings", file=sys.stderr, flush=True)
    finally:
        pool.close()
    stats.seconds = time.monotonic() - t0
    return stats


def save_findings(stats: Stats, out: Path, seed: int, seeds: Path, per_signature: int = 3
                  ) -> None:
    """Each finding's input (and its traceback) under out/, at most per_signature of each
    (reader, outcome, type, place)."""
    out.mkdir(parents=True, exist_ok=True)
    saved: Counter = Counter()
    scratch = Path(tempfile.mkdtemp(prefix="fuzz-save-"))
    try:
        for f in stats.findings:
            key = (f.reader, f.outcome, f.etype, f.where)
            if saved[key] >= per_signature:
                continue
            saved[key] += 1
            reader = BY_NAME[f.reader]
            target = scratch / Path(f.how).name
            case = make_case(reader, f.index, seed, seeds, target)
            stem = f"{f.reader}-{f.outcome}-{f.index}"
            dest = out / f"{stem}-{Path(f.how).name}"
            shutil.copyfile(target, dest)
            (out / f"{stem}.txt").write_text(
                f"reader {f.reader} ({reader.doc}), case {f.index} of seed {seed}: {case.how}\n"
                f"{f.outcome} {f.etype} at {f.where}\n"
                f"replay: tools/fuzz.py --seed {seed} --replay {f.reader}:{f.index}\n\n"
                f"{f.text}")
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def replay(spec: str, seed: int, seeds: Path) -> int:
    """Run one case in this process (with its traceback): READER:INDEX."""
    name, index = spec.split(":")
    reader = BY_NAME[name]
    d = case_folder(seeds, Path(tempfile.mkdtemp(prefix="fuzz-replay-")) / "case", reader)
    rel = random.Random(f"{seed}/{name}/{int(index)}").choice(reader.targets)
    case = make_case(reader, int(index), seed, seeds, d / rel)
    print(f"{name} case {index}: {case.how} ({d / rel})")
    outcome, etype, where, text = classify(reader, d, d / rel)
    print(outcome, etype, where)
    print(text)
    return 0 if outcome in ("ok", "error") else 1


def prepare_seeds(cache: Path | None) -> Path:
    if cache is not None and (cache / "manifest.toml").is_file():
        return cache
    folder = cache or Path(tempfile.mkdtemp(prefix="fuzz-seeds-"))
    folder.mkdir(parents=True, exist_ok=True)
    make_seeds(folder)
    return folder


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, default=100000, help="cases in all (default 100000)")
    ap.add_argument("--seconds", type=float, help="time budget (stops at whichever comes first)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 2, help="worker processes")
    ap.add_argument("--timeout", type=float, default=30.0,
                    help="seconds before a case is a hang (default 30)")
    ap.add_argument("--memory-gb", type=float, default=2.0,
                    help="address space a worker may add to its start-up size (0 = no limit)")
    ap.add_argument("--only", help="comma-separated reader names")
    ap.add_argument("--out", type=Path, help="folder for the findings' inputs and tracebacks")
    ap.add_argument("--seeds", type=Path, help="folder of seed files (made there if missing)")
    ap.add_argument("--replay", metavar="READER:INDEX", help="run one case here and show it")
    ap.add_argument("--list", action="store_true", help="list the readers")
    args = ap.parse_args(argv)
    if args.list:
        for r in READERS:
            print(f"{r.name:18s} {r.doc}")
        return 0
    readers = READERS
    if args.only:
        names = args.only.split(",")
        bad = [n for n in names if n not in BY_NAME]
        if bad:
            ap.error(f"unknown reader(s) {', '.join(bad)}; --list shows them")
        readers = [BY_NAME[n] for n in names]
    t0 = time.monotonic()
    seeds = prepare_seeds(args.seeds)
    if args.replay:
        return replay(args.replay, args.seed, seeds)
    print(f"seed files ready in {time.monotonic() - t0:.1f} s ({seeds})", flush=True)
    work = Path(tempfile.mkdtemp(prefix="fuzz-work-"))
    try:
        stats = run_fuzz(readers, cases=args.cases, seconds=args.seconds, seed=args.seed,
                         jobs=args.jobs, timeout=args.timeout, memory_gb=args.memory_gb,
                         seeds=seeds, work=work, progress=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(stats.table())
    print(f"{stats.total()} cases in {stats.seconds:.0f} s ({args.jobs} workers, seed "
          f"{args.seed}); findings: {len(stats.findings)}")
    if stats.findings:
        sig = Counter((f.reader, f.outcome, f.etype, f.where) for f in stats.findings)
        first = {}
        for f in stats.findings:
            first.setdefault((f.reader, f.outcome, f.etype, f.where), f.index)
        for key, n in sig.most_common():
            reader, outcome, etype, where = key
            print(f"  {n:6d}  {reader:16s} {outcome:6s} {etype} at {where} (e.g. --replay "
                  f"{reader}:{first[key]})")
        out = args.out or Path(tempfile.mkdtemp(prefix="fuzz-findings-"))
        save_findings(stats, out, args.seed, seeds)
        print(f"inputs and tracebacks saved in {out}", flush=True)
    if args.seeds is None:
        shutil.rmtree(seeds, ignore_errors=True)
    return 1 if stats.findings else 0


if __name__ == "__main__":
    sys.exit(main())
