"""Issue #15, acceptance 2, measured: multi-source static scenes as pyroomacoustics' DOA methods
are usually scored. 2 and 3 static sources (speech, music, noise: real clips of the sound
library, python/soundmap/data/library, with their own pauses), 15 dB SNR, the paper's
10 x 18 x 3 m room at RT 0.15 s (pyroomacoustics shoebox), sources 1.5-3 m from the array, at
least 30 deg apart. Every frame after the sources' onset counts, a source's silent frames too:
- found: (source, frame) pairs with an estimate within 5 deg of the source;
- false: estimates within 5 deg of no source, of all estimates.
soundmap (DSBF > MLF, [frontend] defaults or --config, frames of one scene in order) is compared
in the same run with pyroomacoustics' MUSIC and SRP-PHAT (pra.doa, same 360-point grid, same
700-3000 Hz band) told the true source count, on every --peer-step-th frame (soundmap is
reported on those same frames too). Targets: found >= 88 % (2) / >= 82 % (3), false <= 5 %.

    .venv/bin/python tools/bench_multisource.py [--scenes 4] [--seconds 4] [--seed-offset 0]

The defaults are the acceptance scenes; choose thresholds on others (--seed-offset 100).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "python"))

from frontend_scenes import ARRAY_HEIGHT, FS, angle_error, spread_azimuths  # noqa: E402

LIBRARY = ROOT / "python" / "soundmap" / "data" / "library"
# Speech, music and noise: recorded clips only (the library's synthesized classes left out).
KINDS = {"speech": ("female_voice", "male_voice"), "music": ("classical_music",),
         "noise": ("running_water",)}
ROOM = (10.0, 18.0, 3.0)
RT60 = 0.15
N, HOP = 1024, 512


def clip_signal(rng: np.random.Generator, classes: tuple[str, ...], seconds: float,
                manifest: dict) -> np.ndarray:
    """`seconds` of one kind: library clips of its classes, in random order, end to end (each
    keeps its own pauses), scaled to unit power over the whole signal."""
    import soundfile as sf

    files = [c["file"] for c in manifest["clips"] if c["class"] in classes]
    n = int(seconds * FS)
    parts: list[np.ndarray] = []
    have = 0
    while have < n:
        x, fs = sf.read(LIBRARY / files[int(rng.integers(len(files)))], dtype="float64",
                        always_2d=True)
        if fs != FS:
            raise SystemExit(f"library clips must be {FS} Hz (got {fs}): prepare the library")
        x = x.mean(axis=1)
        if not parts:  # start anywhere in the first clip
            x = x[int(rng.integers(max(1, len(x) // 2))):]
        parts.append(x)
        have += len(x)
    s = np.concatenate(parts)[:n]
    return s / np.sqrt(np.mean(s**2) + 1e-20)


def simulate(geo, signals: list[np.ndarray], azimuths: np.ndarray, distances: np.ndarray,
             rng: np.random.Generator, snr_db: float = 15.0) -> tuple[np.ndarray, int]:
    """The mixture at the array (M, N) float32 and the first frame start after every onset."""
    import pyroomacoustics as pra

    centre = np.array([ROOM[0] / 2, ROOM[1] / 2, ARRAY_HEIGHT])
    centre[:2] += rng.uniform(-0.3, 0.3, 2)
    mics = (geo.mics - geo.mics.mean(axis=0) + centre).T
    v = ROOM[0] * ROOM[1] * ROOM[2]
    s = 2 * (ROOM[0] * ROOM[1] + ROOM[0] * ROOM[2] + ROOM[1] * ROOM[2])
    alpha = 1 - np.exp(-0.161 * v / (s * RT60))  # Eyring (as tests/python/frontend_scenes.py)
    room = pra.ShoeBox(list(ROOM), fs=FS, materials=pra.Material(float(alpha)), max_order=10)
    for sig, a, d in zip(signals, azimuths, distances, strict=True):
        pos = centre + d * np.array([np.cos(np.deg2rad(a)), np.sin(np.deg2rad(a)), 0.0])
        room.add_source(pos, signal=sig * 0.05 * d)  # equal power at the array centre
    room.add_microphone_array(pra.MicrophoneArray(mics, FS))
    n = len(signals[0])
    x = room.simulate(return_premix=True)[:, :, :n].sum(axis=0)
    x = x + rng.standard_normal(x.shape) * np.sqrt(np.mean(x**2) / 10 ** (snr_db / 10))
    onset = int((distances.max() / 343.0 + 0.01) * FS) + 40
    return x.astype(np.float32), onset


def tally(est: np.ndarray, az: np.ndarray) -> np.ndarray:
    """[pairs found, estimates, false estimates] of one frame."""
    if len(est) == 0:
        return np.zeros(3)
    found = sum(bool(angle_error(est, a).min() <= 5.0) for a in az)
    false = sum(bool(angle_error(e, az).min() > 5.0) for e in est)
    return np.array([found, len(est), false], dtype=float)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=4, help="scenes per source count")
    ap.add_argument("--seconds", type=float, default=4.0, help="seconds per scene")
    ap.add_argument("--seed-offset", type=int, default=0,
                    help="first scene seed (0 = the acceptance scenes; tune on others)")
    ap.add_argument("--peer-step", type=int, default=4,
                    help="the pra peers take ~0.2-0.6 s a frame: run them on every n-th frame")
    ap.add_argument("--config", type=Path, help="a soundmap config ([frontend] is used)")
    args = ap.parse_args()
    import pyroomacoustics as pra

    from soundmap.config import Config
    from soundmap.frontend import Frontend
    from soundmap.io import ArrayGeometry

    manifest = json.loads((LIBRARY / "manifest.json").read_text())
    geo = ArrayGeometry.load("soundmap32")
    cfg = Config.load(args.config) if args.config else Config()
    fe = Frontend(geo, cfg.frontend)
    grid = np.deg2rad(np.arange(360.0))
    mics2d = (geo.mics - geo.mics.mean(axis=0))[:, :2].T
    methods = ("soundmap", "soundmap (peer frames)", "pra MUSIC", "pra SRP-PHAT")
    t0 = time.perf_counter()
    kinds_text = ", ".join(f"{k} ({'/'.join(v)})" for k, v in KINDS.items())
    print(f"soundmap32, {ROOM[0]:g} x {ROOM[1]:g} x {ROOM[2]:g} m room, RT {RT60} s, 15 dB SNR, "
          f"{args.scenes} scene(s) of {args.seconds:g} s per source count, seeds from "
          f"{args.seed_offset}; kinds {kinds_text}")
    table: dict[int, dict[str, np.ndarray]] = {}
    for n_src in (2, 3):
        acc = {m: np.zeros(4) for m in methods}  # pairs found, pairs, estimates, false
        for scene in range(args.scenes):
            rng = np.random.default_rng([args.seed_offset + scene, n_src])
            kinds = rng.choice(list(KINDS), size=n_src, replace=False)
            az = spread_azimuths(rng, n_src, 30.0, 120.0)
            dist = rng.uniform(1.5, 3.0, n_src)
            sigs = [clip_signal(rng, KINDS[k], args.seconds, manifest) for k in kinds]
            x, onset = simulate(geo, sigs, az, dist, rng)
            starts = np.arange(onset, x.shape[1] - N + 1, HOP)
            fe.reset()
            peer_frames = set(range(0, len(starts), args.peer_step))
            spectra = {}
            for i, s in enumerate(starts):
                frame = np.ascontiguousarray(x[:, s:s + N])
                est = np.array([d.azimuth_deg for d in fe.process(frame).detections])
                t = tally(est, az)
                acc["soundmap"] += [t[0], n_src, t[1], t[2]]
                if i in peer_frames:
                    acc["soundmap (peer frames)"] += [t[0], n_src, t[1], t[2]]
                    spectra[i] = fe.stft.forward(frame)
            for name, key in (("pra MUSIC", "MUSIC"), ("pra SRP-PHAT", "SRP")):
                doa = pra.doa.algorithms[key](mics2d, FS, N, c=343.0, num_src=n_src,
                                              azimuth=grid)
                for i in sorted(spectra):
                    doa.locate_sources(spectra[i][:, :, None], num_src=n_src,
                                       freq_range=[700.0, 3000.0])
                    t = tally(np.rad2deg(np.asarray(doa.azimuth_recon)) % 360.0, az)
                    acc[name] += [t[0], n_src, t[1], t[2]]
            print(f"  {n_src} sources, scene {scene}: {', '.join(kinds)} at "
                  f"{np.round(az).astype(int).tolist()} deg, {len(starts)} frames "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
        table[n_src] = acc
    print(f"\n{'sources':>7s}  {'method':<24s}{'pairs':>7s}{'found':>8s}{'false':>8s}   target")
    for n_src, acc in table.items():
        target = ">= 88 % found" if n_src == 2 else ">= 82 % found"
        for m in methods:
            a = acc[m]
            print(f"{n_src:7d}  {m:<24s}{int(a[1]):7d}{100 * a[0] / max(a[1], 1):7.1f}%"
                  f"{100 * a[3] / max(a[2], 1):7.1f}%   "
                  f"{target + ', <= 5 % false' if m == 'soundmap' else ''}")
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
