"""Multichannel audio: WAV (any channel count) or FLAC (libsndfile: at most 8 channels per file,
so a 32-channel FLAC recording comes as several files whose channels are stacked in order)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import soundfile as sf

from soundmap.errors import InputError
from soundmap.limits import check_audio_header, check_read_samples


@dataclass
class Audio:
    """samples: (channels, frames) float32; sample_rate in Hz."""

    samples: np.ndarray
    sample_rate: int

    @property
    def channels(self) -> int:
        return int(self.samples.shape[0])

    @property
    def frames(self) -> int:
        return int(self.samples.shape[1])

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
        info = _file_info(p)  # exists, not empty, not truncated, readable, holds samples
        # the whole file is decoded at once (and resampled): its size within the limit first
        out_frames = info.frames if sample_rate is None else max(
            info.frames, -(-info.frames * sample_rate // info.samplerate))
        check_read_samples(str(p), out_frames, info.channels * len(paths))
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
    _check_finite(samples, rate)
    _check_channels(samples.shape[0], channels)
    if sample_rate is not None and rate != sample_rate:
        if not resample:
            raise InputError(f"audio is at {rate} Hz; soundmap runs at {sample_rate} Hz")
        samples = resample_to(samples, rate, sample_rate)
        rate = sample_rate
    return Audio(samples, rate)


CLIP_LEVEL = 0.999  # |sample| at or above this is taken as clipped (full scale is 1)
CLIP_WARN_FRACTION = 0.01  # clipped in more than 1 % of samples: warned
QUIET_PEAK = 1e-4  # a peak below -80 dBFS: the PCMs silence floor (-40 dBFS) hears nothing


@dataclass
class AudioLevels:
    """Running level statistics of a recording, for the plausibility checks (issue #12):
    all-zero input, clipping, a scale far from full scale."""

    samples: int = 0
    peak: float = 0.0
    clipped: int = 0

    def add(self, block: np.ndarray) -> None:
        a = np.abs(block)
        self.samples += a.size
        if a.size:
            self.peak = max(self.peak, float(a.max()))
            self.clipped += int(np.count_nonzero(a >= CLIP_LEVEL))

    def check(self, what: str) -> list[str]:
        """Warnings about what; raises InputError for a recording that is all zeros."""
        if self.samples and self.peak == 0.0:
            raise InputError(f"{what} is all zeros: a muted or unplugged input? Nothing can be "
                             "heard in it")
        out = []
        if self.samples and self.clipped > CLIP_WARN_FRACTION * self.samples:
            out.append(f"{what}: {100 * self.clipped / self.samples:.1f} % of the samples are "
                       "at full scale (clipped): lower the input gain; bearings and labels of "
                       "the loud parts suffer")
        if self.peak > 1.5:
            out.append(f"{what}: samples reach {self.peak:.4g}, far beyond full scale (1.0): "
                       "float audio must be scaled to [-1, 1] (integer units?)")
        elif 0.0 < self.peak < QUIET_PEAK:
            out.append(f"{what}: the loudest sample is {20 * np.log10(self.peak):.0f} dBFS: "
                       "below PCMs' silence floor nothing is identified; is it scaled?")
        return out


class StreamedAudio:
    """A recording read in blocks as the chain goes, so memory does not depend on its length:
    ``frames`` samples per channel at ``sample_rate``, known before reading; ``blocks()`` yields
    consecutive (channels, n) float32 blocks (NaN/Inf refused, naming where); ``levels`` holds
    the statistics of what blocks() has read so far. AudioStream (files) and
    soundmap.io.rosbag.BagAudioStream (a bag's audio topic) are the two kinds."""

    frames: int
    sample_rate: int
    channels: int
    levels: AudioLevels

    @property
    def duration(self) -> float:
        return self.frames / self.sample_rate

    def blocks(self, size: int = 16384) -> Iterator[np.ndarray]:
        raise NotImplementedError


class AudioStream(StreamedAudio):
    """A recording read in blocks, with read_audio's checks, so memory does not depend on its
    length: one file or several (channels stacked in order), at the pipeline's sample rate.
    ``levels`` holds the statistics of what blocks() has read so far."""

    def __init__(self, paths: Sequence[Path], channels: int | None, sample_rate: int):
        self.paths = [Path(p) for p in paths]
        self.sample_rate = sample_rate
        counts = []
        self.frames = -1
        for p in self.paths:
            info = _file_info(p)
            if info.samplerate != sample_rate:
                raise InputError(f"{p} is at {info.samplerate} Hz; soundmap runs at "
                                 f"{sample_rate} Hz (--resample converts it)")
            if self.frames >= 0 and info.frames != self.frames:
                raise InputError(f"{p} has {info.frames} frames but the first file has "
                                 f"{self.frames}")
            self.frames = int(info.frames)
            counts.append(int(info.channels))
        self.channels = sum(counts)
        _check_channels(self.channels, channels)
        self.levels = AudioLevels()

    def blocks(self, size: int = 16384) -> Iterator[np.ndarray]:
        """(channels, <= size) float32 blocks in order; NaN/Inf raise InputError with the
        channel and time of the first one."""
        files = [sf.SoundFile(str(p)) for p in self.paths]
        try:
            start = 0
            while True:
                parts = [f.read(size, dtype="float32", always_2d=True) for f in files]
                n = min(len(x) for x in parts)
                if n == 0:
                    return
                block = np.ascontiguousarray(np.concatenate([x[:n] for x in parts], axis=1).T)
                _check_finite(block, self.sample_rate, start)
                self.levels.add(block)
                start += n
                yield block
        except (RuntimeError, sf.LibsndfileError) as e:
            raise InputError(f"cannot read audio {self.paths[0]}: {e}") from e
        finally:
            for f in files:
                f.close()


def _check_finite(samples: np.ndarray, rate: int, start: int = 0) -> None:
    """NaN/Inf refused, naming the first one's channel, sample and time (samples begin at
    sample `start` of the recording)."""
    bad = ~np.isfinite(samples)
    if bad.any():
        ch, fr = np.argwhere(bad)[0]
        raise InputError(f"audio contains NaN or Inf (first at channel {ch}, sample "
                         f"{start + fr}, t = {(start + fr) / rate:.3f} s)")


def _check_channels(have: int, want: int | None) -> None:
    if want is not None and have != want:
        raise InputError(f"audio has {have} channels but the array has {want} mics; channel i "
                         "must be mic i of the array file")


def _file_info(p: Path):
    if not p.is_file():
        raise InputError(f"audio file {p} does not exist")
    if p.stat().st_size == 0:
        raise InputError(f"audio file {p} is empty (0 bytes)")
    _check_wav_complete(p)
    try:
        info = sf.info(str(p))
    except (RuntimeError, sf.LibsndfileError) as e:
        raise InputError(f"cannot read audio {p}: {e} (WAV or FLAC expected)") from e
    if info.frames == 0:
        raise InputError(f"audio file {p} holds no samples")
    check_audio_header(f"audio file {p}", info.samplerate, info.channels)
    return info


def open_audio(paths: str | Path | Sequence[str | Path], *, channels: int | None = None,
               sample_rate: int = 16000, resample: bool = False) -> Audio | AudioStream:
    """The recording for a run: an AudioStream read in blocks, or, when it must be resampled
    (resample=True and another rate), read whole by read_audio (resampling needs it all)."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    if not paths:
        raise InputError("no audio file given")
    if resample and any(_file_info(Path(p)).samplerate != sample_rate for p in paths):
        return read_audio(paths, channels=channels, sample_rate=sample_rate, resample=True)
    return AudioStream([Path(p) for p in paths], channels, sample_rate)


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
