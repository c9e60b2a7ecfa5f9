"""Training-data augmentation for PCMs (issue #16 check 3): seeded, perturbed copies of the
training signals, so the codebooks cover how recordings of one class differ (level, microphone
and room colouring, a bigger or smaller animal's pitch, tempo, background noise).

Each augmented copy draws every enabled perturbation at random from its range (``PcmsConfig``
``augment_*``; all off by default, see README 'PCMs' / docs/benchmark.md for what each did):

- gain: +-``augment_gain_db`` dB;
- spectral tilt: +-``augment_tilt_db_per_octave`` dB per octave about 1 kHz;
- random EQ: a smooth curve through independent gains of +-``augment_eq_db`` dB at the octave
  centres 125 Hz ... 8 kHz (linear in log-frequency between them);
- pitch shift: +-``augment_pitch_semitones`` semitones, duration kept (resampling, then the
  phase vocoder back to the original length);
- time stretch: a rate in 1 +- ``augment_stretch`` (phase vocoder: pitch kept);
- additive white noise at an SNR drawn from [``augment_noise_min_snr_db``,
  ``augment_noise_max_snr_db``] dB against the signal's power (off while the maximum is 0).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

SAMPLE_RATE = 16000
_EQ_CENTRES = 125.0 * 2.0 ** np.arange(7)  # 125 Hz ... 8 kHz, octaves
_PV_FRAME, _PV_HOP = 1024, 256  # phase vocoder: 64-ms frames (PCMs' own), 75 % overlap


@dataclass(frozen=True)
class AugmentSettings:
    """The ranges of the perturbations (0: that perturbation off)."""

    gain_db: float = 0.0
    tilt_db_per_octave: float = 0.0
    eq_db: float = 0.0
    pitch_semitones: float = 0.0
    stretch: float = 0.0
    noise_min_snr_db: float = 0.0
    noise_max_snr_db: float = 0.0

    @classmethod
    def from_config(cls, cfg) -> AugmentSettings:
        """From a PcmsConfig: each field is its ``augment_<field>`` key (matched by name)."""
        return cls(**{f.name: getattr(cfg, f"augment_{f.name}") for f in fields(cls)})

    @property
    def active(self) -> bool:
        return any(v > 0 for v in (self.gain_db, self.tilt_db_per_octave, self.eq_db,
                                   self.pitch_semitones, self.stretch, self.noise_max_snr_db))


def phase_vocoder(x: np.ndarray, rate: float) -> np.ndarray:
    """x played ``rate`` times as fast, pitch kept (output length ~ len(x) / rate): the
    classic phase vocoder (STFT magnitudes interpolated between analysis frames, phases
    advanced by each bin's measured instantaneous frequency), Hann windows, overlap-add."""
    x = np.asarray(x, dtype=np.float64)
    if rate == 1.0 or len(x) < _PV_FRAME:
        return x.copy()
    win = np.hanning(_PV_FRAME + 1)[:-1]
    # no zeros in front: the first frame's phases seed every later frame's, and a half-silent
    # first frame would seed an incoherent pattern across the bins of each partial
    pad = np.concatenate([x, np.zeros(_PV_FRAME)])
    n = (len(pad) - _PV_FRAME) // _PV_HOP + 1
    idx = np.arange(_PV_FRAME)[None, :] + _PV_HOP * np.arange(n)[:, None]
    spec = np.fft.rfft(pad[idx] * win, axis=1)
    steps = np.arange(0, n - 1, rate)
    omega = 2 * np.pi * _PV_HOP * np.arange(spec.shape[1]) / _PV_FRAME  # expected advance
    phase = np.angle(spec[0])
    out = np.zeros(len(steps) * _PV_HOP + _PV_FRAME)
    norm = np.zeros_like(out)
    for k, t in enumerate(steps):
        i = int(t)
        frac = t - i
        mag = (1 - frac) * np.abs(spec[i]) + frac * np.abs(spec[i + 1])
        frame = np.fft.irfft(mag * np.exp(1j * phase), _PV_FRAME) * win
        out[k * _PV_HOP:k * _PV_HOP + _PV_FRAME] += frame
        norm[k * _PV_HOP:k * _PV_HOP + _PV_FRAME] += win ** 2
        dphi = np.angle(spec[i + 1]) - np.angle(spec[i]) - omega
        dphi -= 2 * np.pi * np.round(dphi / (2 * np.pi))
        phase = phase + omega + dphi
    out = out / np.maximum(norm, 1e-3)
    return out[:int(round(len(x) / rate))]


def pitch_shift(x: np.ndarray, semitones: float) -> np.ndarray:
    """x shifted by ``semitones``, same length: resampled by 2^(-s/12) (tape speed: pitch
    and tempo), then time-stretched back by the phase vocoder."""
    from scipy.signal import resample

    x = np.asarray(x, dtype=np.float64)
    if semitones == 0 or len(x) < _PV_FRAME:
        return x.copy()
    r = 2.0 ** (semitones / 12.0)
    faster = resample(x, max(_PV_FRAME, int(round(len(x) / r))))  # r times higher, shorter
    y = phase_vocoder(faster, 1.0 / r)  # back to (about) the original length
    return np.pad(y, (0, max(0, len(x) - len(y))))[:len(x)]


def colour(x: np.ndarray, tilt_db_per_octave: float, eq_db: np.ndarray | None) -> np.ndarray:
    """x through a zero-phase filter: a tilt about 1 kHz and an EQ curve (dB at _EQ_CENTRES,
    held flat below the first and above the last centre)."""
    x = np.asarray(x, dtype=np.float64)
    f = np.fft.rfftfreq(len(x), 1.0 / SAMPLE_RATE)
    octaves = np.log2(np.maximum(f, 50.0) / 1000.0)
    db = tilt_db_per_octave * octaves
    if eq_db is not None:
        db = db + np.interp(octaves, np.log2(_EQ_CENTRES / 1000.0), eq_db)
    return np.fft.irfft(np.fft.rfft(x) * 10.0 ** (db / 20.0), len(x))


def augment(x: np.ndarray, s: AugmentSettings, rng: np.random.Generator) -> np.ndarray:
    """One perturbed copy of a mono 16 kHz signal (float32); every enabled perturbation is
    drawn from its range, in the order pitch, tempo, colour, noise, gain."""
    y = np.asarray(x, dtype=np.float64)
    if s.pitch_semitones > 0:
        y = pitch_shift(y, rng.uniform(-s.pitch_semitones, s.pitch_semitones))
    if s.stretch > 0:
        y = phase_vocoder(y, rng.uniform(1.0 - s.stretch, 1.0 + s.stretch))
    if s.tilt_db_per_octave > 0 or s.eq_db > 0:
        tilt = rng.uniform(-s.tilt_db_per_octave, s.tilt_db_per_octave) \
            if s.tilt_db_per_octave > 0 else 0.0
        eq = rng.uniform(-s.eq_db, s.eq_db, len(_EQ_CENTRES)) if s.eq_db > 0 else None
        y = colour(y, tilt, eq)
    if s.noise_max_snr_db > 0:
        snr = rng.uniform(min(s.noise_min_snr_db, s.noise_max_snr_db), s.noise_max_snr_db)
        p = float(np.mean(y ** 2))
        y = y + rng.standard_normal(len(y)) * np.sqrt(p / 10.0 ** (snr / 10.0))
    if s.gain_db > 0:
        y = y * 10.0 ** (rng.uniform(-s.gain_db, s.gain_db) / 20.0)
    return y.astype(np.float32)
