"""The frozen PCMs benchmark (issue #16): versioned manifests of the library's held-out clips.

A benchmark version is a data file, ``data/benchmark/v<N>.json``, that lists clips of the sound
library (class, source-file key, file relative to the library root, SHA-256) and the recipe of
the library build it was frozen from. It is never edited once shipped. ``soundmap data
prepare`` puts exactly the sources some version holds out into their class's test split, so a
recording added to the library later trains (library.prepare, library._split) and never moves a
held-out one; ``soundmap pcms evaluate MODELS --benchmark [VERSION]`` scores those very files
after checking every checksum, and refuses a library that differs. A new held-out set is a new
version (``freeze``, ``tools/make_benchmark.py``). See docs/benchmark.md.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from soundmap import library
from soundmap.errors import InputError

FORMAT = "soundmap-benchmark"
LATEST = "latest"
_VERSION = re.compile(r"v([1-9][0-9]*)")
_HEX64 = re.compile(r"[0-9a-f]{64}")
_CLIP_KEYS = ("class", "source", "file", "sha256")


def benchmark_dir() -> Path:
    """Where the shipped benchmark manifests are (package data, installed with soundmap)."""
    return Path(__file__).parent / "data" / "benchmark"


def versions() -> list[str]:
    """The shipped benchmark versions, oldest first (v1, v2, ..., v10)."""
    d = benchmark_dir()
    found = [p.stem for p in d.glob("v*.json") if _VERSION.fullmatch(p.stem)] if d.is_dir() else []
    return sorted(found, key=lambda v: int(v[1:]))


def manifest_paths() -> list[Path]:
    """The shipped manifests' files, oldest first (library._recipe fingerprints them)."""
    return [benchmark_dir() / f"{v}.json" for v in versions()]


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@dataclass(frozen=True)
class Benchmark:
    """One loaded benchmark version. ``sha256`` is the manifest file's checksum."""

    version: str
    path: Path
    sha256: str
    manifest: dict

    @property
    def clips(self) -> list[dict]:
        return list(self.manifest["clips"])

    def sources(self) -> dict[str, set[str]]:
        """{class: the source-file keys this version holds out}."""
        out: dict[str, set[str]] = {}
        for c in self.clips:
            out.setdefault(c["class"], set()).add(c["source"])
        return out

    def summary(self) -> dict:
        """What `pcms evaluate --benchmark` writes into its JSON under "benchmark"."""
        return {"version": self.version, "manifest": f"data/benchmark/{self.path.name}",
                "manifest_sha256": self.sha256, "created": self.manifest.get("created"),
                "clips": len(self.clips), "classes": len(self.sources())}


def load(version: str | None = None) -> Benchmark:
    """A shipped benchmark version (None or "latest": the newest), checked for shape."""
    names = versions()
    if not names:
        raise InputError(f"no benchmark manifest (v1.json, ...) in {benchmark_dir()}; "
                         "reinstall soundmap or restore the folder from git")
    v = names[-1] if version in (None, "", LATEST) else str(version)
    if v not in names:
        raise InputError(f"there is no benchmark {v!r}: shipped are {', '.join(names)} (in "
                         f"{benchmark_dir()}); name one of them, or give --benchmark alone for "
                         f"the newest ({names[-1]})")
    path = benchmark_dir() / f"{v}.json"
    fix = f"restore it with `git checkout -- {path.name}` in {path.parent}, or reinstall soundmap"
    try:
        m = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"benchmark manifest {path} is unreadable ({e}); {fix}") from e
    if not isinstance(m, dict) or m.get("format") != FORMAT or m.get("version") != v:
        raise InputError(f"benchmark manifest {path} is not a {FORMAT} file of version {v!r} "
                         f"(format {m.get('format') if isinstance(m, dict) else None!r}); {fix}")
    clips = m.get("clips")
    if not isinstance(clips, list) or not clips:
        raise InputError(f"benchmark manifest {path} lists no clips; {fix}")
    seen: set[str] = set()
    for i, c in enumerate(clips):
        bad = not isinstance(c, dict) or any(not isinstance(c.get(k), str) for k in _CLIP_KEYS)
        if bad or not _HEX64.fullmatch(c["sha256"]) or not c["file"].startswith(
                f"{c['class']}/test/") or c["file"] in seen:
            raise InputError(f"benchmark manifest {path}: clip {i} is malformed or repeated "
                             f"({c!r:.160}); each needs class, source, file "
                             f"(<class>/test/<name>.wav, once) and a 64-digit sha256; {fix}")
        seen.add(c["file"])
    return Benchmark(v, path, _sha256(path), m)


def held_out_sources() -> dict[str, set[str]]:
    """{class: source keys} held out by any shipped version: the library's frozen test split."""
    out: dict[str, set[str]] = {}
    for v in versions():
        for label, keys in load(v).sources().items():
            out.setdefault(label, set()).update(keys)
    return out


def _differences(bench: Benchmark, root: Path) -> list[tuple[dict, str]]:
    out = []
    for c in bench.clips:
        f = root / c["file"]
        what = f"{c['class']} clip of {c['source']}"
        if not f.is_file():
            out.append((c, f"{f} ({what}) is missing"))
            continue
        got = _sha256(f)
        if got != c["sha256"]:
            out.append((c, f"{f} ({what}) differs: SHA-256 {got[:16]}... here, "
                           f"{c['sha256'][:16]}... in {bench.path.name}"))
    return out


def differences(bench: Benchmark, root: Path | None = None) -> list[str]:
    """How the library at root (default: library.library_root()) differs from the benchmark's
    clips, one sentence per clip missing or with another SHA-256 (empty: it matches)."""
    root = Path(root) if root is not None else library.library_root()
    return [msg for _, msg in _differences(bench, root)]


def _package_hint(bench: Benchmark, root: Path, source: str) -> str:
    """Why a rebuild may not help: the source's Debian package is another version here."""
    pkg = source.split(":", 1)[0]
    want = (bench.manifest.get("recipe") or {}).get("packages", {}).get(pkg)
    try:
        have = json.loads((root / "manifest.json").read_text()).get("packages", {}).get(pkg)
    except (OSError, json.JSONDecodeError):
        have = None
    if want and have and want != have:
        return (f"; if it still differs after that, the Debian package {pkg} is {have} here but "
                f"{want} in the benchmark: install {pkg}={want}, or freeze a new benchmark "
                "version on this build (docs/benchmark.md)")
    return ""


def verify(bench: Benchmark, root: Path | None = None) -> None:
    """Raise InputError naming the first clip of the benchmark the library at root lacks or
    holds with another SHA-256, and what to do; return when every clip matches."""
    root = Path(root) if root is not None else library.library_root()
    if not (root / "manifest.json").is_file():
        raise InputError(f"benchmark {bench.version}: the sound library at {root} is not prepared "
                         f"({root / 'manifest.json'} is missing); run `soundmap data prepare`")
    diff = _differences(bench, root)
    if diff:
        clip, first = diff[0]
        more = f" (and {len(diff) - 1} more of its {len(bench.clips)} clips)" if len(diff) > 1 \
            else ""
        raise InputError(
            f"benchmark {bench.version}: {first}{more}: this library was built differently "
            f"from the benchmark, so scoring it would measure another test; re-run `soundmap "
            f"data prepare` (`--force` to rebuild it){_package_hint(bench, root, clip['source'])}")


def load_clips(bench: Benchmark, root: Path | None = None) -> dict[str, list[np.ndarray]]:
    """{class: mono 16 kHz signals} of the benchmark's clips, in library class order and file
    order (as ``library:test`` reads them), after verify()."""
    from soundmap.io.audio import read_audio

    root = Path(root) if root is not None else library.library_root()
    verify(bench, root)
    by_class: dict[str, list[str]] = {}
    for c in bench.clips:
        by_class.setdefault(c["class"], []).append(c["file"])
    order = [c for c in library.classes() if c in by_class] + sorted(
        set(by_class) - set(library.classes()))
    return {c: [read_audio(root / f).samples.mean(axis=0) for f in sorted(by_class[c])]
            for c in order}


def freeze(version: str, *, root: Path | None = None, hold_out: Iterable[str] = (),
           created: str | None = None, commit: str | None = None) -> dict:
    """The manifest of a new benchmark version: the test split of the library prepared at root
    plus every clip of the source keys in hold_out (recordings that trained so far; after the
    version ships, `data prepare` moves them to test). Every shipped version must match the
    library first, so the new one holds all of theirs. Write it with ``write``."""
    import datetime

    m = _VERSION.fullmatch(version)
    names = versions()
    if not m:
        raise InputError(f"benchmark version {version!r} must be v1, v2, ...")
    if version in names:
        raise InputError(f"benchmark {version} exists ({benchmark_dir() / (version + '.json')}); "
                         "a shipped version is never rewritten: name the next one")
    want = f"v{int(names[-1][1:]) + 1}" if names else "v1"
    if version != want:
        raise InputError(f"benchmark {version} is not the next version; name {want}")
    root = Path(root) if root is not None else library.library_root()
    man = root / "manifest.json"
    if not man.is_file():
        raise InputError(f"{man} is missing; run `soundmap data prepare` first")
    lib = json.loads(man.read_text())
    for v in names:
        verify(load(v), root)
    extra = set(hold_out)
    known = {c["source"] for c in lib["clips"]}
    if extra - known:
        raise InputError(f"{man} has no source {sorted(extra - known)[0]!r} to hold out; give "
                         "the \"source\" of one of the clips it lists")
    clips = []
    for c in lib["clips"]:
        if c["split"] != "test" and c["source"] not in extra:
            continue
        f = root / c["file"]
        if not f.is_file() or _sha256(f) != c["sha256"]:
            raise InputError(f"{f} does not match {man}; re-run `soundmap data prepare`")
        name = c["file"].rsplit("/", 1)[1]
        clips.append({"class": c["class"], "source": c["source"],
                      "file": f"{c['class']}/test/{name}", "sha256": c["sha256"],
                      "seconds": c.get("seconds")})
    have = {c["file"] for c in clips}
    for v in names:
        lost = [c["file"] for c in load(v).clips if c["file"] not in have]
        if lost:
            raise InputError(f"{man} has {lost[0]} of benchmark {v} outside its test split; "
                             "re-run `soundmap data prepare`")
    clips.sort(key=lambda c: (library.classes().index(c["class"])
                              if c["class"] in library.classes() else len(library.classes()),
                              c["file"]))
    return {
        "format": FORMAT, "version": version,
        "created": created or datetime.date.today().isoformat(),
        "description": "Held-out clips of the built-in sound library that `soundmap pcms "
                       "evaluate --benchmark` scores. Never edited: `soundmap data prepare` "
                       "keeps these sources in the test split whatever recordings are added "
                       "(those train). See docs/benchmark.md.",
        "recipe": {
            "library_recipe": lib.get("recipe"), "library_manifest_version": lib.get("version"),
            "soundmap_commit": commit, "sample_rate": lib.get("sample_rate"),
            "clip_seconds": library.CLIP_SECONDS, "max_source_seconds": library.MAX_SOURCE_SECONDS,
            "split": (f"the library's test split when {version} was frozen"
                      + (f" (held out by {', '.join(names)}, the rest by the length rule)"
                         if names else ": per class, sources ordered by length (longest "
                         "first, ties by key), positions 1, 4, 7, ... (soundmap.library._split)")
                      + (f", plus the sources {sorted(extra)}" if extra else "")),
            "packages": lib.get("packages", {}),
        },
        "clips": clips,
    }


def write(manifest: dict) -> Path:
    """Write a manifest from freeze() as data/benchmark/<version>.json (never over one)."""
    path = benchmark_dir() / f"{manifest['version']}.json"
    if path.exists():
        raise InputError(f"{path} exists; a shipped benchmark version is never rewritten")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(manifest, indent=1) + "\n")
    return path
