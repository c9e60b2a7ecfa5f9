"""Channel health (issue #12): per-microphone monitoring over a sliding window, so one bad
channel does not spoil DSBF for all of them.

Every frame, on the newest hop of each channel:
- level: the channel's power, averaged over ``window`` seconds, against the median channel.
  ``dead_db`` below it is a dead (or unplugged) mic, ``noisy_db`` above it a noisy one. At a
  loudspeaker 1 m away the 0.5-m array's mics differ by < 3 dB, so both gates are far from
  what a healthy array shows.
- clipping: the share of samples within 0.1 % of the hop's own peak. A natural signal has one
  such sample per hop (0.2 %); a clipped one has flat tops. Scale-free: clipping well below full
  scale (a saturated preamp) is seen too.
- delay: every few frames, the cross-spectrum of each mic with the beam of the *other* mics
  steered at the frame's strongest detection (DSBF's far-field model, its delays taken out),
  less the frame's smooth delay surface over the array, is averaged over the window; its
  GCC-PHAT peak is the mic's extra delay. More than ``delay_samples`` is a miswired or delayed
  channel (DSBF steers it wrongly). Why each step (measured on intermittent-150..152,
  docs/robustness.md): a beam holding the mic itself pulls the residual toward 0 wherever the
  field is incoherent (reverb, other sources): a 1-sample delay read 0.7-0.8; against the
  others it reads 0.93-1.0. A source 1-2 m away, above or below the array, bends the wavefront
  by up to ~1 sample at the array's rim (healthy mics read up to 0.65 against the
  leave-one-out beam); that bend is smooth over the array (a plane and a curvature term,
  robustly fitted to the frame's per-mic GCC peaks, where a delayed mic is an outlier), so it
  is taken out frame by frame. Frames where fewer than half the mics fit one smooth wavefront
  (several sources at once, reverb) are left out. Healthy mics then read <= 0.15, 1-sample
  delays >= 0.93.
Dead, noisy and delayed channels are excluded (the pipeline rebuilds the front-end, DSBF
steering and MLF's main-lobe model, for the others) and restored once they have looked healthy
for a whole window; clipping is warned about. Every change is an event (health.json).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy import fft as sfft

from soundmap import _core
from soundmap.config import HealthConfig
from soundmap.io.arrays import ArrayGeometry

_EPS = 1e-20


@dataclass
class HealthEvent:
    """One change of a channel's state at time t (s): what it is ('dead', 'noisy', 'delayed',
    'clipped', 'restored'), and the number behind it (dB against the median channel, samples
    of delay, or the clipped share)."""

    t: float
    channel: int
    event: str
    value: float

    def message(self) -> str:
        what = {"dead": f"dead or unplugged ({self.value:+.0f} dB against the median mic)",
                "noisy": f"noisy ({self.value:+.0f} dB against the median mic)",
                "delayed": f"delayed by {self.value:+.1f} samples against the other mics "
                           "(miswired or a buffer slip?)",
                "clipped": f"clipped ({100 * self.value:.0f} % of its samples at its peak)",
                "restored": "healthy again"}[self.event]
        tail = "; excluded from the front-end" if self.event in ("dead", "noisy",
                                                                    "delayed") else ""
        return f"t = {self.t:.1f} s: channel {self.channel} {what}{tail}"

    def json(self) -> dict:
        return asdict(self)


class ChannelHealth:
    """The monitor of one array; update() once per frame with the frame and its detections."""

    def __init__(self, geometry: ArrayGeometry, sample_rate: int, hop: int,
                 config: HealthConfig | None = None):
        self.cfg = config or HealthConfig()
        self.m = geometry.size
        self.fs, self.hop = sample_rate, hop
        frames = max(self.cfg.window * sample_rate / hop, 1.0)
        self._alpha = 1.0 / frames  # exponential average over about one window
        self._window_frames = int(math.ceil(frames))
        self._power = None
        self._clip = np.zeros(self.m)
        self._mics = np.asarray(geometry.mics, float)
        self._cross = None  # (mics, bins) complex, averaged
        self._cross_frames = 0
        self._delay: np.ndarray | None = None
        self._xc = None  # soundmap._core.DelayCross, made for the first frame's length
        self.state = np.array(["ok"] * self.m, dtype=object)
        self._healthy_for = np.zeros(self.m, int)
        self.events: list[HealthEvent] = []
        self._frames = 0

    @property
    def excluded(self) -> list[int]:
        return [i for i in range(self.m) if self.state[i] in ("dead", "noisy", "delayed")]

    def update(self, frame: np.ndarray, t: float, azimuth_deg: float | None
               ) -> list[HealthEvent]:
        """frame: (M, N) float32, its newest hop last; azimuth_deg: the frame's dominant
        detection (robot frame), None when there is none. Returns this frame's events (there
        are checks every ``config.every`` frames: states change over a window, not a frame)."""
        cfg = self.cfg
        hop = frame[:, -self.hop:]
        self._frames += 1
        p = _core.channel_power(hop)  # in C++: the one per-frame cost of the monitor
        self._power = p if self._power is None else \
            self._power + self._alpha * (p - self._power)
        if self._frames % cfg.every:
            return []
        # Once every `every` frames: clipping of this hop, the cross-spectra, the decisions.
        a = np.abs(hop)
        peak = a.max(axis=1)
        at_peak = np.where(peak > 0, (a >= 0.999 * peak[:, None]).sum(axis=1) / self.hop, 0.0)
        self._clip += min(cfg.every * self._alpha, 1.0) * (at_peak - self._clip)
        if azimuth_deg is not None and self._frames % cfg.delay_every == 0:
            self._add_cross(frame, azimuth_deg)
        if self._frames < self._window_frames:
            return []  # judge only after a whole window
        level = 10 * np.log10(self._power + _EPS)
        rel = level - np.median(level)
        if self._frames % (4 * cfg.delay_every) == 0:
            self._delay = self.delays()  # every 2 s: a lasting fault, a slow estimate
        delay = self._delay
        bad = np.full(self.m, "", dtype=object)
        value = np.zeros(self.m)
        # A channel already out must come well inside its gate to return (no flapping).
        st = self.state
        if delay is not None:
            slow = np.abs(delay) > np.where(st == "delayed", 0.5, 1.0) * cfg.delay_samples
            bad[slow], value[slow] = "delayed", delay[slow]
        noisy = rel > cfg.noisy_db - np.where(st == "noisy", 3.0, 0.0)
        dead = rel < -cfg.dead_db + np.where(st == "dead", 6.0, 0.0)
        bad[noisy], value[noisy] = "noisy", rel[noisy]
        bad[dead], value[dead] = "dead", rel[dead]
        clipped = self._clip > cfg.clip_fraction
        out: list[HealthEvent] = []
        for i in np.nonzero((bad != "") | (self.state != "ok") | clipped)[0]:
            st, b = self.state[i], bad[i]
            if b:
                self._healthy_for[i] = 0
                if st != b:
                    self.state[i] = b
                    out.append(HealthEvent(t, int(i), b, float(value[i])))
            elif st in ("dead", "noisy", "delayed"):
                self._healthy_for[i] += cfg.every
                if self._healthy_for[i] >= self._window_frames:
                    self.state[i] = "ok"
                    out.append(HealthEvent(t, int(i), "restored", 0.0))
            elif clipped[i] and st == "ok":
                self.state[i] = "clipped"
                out.append(HealthEvent(t, int(i), "clipped", float(self._clip[i])))
            elif st == "clipped" and not clipped[i]:
                self.state[i] = "ok"
                out.append(HealthEvent(t, int(i), "restored", 0.0))
        self.events.extend(out)
        return out

    def _add_cross(self, frame: np.ndarray, azimuth_deg: float) -> None:
        """This frame's PHAT cross-spectrum of every mic with the beam of the other mics steered
        at the dominant direction (delay-and-sum, DSBF's far-field model), less the frame's
        smooth delay surface over the array, into the window's average (the arithmetic in C++:
        soundmap/health.hpp DelayCross; the module docstring says why each step). The beam
        stands for the source and attenuates the others, so a mic's residual is its own extra
        delay; the surface (a plane and the curvature along and across the direction, fitted
        robustly to the frame's per-mic GCC peaks, a delayed mic an outlier) is the wavefront's
        bend, taken out of each mic; frames where fewer than half the mics fit one wavefront are
        left out."""
        n = frame.shape[1]
        if self._xc is None or self._n != n:
            self._xc = _core.DelayCross(self._mics, n, self.fs, self.cfg.delay_f_min,
                                        self.cfg.delay_f_max)
            self._k = np.asarray(self._xc.bins)
            self._n = n
        use = np.ones(self.m, bool)  # the beam of the mics in use: a noisy or dead one would
        use[self.excluded] = False   # blur it
        if use.sum() < 3:
            return
        x = self._xc.residual(frame, azimuth_deg, use.tolist())
        if x is None:
            return  # no one wavefront over the array: several sources or reverb, no reference
        self._cross_frames += 1
        if self._cross is None:
            self._cross = x
        else:
            # averaged over delay_window: a delay is a lasting fault, the estimate needs frames
            # (a plain mean until there are that many: the first frame weighs no more)
            rate = self.cfg.delay_every * self.hop / (self.cfg.delay_window * self.fs)
            self._cross += min(max(rate, 1.0 / self._cross_frames), 1.0) * (x - self._cross)

    def delays(self) -> np.ndarray | None:
        """Each channel's extra delay against the beam (samples, median channel 0), or None
        before delay_window's worth of frames with a dominant source."""
        full_window = self.cfg.delay_window * self.fs / (self.cfg.delay_every * self.hop)
        if self._cross is None or self._cross_frames < full_window:
            return None  # not before a whole window of frames with a dominant source
        # GCC-PHAT of the averaged residual cross-spectrum: a residual e^{-j 2 pi k d / n}
        # peaks at lag d (whole samples here, then refined by the phase slope).
        n, k = self._n, self._k.astype(float)
        d = _gcc(self._cross, self._k, n).argmax(axis=1)
        d = np.where(d > n // 2, d - n, d).astype(float)
        # Refine by the phase slope left after the GCC lag, weighted by the averaged
        # coherence |C_k| (bins where the beam does not hold the source average out).
        c = self._cross * np.exp(2j * np.pi * k[None, :] * d[:, None] / n)
        w = np.abs(c)
        d = d - (w * k * np.angle(c)).sum(axis=1) / ((w * k * k).sum(axis=1) + _EPS) * n / (
            2 * np.pi)
        return d - np.median(d)


def _gcc(cross: np.ndarray, k: np.ndarray, n: int) -> np.ndarray:
    """GCC-PHAT (mics, n lags) of cross-spectra given on the rfft bins k of an n-point frame."""
    full = np.zeros((cross.shape[0], n // 2 + 1), np.complex64)
    full[:, k] = cross
    return sfft.irfft(full, n, axis=1)
