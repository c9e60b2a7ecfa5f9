"""Live input (issue #17): microphone blocks from PortAudio (``sounddevice``) or a file replayed at
real-time pace go through one callback into a ring buffer; the main thread takes hops from it
and pushes them through ``Pipeline.push`` — the same hops, so the same map, as ``run``.

* :class:`RingBuffer`: fixed capacity; a block that does not fit is dropped *and counted*
  (``overruns``, ``dropped_samples``), never silently, and replaced by as much silence so
  later audio keeps its times. Each block carries its capture time.
* :class:`Replay`: a thread calling the capture callback with the file's blocks at their due
  times (``speed`` x real time), exactly as PortAudio would.
* :func:`run_live`: the consumer loop; per hop it measures capture -> map latency (from the
  capture of the hop's last sample to the map update that includes it).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from soundmap.errors import InputError

PORTAUDIO_HELP = ("live input needs PortAudio and the sounddevice package: install them with "
                  "`sudo apt-get install libportaudio2` and `.venv/bin/pip install sounddevice` "
                  "(or `pip install 'soundmap[live]'`; tools/setup.sh does both); "
                  "`soundmap live --replay REC.wav` works without them")


class RingBuffer:
    """(channels, capacity) float32 ring of captured samples with their capture times.

    A block that does not fit is not stored: it is counted (``overruns``, ``dropped_samples``)
    and stands in the queue as that many samples of silence, so the audio after it keeps its
    times (the map sees a marked gap, as ``run --bag`` fills recorder gaps)."""

    def __init__(self, channels: int, capacity: int):
        self.channels = channels
        self.capacity = capacity
        self._buf = np.zeros((channels, capacity), np.float32)
        self._head = 0  # ring index of the oldest stored sample
        self._stored = 0  # samples in the ring
        # the queue, oldest first: [kind "data" | "gap", samples left, capture time]
        self._segments: deque[list] = deque()
        self._pending = 0  # samples queued (stored + silence)
        self._cond = threading.Condition()
        self.overruns = 0
        self.dropped_samples = 0
        self.gaps: list[tuple[int, int]] = []  # (sample index, samples) of silence put in
        self._queued_total = 0
        self.closed = False

    def write(self, block: np.ndarray, captured: float) -> bool:
        """Called by the capture callback: (channels, n) samples captured at ``captured``
        (perf_counter seconds, the time of the block's last sample). False = dropped."""
        n = block.shape[1]
        with self._cond:
            fits = self._stored + n <= self.capacity
            if not fits:
                self.overruns += 1
                self.dropped_samples += n
                self.gaps.append((self._queued_total, n))
                if self._segments and self._segments[-1][0] == "gap":
                    self._segments[-1][1] += n
                    self._segments[-1][2] = captured
                else:
                    self._segments.append(["gap", n, captured])
            else:
                a = (self._head + self._stored) % self.capacity
                first = min(n, self.capacity - a)
                self._buf[:, a:a + first] = block[:, :first]
                if first < n:
                    self._buf[:, :n - first] = block[:, first:]
                self._stored += n
                self._segments.append(["data", n, captured])
            self._pending += n
            self._queued_total += n
            self._cond.notify()
        return fits

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()

    def read(self, n: int, timeout: float = 0.2) -> tuple[np.ndarray, float] | None:
        """Wait (at most ``timeout`` s) for n samples; (samples, capture time of the last
        one), or None if they are not there (yet, or ever: closed)."""
        with self._cond:
            end = time.perf_counter() + timeout
            while self._pending < n and not self.closed:
                left = end - time.perf_counter()
                if left <= 0:
                    return None
                self._cond.wait(left)
            if self._pending < n:
                return None
            out = np.zeros((self.channels, n), np.float32)
            got = 0
            captured = 0.0
            while got < n:
                seg = self._segments[0]
                take = min(seg[1], n - got)
                if seg[0] == "data":
                    a = self._head
                    first = min(take, self.capacity - a)
                    out[:, got:got + first] = self._buf[:, a:a + first]
                    if first < take:
                        out[:, got + first:got + take] = self._buf[:, :take - first]
                    self._head = (self._head + take) % self.capacity
                    self._stored -= take
                got += take
                seg[1] -= take
                captured = seg[2]
                if seg[1] == 0:
                    self._segments.popleft()
            self._pending -= n
            return out, captured

    @property
    def backlog(self) -> int:
        """Samples queued (stored and silence) and not read yet."""
        with self._cond:
            return self._pending


class Replay:
    """Feeds (channels, N) samples to ``callback(block, captured)`` in blocks of ``block``
    samples at their due times: block k is delivered at start + (k + 1) * block / (fs *
    speed), when its last sample would have been captured."""

    def __init__(self, samples: np.ndarray, fs: int, callback: Callable[[np.ndarray, float], None],
                 *, block: int = 512, speed: float = 1.0):
        if speed <= 0:
            raise InputError(f"--speed must be positive, got {speed}")
        self.samples, self.fs, self.callback = samples, fs, callback
        self.block, self.speed = block, speed
        self.late_s = 0.0  # how far behind its due time the worst delivery was
        self._thread = threading.Thread(target=self._run, name="soundmap-replay", daemon=True)
        self.done = threading.Event()
        self._stop = threading.Event()

    def stop(self) -> None:
        """End the replay early (the consumer stopped, e.g. --duration)."""
        self._stop.set()

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        start = time.perf_counter()
        n = self.samples.shape[1]
        try:
            for k, a in enumerate(range(0, n, self.block)):
                due = start + (k + 1) * self.block / (self.fs * self.speed)
                wait = due - time.perf_counter()
                if wait > 0 and self._stop.wait(wait):
                    break
                if self._stop.is_set():
                    break
                now = time.perf_counter()
                self.late_s = max(self.late_s, now - due)
                self.callback(self.samples[:, a:a + self.block], now)
        finally:
            self.done.set()

    def join(self) -> None:
        self._thread.join()


def open_device(device, channels: int, fs: int, block: int,
                callback: Callable[[np.ndarray, float], None], status_counter: list[int]):
    """A started sounddevice.InputStream calling ``callback`` per block (InputError with what
    to install when PortAudio or sounddevice is missing)."""
    try:
        import sounddevice as sd
    except (ImportError, OSError) as e:
        raise InputError(f"{PORTAUDIO_HELP} ({e})") from e

    def cb(indata, frames, _time, status) -> None:
        if status and status.input_overflow:
            status_counter[0] += 1  # PortAudio's own overflows: counted as overruns too
        callback(np.ascontiguousarray(indata.T, np.float32), time.perf_counter())

    try:
        dev = int(device) if device is not None and str(device).isdigit() else device
        stream = sd.InputStream(device=dev, channels=channels, samplerate=fs, blocksize=block,
                                dtype="float32", callback=cb)
        stream.start()
    except Exception as e:  # PortAudioError, ValueError: bad device or channel count
        raise InputError(f"audio device {device!r}: cannot capture {channels} channels at {fs} "
                         f"Hz ({e}); list devices with `python -m sounddevice`") from e
    return stream


@dataclass
class LiveStats:
    """What a live run measured."""

    hops: int = 0
    latencies_s: list[float] = field(default_factory=list)
    overruns: int = 0
    dropped_samples: int = 0
    device_overflows: int = 0
    max_backlog_hops: float = 0.0
    wall_s: float = 0.0
    audio_s: float = 0.0
    speed: float = 1.0
    hop_s: float = 0.032
    replay_late_s: float = 0.0
    fs: int = 16000
    gaps: list[tuple[int, int]] = field(default_factory=list)  # (sample, samples) of silence
    interrupted: bool = False

    def median_ms(self) -> float:
        return float(np.median(self.latencies_s) * 1000) if self.latencies_s else float("nan")

    def p99_ms(self) -> float:
        return float(np.percentile(self.latencies_s, 99) * 1000) if self.latencies_s else \
            float("nan")

    @property
    def kept_up(self) -> bool:
        """No block dropped, and the backlog never grew past one second of audio."""
        return (self.overruns == 0 and self.device_overflows == 0
                and self.max_backlog_hops * self.hop_s <= 1.0)

    def lines(self) -> list[str]:
        hop_ms = self.hop_s * 1000
        return [
            f"{self.hops} hops ({self.audio_s:.1f} s of audio) in {self.wall_s:.1f} s at "
            f"--speed {self.speed:g}",
            f"capture -> map latency per hop: median {self.median_ms():.1f} ms "
            f"({self.median_ms() / hop_ms:.2f} hops), p99 {self.p99_ms():.1f} ms "
            f"({self.p99_ms() / hop_ms:.2f} hops), max "
            f"{max(self.latencies_s, default=float('nan')) * 1000:.1f} ms",
            f"overruns: {self.overruns} blocks dropped ({self.dropped_samples} samples, "
            f"{self.dropped_samples / self.fs:.2f} s, mapped as silence), "
            f"device overflows: {self.device_overflows}, largest backlog "
            f"{self.max_backlog_hops:.1f} hops",
            f"kept up: {'yes' if self.kept_up else 'NO'}",
        ]

    def json(self) -> dict:
        return {"hops": self.hops, "audio_s": self.audio_s, "wall_s": self.wall_s,
                "speed": self.speed, "latency_median_ms": self.median_ms(),
                "latency_p99_ms": self.p99_ms(),
                "latency_max_ms": max(self.latencies_s, default=float("nan")) * 1000,
                "overruns": self.overruns, "dropped_samples": self.dropped_samples,
                "gaps": [{"t": a / self.fs, "seconds": n / self.fs} for a, n in self.gaps],
                "device_overflows": self.device_overflows,
                "max_backlog_hops": self.max_backlog_hops, "kept_up": self.kept_up}


def source_table(sources: list[dict], t: float) -> str:
    """The live terminal table of the map's sources (map.json ``sources`` entries)."""
    lines = [f"t = {t:7.2f} s   {len(sources)} sources",
             f"{'id':>4s}  {'label':16s} {'kind':9s} {'x / bearing':>18s}  {'last heard':>10s}"]
    for s in sources:
        if s["kind"] == "position":
            where = f"({s['x']:6.2f}, {s['y']:6.2f}) m"
        else:
            where = f"{np.degrees(s['bearing']):7.1f} deg"
        lines.append(f"{s['id']:4d}  {s['label']:16s} {s['kind']:9s} {where:>18s}  "
                     f"{t - s['last_seen']:8.1f} s ago")
    return "\n".join(lines)


def run_live(pipe, ring: RingBuffer, *, fs: int, hop: int, speed: float = 1.0,
             producer_done: Callable[[], bool], on_refresh: Callable[[float], None] | None = None,
             refresh_s: float = 2.0, max_seconds: float | None = None,
             stop_on_interrupt: bool = False) -> LiveStats:
    """Take hops from the ring and push them through the pipeline until the producer is done
    and the ring is drained (or ``max_seconds`` of audio; or Ctrl-C with
    ``stop_on_interrupt``). ``on_refresh(t)`` every ``refresh_s`` seconds of audio (terminal
    table, map.png)."""
    stats = LiveStats(speed=speed, hop_s=hop / fs, fs=fs)
    t0 = time.perf_counter()
    try:
        _consume(pipe, ring, stats, hop, fs, producer_done, on_refresh, refresh_s, max_seconds)
    except KeyboardInterrupt:
        if not stop_on_interrupt:
            raise
        stats.interrupted = True
    stats.wall_s = time.perf_counter() - t0
    stats.audio_s = stats.hops * hop / fs
    stats.overruns, stats.dropped_samples = ring.overruns, ring.dropped_samples
    stats.gaps = list(ring.gaps)
    return stats


def _consume(pipe, ring, stats, hop, fs, producer_done, on_refresh, refresh_s,
             max_seconds) -> None:
    next_refresh = refresh_s
    while True:
        if max_seconds is not None and stats.hops * hop >= max_seconds * fs:
            break
        got = ring.read(hop)
        if got is None:
            if producer_done():
                break
            continue
        samples, captured = got
        fo = pipe.push(samples)
        if fo is not None:  # the map now includes this hop
            stats.latencies_s.append(time.perf_counter() - captured)
        stats.hops += 1
        stats.max_backlog_hops = max(stats.max_backlog_hops, ring.backlog / hop)
        if fo is not None and on_refresh is not None and fo.t >= next_refresh:
            on_refresh(fo.t)
            next_refresh += refresh_s
