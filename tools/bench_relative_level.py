"""Issue #15, acceptance 1, measured: a weaker source beside a stronger one. Two speech-like
sources 30-90 deg apart, 2.5 m from the array, the weaker at 0 / -6 / -12 / -18 dB, 15 dB SNR,
RT60 0.15-0.35 s (pyroomacoustics shoebox, tests/python/frontend_scenes.py). Per frame after
both sources are heard (every frame: the sources play throughout), the front-end's detections
(DSBF > MLF, the shipped [frontend] or --config) are scored:
- weaker / stronger found: a detection within 5 deg of the source;
- false frames: frames with a detection within 5 deg of neither.
Target (issue #15): the weaker found in >= 95 % of its frames down to -12 dB, -18 dB reported,
false frames <= 5 %. Prints one row per level, then per level and separation.

    .venv/bin/python tools/bench_relative_level.py [--seeds 2] [--seconds 1.5] [--config C.toml]
        [--seed-offset N]

The defaults are the acceptance scenes; choose thresholds on others (--seed-offset 100: the
development scenes), then report the defaults once.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "python"))

from frontend_scenes import angle_error, frames, simulate  # noqa: E402

LEVELS_DB = (0.0, -6.0, -12.0, -18.0)
SEPARATIONS_DEG = (30.0, 45.0, 60.0, 90.0)
RT60_S = (0.15, 0.25, 0.35)


def top_peaks(power: np.ndarray, grid: np.ndarray, count: int, sep_deg: float) -> np.ndarray:
    """Azimuths of the `count` highest local maxima of a spatial spectrum, >= sep_deg apart."""
    p = np.asarray(power)
    peaks = np.flatnonzero((p >= np.roll(p, 1)) & (p >= np.roll(p, -1)))
    out: list[float] = []
    for i in peaks[np.argsort(p[peaks])[::-1]]:
        if all(angle_error(grid[i], a) >= sep_deg for a in out):
            out.append(float(grid[i]))
        if len(out) == count:
            break
    return np.array(out)


def score(frontend, geo, level: float, sep: float, rt60: float, seed: int,
          seconds: float, music=None, peer_step: int = 4) -> np.ndarray:
    """[frames, weaker found, stronger found, false frames] of one scene, then the same three
    for the spatial spectrum told the count (its two highest local maxima >= 10 deg apart: the
    peers' rule, on soundmap's own DSBF spectrum; a diagnosis of what the spectrum holds);
    with `music` (a pyroomacoustics MUSIC told the count), [peer frames, weaker, stronger,
    false] of it on every peer_step-th frame."""
    rng = np.random.default_rng([seed, int(-level), int(sep), int(rt60 * 100)])
    a0 = rng.uniform(0.0, 360.0)
    az = np.array([a0, (a0 + sep) % 360.0])
    scene = simulate(geo, az, [0.0, level], rng=rng, seconds=seconds, rt60=rt60, snr_db=15.0)
    out = np.zeros(11)
    frontend.reset()  # a new scene: the background tracked over frames starts again
    for i, x in enumerate(frames(scene, 10_000)):
        r = frontend.process(x)
        est = np.array([d.azimuth_deg for d in r.detections])
        told = top_peaks(r.spectrum.power, np.asarray(r.spectrum.azimuths), 2, 10.0)
        out[0] += 1
        rows = [(1, est), (4, told)]
        if music is not None and i % peer_step == 0:
            music.locate_sources(frontend.stft.forward(x)[:, :, None], num_src=2,
                                 freq_range=[700.0, 3000.0])
            out[7] += 1
            rows.append((8, np.rad2deg(np.asarray(music.azimuth_recon)) % 360.0))
        for k, e in rows:
            if len(e):
                near_strong = angle_error(e, az[0]) <= 5.0
                near_weak = angle_error(e, az[1]) <= 5.0
                out[k] += near_weak.any()
                out[k + 1] += near_strong.any()
                out[k + 2] += bool(np.any(~(near_strong | near_weak)))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=2, help="scenes per (level, separation, RT)")
    ap.add_argument("--seconds", type=float, default=1.5, help="seconds per scene")
    ap.add_argument("--config", type=Path, help="a soundmap config ([frontend] is used)")
    ap.add_argument("--seed-offset", type=int, default=0,
                    help="first scene seed (0 = the acceptance scenes; tune on others)")
    ap.add_argument("--peers", action="store_true",
                    help="also pyroomacoustics MUSIC told the count (2), on every "
                         "--peer-step-th frame (~0.3 s a frame)")
    ap.add_argument("--peer-step", type=int, default=4, help="default 4")
    args = ap.parse_args()
    from soundmap.config import Config
    from soundmap.frontend import Frontend
    from soundmap.io import ArrayGeometry
    from soundmap.progress import progress_bar

    cfg = Config.load(args.config) if args.config else Config()
    geo = ArrayGeometry.load("soundmap32")
    fe = Frontend(geo, cfg.frontend)
    music = None
    if args.peers:
        import pyroomacoustics as pra

        mics2d = (geo.mics - geo.mics.mean(axis=0))[:, :2].T
        music = pra.doa.algorithms["MUSIC"](mics2d, 16000, 1024, c=343.0, num_src=2,
                                           azimuth=np.deg2rad(np.arange(360.0)))
    grid = list(itertools.product(LEVELS_DB, SEPARATIONS_DEG, RT60_S, range(args.seeds)))
    rows: dict[tuple[float, float], np.ndarray] = {}
    by_rt: dict[tuple[float, float], np.ndarray] = {}
    with progress_bar(total=len(grid), desc="scenes", unit="scene") as bar:
        for level, sep, rt60, seed in grid:
            r = score(fe, geo, level, sep, rt60, args.seed_offset + seed, args.seconds,
                      music, args.peer_step)
            rows[(level, sep)] = rows.get((level, sep), np.zeros(11)) + r
            by_rt[(level, rt60)] = by_rt.get((level, rt60), np.zeros(11)) + r
            bar.update(1)
    print(f"\nsoundmap32, {args.seeds} scene(s) per (level, separation, RT60 in "
          f"{', '.join(f'{r:g}' for r in RT60_S)} s), {args.seconds:g} s each, 15 dB SNR, "
          f"[frontend] {'of ' + str(args.config) if args.config else 'defaults'}"
          f"{f', seeds from {args.seed_offset}' if args.seed_offset else ''}")
    print(f"{'weaker at':>10s} {'frames':>7s} {'weaker found':>13s} {'stronger found':>15s} "
          f"{'false frames':>13s}   spectrum told the count: weaker / stronger / false")
    for level in LEVELS_DB:
        t = sum(rows[(level, s)] for s in SEPARATIONS_DEG)
        target = "  (target >= 95 %)" if level >= -12 else "  (reported)"
        print(f"{level:7.0f} dB {int(t[0]):7d} {100 * t[1] / t[0]:12.1f}% "
              f"{100 * t[2] / t[0]:14.1f}% {100 * t[3] / t[0]:12.1f}%   "
              f"{100 * t[4] / t[0]:5.1f} / {100 * t[5] / t[0]:5.1f} / {100 * t[6] / t[0]:5.1f} %"
              f"{target}")
        if args.peers:
            print(f"{'':10s} {int(t[7]):7d} {100 * t[8] / t[7]:12.1f}% "
                  f"{100 * t[9] / t[7]:14.1f}% {100 * t[10] / t[7]:12.1f}%   "
                  f"(pra MUSIC told the count, every {args.peer_step}th frame)")
    print("\nweaker found % by separation (deg): " + "  ".join(f"{s:5.0f}" for s in
                                                            SEPARATIONS_DEG))
    for level in LEVELS_DB:
        print(f"{level:7.0f} dB {'':27s}" + "  ".join(
            f"{100 * rows[(level, s)][1] / rows[(level, s)][0]:5.1f}" for s in SEPARATIONS_DEG))
    print("\nweaker / stronger found % by RT60 (s):  " + "  ".join(f"{r:11g}" for r in RT60_S))
    for level in LEVELS_DB:
        print(f"{level:7.0f} dB {'':29s}" + "  ".join(
            f"{100 * by_rt[(level, r)][1] / by_rt[(level, r)][0]:5.1f}/"
            f"{100 * by_rt[(level, r)][2] / by_rt[(level, r)][0]:5.1f}" for r in RT60_S))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
