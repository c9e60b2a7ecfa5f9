"""The array front-end (paper III-A, Fig. 1): DSBF spatial spectrum, main-lobe fitting (MLF) and
frequency band selection (FBS) of single 64-ms frames. The work is done in C++
(soundmap._core.FrontEnd); this module validates input and returns dataclasses.

    fe = Frontend(ArrayGeometry.load("soundmap32"))
    result = fe.process(frame)              # frame: (32, 1024) float32, the stream's next
    fe.reset()                              # before the frames of another recording
    for d in result.detections:             # strongest first
        print(d.azimuth_deg, d.power, d.fit_residual)
    results = fe.process_recording(samples)  # (32, N): every full frame, looped in C++
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from soundmap.config import FrontendConfig
from soundmap.config import core_params as core_struct
from soundmap.errors import InputError
from soundmap.io.arrays import ArrayGeometry


@dataclass
class Detection:
    """One point source found by MLF. azimuth_deg: robot frame, counter-clockwise from x,
    0..360. power: DSBF output power toward it (per-bin mean |Y|^2 over the DSBF band, the
    scale of |Stft|^2 of a mono signal at the array centre). fit_residual: normalised misfit of
    the main-lobe model (0 = perfect lobe). peak: fitted height in spatial-spectrum units."""

    azimuth_deg: float
    power: float
    fit_residual: float
    peak: float = 0.0


@dataclass
class SpatialSpectrum:
    """DSBF power over the azimuth grid: power (n_dirs,), band_power (n_bands, n_dirs)."""

    azimuths: np.ndarray
    power: np.ndarray
    band_power: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))


@dataclass
class FrameResult:
    """t: frame centre (s). separated: (n_detections, 513) complex64 FBS spectra, same scale
    as the Stft of a mono signal at the array centre; row i belongs to detections[i].
    background: (n_bands,) the tracked background level MLF tested the peaks against."""

    t: float
    detections: list[Detection]
    separated: np.ndarray
    spectrum: SpatialSpectrum
    background: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))


def core_params(config: FrontendConfig):  # type: ignore[valid-type]  # -> _core.FrontEndParams
    """The C++ parameter block for a FrontendConfig (checked, with messages naming the key)."""
    from soundmap import _core

    c = config
    if c.sample_rate != 16000 or c.frame_length != 1024 or c.hop_length != 512:
        # The shared interface (frames, hop, times) is fixed; say so instead of half-working.
        raise InputError("frontend: soundmap's frames are 1024 samples, hop 512, at 16 kHz "
                         f"(got {c.frame_length}, {c.hop_length}, {c.sample_rate} Hz)")
    if not 0 < c.f_min < c.f_max <= c.sample_rate / 2:
        raise InputError(f"frontend.f_min/f_max must satisfy 0 < f_min < f_max <= "
                         f"{c.sample_rate / 2:.0f} Hz (got {c.f_min}, {c.f_max})")
    n = round(360.0 / c.azimuth_step_deg) if c.azimuth_step_deg > 0 else 0
    if n < 4 or abs(n * c.azimuth_step_deg - 360.0) > 1e-6:
        raise InputError(f"frontend.azimuth_step_deg must divide 360 (got {c.azimuth_step_deg})")
    if c.focus_distance is not None and not c.focus_distance > 0:
        raise InputError("frontend.focus_distance must be > 0 m, or null for far field")
    if not 0.0 <= c.whitening <= 1.0:
        raise InputError(f"frontend.whitening must be in [0, 1] (got {c.whitening})")
    if c.max_sources < 1 or c.subbands < 1 or c.max_candidates < 1:
        raise InputError("frontend.max_sources, subbands and max_candidates must be >= 1")
    if not c.max_fit_residual > 0:
        raise InputError("frontend.max_fit_residual must be > 0")
    methods = _core.spatial_spectrum_methods()
    if c.spatial_spectrum not in methods:
        raise InputError(f"frontend.spatial_spectrum {c.spatial_spectrum!r} is not a method: "
                         f"{', '.join(methods)}")
    return core_struct(c)  # every key of the section into its member; null focus: far field


class Frontend:
    """DSBF + MLF + FBS for one array geometry, configured once (paper defaults)."""

    def __init__(self, geometry: ArrayGeometry, config: FrontendConfig | None = None) -> None:
        from soundmap import _core

        self.geometry = geometry
        self.config = config or FrontendConfig()
        self._core = _core.FrontEnd(geometry.to_core(), core_params(self.config))

    @property
    def mics(self) -> int:
        return self.geometry.size

    @property
    def stft(self):  # -> soundmap._core.Stft
        return self._core.stft

    def _check(self, x: np.ndarray, what: str, min_samples: int) -> np.ndarray:
        x = np.asarray(x)
        if x.ndim != 2:
            raise InputError(f"{what} must be 2-D (mics, samples), got shape {x.shape}")
        if x.shape[0] != self.mics:
            raise InputError(
                f"{what} has {x.shape[0]} channels but array '{self.geometry.name}' has "
                f"{self.mics} mics; channel i must be mic i of the array file")
        if x.shape[1] < min_samples:
            raise InputError(f"{what} has {x.shape[1]} samples; need at least {min_samples} "
                             f"({min_samples / self.config.sample_rate * 1000:.0f} ms)")
        if not np.all(np.isfinite(x)):
            ch, i = np.argwhere(~np.isfinite(x))[0]
            raise InputError(f"{what} contains NaN or Inf (first at channel {ch}, sample {i})")
        return np.ascontiguousarray(x, dtype=np.float32)

    def reset(self) -> None:
        """Forget the background level tracked over frames: the next frame starts a new stream
        (a new recording or scene). process_recording does it itself."""
        self._core.reset()

    def process(self, frame: np.ndarray, t: float = 0.0) -> FrameResult:
        """The next frame (M, 1024) float32 of this stream -> detections, FBS spectra, spatial
        spectrum. MLF tests peaks against the background level tracked over the stream's
        frames (frontend.background_time_constant); reset() between unrelated frames."""
        n = self.config.frame_length
        x = self._check(frame, "frame", n)
        if x.shape[1] != n:
            raise InputError(f"frame must have exactly {n} samples, got {x.shape[1]}")
        return _convert(self._core.process(x, t))

    def process_spectra(self, spectra: np.ndarray, t: float = 0.0) -> FrameResult:
        """Same from precomputed spectra (M, 513) complex64 (Stft.forward of the frame)."""
        s = np.asarray(spectra)
        if s.shape != (self.mics, self.config.frame_length // 2 + 1):
            raise InputError(f"spectra must be ({self.mics}, 513), got {s.shape}")
        return _convert(self._core.process_spectra(s.astype(np.complex64), t))

    def process_recording(self, samples: np.ndarray) -> list[FrameResult]:
        """Every full frame of (M, N) samples: frame i covers [512 i, 512 i + 1024),
        t = (512 i + 512) / 16000 s. The frame loop runs in C++."""
        x = self._check(samples, "recording", self.config.frame_length)
        return [_convert(r) for r in self._core.process_recording(x)]


def _convert(r) -> FrameResult:
    spec = r.spectrum
    return FrameResult(
        t=float(r.t),
        detections=[Detection(float(d.azimuth_deg), float(d.power), float(d.fit_residual),
                              float(d.peak)) for d in r.detections],
        separated=np.asarray(r.separated, dtype=np.complex64).reshape(-1, 513),
        spectrum=SpatialSpectrum(np.asarray(spec.azimuths_deg, dtype=np.float32),
                                 np.asarray(spec.power, dtype=np.float32),
                                 np.asarray(spec.band_power, dtype=np.float32)),
        background=np.asarray(r.background, dtype=np.float32),
    )


def overlap_add(stft, frames: list[np.ndarray], starts: list[int], length: int) -> np.ndarray:
    """Time signal from per-frame spectra (513,) at sample offsets `starts` (Stft.inverse of
    each frame, overlap-added: Hann analysis at hop 512 sums to one)."""
    out = np.zeros(length + 1024, dtype=np.float32)
    for spec, s in zip(frames, starts, strict=True):
        out[s:s + 1024] += np.asarray(stft.inverse(np.asarray(spec, np.complex64)), np.float32)
    return out[:length]
