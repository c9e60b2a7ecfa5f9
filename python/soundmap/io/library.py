"""Reading the prepared sound library (soundmap.library builds it with `soundmap data prepare`):
its classes, the clips of a class and split, their source-file keys, the manifest, and where the
default PCMs models live. A reader, so every layer may use it (the simulator's loudspeakers play
library clips); building the library stays in soundmap.library.

Layout: ``<root>/<class>/<train|test>/<clip>.wav`` and ``<root>/manifest.json``, root =
``python/soundmap/data/library`` (override: env ``SOUNDMAP_LIBRARY_DIR``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from soundmap.errors import InputError

CLASSES = (
    "classical_music", "female_voice", "male_voice", "boiling_water", "pouring_water",
    "running_water", "door", "bell", "phone_ring", "birdsong_a", "birdsong_b", "duck", "cicada",
    "dog", "clock", "vacuum_cleaner",
)


def library_root() -> Path:
    env = os.environ.get("SOUNDMAP_LIBRARY_DIR")
    return Path(env) if env else Path(__file__).parent.parent / "data" / "library"


def default_models_path() -> Path:
    """Where ``soundmap data prepare`` writes the default PCMs models."""
    env = os.environ.get("SOUNDMAP_MODELS")
    return Path(env) if env else Path(__file__).parent.parent / "data" / "models" / "default.pcms"


def room_models_path() -> Path:
    """Where ``soundmap data prepare`` writes the room-condition PCMs models (multi-condition
    training: for separated, reverberant input)."""
    env = os.environ.get("SOUNDMAP_ROOM_MODELS")
    return Path(env) if env else default_models_path().with_name("default-room.pcms")


def classes() -> list[str]:
    """The library's class labels, in model order."""
    return list(CLASSES)


def clips(label: str, split: str = "train") -> list[Path]:
    """The prepared 16 kHz mono WAV clips of one class and split ("train" or "test")."""
    if label not in CLASSES:
        raise InputError(f"unknown class {label!r}; classes: {', '.join(CLASSES)}")
    if split not in ("train", "test"):
        raise InputError(f"split must be 'train' or 'test', got {split!r}")
    d = library_root() / label / split
    files = sorted(d.glob("*.wav"))
    if not files:
        raise InputError(f"no prepared clips in {d}; run `soundmap data prepare`")
    return files


def sources(label: str, split: str = "train") -> list[str]:
    """The source-file key of each clip of clips(label, split), in the same order: clips cut from
    one recording share it (PCMs calibration keeps them together)."""
    files = clips(label, split)
    by_file = {c["file"]: c["source"] for c in manifest()["clips"]}
    root = library_root()
    return [by_file.get(f.relative_to(root).as_posix(), f.stem) for f in files]


def manifest() -> dict:
    p = library_root() / "manifest.json"
    if not p.is_file():
        raise InputError(f"{p} is missing; run `soundmap data prepare`")
    return json.loads(p.read_text())
