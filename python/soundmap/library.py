"""The built-in sound library: 16 classes in the spirit of the paper's PCMs models (VI-A:
classical music, female/male voice, daily sounds, living creatures).

Real recordings come from Debian packages (installed by ``tools/setup.sh``); classes for which no
package on these machines ships a recording are synthesized procedurally (seeded, so every machine
prepares byte-identical files). ``soundmap data prepare`` reads the sources, resamples them to
16 kHz mono, cuts long files into clips of at most ``CLIP_SECONDS`` and splits train/test **by
source file** (every clip of one source file lands in the same split; no file is ever split
across train and test; the test split is the held-out sources of the frozen benchmark,
``soundmap.benchmark``, so added recordings train). It writes a manifest (``manifest.json``)
recording each clip's package, package version, file, licence and SHA-256, and trains the
default PCMs models.

Layout: ``<root>/<class>/<train|test>/<clip>.wav`` and ``<root>/manifest.json``, root =
``python/soundmap/data/library`` (override: env ``SOUNDMAP_LIBRARY_DIR``).
"""

from __future__ import annotations

import contextlib
import fnmatch
import hashlib
import json
import struct
import subprocess
import tempfile
import zlib
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from soundmap.errors import InputError
from soundmap.io.library import (  # noqa: F401  (the prepared library's readers)
    CLASSES,
    classes,
    clips,
    default_models_path,
    library_root,
    manifest,
    room_models_path,
    sources,
)

SAMPLE_RATE = 16000
CLIP_SECONDS = 6.0
MANIFEST_VERSION = 1


# Debian packages the library reads (tools/setup.sh installs them).
PACKAGES = (
    "gcompris-qt-data", "asterisk-core-sounds-en-wav", "asterisk-core-sounds-it-wav",
    "sound-theme-freedesktop", "oxygen-sounds", "scratch", "minetest-data",
)
MAX_SOURCE_SECONDS = 30.0  # longer recordings are truncated (their start is kept)

_GC = "/usr/share/gcompris-qt/rcc"
_AST = "/usr/share/asterisk/sounds"
_SCR = "/usr/share/scratch/Media/Sounds"
_MT = "/usr/share/games/minetest/games/minetest_game/mods"


@dataclass(frozen=True)
class Source:
    """One source file. ``path`` is a file in the installed package; for GCompris, ``member``
    is the file's path inside that Qt resource archive (.rcc)."""

    label: str
    package: str
    path: str
    member: str = ""
    copyright_name: str = ""  # the file's name in the package's copyright file, if it differs

    @property
    def key(self) -> str:
        return f"{self.package}:{self.path}{'#' + self.member if self.member else ''}"


def _gc(label: str, rcc: str, member: str) -> Source:
    return Source(label, "gcompris-qt-data", f"{_GC}/{rcc}.rcc", f"/gcompris/src/{member}")


def _scr(label: str, rel: str) -> Source:
    return Source(label, "scratch", f"{_SCR}/{rel}", copyright_name=f"Media/Sounds/{rel}")


def _mt(label: str, rel: str) -> Source:
    return Source(label, "minetest-data", f"{_MT}/{rel}", copyright_name=f"mtg/mods/{rel}")


_INSTR = ("violin", "cello", "piano", "harp", "flute_traversiere", "clarinet", "horn", "organ",
          "trumpet", "trombone", "tuba", "timpani")

_REAL: tuple[Source, ...] = (
    _gc("classical_music", "explore_world_music",
        "activities/explore_world_music/resource/music/beethoven.ogg"),
    *(_gc("classical_music", "instruments", f"activities/instruments/resource/{i}.ogg")
      for i in _INSTR),
    _gc("pouring_water", "canal_lock", "activities/canal_lock/resource/water_fill.wav"),
    _gc("pouring_water", "core", "core/resource/sounds/water.wav"),
    _scr("running_water", "Effects/WaterRunning.mp3"),
    *(_mt("running_water", f"env_sounds/sounds/env_sounds_water.{i}.ogg") for i in (1, 2, 3, 4)),
    _gc("door", "canal_lock", "activities/canal_lock/resource/door_open.wav"),
    _gc("door", "canal_lock", "activities/canal_lock/resource/door_close.wav"),
    _gc("door", "memory-sound", "activities/memory-sound/resource/LRDoor_Open_2_LA.ogg"),
    _gc("door", "melody", "activities/melody/resource/knock.wav"),
    _scr("door", "Effects/DoorClose.mp3"),
    _scr("door", "Effects/DoorCreak.wav"),
    *(_mt("door", f"doors/sounds/doors_{n}.ogg") for n in
      ("door_open", "door_close", "steel_door_open", "steel_door_close")),
    Source("bell", "sound-theme-freedesktop", "/usr/share/sounds/freedesktop/stereo/bell.oga"),
    Source("bell", "sound-theme-freedesktop",
           "/usr/share/sounds/freedesktop/stereo/alarm-clock-elapsed.oga"),
    _gc("bell", "instruments", "activities/instruments/resource/triangle.ogg"),
    _gc("bell", "memory-sound", "activities/memory-sound/resource/LRBuddhist_gong_05_LA.ogg"),
    _gc("bell", "memory-sound", "activities/memory-sound/resource/LRRing_01_LA.ogg"),
    _scr("bell", "Effects/BellToll.wav"),
    Source("phone_ring", "sound-theme-freedesktop",
           "/usr/share/sounds/freedesktop/stereo/phone-incoming-call.oga"),
    Source("phone_ring", "sound-theme-freedesktop",
           "/usr/share/sounds/freedesktop/stereo/phone-outgoing-calling.oga"),
    Source("phone_ring", "oxygen-sounds", "/usr/share/sounds/Oxygen-Im-Phone-Ring.ogg"),
    _gc("duck", "explore_farm_animals",
        "activities/explore_farm_animals/resource/animals/duck.ogg"),
    _scr("duck", "Animal/Duck.wav"),
    _gc("dog", "explore_farm_animals", "activities/explore_farm_animals/resource/animals/dog.ogg"),
    _gc("dog", "memory-sound", "activities/memory-sound/resource/LRBark_1_LA_cut.ogg"),
    _gc("dog", "memory-sound", "activities/memory-sound/resource/LRBark_3_LA_cut.ogg"),
    _scr("dog", "Animal/Dog1.wav"),
    _scr("dog", "Animal/Dog2.wav"),
)

# Voices: every phrase file of at least VOICE_MIN_BYTES at the top of the voice folder, sorted,
# then every n-th so each voice gives VOICE_FILES source files.
VOICES = {
    "female_voice": ("asterisk-core-sounds-en-wav", f"{_AST}/en_US_f_Allison"),
    "male_voice": ("asterisk-core-sounds-it-wav", f"{_AST}/it_IT_m_Carlo"),
}
VOICE_FILES = 36
VOICE_MIN_BYTES = 40000

SYNTH_FILES = 6  # source files per synthesized class
SYNTH_SECONDS = 5.0
# Classes no reachable package ships a (separable: >= 2 source files) recording of.
SYNTHESIZED = ("boiling_water", "birdsong_a", "birdsong_b", "cicada", "clock", "vacuum_cleaner")


# ----------------------------------------------------------------------------------------------
# Sources


def _voice_sources(label: str) -> list[Source]:
    pkg, folder = VOICES[label]
    d = Path(folder)
    if not d.is_dir():
        raise InputError(_missing(pkg, d))
    files = sorted(p for p in d.glob("*.wav") if p.stat().st_size >= VOICE_MIN_BYTES)
    if len(files) < VOICE_FILES:
        raise InputError(f"{d} holds only {len(files)} long phrases; reinstall {pkg}")
    step = len(files) / VOICE_FILES
    return [Source(label, pkg, str(files[int(i * step)])) for i in range(VOICE_FILES)]


def real_sources() -> list[Source]:
    out = list(_REAL)
    for label in VOICES:
        out += _voice_sources(label)
    return out


def _missing(pkg: str, path: Path) -> str:
    return (f"{path} is missing: install the Debian package {pkg} "
            f"(`apt-get install --no-install-recommends {' '.join(PACKAGES)}` or "
            "`bash tools/setup.sh install`)")


def _read_rcc_member(rcc: Path, member: str) -> bytes:
    """One file from a Qt resource archive (format 'qres' v1-3: big-endian tree of 14/22-byte
    nodes, UTF-16 names, zlib-compressed payloads with a 4-byte size prefix)."""
    buf = rcc.read_bytes()
    if buf[:4] != b"qres":
        raise InputError(f"{rcc} is not a Qt resource file")
    ver, tree, data, names = struct.unpack(">iiii", buf[4:20])
    nsize = 14 if ver < 2 else 22

    def name(off: int) -> str:
        (ln,) = struct.unpack(">H", buf[names + off:names + off + 2])
        return buf[names + off + 6:names + off + 6 + 2 * ln].decode("utf-16-be")

    node = 0
    for part in member.strip("/").split("/"):
        o = tree + node * nsize
        _, flags = struct.unpack(">IH", buf[o:o + 6])
        if not flags & 2:
            break
        count, first = struct.unpack(">II", buf[o + 6:o + 14])
        for c in range(first, first + count):
            (noff,) = struct.unpack(">I", buf[tree + c * nsize:tree + c * nsize + 4])
            if name(noff) == part:
                node = c
                break
        else:
            raise InputError(f"{rcc} has no {member}; is gcompris-qt-data the expected version?")
    o = tree + node * nsize
    _, flags = struct.unpack(">IH", buf[o:o + 6])
    (doff,) = struct.unpack(">I", buf[o + 10:o + 14])
    (size,) = struct.unpack(">I", buf[data + doff:data + doff + 4])
    raw = buf[data + doff + 4:data + doff + 4 + size]
    if flags & 4:
        raise InputError(f"{rcc}:{member} is zstd-compressed, which soundmap cannot read")
    return zlib.decompress(raw[4:]) if flags & 1 else raw


def _decode(src: Source) -> np.ndarray:
    """Mono float32 at SAMPLE_RATE."""
    import io

    import soundfile as sf

    from soundmap.io.audio import resample_to

    p = Path(src.path)
    if not p.is_file():
        raise InputError(_missing(src.package, p))
    blob = _read_rcc_member(p, src.member) if src.member else p.read_bytes()
    try:
        data, fs = sf.read(io.BytesIO(blob), dtype="float32", always_2d=True)
    except (RuntimeError, sf.LibsndfileError) as e:
        raise InputError(f"cannot decode {src.key}: {e}") from e
    x = data.mean(axis=1)[: int(MAX_SOURCE_SECONDS * fs)]
    if fs != SAMPLE_RATE:
        x = resample_to(x, int(fs), SAMPLE_RATE)
    return np.asarray(x, dtype=np.float32)


def _package_version(pkg: str) -> str:
    try:
        r = subprocess.run(["dpkg-query", "-W", "-f=${Version}", pkg], capture_output=True,
                           text=True, check=False)
        return r.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def _licence(src: Source) -> str:
    """The License of the last matching Files stanza of /usr/share/doc/<pkg>/copyright (DEP-5:
    the last match wins; patterns are matched against the tail of the file's path)."""
    cr = Path("/usr/share/doc") / src.package / "copyright"
    if not cr.is_file():
        return "unknown (no copyright file)"
    cand = src.copyright_name or src.member or src.path
    found = "unknown"
    files: list[str] = []
    in_files = False
    for line in cr.read_text(errors="replace").splitlines():
        if line.startswith("Files:"):
            files, in_files = line[6:].split(), True
        elif in_files and line[:1].isspace():
            files += line.split()
        else:
            in_files = False
            if line.startswith("License:") and files:
                if any(f == "*" or fnmatch.fnmatch(cand, f) or fnmatch.fnmatch(cand, "*/" + f)
                       for f in files):
                    found = line[8:].strip()
                files = []
    return found


# ----------------------------------------------------------------------------------------------
# Procedural sounds (seeded): only for classes without a separable real recording.


def _bubble(rng: np.random.Generator, t: np.ndarray, f0: float, rise: float, tau: float
            ) -> np.ndarray:
    # Minnaert resonance of a bubble: a damped sine whose pitch rises as it nears the surface.
    f = f0 * (1.0 + rise * t)
    return np.sin(2 * np.pi * np.cumsum(f) / SAMPLE_RATE) * np.exp(-t / tau)


def _add_events(x: np.ndarray, rng: np.random.Generator, rate: float,
                make: Callable[[np.random.Generator], np.ndarray]) -> None:
    n = rng.poisson(rate * len(x) / SAMPLE_RATE)
    for s in rng.integers(0, len(x), n):
        e = make(rng)
        m = min(len(e), len(x) - s)
        x[s:s + m] += e[:m]


def _colored(rng: np.random.Generator, n: int, lo: float, hi: float) -> np.ndarray:
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, 1 / SAMPLE_RATE)
    spec[(f < lo) | (f > hi)] = 0
    y = np.fft.irfft(spec, n)
    return y / (np.std(y) + 1e-12)


def _place(x: np.ndarray, pos: int, s: np.ndarray) -> None:
    m = min(len(s), len(x) - pos)
    if m > 0:
        x[pos:pos + m] += s[:m]


def _synth(label: str, index: int) -> np.ndarray:
    seed = int.from_bytes(hashlib.sha256(f"{label}/{index}".encode()).digest()[:4], "little")
    rng = np.random.default_rng(seed)
    n = int(SYNTH_SECONDS * SAMPLE_RATE)
    t = np.arange(n) / SAMPLE_RATE
    x = np.zeros(n)
    if label == "boiling_water":
        lo = rng.uniform(200, 400)

        def ev(r: np.random.Generator) -> np.ndarray:
            tt = np.arange(int(0.03 * SAMPLE_RATE)) / SAMPLE_RATE
            return r.uniform(0.2, 1) * _bubble(r, tt, r.uniform(lo, 3 * lo), r.uniform(5, 20),
                                               r.uniform(0.004, 0.01))
        _add_events(x, rng, rng.uniform(150, 300), ev)
        x += 0.3 * _colored(rng, n, 50, 600)
    elif label in ("birdsong_a", "birdsong_b"):
        pos = 0
        while pos < n:
            if label == "birdsong_a":  # fast trill of downward FM syllables
                base, rate, nsyl = rng.uniform(3000, 4500), rng.uniform(12, 20), rng.integers(6, 14)
                for _ in range(nsyl):
                    d = int(SAMPLE_RATE * 0.6 / rate)
                    tt = np.arange(d) / SAMPLE_RATE
                    f = base * (1.3 - 0.6 * tt / tt[-1])
                    s = np.sin(2 * np.pi * np.cumsum(f) / SAMPLE_RATE) * np.hanning(d)
                    s += 0.2 * np.sin(4 * np.pi * np.cumsum(f) / SAMPLE_RATE) * np.hanning(d)
                    _place(x, pos, s)
                    pos += int(SAMPLE_RATE / rate)
            else:  # slow whistled notes with vibrato and sweeps
                for _ in range(rng.integers(2, 5)):
                    d = int(SAMPLE_RATE * rng.uniform(0.15, 0.35))
                    tt = np.arange(d) / SAMPLE_RATE
                    f = rng.uniform(1800, 2800) * (1 + rng.uniform(-0.2, 0.3) * tt / tt[-1])
                    f *= 1 + 0.03 * np.sin(2 * np.pi * rng.uniform(20, 40) * tt)
                    s = np.sin(2 * np.pi * np.cumsum(f) / SAMPLE_RATE) * np.hanning(d)
                    _place(x, pos, s)
                    pos += d + int(SAMPLE_RATE * rng.uniform(0.03, 0.08))
            pos += int(SAMPLE_RATE * rng.uniform(0.2, 0.6))
    elif label == "cicada":
        pulse = rng.uniform(120, 250)
        carrier = _colored(rng, n, rng.uniform(3500, 4500), rng.uniform(6000, 7500))
        am = 0.5 * (1 + np.sign(np.sin(2 * np.pi * pulse * t)))
        swell = 0.6 + 0.4 * np.sin(2 * np.pi * rng.uniform(0.2, 0.5) * t)
        x = carrier * am * swell
    elif label == "clock":
        period = rng.uniform(0.45, 0.55)
        f1, f2 = rng.uniform(2000, 3500), rng.uniform(3500, 5000)
        for k, s in enumerate(np.arange(0.05, SYNTH_SECONDS - 0.05, period)):
            i = int(s * SAMPLE_RATE)
            d = int(0.02 * SAMPLE_RATE)
            tt = np.arange(d) / SAMPLE_RATE
            f = f1 if k % 2 == 0 else f2
            click = np.sin(2 * np.pi * f * tt) * np.exp(-tt / 0.003)
            click += 0.5 * rng.standard_normal(d) * np.exp(-tt / 0.001)
            x[i:i + d] += click
    elif label == "vacuum_cleaner":
        f0 = rng.uniform(150, 300) * (1 + 0.005 * np.sin(2 * np.pi * 0.3 * t))
        ph = 2 * np.pi * np.cumsum(f0) / SAMPLE_RATE
        for h in range(1, 20):
            x += (0.5 / h) * np.sin(h * ph + rng.uniform(0, 6.3))
        x += 1.5 * _colored(rng, n, 200, 7000)
        x += 0.7 * np.sin(2 * np.pi * rng.uniform(1500, 3000) * t)  # turbine whine
    else:
        raise AssertionError(label)
    x += 1e-3 * rng.standard_normal(n) * np.std(x)
    return (x / (np.max(np.abs(x)) + 1e-12)).astype(np.float32)


# ----------------------------------------------------------------------------------------------
# Preparation


def _split(lengths: dict[str, int], held_out: Collection[str] | None = None) -> dict[str, str]:
    """Deterministic split by source file. For a class a benchmark version covers, held_out are
    the source keys it holds out (soundmap.benchmark): exactly those form the test split and
    every other source trains, however long, so a recording added later never moves a held-out
    one (docs/benchmark.md). Otherwise (held_out None: a class no benchmark covers yet) sources
    are ordered by length (longest first, ties by key); positions 1, 4, 7, ... form the test
    split (about a third, at least one), so the longest recording always trains the model and
    both splits span the range of lengths. The shipped v1 is this rule's split of the library
    of 2026-12-17."""
    order = sorted(lengths, key=lambda k: (-lengths[k], k))
    if held_out is not None:
        test = set(held_out) & set(order)
    else:
        test = set(order[1::3]) if len(order) > 1 else set()
    return {k: ("test" if k in test else "train") for k in order}


def _recipe() -> str:
    """A fingerprint of what prepare makes (the source list and this module's code, the class
    list and layout of soundmap.io.library, and the benchmark manifests, which fix the test
    split)."""
    from soundmap import benchmark
    from soundmap.io import library as reader

    h = hashlib.sha256(Path(__file__).read_bytes())
    h.update(Path(reader.__file__).read_bytes())
    for p in benchmark.manifest_paths():
        h.update(p.name.encode() + b"\0" + p.read_bytes())
    return h.hexdigest()[:16]


def _sha256(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def is_prepared(root: Path | None = None) -> bool:
    """True when the manifest matches this code and every clip is present with its SHA-256."""
    root = root or library_root()
    p = root / "manifest.json"
    if not p.is_file():
        return False
    try:
        m = json.loads(p.read_text())
    except json.JSONDecodeError:
        return False
    if m.get("version") != MANIFEST_VERSION or m.get("recipe") != _recipe():
        return False
    for c in m.get("clips", []):
        f = root / c["file"]
        if not f.is_file() or _sha256(f) != c["sha256"]:
            return False
    return bool(m.get("clips"))


def prepare(root: Path | None = None, *, force: bool = False, verbose: bool = True) -> dict:
    """Build the library (idempotent: returns the manifest at once when already prepared)."""
    import shutil

    from soundmap import benchmark
    from soundmap.errors import warn

    root = root or library_root()
    if not force and is_prepared(root):
        return json.loads((root / "manifest.json").read_text())
    root.parent.mkdir(parents=True, exist_ok=True)
    # One builder at a time (test workers, a second `data prepare`): the others wait, then find
    # it prepared. The build goes to a temporary sibling, swapped into place at the end.
    with build_lock(root):
        if not force and is_prepared(root):
            return json.loads((root / "manifest.json").read_text())
        tmp = Path(tempfile.mkdtemp(dir=root.parent, prefix=f".{root.name}-build-"))
        try:
            m = _build(tmp, verbose)
            _swap_in(tmp, root)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    for v in benchmark.versions():  # another package version makes other clips: say so now
        diff = benchmark.differences(benchmark.load(v), root)
        if diff:
            warn(f"this library does not match benchmark {v}: {diff[0]}"
                 f"{f' (and {len(diff) - 1} more)' if len(diff) > 1 else ''}; `soundmap pcms "
                 f"evaluate --benchmark {v}` will refuse it (docs/benchmark.md)")
    return m


@contextlib.contextmanager
def build_lock(path: Path) -> Iterator[None]:
    """Hold the exclusive lock of what is built at ``path`` (a file ``.<name>.lock`` beside it):
    one builder at a time across processes; the others wait, then find it built."""
    import fcntl

    with open(path.parent / f".{path.name}.lock", "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _swap_in(tmp: Path, root: Path) -> None:
    """Move the built library (tmp: class folders + manifest.json) into root, replacing only the
    library's own entries there. The old manifest goes first, the new one comes last: a crash in
    between leaves a library that is_prepared refuses (rebuilt on the next call)."""
    import shutil

    root.mkdir(parents=True, exist_ok=True)
    (root / "manifest.json").unlink(missing_ok=True)
    old = Path(tempfile.mkdtemp(dir=root.parent, prefix=f".{root.name}-old-"))
    try:
        for label in CLASSES:
            if (root / label).exists():
                (root / label).rename(old / label)
            (tmp / label).rename(root / label)
        (tmp / "manifest.json").rename(root / "manifest.json")
    finally:
        shutil.rmtree(old, ignore_errors=True)


def _build(root: Path, verbose: bool) -> dict:
    """Decode, split and write the library into the empty folder root; returns its manifest."""
    import soundfile as sf

    from soundmap import benchmark
    from soundmap.progress import progress

    jobs: list[tuple[str, str, dict, Callable[[], np.ndarray]]] = []
    for src in real_sources():
        meta = {"package": src.package, "package_version": _package_version(src.package),
                "path": src.path, "member": src.member or None, "licence": _licence(src),
                "copyright": f"/usr/share/doc/{src.package}/copyright", "synthesized": False}
        jobs.append((src.label, src.key, meta, lambda s=src: _decode(s)))
    for label in SYNTHESIZED:
        for i in range(SYNTH_FILES):
            key = f"synth:{label}/{i}"
            meta = {"synthesized": True, "generator": f"soundmap.library._synth({label!r}, {i})",
                    "licence": "MIT (soundmap)"}
            jobs.append((label, key, meta, lambda la=label, k=i: _synth(la, k)))
    audio = {key: load() for _, key, _, load in progress(jobs, desc="reading sources",
                                                          enabled=None if verbose else False)}
    held = benchmark.held_out_sources()  # the frozen test split (docs/benchmark.md)
    splits: dict[str, str] = {}
    for label in CLASSES:
        splits.update(_split({k: len(audio[k]) for la, k, _, _ in jobs if la == label},
                             held.get(label)))
    out_clips = []
    clip_n = int(CLIP_SECONDS * SAMPLE_RATE)
    for label, key, meta, _ in jobs:
        x = audio[key]
        peak = float(np.max(np.abs(x))) if x.size else 0.0
        if peak <= 0:
            raise InputError(f"source {key} is silent")
        x = 0.9 * x / peak
        split = splits[key]
        stem = hashlib.sha1(key.encode()).hexdigest()[:8] + "_" + Path(
            meta.get("member") or meta.get("path") or label).stem
        if meta["synthesized"]:
            stem = f"synth{key.rsplit('/', 1)[1]}"
        n_parts = max(1, int(np.ceil(len(x) / clip_n)))
        for j in range(n_parts):
            part = x[j * clip_n:(j + 1) * clip_n]
            if len(part) < SAMPLE_RATE // 2 and j > 0:
                continue  # a tail under 0.5 s adds nothing
            rel = f"{label}/{split}/{stem}_{j:02d}.wav"
            f = root / rel
            f.parent.mkdir(parents=True, exist_ok=True)
            sf.write(str(f), part, SAMPLE_RATE, subtype="PCM_16")
            out_clips.append({"class": label, "split": split, "file": rel, "source": key,
                              "seconds": round(len(part) / SAMPLE_RATE, 3), "sha256": _sha256(f),
                              **meta})
    m = {"version": MANIFEST_VERSION, "recipe": _recipe(), "sample_rate": SAMPLE_RATE,
         "classes": list(CLASSES), "synthesized_classes": list(SYNTHESIZED),
         "packages": {p: _package_version(p) for p in PACKAGES},
         "benchmarks": {p.stem: _sha256(p) for p in benchmark.manifest_paths()},
         "clips": out_clips}
    (root / "manifest.json").write_text(json.dumps(m, indent=1))
    return m
