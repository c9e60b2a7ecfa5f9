"""`soundmap data prepare` on the executor abstraction (issue #19): the room-condition models'
simulated rooms run serially, on a local pool or on a Dask LocalCluster, and the saved models
are byte-identical; nothing is started when the data is up to date."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from soundmap import library, room_training
from soundmap.commands import data
from soundmap.executors import Executor, LocalExecutor, SerialExecutor

# Three of the library's classes (so rooms of 3 loudspeakers, whose detections separate in 1 s)
CLASSES = ["female_voice", "bell", "dog"]


def _tiny_library(root: Path) -> None:
    """CLASSES with 3 source files each (2, 1.5 and 1 s: one held out for the calibration),
    a class = two tones of its own over a little noise."""
    rng = np.random.default_rng(0)
    clips = []
    for k, label in enumerate(CLASSES):
        d = root / label / "train"
        d.mkdir(parents=True)
        for j, seconds in enumerate((2.0, 1.5, 1.0)):
            t = np.arange(int(seconds * 16000)) / 16000
            x = (0.4 * np.sin(2 * np.pi * (500 + 900 * k) * t)
                 + 0.2 * np.sin(2 * np.pi * (700 + 1300 * k + 40 * j) * t)
                 + 0.02 * rng.standard_normal(len(t)))
            rel = f"{label}/train/s{j}_00.wav"
            sf.write(str(root / rel), (0.9 * x / np.max(np.abs(x))).astype(np.float32), 16000,
                     subtype="PCM_16")
            clips.append({"class": label, "split": "train", "file": rel,
                          "source": f"tiny:{label}/{j}"})
    (root / "manifest.json").write_text(json.dumps({"clips": clips}))


def _train(ex: Executor, out: Path) -> bytes:
    # The room-condition recipe of `data prepare` with 2 + 2 rooms of 1 s (set-up: 24 + 8 of 30)
    cfg = dataclasses.replace(room_training.room_models_config(), room_scenes=2,
                              room_validation_scenes=2)
    with ex:
        data.train_models([(out, cfg)], ex, room_seconds=1.0)
    return out.read_bytes()


def _serial(tmp_path: Path, monkeypatch) -> bytes:
    """The tiny library's room-condition models trained serially (in this process)."""
    from soundmap.pcms import PcmsModelSet

    _tiny_library(tmp_path / "library")
    monkeypatch.setenv("SOUNDMAP_LIBRARY_DIR", str(tmp_path / "library"))
    monkeypatch.setattr(library, "classes", lambda: list(CLASSES))
    serial = _train(SerialExecutor(), tmp_path / "serial.pcms")
    rec = PcmsModelSet.load(tmp_path / "serial.pcms").calibration["room_training"]
    # frames of both room sets reached the models (a room lost or reordered would change them)
    assert sum(rec["fit_frames"].values()) > 0 and sum(rec["validation_frames"].values()) > 0
    return serial


def test_room_models_on_a_local_pool_are_the_serial_bytes(tmp_path: Path, monkeypatch) -> None:
    serial = _serial(tmp_path, monkeypatch)
    assert _train(LocalExecutor(2), tmp_path / "local.pcms") == serial


def test_room_models_on_a_dask_local_cluster_are_the_serial_bytes(tmp_path: Path,
                                                                  monkeypatch) -> None:
    pytest.importorskip("distributed", reason="the batch extra (dask.distributed) is missing")
    from soundmap.executors import DaskExecutor

    serial = _serial(tmp_path, monkeypatch)
    assert _train(DaskExecutor(None, 2), tmp_path / "dask.pcms") == serial


def test_prepare_starts_no_executor_when_up_to_date(monkeypatch, capsys) -> None:
    """The set-up's `data prepare` on prepared data: no pool, no cluster (not even Dask's)."""
    from soundmap import executors
    from soundmap.cli import main

    def refuse(*a, **k):
        raise AssertionError("an executor was made with nothing to train")

    monkeypatch.setattr(library, "is_prepared", lambda root=None: True)
    monkeypatch.setattr(library, "prepare", lambda **k: {"clips": [{}], "classes": ["a"],
                                                         "synthesized_classes": []})
    monkeypatch.setattr(data, "models_to_train", lambda force=False: [])
    monkeypatch.setattr(executors, "make_executor", refuse)
    monkeypatch.setattr(executors, "SerialExecutor", refuse)
    assert main(["data", "prepare", "--executor", "dask", "--workers", "4"]) == 0
    assert "(up to date)" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["--address", "tcp://127.0.0.1:1"], "--address needs --executor dask"),
    (["--workers", "0"], "--workers must be >= 1"),
])
def test_prepare_refuses_bad_executor_options(argv, message, monkeypatch, capsys) -> None:
    from soundmap.cli import main

    monkeypatch.setattr(library, "prepare", lambda **k: pytest.fail("prepared anyway"))
    assert main(["data", "prepare", *argv]) == 1
    assert message in capsys.readouterr().err


def test_prepare_executor_kinds() -> None:
    assert isinstance(data.prepare_executor("local", 1), SerialExecutor)
    with data.prepare_executor("local", 2) as ex:
        assert isinstance(ex, LocalExecutor) and ex.workers == 2
    assert list(SerialExecutor().map(abs, [-1, 2, -3])) == [1, 2, 3]
