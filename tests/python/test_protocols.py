"""The paper's protocol (VI-C, issue #16): each recording cut in half in time, the first half
trains, the second half plays."""

from __future__ import annotations

import json

import numpy as np
import pytest
import soundfile as sf

from soundmap import library
from soundmap.errors import InputError
from soundmap.protocols import (
    GAP_S,
    MIN_HALF_S,
    _recordings,
    paper_scenario,
    paper_split,
    training_clips,
)
from soundmap.sim import Scenario


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    library.prepare(verbose=False)
    return paper_split(tmp_path_factory.mktemp("paper") / "split")


def test_every_recording_is_cut_once_at_its_middle(split):
    meta = json.loads((split / "split.json").read_text())
    assert meta["protocol"].startswith("paper VI-C")
    rows = meta["recordings"]
    assert {r["class"] for r in rows} == set(library.classes())
    fs = library.SAMPLE_RATE
    for label in ("dog", "female_voice", "clock"):
        recs = _recordings(label, library.manifest())
        mine = [r for r in rows if r["class"] == label]
        assert [r["source"] for r in mine] == [k for k, _ in recs]
        clips, groups = training_clips(split)
        assert groups[label] == [k for k, _ in recs]
        play, _ = sf.read(str(split / label / "play.wav"), dtype="float32")
        at = 0
        for (_key, x), first, r in zip(recs, clips[label], mine, strict=True):
            half = len(x) // 2
            if half < int(MIN_HALF_S * fs):  # too short to halve: it only trains
                assert len(first) == len(x) and r["play_s"] == 0.0
                continue
            # the training half is the recording's first half, the played part its second
            assert len(first) == half and r["train_s"] == round(half / fs, 3)
            assert np.allclose(first, x[:half], atol=1 / 32768)
            second = play[at:at + len(x) - half]
            assert np.allclose(second, x[half:], atol=1 / 32768)
            at += len(x) - half + int(GAP_S * fs)
        assert at - int(GAP_S * fs) == len(play)  # nothing else is played


def test_the_split_is_reused_and_the_scenario_plays_the_second_halves(split):
    stamp = (split / "split.json").stat().st_mtime_ns
    assert paper_split(split) == split and (split / "split.json").stat().st_mtime_ns == stamp
    scn = paper_scenario(Scenario.load("paper-mapping"), split)
    assert all(sp.sound == (split / sp.label / "play.wav").resolve() for sp in scn.speakers)
    assert Scenario.load("paper-mapping").speakers[0].sound is None  # the original is untouched
    own = Scenario.from_dict({"name": "x", "duration": 2.0, "map": "paper_room",
                              "room": {"size": [18.0, 10.0, 3.0], "origin": [-9.0, -5.0, 0.0]},
                              "speakers": [{"id": 1, "position": [0.0, 0.0, 1.0],
                                            "sound": str(split / "dog" / "play.wav")}],
                              "trajectory": {"kind": "polyline", "waypoints": [[-2, 0], [2, 0]],
                                             "speed": 0.4}})
    with pytest.raises(InputError, match="needs library sounds"):
        paper_scenario(own, split)


def test_demo_refuses_its_own_models_with_the_paper_protocol(tmp_path, capsys):
    from soundmap.cli import main

    out = tmp_path / "out"
    assert main(["demo", "--protocol", "paper", "--models", "default", "--out", str(out)]) == 1
    assert "drop --models" in capsys.readouterr().err
    assert not out.exists()
