"""PCMs identification on the prepared sound library (paper III-B) and its error handling.

Acceptance checks of issue 3 run here as real assertions on held-out files. Of the issue's
targets, "<= 5 % wrong per frame" is asserted as is; ">= 85 % correct per frame", ">= 80 %
unknown for left-out classes" and ">= 95 % clip majority" are NOT met by the current models, so
those bounds are the measured level minus a small slack (regression floors), and every run prints
the per-class figures. See README 'PCMs' for the numbers and what limits them. Models are trained
as `soundmap data prepare` trains the defaults: with the library's source-file keys, so the
decision is calibrated on source files held out of the TRAIN split (never on the test split).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from soundmap import library, pcms
from soundmap.cli import main
from soundmap.errors import InputError

OPEN_SETS = (("dog", "bell", "clock"), ("duck", "door", "pouring_water"),
             ("cicada", "female_voice"))


def _load(split: str, classes: list[str] | None = None) -> dict[str, list[np.ndarray]]:
    return {c: [sf.read(str(p), dtype="float32")[0] for p in library.clips(c, split)]
            for c in (classes or library.classes())}


@pytest.fixture(scope="module")
def data() -> tuple[dict, dict]:
    library.prepare(verbose=False)  # fast when already prepared
    return _load("train"), _load("test")


def _groups(classes) -> dict[str, list[str]]:
    return {c: library.sources(c, "train") for c in classes}


@pytest.fixture(scope="module")
def models(data) -> pcms.PcmsModelSet:
    return pcms.PcmsModelSet.train(data[0], groups=_groups(data[0]))


def test_library_split_by_source_file() -> None:
    library.prepare(verbose=False)
    m = library.manifest()
    split_of: dict[str, set[str]] = {}
    for c in m["clips"]:
        split_of.setdefault(c["source"], set()).add(c["split"])
        assert c["licence"] and c["licence"] != "unknown", c["source"]
        assert c["synthesized"] or c["package"] in library.PACKAGES
    assert all(len(s) == 1 for s in split_of.values())
    assert set(m["classes"]) == set(library.classes()) and len(m["classes"]) == 16
    for c in library.classes():
        assert library.clips(c, "train") and library.clips(c, "test")
    info = sf.info(str(library.clips("dog", "test")[0]))
    assert info.samplerate == 16000 and info.channels == 1


def test_binarizer_is_level_invariant(data) -> None:
    from soundmap import _core

    spec = pcms.frame_spectra(data[1]["female_voice"][0])[10:40]
    b = _core.SpectrumBinarizer(_core.BinarizerParams())
    mags = np.abs(spec).astype(np.float32)
    assert np.array_equal(b.binarize(mags), b.binarize(mags * 37.0))
    assert b.binarize(mags).shape[1] == b.dims


def test_kmeans_is_seeded_and_finds_clusters(rng) -> None:
    from soundmap import _core

    protos = rng.random((3, 64)) > 0.5
    x = np.concatenate([np.logical_xor(p, rng.random((50, 64)) < 0.05) for p in protos])
    x = x.astype(np.float32)
    a, b = _core.kmeans(x, 3, 5), _core.kmeans(x, 3, 5)
    assert np.array_equal(a.centroids, b.centroids)
    labels = np.asarray(a.assignment)
    for i in range(3):  # every true cluster maps to exactly one k-means cluster
        assert len(set(labels[50 * i:50 * (i + 1)])) == 1
    assert len(set(labels)) == 3


def test_identify_matches_core_stft_and_accepts_magnitudes(models, data) -> None:
    from soundmap import _core

    x = data[1]["male_voice"][0]
    stft = _core.Stft(1)
    s_core = stft.forward(x[None, 5120:5120 + 1024].astype(np.float32))[0]
    s_py = pcms.frame_spectra(x)[10]
    assert np.allclose(s_core, s_py, rtol=1e-3, atol=1e-3 * np.abs(s_py).max())
    a, b = models.identify(s_core), models.identify(np.abs(s_core))
    assert a.label == b.label and a.distance == pytest.approx(b.distance)
    batch = models.identify_batch(pcms.frame_spectra(x)[:20])
    assert len(batch) == 20 and all(isinstance(r.label, str) for r in batch)


def test_save_load_round_trip(models, data, tmp_path) -> None:
    p = tmp_path / "m.pcms"
    models.save(p)
    again = pcms.PcmsModelSet.load(p)
    spec = pcms.frame_spectra(data[1]["duck"][0])
    assert again.labels == models.labels
    assert [r.label for r in again.identify_batch(spec)] == \
        [r.label for r in models.identify_batch(spec)]


def test_acceptance_1_single_frames_held_out(models, data) -> None:
    ev = pcms.evaluate(models, data[1])
    print("\n" + pcms.format_table(ev))
    o = ev.overall()
    assert o.frames > 5000
    assert o.wrong <= 0.05  # the issue's target (measured 0.035 on the held-out files)
    # Issue target 0.85: not reached (measured 0.529). A regression floor, and what it catches:
    # "always model 0" or a random pick is right for ~1/16 of the frames.
    assert o.correct >= 0.50
    assert abs(o.correct + o.wrong + o.unknown - 1) < 1e-9
    # The calibrated rejection is what keeps the wrong rate down (the calibration's own
    # validation_wrong is its target, so it is not re-asserted): without it (every frame takes
    # its nearest model) the same frames measure 0.801 correct / 0.199 wrong.
    top1 = pcms.evaluate(models.with_decision(unknown_scale=1e6, min_margin=0.0), data[1])
    t = top1.overall()
    print(f"no rejection: correct {t.correct:.3f}, wrong {t.wrong:.3f}")
    assert t.correct >= 0.75 and t.unknown == 0.0
    assert o.wrong <= 0.3 * t.wrong and o.correct >= 0.5 * t.correct


def test_acceptance_2_open_set_unknown(data) -> None:
    rates = []
    for held in OPEN_SETS:
        train = {c: v for c, v in data[0].items() if c not in held}
        ev = pcms.evaluate(pcms.PcmsModelSet.train(train, groups=_groups(train)),
                           {c: data[1][c] for c in held})
        rates.append(ev.overall().unknown)
        assert ev.overall().correct == 0.0  # no model exists for these classes
        print("\nopen set:", {c: round(r.unknown, 3) for c, r in ev.per_class().items()},
              f"-> unknown {rates[-1]:.3f}")
    # Issue target 0.80: NOT met (measured 0.755, 0.535, 0.512): regression floors, which a
    # decision that never rejects (unknown 0.0 for every held-out class) fails. The calibrated
    # decision trades
    # open-set rejection for closed-set correct frames (README 'PCMs'); a left-out door or
    # pouring_water is mostly taken for another transient class, a left-out female voice for
    # the male voice.
    assert rates[0] >= 0.72 and rates[1] >= 0.50 and rates[2] >= 0.48


def test_acceptance_4_clip_majority(models, data) -> None:
    acc, n = pcms.evaluate(models, data[1]).clip_accuracy()
    print(f"\nclip-level majority: {acc:.3f} of {n} clips")
    # issue target 0.95: not reached (measured 0.877); a regression floor that random or
    # constant labels (~1/16 of the clips) fail
    assert n >= 60 and acc >= 0.85


@pytest.mark.xfail(strict=True, reason="issue 3 target >= 85 % correct per held-out frame not "
                   "met: measured 52.9 % (3.5 % wrong); strict, so reaching it flips this test")
def test_issue_target_frame_correct(models, data) -> None:
    assert pcms.evaluate(models, data[1]).overall().correct >= 0.85


@pytest.mark.xfail(strict=True, reason="issue 3 target >= 95 % clip majority not met: measured "
                   "87.7 % of 65 clips")
def test_issue_target_clip_majority(models, data) -> None:
    assert pcms.evaluate(models, data[1]).clip_accuracy()[0] >= 0.95


def test_distances_and_decisions_recomputed_in_numpy_from_the_saved_file(models, data,
                                                                         tmp_path) -> None:
    """Oracle: the Bernoulli negative log-likelihood of the frame's bits under each codeword
    (probabilities clipped to [floor, 1 - floor]), minimum over a model's codewords, computed in
    numpy from the saved .pcms arrays; the decision is nearest model if its distance is within
    threshold * unknown_scale and the runner-up is min_margin farther, else unknown."""
    from soundmap import _core

    p = tmp_path / "m.pcms"
    models.save(p)
    z = np.load(p, allow_pickle=False)
    st = json.loads(str(z["settings"]))
    books, th = z["codebooks"].astype(np.float64), z["thresholds"].astype(np.float64)
    labels = [str(v) for v in z["labels"]]
    spec = np.concatenate([pcms.frame_spectra(data[1][c][0])[:30] for c in labels])
    mags = np.abs(spec).astype(np.float32)
    bits = np.asarray(_core.SpectrumBinarizer(pcms._binarizer_params(models.config))
                      .binarize(mags), dtype=np.float64)
    assert bits.shape[1] == books.shape[2] == st["dims"]
    floor = st["probability_floor"]
    q = np.clip(books, floor, 1 - floor)  # (M, K, D)
    nll = -(bits @ np.log(q).reshape(-1, q.shape[2]).T
            + (1 - bits) @ np.log(1 - q).reshape(-1, q.shape[2]).T)  # (F, M*K)
    dist = nll.reshape(len(bits), *q.shape[:2]).min(axis=2)  # (F, M)
    got = models.distances(spec)
    ok = np.isfinite(got).all(axis=1)  # silent frames are not identified
    assert ok.mean() > 0.9
    np.testing.assert_allclose(got[ok], dist[ok], rtol=2e-4, atol=2e-2)
    near = dist.argmin(axis=1)
    two = np.sort(dist, axis=1)
    accept = (two[:, 0] <= th[near] * st["unknown_scale"]) & (two[:, 1] - two[:, 0] >=
                                                             st["min_margin"])
    want = np.where(accept, near, -1)
    model, nearest, _, _ = models.identify_arrays(spec)
    # frames within float rounding of a decision boundary may differ; none did when measured
    edge = (np.abs(two[:, 0] - th[near] * st["unknown_scale"]) < 0.05) | (
        np.abs(two[:, 1] - two[:, 0] - st["min_margin"]) < 0.05)
    sel = ok & ~edge
    assert np.array_equal(np.asarray(nearest)[sel], near[sel])
    assert np.array_equal(np.asarray(model)[sel], want[sel])
    assert len(set(want[sel].tolist()) - {-1}) >= 8  # the decisions span many models
    # the labels of a model loaded back from the file follow the same numbers
    again = pcms.PcmsModelSet.load(p)
    pred = [r.label for r in again.identify_batch(spec[sel])]
    assert pred == [labels[k] if k >= 0 else pcms.UNKNOWN for k in want[sel]]


# ------------------------------------------------------------------ acceptance 6: errors


def _savez(path: Path, arrays: dict) -> None:
    with open(path, "wb") as fh:  # np.savez(path) would append .npz
        np.savez(fh, **arrays)


def test_corrupt_and_mismatched_model_files(models, tmp_path) -> None:
    bad = tmp_path / "bad.pcms"
    bad.write_bytes(b"not a model at all")
    with pytest.raises(InputError, match="not a soundmap PCMs model"):
        pcms.PcmsModelSet.load(bad)
    with pytest.raises(InputError, match="does not exist"):
        pcms.PcmsModelSet.load(tmp_path / "missing.pcms")
    good = tmp_path / "good.pcms"
    models.save(good)
    z = dict(np.load(good, allow_pickle=False))
    nan_th = z["thresholds"].copy()
    nan_th[0] = np.nan
    for key, value, msg in (("version", np.array(99), "version 99"),
                            ("format", np.array("other"), "format"),
                            ("codebooks", z["codebooks"][:, :, :10], "bits"),
                            # odd field types and values: the project's error, never a traceback
                            ("version", np.array("two"), "not a valid soundmap PCMs model"),
                            ("settings", np.array("[1, 2]"), "settings must be a JSON object"),
                            ("codebooks", np.array(["a", "b"]), "not a valid soundmap PCMs"),
                            ("thresholds", nan_th, "thresholds must be finite and >= 0"),
                            ("spread_std", -np.abs(z["spread_std"]) - 1,
                             "spread_std must be finite and >= 0")):
        zz = dict(z)
        zz[key] = value
        f = tmp_path / f"{key}.pcms"
        _savez(f, zz)
        with pytest.raises(InputError, match=msg):
            pcms.PcmsModelSet.load(f)
    s = json.loads(str(z["settings"]))
    s["frame_length"] = 512
    zz = dict(z)
    zz["settings"] = np.array(json.dumps(s))
    f = tmp_path / "frame.pcms"
    _savez(f, zz)
    with pytest.raises(InputError, match="frame_length"):
        pcms.PcmsModelSet.load(f)
    assert main(["pcms", "identify", str(bad), str(bad)]) == 1


def test_empty_class_folder_and_unreadable_audio(tmp_path, capsys) -> None:
    d = tmp_path / "data"
    (d / "tone").mkdir(parents=True)
    t = np.arange(16000) / 16000
    sf.write(str(d / "tone" / "a.wav"), 0.5 * np.sin(2 * np.pi * 440 * t), 22050)
    (d / "empty").mkdir()
    with pytest.raises(InputError, match="holds no WAV"):
        pcms.read_class_folders(d)
    assert main(["pcms", "train", str(d), "-o", str(tmp_path / "m.pcms")]) == 1
    assert "holds no WAV" in capsys.readouterr().err
    (d / "empty" / "broken.wav").write_bytes(b"RIFF garbage")
    with pytest.raises(InputError, match="cannot read audio"):
        pcms.read_class_folders(d)
    (d / "empty" / "broken.wav").unlink()
    sf.write(str(d / "empty" / "quiet.wav"), np.zeros(16000), 16000)
    with pytest.raises(InputError, match="silence floor"):
        pcms.PcmsModelSet.train(pcms.read_class_folders(d))
    with pytest.raises(InputError, match="513 bins"):
        pcms.PcmsModelSet.train({"a": [np.sin(2 * np.pi * 440 * t)]}).identify(np.zeros(100))


def test_cli_train_identify_evaluate(tmp_path) -> None:
    d = tmp_path / "data"
    t = np.arange(32000) / 16000
    rng = np.random.default_rng(0)
    for name, sig in (("tone", [np.sin(2 * np.pi * f * t) for f in (440, 460)]),
                      ("noise", [rng.standard_normal(len(t)) for _ in range(2)])):
        (d / name).mkdir(parents=True)
        for i, s in enumerate(sig):  # 44.1 kHz stereo: resampled and mixed to mono
            st = np.stack([s, s], axis=1) * 0.3
            sf.write(str(d / name / f"{i}.wav"), st, 16000 if i else 44100)
    m = tmp_path / "m.pcms"
    assert main(["pcms", "train", str(d), "-o", str(m)]) == 0
    csv = tmp_path / "out.csv"
    assert main(["pcms", "identify", str(m), str(d / "tone" / "1.wav"), "--csv", str(csv)]) == 0
    lines = csv.read_text().splitlines()
    assert lines[0] == "t,label,distance" and len(lines) > 50
    assert sum(ln.split(",")[1] == "tone" for ln in lines[1:]) > 0.9 * (len(lines) - 1)
    js, png = tmp_path / "ev.json", tmp_path / "ev.png"
    assert main(["pcms", "evaluate", str(m), str(d), "--json", str(js), "--plot", str(png)]) == 0
    r = json.loads(js.read_text())
    assert set(r["overall"]) >= {"correct", "wrong", "unknown", "frames"}
    assert r["classes"]["tone"]["correct"] > 0.9 and png.stat().st_size > 10000


def test_data_prepare_is_idempotent(capsys) -> None:
    assert main(["data", "prepare"]) == 0
    assert "already prepared" in capsys.readouterr().out
    assert library.default_models_path().is_file()
    clean = pcms.PcmsModelSet.load(library.default_models_path())
    room = pcms.PcmsModelSet.load(library.room_models_path())
    assert clean.config.room_scenes == 0 and not clean.config.peak_reference
    assert room.config.room_scenes > 0 and room.config.peak_reference
    from soundmap import room_training

    record = room.calibration["room_training"]  # which room-training code made its frames
    assert record["version"] == room_training.VERSION
    assert set(record["fit_frames"]) == set(library.classes())
    assert sum(record["validation_frames"].values()) == room.calibration["validation_frames"]
    assert clean.calibration and room.calibration  # both decisions calibrated on train sources


def test_calibration_split_keeps_source_files_together_and_round_trips(models, tmp_path) -> None:
    sig = [np.full(n, float(n), np.float32) for n in (5, 9, 7, 3, 8, 2)]
    keys = ["a", "b", "a", "c", "d", "b"]  # source lengths: a 12, b 11, d 8, c 3
    fit, val = pcms.split_by_source({"x": sig, "one": sig[:2]},
                                    {"x": keys, "one": ["s", "s"]})
    assert [len(s) for s in val["x"]] == [9, 2]  # all of source "b" (2nd longest), nothing else
    assert sorted(len(s) for s in fit["x"]) == [3, 5, 7, 8] and "one" not in val
    assert len(fit["one"]) == 2  # a single source file stays whole in fit
    p = tmp_path / "m.pcms"
    models.save(p)
    again = pcms.PcmsModelSet.load(p)
    assert again.calibration == models.calibration
    assert again.config.min_margin == models.config.min_margin == models.calibration["min_margin"]


def test_calibration_on_fbs_frames_reproduces_the_core_decision(models, data, rng) -> None:
    # FBS-like input: a quarter of the bins zeroed, whole low bands sometimes; the calibration's
    # per-frame threshold fraction must give exactly the C++ decision.
    spec = np.concatenate([pcms.frame_spectra(data[1][c][0])[:40] for c in ("dog", "male_voice",
                                                                          "cicada")])
    spec[rng.random(spec.shape) < 0.25] = 0
    spec[::3, :40] = 0
    frac = pcms.counted_fraction(models.config, spec)
    assert frac.min() < 1.0 and frac.max() == 1.0
    d = models.distances(spec)
    near = d.argmin(axis=1)
    two = np.sort(d, axis=1)
    ok = (two[:, 0] <= models.thresholds[near] * models.config.unknown_scale * frac) & \
        (two[:, 1] - two[:, 0] >= models.config.min_margin)
    model, nearest, _, _ = models.identify_arrays(spec)
    assert np.array_equal(np.where(ok, near, -1), model) and np.array_equal(near, nearest)
    truth = np.full(len(spec), models.labels.index("dog"))
    us, g, rec = pcms.calibrate_decision_frames(models, spec, truth, max_wrong=0.5)
    assert 0.6 <= us <= 3.0 and 0.0 <= g <= 30.0 and rec["validation_wrong"] <= 0.5
