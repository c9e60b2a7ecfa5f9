"""Multichannel audio: WAV (any channel count) or FLAC (libsndfile: at most 8 channels per file,
so a 32-channel FLAC recording comes as several files whose channels are stacked in order)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import soundfile as sf

from soundmap.errors import InputError


@dataclass
class Audio:
    """samples: (channels, frames) float32; sample_rate in Hz."""

    samples: np.ndarray
    sample_rate: int

    @property
    def channels(self) -> int:
        return int(self.samples.shape[0])

    @property
    def duration(self) -> float:
        return self.samples.shape[1] / self.sample_rate


def read_audio(
    paths: str | Path | Sequence[str | Path],
    *,
    channels: int | None = None,
    sample_rate: int | None = 16000,
    resample: bool = True,
) -> Audio:
    """Read one file or several (channels stacked in the given order).

    channels: required channel count (the array's mic count), checked with a message that
    names both numbers. sample_rate: the pipeline rate; other rates are resampled (polyphase)
    when ``resample`` is true, refused otherwise. NaN/Inf, empty and unreadable files raise
    InputError.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    if not paths:
        raise InputError("no audio file given")
    parts: list[np.ndarray] = []
    rate: int | None = None
    for path in paths:
        p = Path(path)
        if not p.is_file():
            raise InputError(f"audio file {p} does not exist")
        if p.stat().st_size == 0:
            raise InputError(f"audio file {p} is empty (0 bytes)")
        _check_wav_complete(p)
        try:
            data, fs = sf.read(str(p), dtype="float32", always_2d=True)
        except (RuntimeError, sf.LibsndfileError) as e:
            raise InputError(f"cannot read audio {p}: {e} (WAV or FLAC expected)") from e
        if data.shape[0] == 0:
            raise InputError(f"audio file {p} holds no samples")
        if rate is not None and fs != rate:
            raise InputError(f"{p} is at {fs} Hz but the first file is at {rate} Hz")
        if parts and data.shape[0] != parts[0].shape[1]:
            raise InputError(
                f"{p} has {data.shape[0]} frames but the first file has {parts[0].shape[1]}"
            )
        rate = int(fs)
        parts.append(data.T)
    samples = np.ascontiguousarray(np.concatenate(parts, axis=0), dtype=np.float32)
    assert rate is not None
    bad = ~np.isfinite(samples)
    if bad.any():
        ch, fr = np.argwhere(bad)[0]
        raise InputError(
            f"audio contains NaN or Inf (first at channel {ch}, sample {fr}, t = {fr / rate:.3f} s)"
        )
    if channels is not None and samples.shape[0] != channels:
        raise InputError(
            f"audio has {samples.shape[0]} channels but the array has {channels} mics; "
            "channel i must be mic i of the array file"
        )
    if sample_rate is not None and rate != sample_rate:
        if not resample:
            raise InputError(f"audio is at {rate} Hz; soundmap runs at {sample_rate} Hz")
        samples = resample_to(samples, rate, sample_rate)
        rate = sample_rate
    return Audio(samples, rate)


def _check_wav_complete(p: Path) -> None:
    """libsndfile silently shortens a truncated WAV to what is there; compare the header's data
    size with the file instead, so a cut-off copy is an error, not a shorter recording."""
    import struct

    size = p.stat().st_size
    with p.open("rb") as f:
        head = f.read(12)
        if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"WAVE":
            return  # not a plain RIFF/WAVE file (RF64, FLAC...): libsndfile checks those
        pos = 12
        while pos + 8 <= size:
            f.seek(pos)
            cid, n = struct.unpack("<4sI", f.read(8))
            if cid == b"data":
                if pos + 8 + n > size:
                    raise InputError(
                        f"audio file {p} is truncated: its header announces {n} bytes of "
                        f"samples but only {size - pos - 8} are there (incomplete copy?)")
                return
            pos += 8 + n + (n & 1)


def resample_to(samples: np.ndarray, rate: int, target: int) -> np.ndarray:
    """Polyphase resampling along the last axis."""
    from math import gcd

    from scipy.signal import resample_poly

    g = gcd(rate, target)
    return resample_poly(samples, target // g, rate // g, axis=-1).astype(np.float32)


def write_audio(path: str | Path, samples: np.ndarray, sample_rate: int) -> None:
    """Write (channels, frames) samples; WAV for any count (RF64 past 4 GB), FLAC up to 8."""
    p = Path(path)
    samples = np.asarray(samples, dtype=np.float32)
    if samples.ndim == 1:
        samples = samples[None, :]
    if p.suffix.lower() == ".flac" and samples.shape[0] > 8:
        raise InputError(f"{p}: FLAC holds at most 8 channels; write .wav for {samples.shape[0]}")
    peak = float(np.max(np.abs(samples))) if samples.size else 0.0
    if peak > 1.0:
        raise InputError(f"{p}: samples exceed full scale (peak {peak:.2f}); scale them first")
    fmt = "RF64" if p.suffix.lower() == ".wav" and samples.nbytes > 2**32 - 2**20 else None
    sf.write(str(p), samples.T, sample_rate, subtype="FLOAT" if p.suffix.lower() == ".wav"
             else "PCM_24", format=fmt)
