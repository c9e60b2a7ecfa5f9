"""Channel health (issue #12): dead, noisy, delayed and clipped mics are named, bad ones are
left out of a rebuilt front-end and come back when they recover."""

import math

import numpy as np
import pytest

from soundmap import Config
from soundmap.health import ChannelHealth
from soundmap.io import ArrayGeometry

FS, HOP, N = 16000, 512, 1024


def plane_wave(geo: ArrayGeometry, seconds: float, az_deg: float, delays=None, seed=1):
    """White noise arriving from az_deg (far field), channel i delayed by delays[i] samples
    more (fractional, exact by FFT)."""
    n = int(seconds * FS)
    s = np.random.default_rng(seed).normal(0, 0.1, n)
    spec, f = np.fft.rfft(s), np.fft.rfftfreq(n, 1 / FS)
    u = np.array([math.cos(math.radians(az_deg)), math.sin(math.radians(az_deg)), 0.0])
    tau = -(geo.mics @ u) / 343.0 + (np.zeros(geo.size) if delays is None else delays) / FS
    return np.fft.irfft(spec[None] * np.exp(-2j * np.pi * f[None] * tau[:, None]), n
                        ).astype(np.float32)


def near_sources(geo: ArrayGeometry, seconds: float, sources, delays=None, noise=0.1, seed=1):
    """White-noise sources (azimuth deg, range m, height above the array m, rms) as spherical
    waves (1/r), channel i delayed by delays[i] samples more (exact by FFT), plus independent
    noise of rms `noise` on every mic (the incoherent part a room's reverb also adds)."""
    n = int(seconds * FS)
    rng = np.random.default_rng(seed)
    f = np.fft.rfftfreq(n, 1 / FS)
    extra = np.zeros(geo.size) if delays is None else np.asarray(delays, float)
    spec = np.zeros((geo.size, len(f)), complex)
    for az, r, h, rms in sources:
        p = np.array([r * math.cos(math.radians(az)), r * math.sin(math.radians(az)), h])
        dist = np.linalg.norm(geo.mics - p, axis=1)
        tau = (dist - np.linalg.norm(p)) / 343.0 + extra / FS
        spec += np.fft.rfft(rng.normal(0, rms, n))[None] * (np.linalg.norm(p) / dist)[:, None] \
            * np.exp(-2j * np.pi * f[None] * tau[:, None])
    x = np.fft.irfft(spec, n) + rng.normal(0, noise, (geo.size, n))
    return x.astype(np.float32)


def feed(h: ChannelHealth, x: np.ndarray, az: float | None, t0: float = 0.0):
    events = []
    for k in range((x.shape[1] - N) // HOP + 1):
        events += h.update(x[:, k * HOP:k * HOP + N], t0 + (k * HOP + N / 2) / FS, az)
    return events


@pytest.fixture(scope="module")
def geo():
    return ArrayGeometry.load("soundmap32")


def test_delays_are_measured_against_the_beam(geo):
    d = np.zeros(geo.size)
    d[[3, 11]], d[20] = 2.0, -1.0
    h = ChannelHealth(geo, FS, HOP, Config().health)
    events = feed(h, plane_wave(geo, 14.0, 40.0, d), 40.0)
    est = h.delays()
    assert est is not None
    np.testing.assert_allclose(est[[3, 11, 20]], [2.0, 2.0, -1.0], atol=0.05)
    assert np.max(np.abs(np.delete(est, [3, 11, 20]))) < 0.05
    assert {(e.channel, e.event) for e in events} == {(3, "delayed"), (11, "delayed"),
                                                       (20, "delayed")}
    assert sorted(h.excluded) == [3, 11, 20]


def test_one_sample_delay_near_the_array_is_named_on_all_four_mics(geo):
    # A source 1.2 m away, 0.3 m above the array (its wavefront bends by up to ~1 sample over
    # the 0.5-m array), a second source and uncorrelated noise. The earlier estimator (a
    # far-field beam of all mics as the reference) read healthy mics here up to 1.1 samples
    # (6 named) and the 4 delayed ones 0.4-1.25. Healthy mics must stay unnamed, the 4 named.
    sources = [(40.0, 1.2, 0.3, 0.1), (160.0, 2.0, -0.2, 0.07)]
    bad = [0, 8, 16, 24]
    d = np.zeros(geo.size)
    d[bad] = 1.0
    clean = ChannelHealth(geo, FS, HOP, Config().health)
    assert feed(clean, near_sources(geo, 14.0, sources), 40.0) == []
    assert np.max(np.abs(clean.delays())) < 0.25
    h = ChannelHealth(geo, FS, HOP, Config().health)
    events = feed(h, near_sources(geo, 14.0, sources, d), 40.0)
    assert {(e.channel, e.event) for e in events} == {(c, "delayed") for c in bad}
    est = h.delays()
    assert est is not None and np.all(np.abs(est[bad] - 1.0) < 0.15)
    assert np.max(np.abs(np.delete(est, bad))) < 0.25


def test_dead_and_noisy_mics_are_excluded_and_restored(geo):
    cfg = Config().health
    h = ChannelHealth(geo, FS, HOP, cfg)
    x = plane_wave(geo, 4.0, 0.0)
    x[5] = 0.0
    x[9] += np.random.default_rng(2).normal(0, 1.0, x.shape[1]).astype(np.float32)  # +20 dB
    events = feed(h, x, None)
    got = {(e.channel, e.event) for e in events}
    assert got == {(5, "dead"), (9, "noisy")}
    assert "dead or unplugged" in next(e.message() for e in events if e.channel == 5)
    assert sorted(h.excluded) == [5, 9]
    # Both recover: once their averaged level is back inside the gate (the 2-s average of a
    # +20 dB channel takes ~5 s) and has stayed there a whole window, they are restored.
    back = feed(h, plane_wave(geo, 12.0, 0.0, seed=3), None, t0=4.0)
    assert {(e.channel, e.event) for e in back} == {(5, "restored"), (9, "restored")}
    assert h.excluded == []


def test_clipping_below_full_scale_is_named_but_kept(geo):
    h = ChannelHealth(geo, FS, HOP, Config().health)
    x = plane_wave(geo, 3.0, 0.0)
    x = np.clip(x, -0.02, 0.02)  # a saturated preamp: flat tops far below full scale
    events = feed(h, x, None)
    assert {e.event for e in events} == {"clipped"} and len(events) == geo.size
    assert h.excluded == []  # warned, not excluded: clipped mics still carry the phase
    healthy = ChannelHealth(geo, FS, HOP, Config().health)
    assert feed(healthy, plane_wave(geo, 3.0, 0.0), 0.0) == []


def test_pipeline_rebuilds_the_front_end_without_dead_mics(geo):
    from soundmap.io.poses import Poses
    from soundmap.pipeline import GivenPoses, Pipeline
    from soundmap.runner import load_models

    cfg = Config()
    x = plane_wave(geo, 5.0, 30.0)
    x[[0, 8, 16, 24]] = 0.0
    poses = GivenPoses(Poses(np.array([0.0, 10.0]), np.zeros(2), np.zeros(2), np.zeros(2)))
    pipe = Pipeline(geo, load_models(None, cfg), poses, cfg)
    seen = []
    pipe.on_health = seen.append
    rec = pipe.run(x)
    assert sorted(e.channel for e in seen) == [0, 8, 16, 24]
    assert len(pipe.mics_in_use) == 28
    assert sorted({e["channel"] for e in rec.health}) == [0, 8, 16, 24]
    # The source is still found, at its direction, by the 28 healthy mics.
    late = [o.azimuth_deg for o in rec.observations if o.t > 3.0]
    assert late and np.median(np.abs(np.asarray(late) - 30.0)) < 1.0


def test_delay_cross_kernels_match_their_definitions():
    """The delay check's C++ kernels (soundmap/health.hpp DelayCross): the GCC peak is the
    parabola through numpy's irfft at lags -4..4; the smooth surface fit recovers a plane and a
    curvature over the array and leaves a delayed mic out as an outlier."""
    from scipy import fft as sfft

    from soundmap import _core

    geo = ArrayGeometry.load("soundmap32")
    xc = _core.DelayCross(np.asarray(geo.mics, float), N, FS, 500.0, 6000.0)
    k = np.asarray(xc.bins)
    assert k[0] == 32 and k[-1] == 384  # 500 and 6000 Hz at 15.625 Hz per bin
    rng = np.random.default_rng(3)
    cross = np.exp(2j * np.pi * rng.uniform(size=(geo.size, len(k)))).astype(np.complex64)
    lag = rng.uniform(-3.0, 3.0, geo.size)
    cross *= np.exp(-2j * np.pi * k[None] * lag[:, None] / N).astype(np.complex64) * 8
    full = np.zeros((geo.size, N // 2 + 1), np.complex64)
    full[:, k] = cross
    g = sfft.irfft(full, N, axis=1)[:, np.r_[N - 4:N, 0:5]].astype(float)
    j = g.argmax(axis=1)
    rows = np.arange(geo.size)
    y0, y1, y2 = g[rows, np.maximum(j - 1, 0)], g[rows, j], g[rows, np.minimum(j + 1, 8)]
    inner = (j > 0) & (j < 8)
    frac = np.where(inner, 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2 - 1e-20), 0.0)
    expected = j - 4 + np.clip(frac, -0.5, 0.5)
    assert np.allclose(xc.gcc_peaks(cross), expected, atol=1e-4)

    u = np.array([0.6, 0.8])
    a, b = geo.mics[:, :2] @ u, geo.mics[:, :2] @ np.array([-u[1], u[0]])
    bend = 0.8 * a + 0.3 * b + 2.0 * a * a - 1.0 * b * b
    tau = 0.25 + bend
    tau[7] += 1.0  # a delayed mic: an outlier of the fit
    use = [True] * geo.size
    fit = np.asarray(xc.smooth_delays(tau, u[0], u[1], use))
    # the Cauchy weight leaves the outlier a little pull (weight ~0.08 at 1 sample)
    assert np.abs(np.delete(fit - bend, 7)).max() < 0.02
    assert tau[7] - 0.25 - fit[7] > 0.9  # its delay stays in its residual
    scattered = rng.uniform(-2.0, 2.0, geo.size)  # no one wavefront
    assert xc.smooth_delays(scattered, u[0], u[1], use) is None
    assert not np.any(xc.smooth_delays(tau, u[0], u[1], [True] * 9 + [False] * 23))  # < 10 mics
