"""Training augmentation (soundmap.augment, issue #16 check 3): each perturbation does what its
range says on a signal whose answer is known, the copies are seeded, and augmentation that is
off leaves the models exactly as they were."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from soundmap import augment as aug
from soundmap.config import PcmsConfig
from soundmap.pcms import PcmsModelSet

FS = 16000


def _peak_hz(x: np.ndarray) -> float:
    f = np.fft.rfftfreq(len(x), 1 / FS)
    return float(f[np.argmax(np.abs(np.fft.rfft(x * np.hanning(len(x)))))])


def _tone(hz: float, seconds: float = 2.0) -> np.ndarray:
    return np.sin(2 * np.pi * hz * np.arange(int(seconds * FS)) / FS)


def test_pitch_shift_moves_a_tone_by_its_semitones_and_keeps_the_length() -> None:
    x = _tone(1000.0)
    for st in (-2.0, 2.0):
        y = aug.pitch_shift(x, st)
        assert len(y) == len(x)
        assert _peak_hz(y) == pytest.approx(1000 * 2 ** (st / 12), rel=0.01)


def test_stretch_changes_the_length_and_keeps_the_pitch() -> None:
    x = _tone(700.0)
    for rate in (0.85, 1.15):
        y = aug.phase_vocoder(x, rate)
        assert len(y) == pytest.approx(len(x) / rate, abs=2)
        assert _peak_hz(y[FS // 10:-FS // 10]) == pytest.approx(700.0, rel=0.01)
        # the steady tone's level is kept (no comb or gap from the overlap-add)
        assert np.std(y[FS // 4:-FS // 4]) == pytest.approx(np.std(x), rel=0.05)


def test_colour_tilts_per_octave_and_noise_meets_its_snr() -> None:
    rng = np.random.default_rng(0)
    x = rng.standard_normal(4 * FS)
    f = np.fft.rfftfreq(len(x), 1 / FS)

    def band_db(y: np.ndarray, lo: float, hi: float) -> float:
        s = np.abs(np.fft.rfft(y)) ** 2
        return 10 * np.log10(s[(f >= lo) & (f < hi)].mean())

    y = aug.colour(x, 6.0, None)
    # 1 kHz -> 4 kHz is two octaves: +12 dB more than the input's own difference
    d_in = band_db(x, 3800, 4200) - band_db(x, 950, 1050)
    assert band_db(y, 3800, 4200) - band_db(y, 950, 1050) - d_in == pytest.approx(12.0, abs=1.0)
    s = aug.AugmentSettings(noise_min_snr_db=5.0, noise_max_snr_db=5.0)
    tone = _tone(500.0)
    noisy = aug.augment(tone, s, np.random.default_rng(1))
    snr = 10 * np.log10(np.mean(tone**2) / np.mean((noisy - tone) ** 2))
    assert snr == pytest.approx(5.0, abs=0.2)
    g = aug.augment(tone, aug.AugmentSettings(gain_db=6.0), np.random.default_rng(2))
    ratio_db = 20 * np.log10(np.std(g) / np.std(tone))
    assert abs(ratio_db) <= 6.0 + 1e-6 and abs(ratio_db) > 0


def _data() -> tuple[dict[str, list[np.ndarray]], dict[str, list[str]]]:
    rng = np.random.default_rng(3)
    data = {"low": [_tone(f, 1.5) + 0.05 * rng.standard_normal(24000) for f in (300, 320, 340)],
            "high": [_tone(f, 1.5) + 0.05 * rng.standard_normal(24000) for f in (3000, 3200, 3100)]}
    return data, {c: [f"{c}{i}" for i in range(3)] for c in data}


def test_augmentation_off_leaves_models_as_they_were_and_on_is_seeded() -> None:
    data, groups = _data()
    base = PcmsConfig()
    plain = PcmsModelSet.train(data, base, groups=groups)
    # ranges set but no copies, or copies with every range 0: the same models
    for cfg in (dataclasses.replace(base, augment_pitch_semitones=2.0),
                dataclasses.replace(base, augment_copies=2)):
        m = PcmsModelSet.train(data, cfg, groups=groups)
        assert np.array_equal(m.codebooks, plain.codebooks)
        assert np.array_equal(m.thresholds, plain.thresholds)
    on = dataclasses.replace(base, augment_copies=2, augment_pitch_semitones=2.0,
                             augment_noise_max_snr_db=20.0)
    a = PcmsModelSet.train(data, on, groups=groups)
    b = PcmsModelSet.train(data, on, groups=groups)
    assert np.array_equal(a.codebooks, b.codebooks)  # seeded
    assert not np.array_equal(a.codebooks, plain.codebooks)  # and it did something
    assert a.config.augment_copies == 2
