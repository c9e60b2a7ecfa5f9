"""The frozen PCMs benchmark (issue #16, acceptance check 2): a versioned manifest of held-out
library clips with their SHA-256 that library growth never changes.

- the split function given one more (longest) source keeps every held-out source in test and
  sends the new one to train, where the length rule would have reshuffled the test split;
- a real temporary library build with one more dog recording holds exactly v1's clips in its
  test split, byte for byte (so v1 is today's test split), the new recording trains, and a v2
  frozen on that build holds v1's clips plus the new recording's;
- `soundmap pcms evaluate --benchmark` scores the benchmark's clips and names version and
  manifest checksum in its JSON, and refuses (InputError naming the file and what to do) a
  library whose clips differ, a missing clip, an unknown version, a damaged manifest.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from soundmap import benchmark, library, pcms
from soundmap.cli import main
from soundmap.errors import InputError


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _test_set(split: dict[str, str]) -> set[str]:
    return {k for k, s in split.items() if s == "test"}


def test_split_keeps_held_out_sources_when_a_source_is_added() -> None:
    lengths = {f"src{i}": 1000 * (10 - i) for i in range(7)}  # src0 longest
    before = library._split(lengths)
    assert _test_set(before) == {"src1", "src4"}  # the length rule: positions 1, 4
    grown = {**lengths, "new": 10 ** 6}  # a new longest recording
    assert _test_set(library._split(grown)) == {"src0", "src3", "src6"}  # reshuffled
    frozen = library._split(grown, held_out=_test_set(before))
    assert _test_set(frozen) == {"src1", "src4"} and frozen["new"] == "train"
    assert set(frozen) == set(grown)  # every source is placed
    # a held-out source the library no longer has is simply absent; nothing else moves in
    assert _test_set(library._split({"src0": 5, "src2": 3}, held_out={"src1"})) == set()


def test_shipped_v1_is_wellformed_and_frozen() -> None:
    assert benchmark.versions()[0] == "v1"
    v1 = benchmark.load("v1")
    assert v1.sha256 == _sha(benchmark.benchmark_dir() / "v1.json")
    assert v1.manifest["created"] == "2026-12-17"
    assert v1.manifest["recipe"]["library_recipe"] == "a695c06bd8b2d99a"  # the build it froze
    assert len(v1.clips) == 65 and set(v1.sources()) == set(library.classes())
    assert all(c["file"].startswith(f"{c['class']}/test/") for c in v1.clips)
    held = benchmark.held_out_sources()
    assert all(keys <= held[c] for c, keys in v1.sources().items())
    assert benchmark.load().version == benchmark.load("latest").version == benchmark.versions()[-1]
    s = v1.summary()
    assert (s["version"], s["manifest_sha256"], s["clips"]) == ("v1", v1.sha256, 65)


def test_v1_is_the_prepared_library_test_split() -> None:
    library.prepare(verbose=False)  # fast when already prepared
    v1 = benchmark.load("v1")
    benchmark.verify(v1)  # every clip present with its SHA-256
    root = library.library_root()
    for c in library.classes():
        files = [f.relative_to(root).as_posix() for f in library.clips(c, "test")]
        assert files == sorted(x["file"] for x in v1.clips if x["class"] == c), c
    # the split function with one more, longest source in every class: v1 stays, it trains
    seconds: dict[str, dict[str, float]] = {}
    for c in library.manifest()["clips"]:
        per = seconds.setdefault(c["class"], {})
        per[c["source"]] = per.get(c["source"], 0.0) + c["seconds"]
    for label, per in seconds.items():
        lengths = {k: round(v * 16000) for k, v in per.items()}
        lengths["new:recording.wav"] = max(lengths.values()) + 16000
        split = library._split(lengths, benchmark.held_out_sources().get(label))
        assert _test_set(split) == v1.sources()[label], label
        assert split["new:recording.wav"] == "train"


def _packages_installed() -> bool:
    try:
        return all(Path(s.path).is_file() for s in library.real_sources())
    except InputError:
        return False


@pytest.mark.skipif(not _packages_installed(), reason="the library's Debian packages are not "
                    "installed (bash tools/setup.sh install)")
def test_a_new_recording_trains_and_the_benchmark_stays(tmp_path, monkeypatch, capsys) -> None:
    """A temporary library build (about 10 s) with one more dog recording, the longest: by the
    length rule it would train and shift every other dog source by one position."""
    wav = tmp_path / "new_dog.wav"
    rng = np.random.default_rng(16)
    sf.write(str(wav), 0.3 * rng.standard_normal(20 * 16000), 16000)
    extra = library.Source("dog", "soundmap-test", str(wav))
    real = library.real_sources
    monkeypatch.setattr(library, "real_sources", lambda: [*real(), extra])
    root = tmp_path / "library"
    m = library.prepare(root=root, verbose=False)
    assert "does not match benchmark" not in capsys.readouterr().err
    v1 = benchmark.load("v1")
    test = {c["file"]: c["sha256"] for c in m["clips"] if c["split"] == "test"}
    assert test == {c["file"]: c["sha256"] for c in v1.clips}  # same files, same bytes, no new
    assert benchmark.differences(v1, root) == []  # and so on disk
    new = [c for c in m["clips"] if c["source"] == extra.key]
    assert len(new) == 4 and all(c["split"] == "train" for c in new)  # 20 s: four 6-s clips
    assert m["benchmarks"]["v1"] == v1.sha256
    # the test has teeth: the length rule alone would have moved held-out dog recordings
    dog = {}
    for c in m["clips"]:
        if c["class"] == "dog":
            dog[c["source"]] = dog.get(c["source"], 0) + round(16000 * c["seconds"])
    assert _test_set(library._split(dog)) != v1.sources()["dog"]

    # a v2 that holds the new recording out: v1's clips plus its clips, under dog/test/
    v2 = benchmark.freeze("v2", root=root, hold_out=[extra.key], created="2026-12-18")
    files = {c["file"]: c["sha256"] for c in v2["clips"]}
    assert {c["file"]: c["sha256"] for c in v1.clips}.items() <= files.items()
    added = {f: s for f, s in files.items() if f not in test}
    assert sorted(added) == sorted(c["file"].replace("/train/", "/test/") for c in new)
    assert sorted(added.values()) == sorted(c["sha256"] for c in new)
    # shipped (in a copy of the benchmark folder), the next build would hold it out
    bdir = tmp_path / "benchmark"
    shutil.copytree(benchmark.benchmark_dir(), bdir)
    monkeypatch.setattr(benchmark, "benchmark_dir", lambda: bdir)
    benchmark.write(v2)
    held = benchmark.held_out_sources()["dog"]
    assert _test_set(library._split(dog, held)) == v1.sources()["dog"] | {extra.key}
    assert benchmark.load().version == "v2" and not library.is_prepared(root)  # recipe moved
    with pytest.raises(InputError, match="never rewritten"):
        benchmark.write(v2)


# A small library of two classes in a temporary folder, with its own v1 and models.


@pytest.fixture
def small(tmp_path, monkeypatch) -> tuple[Path, Path]:
    root, bdir = tmp_path / "library", tmp_path / "benchmark"
    monkeypatch.setenv("SOUNDMAP_LIBRARY_DIR", str(root))
    monkeypatch.setattr(benchmark, "benchmark_dir", lambda: bdir)
    t = np.arange(32000) / 16000
    rng = np.random.default_rng(0)
    signals = {"tone": [np.sin(2 * np.pi * f * t) for f in (440, 460, 450)],
               "noise": [rng.standard_normal(len(t)) for _ in range(3)]}
    clips = []
    for label, sigs in signals.items():
        for i, s in enumerate(sigs):
            split = "test" if i == 1 else "train"
            rel = f"{label}/{split}/{label}{i}_00.wav"
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            sf.write(str(root / rel), 0.3 * s, 16000, subtype="PCM_16")
            clips.append({"class": label, "split": split, "file": rel, "seconds": 2.0,
                          "source": f"pkg-{label}:/usr/share/{label}{i}.wav",
                          "sha256": _sha(root / rel)})
    (root / "manifest.json").write_text(json.dumps(
        {"version": 1, "recipe": "test", "sample_rate": 16000,
         "packages": {"pkg-tone": "2.0", "pkg-noise": "1.0"}, "clips": clips}))
    v1 = benchmark.freeze("v1", root=root, created="2026-12-17")
    v1["recipe"]["packages"]["pkg-tone"] = "1.0"  # as if frozen on another package version
    benchmark.write(v1)
    train = {c: [s for i, s in enumerate(sigs) if i != 1] for c, sigs in signals.items()}
    models = tmp_path / "m.pcms"
    pcms.PcmsModelSet.train(train).save(models)
    return root, models


def test_evaluate_benchmark_scores_it_and_names_the_version(small, tmp_path, capsys) -> None:
    root, models = small
    out = tmp_path / "r.json"
    assert main(["pcms", "evaluate", str(models), "--benchmark", "--json", str(out)]) == 0
    assert "benchmark v1: 2 clips of 2 classes" in capsys.readouterr().out
    r = json.loads(out.read_text())
    assert r["benchmark"]["version"] == "v1" and r["benchmark"]["clips"] == 2
    assert r["benchmark"]["manifest_sha256"] == _sha(benchmark.benchmark_dir() / "v1.json")
    assert set(r["classes"]) == {"tone", "noise"} and r["clips"]["count"] == 2
    assert r["overall"]["frames"] > 100 and r["overall"]["correct"] > 0.8
    again = tmp_path / "r1.json"
    assert main(["pcms", "evaluate", str(models), "--benchmark", "v1", "--json", str(again)]) == 0
    assert json.loads(again.read_text()) == r
    # the same clips as class folders: the same rates, and no "benchmark" key
    folders = tmp_path / "folders"
    for c in benchmark.load().clips:
        (folders / c["class"]).mkdir(parents=True)
        shutil.copy(root / c["file"], folders / c["class"])
    plain = tmp_path / "plain.json"
    assert main(["pcms", "evaluate", str(models), str(folders), "--json", str(plain)]) == 0
    p = json.loads(plain.read_text())
    assert "benchmark" not in p and p["overall"] == r["overall"]


def test_evaluate_benchmark_refuses_another_build(small, capsys) -> None:
    root, models = small
    clip = root / "tone/test/tone1_00.wav"
    sf.write(str(clip), 0.2 * np.sin(2 * np.pi * 300 * np.arange(32000) / 16000), 16000)
    assert main(["pcms", "evaluate", str(models), "--benchmark"]) == 1
    err = capsys.readouterr().err
    assert str(clip) in err and "differs" in err and "soundmap data prepare" in err
    assert "install pkg-tone=1.0" in err  # the package is another version here
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    with pytest.raises(InputError, match="tone1_00.wav"):
        benchmark.load_clips(benchmark.load())
    clip.unlink()
    with pytest.raises(InputError, match=r"tone1_00.wav \(tone clip of pkg-tone:.*\) is missing"):
        benchmark.verify(benchmark.load())
    (root / "manifest.json").unlink()
    with pytest.raises(InputError, match="not prepared.*soundmap data prepare"):
        benchmark.verify(benchmark.load())


def test_benchmark_bad_requests(small, tmp_path, capsys) -> None:
    root, models = small
    assert main(["pcms", "evaluate", str(models), "--benchmark", "v9"]) == 1
    assert "there is no benchmark 'v9': shipped are v1" in capsys.readouterr().err
    assert main(["pcms", "evaluate", str(models), str(root), "--benchmark"]) == 1
    assert "not both" in capsys.readouterr().err
    assert main(["pcms", "evaluate", str(models)]) == 1
    assert "give DATA_DIR" in capsys.readouterr().err
    with pytest.raises(InputError, match="never rewritten"):
        benchmark.freeze("v1", root=root)
    with pytest.raises(InputError, match="must be v1, v2"):
        benchmark.freeze("version2", root=root)
    with pytest.raises(InputError, match="no source 'pkg:nothing'"):
        benchmark.freeze("v2", root=root, hold_out=["pkg:nothing"])
    bad = benchmark.benchmark_dir() / "v2.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match=r"v2.json is unreadable.*restore it"):
        benchmark.load()  # the newest is v2 now
    bad.write_text(json.dumps({"format": benchmark.FORMAT, "version": "v2", "clips": [
        {"class": "tone", "source": "s", "file": "tone/train/x.wav", "sha256": "0" * 64}]}))
    with pytest.raises(InputError, match=r"v2.json: clip 0 is malformed"):
        benchmark.load("v2")
    assert benchmark.load("v1").version == "v1"  # the others still load
    bad.unlink()
    v1 = benchmark.benchmark_dir() / "v1.json"
    v1.unlink()
    with pytest.raises(InputError, match="no benchmark manifest"):
        benchmark.load()
