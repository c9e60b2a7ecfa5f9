"""Design soundmap's 32-mic robot array (paper V-B: "the focus direction gain compared to the
highest side-lobe has 16 dB in average" over 700-3000 Hz).

Figure of merit (printed, and the one the issue asks for): for each frequency f in 700-3000 Hz
(25 Hz steps) and each steering azimuth theta_s (every 5 deg), take the far-field delay-and-sum
power pattern P(theta) = |a(theta)^H a(theta_s)|^2 / M^2 over azimuth (0.25 deg grid, horizontal
plane). The main lobe spans from theta_s to the first local minimum on each side (its first
nulls); the side-lobe level is the highest P outside it. Gain = 10 log10(P(theta_s) / max
side-lobe) in dB; the figure is the mean gain over all (f, theta_s).

Constraints: mics on a robot body no wider than 0.6 m, i.e. inside a horizontal disk of radius
0.3 m around the array centre. The layout is constrained to be centro-symmetric (16 antipodal
pairs r, -r): Dsbf then evaluates a pair's two steering phases with one real cos/sin product
(dsbf.hpp), which halves the work per direction, and the beam pattern is the same at theta and
theta + 180 deg. All mics sit on the robot's top plate (z = 0, the array centre at 0.8 m).

Search: seeded simulated annealing over the 16 pair positions (polar coordinates within the
disk), started from the best of a few seeded random/spiral layouts. Writes
python/soundmap/data/arrays/soundmap32.json and docs/beam_pattern.png.

    PYTHONPATH=python /work/devenv/bin/python tools/design_array.py [--iterations N] [--seed S]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

C = 343.0  # m/s, soundmap.SPEED_OF_SOUND
BODY_RADIUS = 0.3  # m: robot body no wider than 0.6 m
MIN_SPACING = 0.02  # m between mics (capsule size)
# Resolution constraint: the main-lobe width scales with 1/(rms horizontal radius). Without it the
# search shrinks the array until the main lobe at 700 Hz covers +-150 deg (then there is hardly a
# side-lobe left to count: a high figure, a useless array). 0.2 m ~ a uniformly filled body disk.
RMS_RADIUS_MIN = 0.2  # m (default of --rms-radius-min)
ROOT = Path(__file__).resolve().parent.parent


def patterns(xy: np.ndarray, freqs: np.ndarray, steer: np.ndarray, dtheta: np.ndarray
             ) -> np.ndarray:
    """Power patterns P[f, s, d] for steering azimuth steer[s] evaluated at steer[s] + dtheta[d]."""
    th = steer[:, None] + dtheta[None, :]
    du = np.stack([np.cos(steer)[:, None] - np.cos(th), np.sin(steer)[:, None] - np.sin(th)], -1)
    proj = du @ xy.T  # (S, D, M): path difference (m)
    k = 2 * np.pi * freqs / C
    ph = k[:, None, None, None] * proj[None]
    b = np.exp(1j * ph).mean(axis=-1)
    return np.abs(b) ** 2


def sidelobe_gain_db(p: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
    """Main-lobe peak over highest side-lobe (dB) per (f, s); p[..., d] with dtheta[0] == 0 and
    dtheta increasing over a full circle, so the right side is d = 1.. and the left d = -1, -2..
    The main lobe ends at the first local minimum on each side (first null)."""
    n = p.shape[-1]
    right = p[..., : n // 2 + 1]
    left = np.concatenate([p[..., :1], p[..., :n // 2 - 1:-1]], axis=-1)

    def first_min(side: np.ndarray) -> np.ndarray:
        rising = np.diff(side, axis=-1) > 0
        idx = np.argmax(rising, axis=-1)
        idx[~rising.any(axis=-1)] = side.shape[-1] - 1
        return idx

    r_end = first_min(right)
    l_end = first_min(left)
    d = np.arange(n)
    # Mask of the main lobe in the original index order.
    inside = (d[None, None, :] <= r_end[..., None]) | (d[None, None, :] >= n - l_end[..., None])
    side = np.where(inside, -np.inf, p).max(axis=-1)
    gain = 10 * np.log10(p[..., 0] / np.maximum(side, 1e-12))
    # No null at all inside the circle: the lobe fills everything, no gain over anything.
    gain[~np.isfinite(side)] = 0.0
    return gain


def figure(xy: np.ndarray, fine: bool = False) -> tuple[float, np.ndarray, np.ndarray]:
    step_f = 25.0 if fine else 100.0
    freqs = np.arange(700.0, 3000.0 + 1e-9, step_f)
    steer = np.deg2rad(np.arange(0, 180, 5.0 if fine else 15.0))  # centro-symmetric: 180 deg
    dtheta = np.deg2rad(np.arange(0, 360, 0.25 if fine else 0.5))
    g = sidelobe_gain_db(patterns(xy, freqs, steer, dtheta), dtheta)
    return float(g.mean()), freqs, g.mean(axis=1)


def to_xy(half: np.ndarray) -> np.ndarray:
    """half: (16, 2) polar (r, phi) -> (32, 2) positions; mic 2i+1 mirrors mic 2i."""
    p = np.stack([half[:, 0] * np.cos(half[:, 1]), half[:, 0] * np.sin(half[:, 1])], -1)
    out = np.empty((2 * len(p), 2))
    out[0::2] = p
    out[1::2] = -p
    return out


def feasible(xy: np.ndarray, rms_min: float | None = None) -> bool:
    rms_min = RMS_RADIUS_MIN if rms_min is None else rms_min
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    d[np.diag_indices(len(xy))] = np.inf
    r = np.linalg.norm(xy, axis=1)
    return bool(d.min() >= MIN_SPACING and r.max() <= BODY_RADIUS + 1e-9
                and np.sqrt(np.mean(r**2)) >= rms_min)


class Evaluator:
    """Keeps the array factor sum over mics for a coarse (f, theta_s, dtheta) grid, so moving one
    antipodal pair costs two mics' phasors, not 32 (annealing does thousands of moves)."""

    def __init__(self, half: np.ndarray) -> None:
        self.freqs = np.arange(700.0, 3000.0 + 1e-9, 100.0)
        self.steer = np.deg2rad(np.arange(0, 180, 15.0))
        self.dtheta = np.deg2rad(np.arange(0, 360, 0.5))
        th = self.steer[:, None] + self.dtheta[None, :]
        self.du = np.stack([np.cos(self.steer)[:, None] - np.cos(th),
                            np.sin(self.steer)[:, None] - np.sin(th)], -1)
        self.k = 2 * np.pi * self.freqs / C
        self.half = half.copy()
        self.sum = sum(self._pair(p) for p in self.half)

    def _pair(self, rp: np.ndarray) -> np.ndarray:
        xy = np.array([rp[0] * np.cos(rp[1]), rp[0] * np.sin(rp[1])])
        ph = self.k[:, None, None] * (self.du @ xy)[None]
        return 2 * np.cos(ph)  # e^{j ph} + e^{-j ph}: a pair's phasors are conjugate

    def score(self, s: np.ndarray) -> float:
        p = (s / (2 * len(self.half))) ** 2
        return float(sidelobe_gain_db(p, self.dtheta).mean())

    def propose(self, i: int, rp: np.ndarray) -> tuple[np.ndarray, float]:
        s = self.sum - self._pair(self.half[i]) + self._pair(rp)
        return s, self.score(s)


def anneal(rng: np.random.Generator, start: np.ndarray, iterations: int
           ) -> tuple[np.ndarray, float]:
    ev = Evaluator(start)
    cur_f = ev.score(ev.sum)
    best, best_f = ev.half.copy(), cur_f
    for it in range(iterations):
        frac = it / iterations
        temp = 0.3 * (1 - frac) + 1e-3
        i = int(rng.integers(len(ev.half)))
        rp = ev.half[i].copy()
        scale = 0.04 * (1 - frac) + 0.003
        rp[0] = np.clip(rp[0] + rng.normal(0, scale), 0.02, BODY_RADIUS)
        rp[1] = rp[1] + rng.normal(0, scale / max(rp[0], 0.05))
        cand = ev.half.copy()
        cand[i] = rp
        if not feasible(to_xy(cand)):
            continue
        s, f = ev.propose(i, rp)
        if f > cur_f or rng.random() < np.exp((f - cur_f) / temp):
            ev.half, ev.sum, cur_f = cand, s, f
            if f > best_f:
                best, best_f = cand.copy(), f
    return best, best_f


def starts(rng: np.random.Generator) -> list[np.ndarray]:
    out = []
    n = 16
    # Fermat (sunflower) spiral over the disk, the classic low-side-lobe planar layout.
    for rmax in (0.3, 0.295):
        i = np.arange(n) + 0.5
        out.append(np.stack([rmax * np.sqrt(i / n), i * np.pi * (3 - np.sqrt(5))], -1))
    for _ in range(6):
        out.append(np.stack([BODY_RADIUS * np.sqrt(rng.uniform(0.02, 1, n)),
                             rng.uniform(0, np.pi, n)], -1))
    return [s for s in out if feasible(to_xy(s))]


def plot(xy: np.ndarray, path: Path, freqs: np.ndarray, per_f: np.ndarray, fig_db: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dtheta = np.deg2rad(np.arange(-180, 180, 0.25))
    fs = np.array([700.0, 1000.0, 1500.0, 2000.0, 3000.0])
    p = patterns(xy, fs, np.array([0.0]), dtheta)[:, 0]
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.4))
    ax[0].scatter(xy[:, 0], xy[:, 1], s=25)
    ax[0].add_patch(plt.Circle((0, 0), BODY_RADIUS, fill=False, ls="--", color="grey"))
    ax[0].set_aspect("equal")
    ax[0].set_title("soundmap32: 32 mics, top view (x forward, y left)")
    ax[0].set_xlabel("x (m)")
    ax[0].set_ylabel("y (m)")
    for f, pp in zip(fs, p, strict=True):
        ax[1].plot(np.rad2deg(dtheta), 10 * np.log10(np.maximum(pp, 1e-6)), label=f"{f:.0f} Hz")
    ax[1].set_ylim(-35, 1)
    ax[1].set_xlabel("azimuth (deg), focus at 0")
    ax[1].set_ylabel("DSBF power (dB)")
    ax[1].set_title("beam pattern, far field")
    ax[1].legend(fontsize=8)
    ax[2].plot(freqs, per_f)
    ax[2].axhline(16, color="r", ls="--", lw=1, label="paper: 16 dB")
    ax[2].axhline(fig_db, color="g", ls=":", lw=1, label=f"mean {fig_db:.1f} dB")
    ax[2].set_xlabel("frequency (Hz)")
    ax[2].set_ylabel("main lobe / highest side-lobe (dB)")
    ax[2].set_title("focus gain over highest side-lobe")
    ax[2].legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)


def main() -> int:
    global RMS_RADIUS_MIN
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--iterations", type=int, default=1500, help="annealing steps (default 1500)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--rms-radius-min", type=float, default=RMS_RADIUS_MIN,
                    help="resolution constraint: minimum rms horizontal mic radius in m (default "
                    "0.2 = a filled 0.6 m body disk; smaller values trade main-lobe width for "
                    "side-lobe gain)")
    ap.add_argument("--out", default=str(ROOT / "python/soundmap/data/arrays/soundmap32.json"))
    ap.add_argument("--png", default=str(ROOT / "docs/beam_pattern.png"))
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    RMS_RADIUS_MIN = args.rms_radius_min

    uca = np.stack([0.3 * np.cos(np.arange(32) * np.pi / 16),
                    0.3 * np.sin(np.arange(32) * np.pi / 16)], -1)
    print(f"reference: uniform circle r = 0.3 m: {figure(uca, fine=True)[0]:.2f} dB")
    cands = starts(rng)
    scores = [Evaluator(s).score(Evaluator(s).sum) for s in cands]
    start = cands[int(np.argmax(scores))]
    print(f"best of {len(cands)} starting layouts: {max(scores):.2f} dB (coarse grid)")
    best, best_f = anneal(rng, start, args.iterations)
    xy = to_xy(best)
    fig_db, freqs, per_f = figure(xy, fine=True)
    print(f"annealed ({args.iterations} steps, seed {args.seed}): coarse {best_f:.2f} dB")
    print(f"soundmap32 focus gain over highest side-lobe, mean over 700-3000 Hz: {fig_db:.2f} dB"
          f" (min {per_f.min():.1f} dB at {freqs[np.argmin(per_f)]:.0f} Hz,"
          f" max {per_f.max():.1f} dB); horizontal radius {np.linalg.norm(xy, axis=1).max():.3f} m,"
          f" rms radius {np.sqrt(np.mean(np.sum(xy**2, axis=1))):.3f} m")
    mics = [[round(float(x), 5), round(float(y), 5), 0.0] for x, y in xy]
    desc = (f"soundmap's 32-mic robot array, designed by tools/design_array.py (seed {args.seed}):"
            f" 16 centro-symmetric pairs on the robot top (disk radius {BODY_RADIUS} m);"
            f" mean main-lobe over highest side-lobe 700-3000 Hz = {fig_db:.2f} dB")
    Path(args.out).write_text(json.dumps({"name": "soundmap32", "description": desc,
                                          "mics": mics}, indent=1) + "\n")
    plot(xy, Path(args.png), freqs, per_f, fig_db)
    print(f"wrote {args.out} and {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
