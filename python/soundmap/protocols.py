"""The paper's own evaluation protocol (VI-C), as a data recipe: "half of each original
recording" made the PCMs codebooks and the other half was played by the loudspeakers.

``paper_split`` cuts every source recording of the built-in library (the clips of one source
file, train and test splits alike, joined in order) at its midpoint in time: the first half
becomes that class's training clip(s), the second half what its loudspeaker plays. Models then
train on the first halves with any recipe (``paper_models``), and ``paper_scenario`` makes a
scenario's loudspeakers play the second halves. The default demo keeps the stricter protocol:
models from some recordings, loudspeakers playing others (the library's held-out files).

Both products are cached beside the library and rebuilt when the library's manifest changes.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import tempfile
from pathlib import Path

import numpy as np

from soundmap import library
from soundmap.errors import InputError

VERSION = 1  # of the split below: a change rebuilds every cached split and its models
GAP_S = 0.25  # silence between consecutive second halves in a loudspeaker's sound (as render's)
MIN_HALF_S = 0.2  # a recording shorter than twice this gives both halves to training only


def split_root() -> Path:
    """Where the paper-protocol split is kept: beside the library."""
    return library.library_root().with_name(library.library_root().name + "-paper")


def _stamp(manifest: dict) -> str:
    key = json.dumps({"version": VERSION, "recipe": manifest.get("recipe"),
                      "clips": [c["sha256"] for c in manifest["clips"]]})
    return hashlib.sha256(key.encode()).hexdigest()[:16]


def _recordings(label: str, manifest: dict) -> list[tuple[str, np.ndarray]]:
    """(source key, samples) of every source recording of a class: its clips (train and test
    splits) joined in file order, i.e. the recording as the library cut it."""
    import soundfile as sf

    root = library.library_root()
    by_source: dict[str, list[Path]] = {}
    for c in manifest["clips"]:
        if c["class"] == label:
            by_source.setdefault(c["source"], []).append(root / c["file"])
    out = []
    for key in sorted(by_source):
        parts = []
        for f in sorted(by_source[key]):
            try:
                x, fs = sf.read(str(f), dtype="float32")
            except Exception as e:  # a damaged clip names itself
                raise InputError(f"{f}: cannot read this library clip ({e}); run "
                                 "`soundmap data prepare --force`") from e
            if fs != library.SAMPLE_RATE:
                raise InputError(f"{f}: {fs} Hz, the library is {library.SAMPLE_RATE} Hz; run "
                                 "`soundmap data prepare --force`")
            parts.append(x)
        out.append((key, np.concatenate(parts)))
    return out


def _is_current(root: Path, stamp: str) -> bool:
    try:
        return json.loads((root / "split.json").read_text()).get("stamp") == stamp
    except (OSError, ValueError):
        return False  # missing or unreadable: (re)built


def paper_split(root: Path | None = None) -> Path:
    """Build (or reuse) the split: ROOT/<class>/train/NN.wav (first halves, one per recording),
    ROOT/<class>/play.wav (the second halves, GAP_S apart) and ROOT/split.json (per recording:
    class, source, seconds of each half). Returns ROOT. Built in a temporary sibling under the
    library's build lock and swapped in whole (ROOT is only ever this split's own folder)."""
    import shutil

    root = root or split_root()
    manifest = library.manifest()
    stamp = _stamp(manifest)
    if _is_current(root, stamp):
        return root
    if root.exists() and not (root / "split.json").is_file():
        raise InputError(f"{root} exists but is not a paper-protocol split (no split.json): "
                         "move it away")
    root.parent.mkdir(parents=True, exist_ok=True)
    with library.build_lock(root):
        if _is_current(root, stamp):  # another process built it while we waited
            return root
        tmp = Path(tempfile.mkdtemp(dir=root.parent, prefix=f".{root.name}-build-"))
        old = Path(tempfile.mkdtemp(dir=root.parent, prefix=f".{root.name}-old-"))
        try:
            _write_split(tmp / "split", manifest, stamp)
            if root.exists():
                root.rename(old / "split")
            (tmp / "split").rename(root)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
            shutil.rmtree(old, ignore_errors=True)
    return root


def _write_split(out: Path, manifest: dict, stamp: str) -> None:
    import soundfile as sf

    fs = library.SAMPLE_RATE
    rows = []
    for label in library.classes():
        plays = []
        for k, (key, x) in enumerate(_recordings(label, manifest)):
            half = len(x) // 2
            if half < int(MIN_HALF_S * fs):
                first, second = x, x[:0]
            else:
                first, second = x[:half], x[half:]
            (out / label / "train").mkdir(parents=True, exist_ok=True)
            sf.write(str(out / label / "train" / f"{k:02d}.wav"), first, fs, subtype="PCM_16")
            if len(second):
                plays.append(second)
            rows.append({"class": label, "source": key, "train_s": round(len(first) / fs, 3),
                         "play_s": round(len(second) / fs, 3)})
        if not plays:
            raise InputError(f"class {label!r}: no recording is long enough to halve "
                             f"(>= {2 * MIN_HALF_S} s)")
        gap = np.zeros(int(GAP_S * fs), np.float32)
        sound = np.concatenate([p for s in plays for p in (s, gap)][:-1])
        sf.write(str(out / label / "play.wav"), sound, fs, subtype="PCM_16")
    (out / "split.json").write_text(json.dumps(
        {"stamp": stamp, "version": VERSION, "protocol": "paper VI-C: first half of each "
         "recording trains, second half plays", "recordings": rows}, indent=1))


def training_clips(root: Path) -> tuple[dict[str, list[np.ndarray]], dict[str, list[str]]]:
    """The first halves by class, and their source keys (calibration keeps a recording whole)."""
    import soundfile as sf

    meta = json.loads((root / "split.json").read_text())["recordings"]
    clips: dict[str, list[np.ndarray]] = {}
    groups: dict[str, list[str]] = {}
    counters: dict[str, int] = {}
    for r in meta:
        k = counters.get(r["class"], 0)
        counters[r["class"]] = k + 1
        x, _ = sf.read(str(root / r["class"] / "train" / f"{k:02d}.wav"), dtype="float32")
        clips.setdefault(r["class"], []).append(x)
        groups.setdefault(r["class"], []).append(r["source"])
    return clips, groups


def paper_models(config, root: Path | None = None, path: Path | None = None):
    """PCMs models trained with ``config`` (a PcmsConfig: the recipe) on the first halves,
    cached at ``path`` (default: paper-room.pcms beside the room models) while the split and
    the recipe are unchanged. Returns the PcmsModelSet."""
    from soundmap import room_training
    from soundmap.pcms import PcmsModelSet

    root = paper_split(root)
    path = path or library.room_models_path().with_name("paper-room.pcms")
    stamp = json.loads((root / "split.json").read_text())["stamp"]
    want = {"split": stamp, "recipe": dataclasses.asdict(config)}
    tag = path.with_suffix(".json")

    def cached():
        if path.is_file() and tag.is_file():
            try:
                if json.loads(tag.read_text()) == json.loads(json.dumps(want)):
                    return PcmsModelSet.load(path)
            except (OSError, ValueError, InputError):
                pass  # retrained
        return None

    if (models := cached()) is not None:
        return models
    path.parent.mkdir(parents=True, exist_ok=True)
    with library.build_lock(path):  # one trainer at a time; the others load its models
        if (models := cached()) is not None:
            return models
        clips, groups = training_clips(root)
        if config.room_scenes > 0:
            print(f"training {path.name} on the first halves: simulating {config.room_scenes} "
                  f"+ {config.room_validation_scenes} rooms of separated frames (a few minutes, "
                  "once)", flush=True)
        models = room_training.train_models(clips, config, groups=groups)
        part = path.with_name(path.name + ".partial")
        models.save(part)
        part.replace(path)
        tag.write_text(json.dumps(want, indent=1))
    return models


def paper_scenario(scenario, root: Path | None = None):
    """The scenario with every library loudspeaker playing its class's second halves."""
    root = paper_split(root)
    out = copy.copy(scenario)
    speakers = []
    for sp in scenario.speakers:
        if sp.sound is not None:
            raise InputError(f"speaker {sp.id} plays its own file {sp.sound}: the paper "
                             "protocol needs library sounds (label only)")
        speakers.append(dataclasses.replace(sp, sound=(root / sp.label / "play.wav").resolve()))
    out.speakers = speakers
    return out
