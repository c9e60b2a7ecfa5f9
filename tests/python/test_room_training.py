"""Room-condition PCMs training (soundmap.room_training) and the peak-referenced binarizer."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from soundmap import pcms, room_training
from soundmap.config import PcmsConfig
from soundmap.sim import Scenario

FS = 16000
LEVELS = (-30.0, -20.0, -12.0, -6.0, -3.0)


def _tone(f0: float, seconds: float, rng: np.random.Generator) -> np.ndarray:
    t = np.arange(int(seconds * FS)) / FS
    x = sum(np.sin(2 * np.pi * h * f0 * t) / h for h in range(1, 6))
    return (0.3 * x + 0.01 * rng.standard_normal(len(t))).astype(np.float32)


def test_peak_reference_bits_ignore_a_raised_noise_floor() -> None:
    """Pink-ish noise 25 dB under a harmonic tone moves the mean-referenced code, not the
    peak-referenced one: the room condition the room models are made for."""
    rng = np.random.default_rng(3)
    x = _tone(440.0, 1.0, rng)
    noise = np.cumsum(rng.standard_normal(len(x))).astype(np.float32)
    noise -= np.convolve(noise, np.ones(64) / 64, mode="same")  # drop the DC drift
    noise *= np.std(x) / np.std(noise) * 10 ** (-25 / 20)
    clean, noisy = pcms.frame_spectra(x)[5:25], pcms.frame_spectra(x + noise)[5:25]
    from soundmap import _core

    def flips(cfg: PcmsConfig) -> float:
        b = _core.SpectrumBinarizer(pcms._binarizer_params(cfg))
        a = np.asarray(b.binarize(np.abs(clean).astype(np.float32)))
        c = np.asarray(b.binarize(np.abs(noisy).astype(np.float32)))
        return float(np.mean(a != c))

    mean_ref = flips(PcmsConfig())
    peak_ref = flips(PcmsConfig(peak_reference=True, levels_db=(-25, -20, -15, -10, -5)))
    assert peak_ref < 0.02 and mean_ref > 2 * peak_ref, (mean_ref, peak_ref)


def test_peak_reference_refuses_levels_at_or_above_the_peak() -> None:
    with pytest.raises(pcms.InputError, match="below 0 dB"):
        pcms.PcmsModelSet(["a"], np.full((1, 15, 255), 0.5, np.float32), np.ones(1, np.float32),
                          np.ones(1, np.float32), np.ones(1, np.float32),
                          PcmsConfig(peak_reference=True))


def test_unmarginalized_missing_bands_read_as_zero_bits() -> None:
    cfg = PcmsConfig(peak_reference=True, marginalize_missing=False, levels_db=LEVELS)
    from soundmap import _core

    b = _core.SpectrumBinarizer(pcms._binarizer_params(cfg))
    mag = np.ones((1, pcms.BINS), np.float32)
    mag[0, 200:] = 0.0  # FBS gave the upper bins to another source
    bits = np.asarray(b.binarize(mag))[0]
    n_bands = cfg.bands
    levels = bits[: n_bands * len(cfg.levels_db)].reshape(len(cfg.levels_db), n_bands)
    hi = np.array(b.centres) > 200 * FS / 1024 + 200  # bands well above the cut
    assert levels[:, hi].sum() == 0 and levels[:, ~hi].sum() > 0
    assert np.all(pcms.counted_fraction(cfg, mag) == 1.0)  # nothing marginalized


def test_training_scene_is_a_valid_scenario_cycling_the_classes(tmp_path) -> None:
    files = {c: tmp_path / f"{c}.wav" for c in ("a", "b", "c", "d")}
    for f in files.values():
        f.write_bytes(b"")  # the loader only checks that the files exist
    firsts = []
    for i in range(4):
        d = room_training.scene(i, 0, files)
        scn = Scenario.from_dict(d, base_dir=tmp_path)
        labels = [s.label for s in scn.speakers]
        assert len(set(labels)) == len(labels) >= 3
        assert all(abs(s.position[1]) > 1.0 for s in scn.speakers)
        firsts.append(labels[0])
    assert sorted(firsts) == ["a", "b", "c", "d"]  # every class leads one room
    assert room_training.scene(2, 0, files) == room_training.scene(2, 0, files)  # seeded


def _band_noise(lo: float, hi: float, seconds: float, rng: np.random.Generator) -> np.ndarray:
    from scipy.signal import butter, sosfilt

    sos = butter(4, [lo, hi], btype="band", fs=FS, output="sos")
    return (0.3 * sosfilt(sos, rng.standard_normal(int(seconds * FS)))).astype(np.float32)


BANDS = {"low": (600.0, 1400.0), "mid": (1200.0, 2400.0), "high": (2000.0, 4000.0)}


@pytest.fixture(scope="module")
def room_frames() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    clips = {k: [_band_noise(lo, hi, 3.0, rng)] for k, (lo, hi) in BANDS.items()}
    # one short room keeps the test quick
    return room_training.collect(clips, scenes=1, seed=0, workers=1, seconds=6.0)


def test_collect_labels_separated_detections_of_each_loudspeaker(room_frames) -> None:
    assert set(room_frames) == set(BANDS)
    f = np.arange(pcms.BINS) * FS / 1024
    for label, mags in room_frames.items():
        assert mags.ndim == 2 and mags.shape[1] == pcms.BINS and len(mags) > 20, label
        assert np.all(np.isfinite(mags)) and mags.min() >= 0
        # Each loudspeaker's separated spectra carry its own band: the power centroid lies in it.
        lo, hi = BANDS[label]
        p = mags.astype(np.float64) ** 2
        centroid = (p * f).sum(axis=1) / p.sum(axis=1)
        assert lo - 200 < np.median(centroid) < hi + 200, (label, np.median(centroid))


def _rates(m: pcms.PcmsModelSet, frames: dict[str, np.ndarray]) -> tuple[float, float]:
    got = m.identify_batch(np.concatenate(list(frames.values())))
    truth = [k for k, v in frames.items() for _ in range(len(v))]
    right = np.mean([g.label == t for g, t in zip(got, truth, strict=True)])
    wrong = np.mean([g.label not in (t, pcms.UNKNOWN) for g, t in zip(got, truth, strict=True)])
    return float(right), float(wrong)


def test_train_with_room_frames_and_calibration_on_them(room_frames) -> None:
    """Fit on the first half of each loudspeaker's room frames, calibrate on the second half
    (2 frames apart: neighbouring frames overlap by half), score on another room (seed 1) that
    neither saw: no frame scored is a training or calibration frame or overlaps one."""
    rng = np.random.default_rng(1)
    clips = {k: [_band_noise(lo, hi, 2.0, rng)] for k, (lo, hi) in BANDS.items()}
    cfg = PcmsConfig(peak_reference=True, marginalize_missing=False, f_min=200.0, f_max=6000.0,
                     bands=40, levels_db=LEVELS)
    fit = {k: v[: len(v) // 2] for k, v in room_frames.items()}
    cal = {k: v[len(v) // 2 + 2:] for k, v in room_frames.items()}
    m = pcms.PcmsModelSet.train(clips, cfg, frames=fit, validation_frames=cal)
    assert m.calibration and m.calibration["validation_frames"] == sum(map(len, cal.values()))
    rng0 = np.random.default_rng(0)  # the same loudspeaker signals, played in another room
    sig = {k: [_band_noise(lo, hi, 3.0, rng0)] for k, (lo, hi) in BANDS.items()}
    other = room_training.collect(sig, scenes=1, seed=1, workers=1, seconds=5.0)
    assert sum(map(len, other.values())) > 100
    right, wrong = _rates(m, other)
    # measured 0.901 right / 0.010 wrong (202 frames); the clean-only models get 0.0 right here,
    # so a training that ignored the room frames fails
    assert right > 0.75 and wrong <= 0.05, (right, wrong)
    assert _rates(pcms.PcmsModelSet.train(clips, cfg), other)[0] < right - 0.4
    with pytest.raises(pcms.InputError, match="no training clips"):
        pcms.PcmsModelSet.train(clips, dataclasses.replace(cfg, calibrate_max_wrong=0),
                                frames={"other": cal["low"]})


def test_identification_layer_does_not_simulate_rooms_itself() -> None:
    """PcmsModelSet.train (identify layer) refuses room_scenes without the rooms' frames and
    names the recipe that simulates them (room_training.train_models, datasets layer)."""
    from soundmap import InputError

    rng = np.random.default_rng(0)
    clips = {"a": [rng.standard_normal(16000).astype(np.float32) * 0.1]}
    cfg = dataclasses.replace(PcmsConfig(), room_scenes=2, calibrate_max_wrong=0.0)
    with pytest.raises(InputError, match=r"room_scenes = 2 .*room_training\.train_models"):
        pcms.PcmsModelSet.train(clips, cfg)
    plain = room_training.train_models(clips, dataclasses.replace(cfg, room_scenes=0))
    assert plain.labels == ["a"] and "room_training" not in (plain.calibration or {})
