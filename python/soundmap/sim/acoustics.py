"""Room acoustics for the simulator: image-source RIRs on pyroomacoustics' own builder, a calibrated
diffuse late tail, diffuse-field coherence and the Schroeder RT20 (paper VI-A: RT20 = 150 ms).

Why a hybrid: the paper's 10 x 18 x 3 m room has RT20 = 150 ms, which Sabine cannot reach
(absorption > 1) and which a pure image-source shoebox does not reproduce either: with the Eyring
absorption the sparse, non-diffuse ISM decay is dominated by slow grazing horizontal paths
(measured RT20 0.31-0.44 s for Eyring's a = 0.667), and with near-total absorption RT20 scatters
0.08-0.22 s with position. So the early part is pyroomacoustics' exact image-source model (order 3
by default, Eyring absorption) and the late part is a diffuse Gaussian tail with the statistical
energy envelope e(t) = 4 pi c / (V fs) 10^(-6 t / T) (each image contributes 1/r^2, images fill a
shell at 4 pi r^2 dr / V), weighted by the fraction of images the truncated ISM lacks at that
distance. T is solved so that the RT20 measured on the simulator's own RIRs hits the target.
The tail is spatially coherent across the array like a diffuse field (sinc coherence) and, being
a room property, independent of the robot pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pyroomacoustics as pra
from scipy import fft as sfft

from soundmap.errors import InputError

C_SOUND = 343.0  # m/s, as pyroomacoustics
FDL = 81  # pyroomacoustics' fractional-delay length (constants 'frac_delay_length')


def schroeder_rt20(h: np.ndarray, fs: int) -> float:
    """RT20 (s) of one impulse response: Schroeder backward integration, line fit -5..-25 dB,
    extrapolated to 60 dB. NaN if the decay never reaches -25 dB."""
    e = np.cumsum(np.asarray(h, dtype=float)[::-1] ** 2)[::-1]
    if e[0] <= 0:
        return float("nan")
    with np.errstate(divide="ignore"):
        db = 10 * np.log10(e / e[0])
    below5 = np.nonzero(db <= -5.0)[0]
    below25 = np.nonzero(db <= -25.0)[0]
    if not len(below25) or not len(below5):
        return float("nan")
    i5, i25 = int(below5[0]), int(below25[0])
    if i25 - i5 < 3:
        return float("nan")
    t = np.arange(i5, i25) / fs
    slope = np.polyfit(t, db[i5:i25], 1)[0]
    return float(-60.0 / slope) if slope < 0 else float("nan")


def eyring_absorption(t60: float, volume: float, surface: float) -> float:
    """Uniform energy absorption giving T60 by Eyring's formula (always < 1, unlike Sabine)."""
    return float(1.0 - math.exp(-0.161 * volume / (surface * t60)))


def diffuse_mixing(mics: np.ndarray, nfft: int, fs: int) -> np.ndarray:
    """(nfft//2+1, M, M) real float32 matrices A_f with A_f A_f^T ~ sinc coherence of a spherically
    isotropic field: Gamma_ij(f) = sin(k d_ij) / (k d_ij). Unit diagonal keeps channel power."""
    d = np.linalg.norm(mics[:, None, :] - mics[None, :, :], axis=-1)
    f = np.arange(nfft // 2 + 1) * fs / nfft
    gam = np.sinc(2.0 * f[:, None, None] * d[None] / C_SOUND)
    # Cholesky of (Gamma + eps I) / (1 + eps): smooth in f, 100x faster than batched eigh; the
    # eps = 1e-4 floor is an incoherent part 40 dB down (Gamma is near rank 1 at low f).
    eps = 1e-4
    chol = np.linalg.cholesky((gam + eps * np.eye(len(mics))) / (1.0 + eps))
    return chol.astype(np.float32)  # real: Gamma is real symmetric


def coherent_noise(mix: np.ndarray, n_samples: int, rng: np.random.Generator,
                   shape: np.ndarray | None = None) -> np.ndarray:
    """(M, n_samples) Gaussian noise with the per-bin mixing ``mix`` (from diffuse_mixing with the
    same nfft) applied in 50%-overlap sqrt-Hann frames; ``shape`` (bins,) scales amplitude."""
    nb, m, _ = mix.shape
    nfft = 2 * (nb - 1)
    hop = nfft // 2
    win = np.sqrt(np.hanning(nfft + 1)[:-1]).astype(np.float32)  # periodic; win^2 sums to 1
    n_frames = n_samples // hop + 2
    total = (n_frames + 1) * hop
    white = rng.standard_normal((m, total), dtype=np.float32)
    out = np.zeros((m, total), dtype=np.float32)
    amp = mix if shape is None else mix * shape[:, None, None].astype(np.float32)
    amp = np.ascontiguousarray(amp, dtype=np.float32)
    chunk = 64  # frames per pass: small enough to stay in cache (7x faster than 512)
    for f0 in range(0, n_frames, chunk):
        idx = np.arange(f0, min(n_frames, f0 + chunk))
        pos = idx[:, None] * hop + np.arange(nfft)[None, :]  # (F, nfft)
        spec = sfft.rfft(white[:, pos] * win, axis=-1)  # (M, F, bins) complex64
        # the mixing is real, so mix real and imaginary parts in one real sgemm per bin
        ri = np.ascontiguousarray(spec.transpose(2, 0, 1)).view(np.float32)  # (bins, M, 2F)
        mixed = np.matmul(amp, ri).view(np.complex64)  # (bins, M, F)
        y = sfft.irfft(np.ascontiguousarray(mixed.transpose(1, 2, 0)), n=nfft, axis=-1) * win
        for j, i in enumerate(idx):
            out[:, i * hop:i * hop + nfft] += y[:, j]
    return out[:, hop:hop + n_samples]


@dataclass
class ReverbModel:
    """The room's reverberation: ISM absorption/order and the late-tail decay T (s)."""

    absorption: float
    max_order: int
    tail_t60: float | None  # None = pure image-source model
    early_distance: float | None = None  # m; hybrid keeps images with |image - source| <= this
    rt20_s: float = float("nan")  # measured on the simulator's RIRs (mean over probes)
    rt20_range: tuple[float, float] = (float("nan"), float("nan"))


class ShoeboxAcoustics:
    """RIRs of a shoebox room for any receiver positions, reusing the image sources of each
    loudspeaker (in a shoebox they do not depend on the receiver, so a moving array only needs
    distances per pose). Coordinates are pyroomacoustics' ([0, L] box)."""

    def __init__(self, size: np.ndarray, sources: np.ndarray, model: ReverbModel, fs: int,
                 seed: int = 0, highpass: bool = False) -> None:
        self.size = np.asarray(size, dtype=float)
        self.fs = int(fs)
        self.model = model
        self.sources = np.asarray(sources, dtype=float).reshape(-1, 3)
        self.seed = int(seed)
        self.highpass = highpass
        room = pra.ShoeBox(self.size, fs=self.fs, materials=pra.Material(model.absorption),
                           max_order=model.max_order, air_absorption=False)
        for s in self.sources:
            room.add_source(s)
        room.add_microphone(self.size / 2)
        room.image_source_model()
        self.images, self.damping = [], []
        for pos, src in zip(self.sources, room.sources, strict=True):
            keep = np.ones(src.images.shape[1], dtype=bool)
            if model.early_distance is not None:
                # hybrid: specular images only up to the transition distance, the tail after
                keep = np.linalg.norm(src.images - pos[:, None], axis=0) <= model.early_distance
            self.images.append(np.ascontiguousarray(src.images[:, keep]))
            self.damping.append(np.ascontiguousarray(src.damping[0][keep]))
        self.volume = float(np.prod(self.size))
        diag = float(np.linalg.norm(self.size))
        far = max(float(np.max(np.linalg.norm(im - self.size[:, None] / 2, axis=0)))
                  for im in self.images)
        self.ism_length = int(math.ceil((far + diag / 2) / C_SOUND * fs + FDL // 2 + 1)) + 2
        self.tail_env: list[np.ndarray] = []
        if model.tail_t60 is not None:
            self.tail_env = [self._tail_envelope(i) for i in range(len(self.sources))]
        tail_len = max((len(e) for e in self.tail_env), default=0)
        self.length = max(self.ism_length, tail_len)

    # -- late tail -------------------------------------------------------------------------
    def _tail_envelope(self, s: int) -> np.ndarray:
        """Per-sample amplitude of the diffuse tail of source s (time from emission)."""
        t60 = float(self.model.tail_t60)  # type: ignore[arg-type]
        n = int(math.ceil(t60 * 80.0 / 60.0 * self.fs))  # down to -80 dB
        t = np.arange(n) / self.fs
        energy = 4 * np.pi * C_SOUND / (self.volume * self.fs) * 10 ** (-6.0 * t / t60)
        # fraction of the image-source shell that the truncated ISM already holds
        r = t * C_SOUND
        dist = np.linalg.norm(self.images[s] - self.sources[s][:, None], axis=0)
        dist = dist[dist > 1e-6]
        edges = np.append(r, r[-1] + C_SOUND / self.fs)
        have = np.histogram(dist, bins=edges)[0].astype(float)
        expect = 4 * np.pi * r**2 * (C_SOUND / self.fs) / self.volume
        sigma = max(1, int(round(1.5 / (C_SOUND / self.fs))))  # 1.5 m smoothing
        k = np.exp(-0.5 * (np.arange(-3 * sigma, 3 * sigma + 1) / sigma) ** 2)
        have_s = np.convolve(have, k, mode="same")
        expect_s = np.convolve(expect, k, mode="same")
        frac = np.clip(have_s / np.maximum(expect_s, 1e-12), 0.0, 1.0)
        frac[r < 1.0] = 1.0  # no reverberant energy before the first reflections
        return np.sqrt(energy * (1.0 - frac)).astype(np.float32)

    def tails(self, mics_local: np.ndarray, coherent: bool = True) -> np.ndarray:
        """(S, M, length) diffuse tails for an array of the given local geometry, fixed by seed;
        coherent=False gives independent tails (receivers far apart)."""
        m = len(mics_local)
        out = np.zeros((len(self.sources), m, self.length), dtype=np.float32)
        if not self.tail_env:
            return out
        nfft = 1 << int(math.ceil(math.log2(self.length)))
        mix = diffuse_mixing(mics_local, nfft, self.fs) if coherent else None
        for s, env in enumerate(self.tail_env):
            rng = np.random.default_rng([self.seed, 7919, s])
            white = rng.standard_normal((m, nfft))
            if mix is not None:
                spec = sfft.rfft(white, axis=-1).T[:, :, None]  # (bins, M, 1)
                white = sfft.irfft((mix @ spec)[:, :, 0].T, n=nfft, axis=-1)
            noise = white[:, : len(env)]
            out[s, :, : len(env)] = noise * env
        return out

    # -- early part --------------------------------------------------------------------------
    def near_images(self, within: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per source, the images (P, 3) and damping (P,) at most ``within`` m from it (0: the
        direct path only)."""
        out = []
        for s, (img, att) in enumerate(zip(self.images, self.damping, strict=True)):
            near = np.linalg.norm(img - self.sources[s][:, None], axis=0) <= within + 1e-4
            out.append((img[:, near].T.astype(float), att[near].astype(float)))
        return out

    def ism_rirs(self, mics: np.ndarray, direct: bool = True,
                 exclude_within: float = 0.0) -> np.ndarray:
        """(S, M, length) float32 image-source RIRs to mics (M, 3): pyroomacoustics'
        compute_ism_rir (flat absorption, omni, no air absorption) with its rir_builder's
        windowed-sinc LUT interpolation re-done vectorised over all mics and sources (the C
        builder costs ~0.2 ms per call in thread-pool set-up alone), zero-padded to length.
        direct=False leaves out the direct path and every image within exclude_within m of its
        source (rendered separately for a moving array, see near_images)."""
        mics = np.asarray(mics, dtype=float).reshape(-1, 3)
        n_s, n_m = len(self.sources), len(mics)
        times, amps, rows = [], [], []
        for s, (img, att) in enumerate(zip(self.images, self.damping, strict=True)):
            if not direct:
                far = np.linalg.norm(img - self.sources[s][:, None], axis=0)
                mirror = far > exclude_within + 1e-4  # float32 images: not an exact 0
                img, att = img[:, mirror], att[mirror]
            dist = np.sqrt(((img[None, :, :] - mics[:, :, None]) ** 2).sum(axis=1))  # (M, K)
            times.append((dist / C_SOUND + (FDL // 2) / self.fs).astype(np.float32).ravel())
            amps.append((att[None, :] / dist).astype(np.float32).ravel())
            rows.append(np.repeat(s * n_m + np.arange(n_m), img.shape[1]))
        out = build_rirs(np.concatenate(times), np.concatenate(amps), np.concatenate(rows),
                         n_s * n_m, self.length, self.fs)
        if self.highpass:
            # pyroomacoustics' optional RIR high-pass (constants rir_hpf_*), zero-phase
            from pyroomacoustics.utilities import design_highpass_filter_sos
            from scipy.signal import sosfiltfilt

            sos = design_highpass_filter_sos(self.fs, pra.constants.get("rir_hpf_fc"),
                                             **pra.constants.get("rir_hpf_kwargs"))
            t_all = np.concatenate(times)
            row_all = np.concatenate(rows)
            t_max = np.full(n_s * n_m, -np.inf)
            np.maximum.at(t_max, row_all, t_all.astype(np.float64))
            for i in range(n_s * n_m):  # on each RIR's own length, as compute_rir does
                n_i = int(math.ceil(t_max[i] * self.fs + FDL // 2 + 1)) + 1
                out[i, :n_i] = sosfiltfilt(sos, out[i, :n_i])
                out[i, n_i:] = 0.0
        return out.reshape(n_s, n_m, self.length)


def _sinc_lut(fdl: int, gran: int) -> tuple[np.ndarray, np.ndarray]:
    """pyroomacoustics' float32 sinc table and Hann window (libroom rir_builder.cpp)."""
    fdl2 = (fdl - 1) // 2
    size = (fdl + 2) * gran
    steps = np.full(size, np.float32(1.0) / np.float32(gran), dtype=np.float32)
    steps[0] = np.float32(-fdl2 - 1)
    n = np.add.accumulate(steps, dtype=np.float32)  # the C loop's running 'n += delta'
    with np.errstate(invalid="ignore", divide="ignore"):
        pn = np.float32(np.pi) * n
        lut = np.where(n == 0, np.float32(1.0), np.sin(pn) / pn).astype(np.float32)
    k = np.arange(fdl, dtype=np.float32)
    hann = (np.float32(0.5) - np.float32(0.5) * np.cos(np.float32(np.pi) * 2 * k /
                                                         np.float32(fdl - 1))).astype(np.float32)
    return lut, hann


_LUT: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}


def build_rirs(times: np.ndarray, amps: np.ndarray, rows: np.ndarray, n_rows: int,
               length: int, fs: int) -> np.ndarray:
    """(n_rows, length) float32 RIRs: each arrival (time s, amplitude, row) is a Hann-windowed
    fractional-delay sinc of FDL taps, exactly pyroomacoustics' rir_builder arithmetic."""
    gran = int(pra.constants.get("sinc_lut_granularity"))
    if (FDL, gran) not in _LUT:
        _LUT[(FDL, gran)] = _sinc_lut(FDL, gran)
    lut, hann = _LUT[(FDL, gran)]
    fdl2 = (FDL - 1) // 2
    sf = np.float32(fs) * times.astype(np.float32)
    ip = np.floor(sf)
    fp = sf - ip
    xf = (np.float32(1.0) - fp) * np.float32(gran)
    lo = np.floor(xf)
    x_off = (xf - lo)[:, None]
    k = np.arange(FDL)
    pos = lo.astype(np.int64)[:, None] + k[None, :] * gran
    vals = amps[:, None] * hann[None, :] * (lut[pos] + x_off * (lut[pos + 1] - lut[pos]))
    first = ip.astype(np.int64) - fdl2
    if len(first) and (first.min() < 0 or first.max() + FDL > length):
        raise ValueError("RIR buffer too short for the arrival times")
    idx = (rows.astype(np.int64) * length + first)[:, None] + k[None, :]
    out = np.bincount(idx.ravel(), weights=vals.ravel().astype(np.float64),
                      minlength=n_rows * length)
    return out.astype(np.float32).reshape(n_rows, length)


def probe_points(size: np.ndarray, height: float) -> np.ndarray:
    """Receiver positions used to measure a room's RT20 (5 points spread over the floor)."""
    fr = [(0.5, 0.5), (0.25, 0.3), (0.75, 0.3), (0.25, 0.7), (0.75, 0.7)]
    return np.array([[a * size[0], b * size[1], min(height, size[2] - 0.1)] for a, b in fr])


def measure_rt20(size: np.ndarray, sources: np.ndarray, model: ReverbModel, fs: int,
                 height: float = 0.8, seed: int = 0) -> tuple[float, float, float]:
    """Mean, min, max RT20 over (loudspeakers x probe points) on the simulator's own RIRs."""
    ac = ShoeboxAcoustics(size, sources, model, fs, seed)
    pts = probe_points(np.asarray(size, float), height)
    h = ac.ism_rirs(pts)
    if model.tail_t60 is not None:
        # independent tail realisations per probe (probes are far apart: incoherent)
        h = h + ac.tails(pts, coherent=False)
    vals = np.array([schroeder_rt20(h[s, p], fs) for s in range(h.shape[0])
                     for p in range(h.shape[1])])
    vals = vals[np.isfinite(vals)]
    if not len(vals):
        return float("nan"), float("nan"), float("nan")
    return float(vals.mean()), float(vals.min()), float(vals.max())


def hybrid_order(size: np.ndarray, early_distance: float) -> int:
    """Image order that holds every image within early_distance of the source."""
    return int(min(25, math.ceil(2 * early_distance / float(np.min(size))) + 1))


def calibrate(size: np.ndarray, sources: np.ndarray, target_rt20: float, fs: int, *,
              max_order: int = 3, hybrid: bool = True, early_distance: float = 10.0,
              height: float = 0.8, seed: int = 0) -> ReverbModel:
    """Solve the reverberation so that the RT20 measured on the simulator's RIRs equals the target.

    hybrid: the tail decay T (and the ISM's Eyring absorption for T) is found by bisection on
    log T. Pure ISM: the uniform absorption is bisected instead; if the measured RT20 cannot get
    within 15% of the target an InputError says so (use the hybrid model)."""
    size = np.asarray(size, float)
    vol = float(np.prod(size))
    surf = 2 * float(size[0] * size[1] + size[0] * size[2] + size[1] * size[2])

    def model_for(x: float) -> ReverbModel:
        if hybrid:
            return ReverbModel(eyring_absorption(x, vol, surf), hybrid_order(size, early_distance),
                               x, early_distance)
        return ReverbModel(x, max_order, None)

    def rt(x: float) -> float:
        return measure_rt20(size, sources, model_for(x), fs, height, seed)[0]

    if hybrid:
        lo, hi = math.log(target_rt20 * 0.3), math.log(target_rt20 * 3.0)
        f = lambda u: rt(math.exp(u)) - target_rt20  # noqa: E731 - increasing in u
    else:
        lo, hi = 0.02, 0.999
        f = lambda u: target_rt20 - rt(u)  # noqa: E731 - RT falls as absorption rises
    flo, fhi = f(lo), f(hi)
    best = (abs(flo), lo) if abs(flo) < abs(fhi) else (abs(fhi), hi)
    if np.isfinite(flo) and np.isfinite(fhi) and flo * fhi < 0:
        for _ in range(18):
            mid = 0.5 * (lo + hi)
            fm = f(mid)
            if not np.isfinite(fm):
                break
            best = min(best, (abs(fm), mid))
            if abs(fm) < 0.01 * target_rt20:
                break
            if fm * flo < 0:
                hi = mid
            else:
                lo, flo = mid, fm
    x = math.exp(best[1]) if hybrid else best[1]
    model = model_for(x)
    mean, mn, mx = measure_rt20(size, sources, model, fs, height, seed)
    model.rt20_s, model.rt20_range = mean, (mn, mx)
    if not (abs(mean - target_rt20) <= 0.15 * target_rt20):
        kind = "hybrid ISM + tail" if hybrid else "image-source-only"
        raise InputError(
            f"room.rt20 = {target_rt20} s: the {kind} model reaches only {mean:.3f} s in this "
            "room; use reverb = \"hybrid\" or set room.absorption explicitly")
    return model
