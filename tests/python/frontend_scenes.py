"""Synthetic scenes for the front-end tests and benchmark: pyroomacoustics (free field or a
reverberant shoebox), harmonic / speech-like sources, white sensor noise at a given SNR."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyroomacoustics as pra

from soundmap.io import ArrayGeometry

FS = 16000
ARRAY_HEIGHT = 0.8  # m (robot array centre)


def harmonic(rng: np.random.Generator, seconds: float, f0: float | None = None) -> np.ndarray:
    """Speech-like voiced sound: f0 100-300 Hz with vibrato and a random formant-ish envelope,
    harmonics up to 4 kHz, syllable-rate amplitude modulation."""
    n = int(seconds * FS)
    t = np.arange(n) / FS
    f0 = rng.uniform(110, 290) if f0 is None else f0
    inst = f0 * (1 + 0.02 * np.sin(2 * np.pi * rng.uniform(3, 6) * t + rng.uniform(0, 6)))
    phase = 2 * np.pi * np.cumsum(inst) / FS
    formants = rng.uniform([400, 1000, 2000], [900, 1800, 3200])
    x = np.zeros(n)
    for h in range(1, int(4000 / f0) + 1):
        fh = h * f0
        env = sum(np.exp(-0.5 * ((fh - f) / 250.0) ** 2) for f in formants) + 0.15
        x += env * np.sin(h * phase + rng.uniform(0, 2 * np.pi)) / np.sqrt(h)
    am = 0.6 + 0.4 * np.sin(2 * np.pi * rng.uniform(3, 5) * t + rng.uniform(0, 6))
    x *= am
    return x / np.sqrt(np.mean(x**2))


@dataclass
class Scene:
    samples: np.ndarray  # (M, N) float32
    azimuths: np.ndarray  # deg, robot frame
    onset: int  # first sample where all sources are heard at the array
    images: np.ndarray  # (n_src, M, N): each source's noise-free signal at the mics


def simulate(geo: ArrayGeometry, azimuths_deg, powers_db=None, *, rng: np.random.Generator,
             seconds: float = 0.4, rt60: float | None = None, snr_db: float = 15.0,
             distance: float = 2.5, room=(7.0, 6.0, 3.0)) -> Scene:
    """Sources at `distance` m around an array at the room centre (or free field if rt60 is
    None); each source's level in dB relative (powers_db) at the array centre."""
    az = np.asarray(azimuths_deg, dtype=float)
    pw = np.zeros(len(az)) if powers_db is None else np.asarray(powers_db, dtype=float)
    centre = np.array([room[0] / 2, room[1] / 2, ARRAY_HEIGHT])
    # Small random offset of the array so the geometry relative to the walls varies.
    centre[:2] += rng.uniform(-0.3, 0.3, 2)
    mics = (geo.mics - geo.mics.mean(axis=0) + centre).T
    if rt60 is None:
        r = pra.AnechoicRoom(3, fs=FS)
    else:
        # Eyring (Sabine fails for large rooms at short RT): alpha = 1 - exp(-0.161 V / (S T)).
        v = room[0] * room[1] * room[2]
        s = 2 * (room[0] * room[1] + room[0] * room[2] + room[1] * room[2])
        alpha = 1 - np.exp(-0.161 * v / (s * rt60))
        r = pra.ShoeBox(list(room), fs=FS, materials=pra.Material(float(alpha)), max_order=10)
    for a, p in zip(az, pw, strict=True):
        pos = centre + distance * np.array([np.cos(np.deg2rad(a)), np.sin(np.deg2rad(a)), 0.0])
        sig = harmonic(rng, seconds) * 10 ** (p / 20) * 0.05 * distance
        r.add_source(pos, signal=sig)
    r.add_microphone_array(pra.MicrophoneArray(mics, FS))
    premix = r.simulate(return_premix=True)[:, :, : int(seconds * FS)]
    x = premix.sum(axis=0)
    sig_pow = np.mean(x[:, int(0.05 * FS):] ** 2)
    x = x + rng.standard_normal(x.shape) * np.sqrt(sig_pow / 10 ** (snr_db / 10))
    onset = int((distance / 343.0 + 0.01) * FS) + 40  # + pra's fractional-delay filter
    return Scene(x.astype(np.float32), az, onset, premix.astype(np.float32))


def frames(scene: Scene, count: int, hop: int = 512) -> list[np.ndarray]:
    """Up to `count` single 64-ms frames after the onset."""
    out = []
    start = scene.onset
    while len(out) < count and start + 1024 <= scene.samples.shape[1]:
        out.append(scene.samples[:, start:start + 1024])
        start += hop
    return out


def spread_azimuths(rng: np.random.Generator, n: int, min_sep: float, max_sep: float = 120.0
                    ) -> np.ndarray:
    """n azimuths with consecutive gaps in [min_sep, max_sep] deg (and >= min_sep all round)."""
    while True:
        gaps = rng.uniform(min_sep, max_sep, n - 1)
        if gaps.sum() <= 360.0 - min_sep:
            return (rng.uniform(0, 360) + np.concatenate([[0.0], np.cumsum(gaps)])) % 360.0


def angle_error(a, b) -> np.ndarray:
    return np.abs((np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0)
