"""Design soundmap's 32-mic robot array (paper V-B: "the focus direction gain compared to the
highest side-lobe has 16 dB in average" over 700-3000 Hz) and measure what the robot's body allows.

Figure of merit (printed, and the one the paper and issue #15 name): for each frequency f in
700-3000 Hz (25 Hz steps) and each steering azimuth theta_s (every 5 deg), take the far-field
delay-and-sum power pattern P(theta) = |a(theta)^H a(theta_s)|^2 / M^2 over azimuth (0.25 deg
grid, horizontal plane). The main lobe spans from theta_s to the first local minimum on each side
(its first nulls); the side-lobe level is the highest P outside it. Gain = 10 log10(P(theta_s) /
max side-lobe) in dB; the figure is the mean gain over all (f, theta_s).

Resolution: the main-lobe width at 700 Hz, measured (not a proxy): the half-power (-3 dB) width,
mean over steering azimuths (5 deg steps, 0.05 deg grid). The null-to-null width (the main lobe
the figure excludes) is printed too: a layout whose lobe keeps a shoulder far out gets credit for
side-lobes it merely hides in the lobe.

Constraints: mics on a robot body no wider than 0.6 m, i.e. inside a horizontal disk of radius
0.3 m around the array centre, at least 0.02 m apart. The layout is centro-symmetric (16 antipodal
pairs r, -r): Dsbf then evaluates a pair's two steering phases with one real cos/sin product
(dsbf.hpp), which halves the work per direction, and the beam pattern is the same at theta and
theta + 180 deg. All mics sit on the robot's top plate (z = 0). --rms-radius-min keeps the old
proxy constraint (rms horizontal radius) available; the search constrains the measured width.

Search (default run): for a sweep of main-lobe width targets W, seeded simulated annealing over
the pair positions maximises the figure subject to width(700 Hz) <= W, in two layout families:
- free: all 16 pairs anywhere on the disk (how soundmap32 was designed);
- nested: an inner cluster of --inner-pairs pairs inside --inner-radius, first annealed alone
  for the same figure over its own band (3-8 kHz, where the wide array aliases), then frozen
  while the outer pairs (outside the inner disk) are annealed for the full array at 700-3000 Hz.
Every result is re-measured on the fine grid; the printed table and docs picture are the measured
Pareto front of figure against width, with the shipped soundmap32 on it. Writes only under --out
(default out/design_array/): the shipped python/soundmap/data/arrays/soundmap32.json is never
written. --docs also writes docs/array_pareto.png and docs/beam_patterns.png.

    PYTHONPATH=python python tools/design_array.py [--quick] [--iterations N] [--seed S]
        [--out DIR] [--docs]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

C = 343.0  # m/s, soundmap.SPEED_OF_SOUND
BODY_RADIUS = 0.3  # m: robot body no wider than 0.6 m
MIN_SPACING = 0.02  # m between mics (capsule size)
# The old proxy resolution constraint (rms horizontal radius; 0.2 m ~ a uniformly filled body
# disk). The search now constrains the measured main-lobe width instead; 0 disables the proxy.
RMS_RADIUS_MIN = 0.0  # m (default of --rms-radius-min)
BAND = (700.0, 3000.0)  # Hz: the paper's band, the figure of merit's
HIGH_BAND = (3000.0, 8000.0)  # Hz: above it the wide array aliases; 8 kHz = Nyquist at 16 kHz
WIDTH_FREQ = 700.0  # Hz: resolution is worst at the band's bottom
BEAM_FREQS = (700.0, 1500.0, 3000.0, 6000.0)  # the README's beam patterns
ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "python/soundmap/data/arrays/soundmap32.json"


def _paired(xy: np.ndarray) -> bool:
    """Mic 2i+1 mirrors mic 2i (the layouts this tool writes, soundmap32)."""
    return len(xy) % 2 == 0 and bool(np.allclose(xy[1::2], -xy[0::2], atol=1e-9))


def patterns(xy: np.ndarray, freqs: np.ndarray, steer: np.ndarray, dtheta: np.ndarray
             ) -> np.ndarray:
    """Power patterns P[f, s, d] for steering azimuth steer[s] evaluated at steer[s] + dtheta[d]."""
    th = steer[:, None] + dtheta[None, :]
    du = np.stack([np.cos(steer)[:, None] - np.cos(th), np.sin(steer)[:, None] - np.sin(th)], -1)
    k = 2 * np.pi * np.asarray(freqs, dtype=float) / C
    out = np.empty((len(k), len(steer), len(dtheta)))
    if _paired(xy):
        # A pair's phasors are conjugate: sum = 2 cos, real; 4x fewer transcendental calls.
        proj = du @ xy[0::2].T  # (S, D, M/2): path difference (m)
        for i, ki in enumerate(k):
            out[i] = (np.cos(ki * proj).sum(axis=-1) * (2.0 / len(xy))) ** 2
    else:
        proj = du @ xy.T
        for i, ki in enumerate(k):
            out[i] = np.abs(np.exp(1j * ki * proj).mean(axis=-1)) ** 2
    return out


def sidelobe_gain_db(p: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
    """Main-lobe peak over highest side-lobe (dB) per (f, s); p[..., d] with dtheta[0] == 0 and
    dtheta increasing over a full circle, so the right side is d = 1.. and the left d = -1, -2..
    The main lobe ends at the first local minimum on each side (first null)."""
    n = p.shape[-1]
    right = p[..., : n // 2 + 1]
    left = np.concatenate([p[..., :1], p[..., :n // 2 - 1:-1]], axis=-1)
    r_end = _first_min(right)
    l_end = _first_min(left)
    d = np.arange(n)
    # Mask of the main lobe in the original index order.
    inside = (d <= r_end[..., None]) | (d >= n - l_end[..., None])
    side = np.where(inside, -np.inf, p).max(axis=-1)
    gain = 10 * np.log10(p[..., 0] / np.maximum(side, 1e-12))
    # No null at all inside the circle: the lobe fills everything, no gain over anything.
    gain[~np.isfinite(side)] = 0.0
    return gain


def _first_min(side: np.ndarray) -> np.ndarray:
    rising = np.diff(side, axis=-1) > 0
    idx = np.argmax(rising, axis=-1)
    idx[~rising.any(axis=-1)] = side.shape[-1] - 1
    return idx


def figure(xy: np.ndarray, fine: bool = False, band: tuple[float, float] = BAND
           ) -> tuple[float, np.ndarray, np.ndarray]:
    """(mean gain dB, freqs, gain per frequency averaged over steering)."""
    step_f = 25.0 if fine else 100.0
    freqs = np.arange(band[0], band[1] + 1e-9, step_f)
    steer = np.deg2rad(np.arange(0, 180, 5.0 if fine else 15.0))  # centro-symmetric: 180 deg
    dtheta = np.deg2rad(np.arange(0, 360, 0.25 if fine else 0.5))
    g = sidelobe_gain_db(patterns(xy, freqs, steer, dtheta), dtheta)
    return float(g.mean()), freqs, g.mean(axis=1)


def _half_power_width(p: np.ndarray, step_deg: float) -> np.ndarray:
    """-3 dB width (deg) of the lobe at d = 0 of p[s, d] (d over a full circle, step_deg apart),
    linearly interpolated between grid points."""
    n = p.shape[-1]
    out = np.zeros(p.shape[0])
    for side in (p[:, : n // 2 + 1], np.concatenate([p[:, :1], p[:, :n // 2 - 1:-1]], axis=-1)):
        below = side < 0.5
        i = np.argmax(below, axis=-1)
        i[~below.any(axis=-1)] = side.shape[-1] - 1
        rows = np.arange(len(i))
        hi, lo = side[rows, np.maximum(i - 1, 0)], side[rows, i]
        frac = np.where(hi > lo, (hi - 0.5) / np.maximum(hi - lo, 1e-12), 0.0)
        out += (np.maximum(i - 1, 0) + np.clip(frac, 0, 1)) * step_deg
    return out


def lobe_widths(xy: np.ndarray, f: float = WIDTH_FREQ, steer_step: float = 5.0
                ) -> tuple[float, float]:
    """(half-power width, null-to-null width) in deg at f, mean over steering azimuths."""
    step = 0.05
    dtheta = np.deg2rad(np.arange(0, 360, step))
    steer = np.deg2rad(np.arange(0, 180, steer_step))
    p = patterns(xy, np.array([f]), steer, dtheta)[0]
    n = p.shape[-1]
    nn = (_first_min(p[:, : n // 2 + 1])
          + _first_min(np.concatenate([p[:, :1], p[:, :n // 2 - 1:-1]], axis=-1))) * step
    return float(_half_power_width(p, step).mean()), float(nn.mean())


def to_xy(half: np.ndarray) -> np.ndarray:
    """half: (P, 2) polar (r, phi) -> (2P, 2) positions; mic 2i+1 mirrors mic 2i."""
    p = np.stack([half[:, 0] * np.cos(half[:, 1]), half[:, 0] * np.sin(half[:, 1])], -1)
    out = np.empty((2 * len(p), 2))
    out[0::2] = p
    out[1::2] = -p
    return out


def rms_radius(xy: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(xy**2, axis=1))))


def feasible(xy: np.ndarray, rms_min: float | None = None) -> bool:
    rms_min = RMS_RADIUS_MIN if rms_min is None else rms_min
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    d[np.diag_indices(len(xy))] = np.inf
    r = np.linalg.norm(xy, axis=1)
    return bool(d.min() >= MIN_SPACING and r.max() <= BODY_RADIUS + 1e-9
                and rms_radius(xy) >= rms_min)


class Evaluator:
    """Keeps the array factor sum over mics for a coarse (f, theta_s, dtheta) grid, so moving one
    antipodal pair costs two mics' phasors, not 32 (annealing does thousands of moves). With
    width_f, it also keeps a fine 700 Hz pattern near the focus for the main-lobe width."""

    def __init__(self, half: np.ndarray, band: tuple[float, float] = BAND,
                 width_f: float | None = None) -> None:
        self.freqs = np.arange(band[0], band[1] + 1e-9, 100.0)
        self.steer = np.deg2rad(np.arange(0, 180, 15.0))
        self.dtheta = np.deg2rad(np.arange(0, 360, 0.5))
        self.du = self._du(self.dtheta)
        self.k = 2 * np.pi * self.freqs / C
        self.half = half.copy()
        self.sum = sum(self._pair(p) for p in self.half)
        self.width_f = width_f
        if width_f is not None:
            # +-90 deg is enough: a -3 dB half-width beyond 90 deg is no resolution at all.
            self.w_step = 0.1
            half_d = np.arange(0, 90 + 1e-9, self.w_step)
            self.w_dtheta = np.deg2rad(np.concatenate([half_d, -half_d[:0:-1]]))
            self.w_du = self._du(self.w_dtheta)
            self.wsum = sum(self._wpair(p) for p in self.half)

    def _du(self, dtheta: np.ndarray) -> np.ndarray:
        th = self.steer[:, None] + dtheta[None, :]
        return np.stack([np.cos(self.steer)[:, None] - np.cos(th),
                         np.sin(self.steer)[:, None] - np.sin(th)], -1)

    @staticmethod
    def _xy(rp: np.ndarray) -> np.ndarray:
        return np.array([rp[0] * np.cos(rp[1]), rp[0] * np.sin(rp[1])])

    def _pair(self, rp: np.ndarray) -> np.ndarray:
        ph = self.k[:, None, None] * (self.du @ self._xy(rp))[None]
        return 2 * np.cos(ph)  # e^{j ph} + e^{-j ph}: a pair's phasors are conjugate

    def _wpair(self, rp: np.ndarray) -> np.ndarray:
        assert self.width_f is not None
        return 2 * np.cos(2 * np.pi * self.width_f / C * (self.w_du @ self._xy(rp)))

    def score(self, s: np.ndarray) -> float:
        p = (s / (2 * len(self.half))) ** 2
        return float(sidelobe_gain_db(p, self.dtheta).mean())

    def width(self, ws: np.ndarray) -> float:
        p = (ws / (2 * len(self.half))) ** 2
        return float(_half_power_width(p, self.w_step).mean())

    def propose(self, i: int, rp: np.ndarray) -> tuple[np.ndarray, float]:
        s = self.sum - self._pair(self.half[i]) + self._pair(rp)
        return s, self.score(s)


@dataclass
class Bounds:
    """Where each pair may go: radius range per pair, and which pairs move."""

    r_lo: np.ndarray
    r_hi: np.ndarray
    movable: np.ndarray  # pair indices the annealer moves


def anneal(rng: np.random.Generator, start: np.ndarray, iterations: int,
           bounds: Bounds | None = None, width_max: float = np.inf,
           band: tuple[float, float] = BAND) -> tuple[np.ndarray, float]:
    """Maximise the coarse figure over `band` subject to feasible() and, if finite, the coarse
    half-power width at 700 Hz <= width_max. `start` must satisfy both."""
    n = len(start)
    if bounds is None:
        bounds = Bounds(np.full(n, 0.02), np.full(n, BODY_RADIUS), np.arange(n))
    constrained = bool(np.isfinite(width_max))
    ev = Evaluator(start, band, WIDTH_FREQ if constrained else None)
    cur_f = ev.score(ev.sum)
    best, best_f = ev.half.copy(), cur_f
    for it in range(iterations):
        frac = it / iterations
        temp = 0.3 * (1 - frac) + 1e-3
        i = int(bounds.movable[rng.integers(len(bounds.movable))])
        rp = ev.half[i].copy()
        scale = 0.04 * (1 - frac) + 0.003
        rp[0] = np.clip(rp[0] + rng.normal(0, scale), bounds.r_lo[i], bounds.r_hi[i])
        rp[1] = rp[1] + rng.normal(0, scale / max(rp[0], 0.05))
        cand = ev.half.copy()
        cand[i] = rp
        if not feasible(to_xy(cand)):
            continue
        if constrained:
            ws = ev.wsum - ev._wpair(ev.half[i]) + ev._wpair(rp)
            if ev.width(ws) > width_max:
                continue
        s, f = ev.propose(i, rp)
        if f > cur_f or rng.random() < np.exp((f - cur_f) / temp):
            ev.half, ev.sum, cur_f = cand, s, f
            if constrained:
                ev.wsum = ws
            if f > best_f:
                best, best_f = cand.copy(), f
    return best, best_f


def _sunflower(n: int, r_lo: float, r_hi: float, power: float, phase: float = 0.0
               ) -> np.ndarray:
    """n pairs (polar) on a Fermat spiral between r_lo and r_hi; power < 0.5 pushes mics out
    towards r_hi (0 = a ring), 0.5 fills the annulus evenly."""
    i = np.arange(n) + 0.5
    r = r_lo + (r_hi - r_lo) * (i / n) ** power
    return np.stack([r, phase + i * np.pi * (3 - np.sqrt(5))], -1)


def starts(rng: np.random.Generator, n: int = 16, r_lo: float = 0.0) -> list[np.ndarray]:
    """Candidate starting layouts of n pairs in the annulus r_lo..0.3 m (feasibility not checked).
    The first ones are the original tool's (it seeded soundmap32 from them)."""
    out = []
    # Fermat (sunflower) spiral over the disk, the classic low-side-lobe planar layout.
    for rmax in (0.3, 0.295):
        out.append(_sunflower(n, r_lo, rmax, 0.5))
    for _ in range(6):
        r2 = rng.uniform((r_lo / BODY_RADIUS) ** 2 + 0.02, 1, n)
        out.append(np.stack([BODY_RADIUS * np.sqrt(r2), rng.uniform(0, np.pi, n)], -1))
    # Towards a ring: the narrow-lobe end of the sweep needs mics near the rim to start feasible.
    for power in (0.35, 0.25, 0.15, 0.08):
        out.append(_sunflower(n, max(r_lo, 0.02), 0.295, power))
    # Uniform half-ring of pairs (for n = 16: the uniform 32-mic circle, the narrowest lobe).
    out.append(np.stack([np.full(n, BODY_RADIUS), np.arange(n) * np.pi / n], -1))
    return out


@dataclass
class Measured:
    name: str
    family: str
    width_target: float  # deg; inf = unconstrained
    figure_db: float  # full array, fine grid, 700-3000 Hz
    width_db3: float  # deg, half-power at 700 Hz
    width_nulls: float  # deg, null-to-null at 700 Hz
    rms_radius: float
    high_figure_db: float  # full array over HIGH_BAND (aliasing)
    inner_high_figure_db: float | None = None  # inner sub-array over HIGH_BAND
    # Outer mics alone over BAND (fine): the low band if the front-end drops the inner cluster.
    outer_figure_db: float | None = None
    inner_mics: list[int] = field(default_factory=list)
    file: str = ""
    on_front: bool = False


def measure(name: str, family: str, target: float, xy: np.ndarray, inner: list[int]
            ) -> Measured:
    w3, wn = lobe_widths(xy)
    return Measured(
        name=name, family=family, width_target=target,
        figure_db=figure(xy, fine=True)[0], width_db3=w3, width_nulls=wn,
        rms_radius=rms_radius(xy), high_figure_db=figure(xy, fine=False, band=HIGH_BAND)[0],
        inner_high_figure_db=(figure(xy[inner], fine=False, band=HIGH_BAND)[0]
                              if inner else None),
        outer_figure_db=(figure(np.delete(xy, inner, axis=0), fine=True)[0] if inner else None),
        inner_mics=inner)


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points (width, figure) no other point dominates (narrower or equal width
    and higher or equal figure, one of them strictly)."""
    front = []
    for i, (w, f) in enumerate(points):
        if not any((w2 <= w and f2 >= f and (w2 < w or f2 > f))
                   for j, (w2, f2) in enumerate(points) if j != i):
            front.append(i)
    return front


def design_inner(rng: np.random.Generator, pairs: int, radius: float, iterations: int
                 ) -> np.ndarray:
    """The inner cluster alone, annealed for the figure over HIGH_BAND inside `radius`."""
    bounds = Bounds(np.full(pairs, MIN_SPACING / 2), np.full(pairs, radius), np.arange(pairs))
    cands = [s for s in (_sunflower(pairs, 0.01, radius, p, ph) for p in (0.5, 0.7)
                         for ph in (0.0, 0.3)) if feasible(to_xy(s), 0.0)]
    if not cands:
        raise SystemExit(f"{pairs} pairs do not fit inside {radius} m at {MIN_SPACING} m spacing")
    scores = [Evaluator(s, HIGH_BAND).score(Evaluator(s, HIGH_BAND).sum) for s in cands]
    start = cands[int(np.argmax(scores))]
    return anneal(rng, start, iterations, bounds, band=HIGH_BAND)[0]


def search_one(rng: np.random.Generator, target: float, iterations: int,
               inner: np.ndarray | None, inner_radius: float, extra: list[np.ndarray]
               ) -> np.ndarray | None:
    """Best layout (16 pairs, polar) with coarse width <= target, or None if no start fits.
    `extra`: whole layouts also tried as starts (the previous, narrower target's result, so the
    sweep's front cannot fall back as the constraint loosens; for free, soundmap32 itself)."""
    n_in = 0 if inner is None else len(inner)
    n_out = 16 - n_in
    r_lo_out = inner_radius + MIN_SPACING / 2 if n_in else 0.02
    fresh = []
    for s in starts(rng, n_out, r_lo_out if n_in else 0.0):
        s = s.copy()
        s[:, 0] = np.clip(s[:, 0], r_lo_out, BODY_RADIUS)
        fresh.append(s if inner is None else np.vstack([inner, s]))

    def best_start(cands: list[np.ndarray]) -> np.ndarray | None:
        ok = []
        for full in cands:
            if not feasible(to_xy(full)):
                continue
            if np.isfinite(target):
                ev = Evaluator(full, width_f=WIDTH_FREQ)
                if ev.width(ev.wsum) > target:
                    continue
            ok.append(full)
        if not ok:
            return None
        return ok[int(np.argmax([Evaluator(s).score(Evaluator(s).sum) for s in ok]))]

    bounds = Bounds(np.r_[np.full(n_in, 0.01), np.full(n_out, r_lo_out)],
                    np.r_[np.full(n_in, inner_radius), np.full(n_out, BODY_RADIUS)],
                    np.arange(n_in, 16))
    # Two runs, kept the better: one from fresh layouts (explores), one from the extra ones (a
    # warm start alone gets trapped near the previous optimum).
    runs = [anneal(rng, s, iterations, bounds, width_max=target)
            for s in (best_start(fresh), best_start(extra) if extra else None) if s is not None]
    return max(runs, key=lambda r: r[1])[0] if runs else None


def write_layout(path: Path, name: str, xy: np.ndarray, m: Measured, seed: int) -> None:
    desc = (f"{name}: designed by tools/design_array.py (family {m.family}, seed {seed}, 700 Hz "
            f"half-power width target {m.width_target:.1f} deg): 16 centro-symmetric pairs on "
            f"the robot top (disk radius {BODY_RADIUS} m); mean main-lobe over highest side-lobe "
            f"700-3000 Hz = {m.figure_db:.2f} dB, 700 Hz half-power width {m.width_db3:.1f} deg")
    data: dict[str, object] = {"name": name, "description": desc,
                               "mics": [[round(float(x), 5), round(float(y), 5), 0.0]
                                        for x, y in xy]}
    if m.inner_mics:
        data["inner_mics"] = m.inner_mics  # the nested high-band sub-array (readers ignore it)
    path.write_text(json.dumps(data, indent=1) + "\n")


def load_xy(path: Path) -> tuple[np.ndarray, list[int]]:
    data = json.loads(path.read_text())
    return np.array(data["mics"], dtype=float)[:, :2], list(data.get("inner_mics", []))


def _plt():  # noqa: ANN202 (matplotlib's pyplot module)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_pareto(ms: list[Measured], ref: Measured, uca: Measured, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 5))
    for fam, mk in (("free", "o"), ("nested", "s")):
        pts = [m for m in ms if m.family.startswith(fam)]
        if pts:
            ax.scatter([m.width_db3 for m in pts], [m.figure_db for m in pts], marker=mk,
                       facecolors="none", edgecolors="C0" if fam == "free" else "C1",
                       label=f"searched: {fam}")
    front = sorted((m for m in ms + [ref, uca] if m.on_front), key=lambda m: m.width_db3)
    ax.plot([m.width_db3 for m in front], [m.figure_db for m in front], "k-", lw=1,
            label="measured Pareto front")
    ax.scatter([ref.width_db3], [ref.figure_db], marker="*", s=180, c="C3", zorder=5,
               label=f"soundmap32 (shipped): {ref.figure_db:.1f} dB, {ref.width_db3:.1f} deg")
    ax.scatter([uca.width_db3], [uca.figure_db], marker="^", s=60, c="grey", zorder=5,
               label="uniform 32-mic circle r = 0.3 m")
    ax.axhline(16, color="r", ls="--", lw=1, label="paper: 16 dB")
    ax.axvline(ref.width_db3, color="C3", ls=":", lw=1)
    ax.set_xlabel("main-lobe half-power width at 700 Hz (deg, mean over steering)")
    ax.set_ylabel("mean main lobe / highest side-lobe, 700-3000 Hz (dB)")
    ax.set_title("32 mics on a 0.6 m body: side-lobe gain against resolution")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def beam_table(arrays: list[tuple[str, np.ndarray]]) -> list[dict[str, object]]:
    """Per array and BEAM_FREQS frequency: mean gain over steering (dB) and half-power width."""
    rows: list[dict[str, object]] = []
    steer = np.deg2rad(np.arange(0, 180, 5.0))
    dtheta = np.deg2rad(np.arange(0, 360, 0.25))
    for label, xy in arrays:
        g = sidelobe_gain_db(patterns(xy, np.array(BEAM_FREQS), steer, dtheta), dtheta)
        for f, gf in zip(BEAM_FREQS, g.mean(axis=1), strict=True):
            rows.append({"array": label, "freq": f, "gain_db": float(gf),
                         "width_db3": lobe_widths(xy, f, steer_step=15.0)[0]})
    return rows


def plot_beams(arrays: list[tuple[str, np.ndarray]], path: Path) -> None:
    """Layouts, the 0-deg-steered patterns at BEAM_FREQS, and the side-lobe gain per frequency
    up to 8 kHz (where the wide array's side-lobes rise: its spacing aliases)."""
    plt = _plt()
    dtheta = np.deg2rad(np.arange(-180, 180, 0.25))
    fig, axes = plt.subplots(2, 3, figsize=(16, 8.5))
    ax0 = axes[0, 0]
    for c, (label, xy) in enumerate(arrays):
        ax0.scatter(xy[:, 0], xy[:, 1], s=30 if c == 0 else 12, marker="os^"[c % 3],
                    facecolors="none" if c == 0 else f"C{c}", edgecolors=f"C{c}", label=label)
    ax0.add_patch(plt.Circle((0, 0), BODY_RADIUS, fill=False, ls="--", color="grey"))
    ax0.set_aspect("equal")
    ax0.set_xlabel("x (m), forward")
    ax0.set_ylabel("y (m)")
    ax0.set_title("layouts, top view")
    ax0.legend(fontsize=7, loc="lower left")
    for ax, f in zip([axes[0, 1], axes[0, 2], axes[1, 0], axes[1, 1]], BEAM_FREQS, strict=True):
        for c, (label, xy) in enumerate(arrays):
            p = patterns(xy, np.array([f]), np.array([0.0]), dtheta)[0, 0]
            ax.plot(np.rad2deg(dtheta), 10 * np.log10(np.maximum(p, 1e-6)), color=f"C{c}",
                    lw=1.1 if c == 0 else 0.9, label=label)
        ax.set_ylim(-35, 1)
        ax.set_xlim(-180, 180)
        ax.set_xticks(np.arange(-180, 181, 60))
        ax.set_title(f"beam pattern at {f:.0f} Hz, focus at 0 deg")
        ax.set_xlabel("azimuth (deg)")
        ax.set_ylabel("DSBF power (dB)")
        ax.grid(alpha=0.3)
    axes[1, 1].legend(fontsize=7, loc="lower center")
    ax = axes[1, 2]
    for c, (label, xy) in enumerate(arrays):
        _, freqs, per_f = figure(xy, fine=False, band=(BAND[0], HIGH_BAND[1]))
        ax.plot(freqs, per_f, color=f"C{c}", label=label)
    ax.axhline(16, color="r", ls="--", lw=1, label="paper: 16 dB")
    ax.axvspan(*BAND, color="grey", alpha=0.12, label="paper's band")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("main lobe / highest side-lobe (dB)")
    ax.set_title("side-lobe gain, mean over steering")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _jsonable(v: object) -> object:
    """JSON has no infinity: an unconstrained width target is written as null."""
    if isinstance(v, float) and not np.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_jsonable(x) for x in v]
    return v


def _fmt_target(t: float) -> str:
    return "none" if not np.isfinite(t) else f"{t:.1f}"


def main() -> int:
    global RMS_RADIUS_MIN
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--iterations", type=int, default=1500,
                    help="annealing steps per search (default 1500)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--widths", type=float, nargs="+", default=None,
                    help="700 Hz half-power width targets in deg (default: a sweep 36-100 plus "
                    "soundmap32's own width; 0 = unconstrained)")
    ap.add_argument("--families", nargs="+", default=["free", "8:0.07", "4:0.045"],
                    help="layout families: 'free', or a nested one as PAIRS:RADIUS (an inner "
                    "cluster of PAIRS pairs inside RADIUS m); default free 8:0.07 4:0.045")
    ap.add_argument("--rms-radius-min", type=float, default=RMS_RADIUS_MIN,
                    help="old proxy resolution constraint: minimum rms horizontal mic radius in m"
                    " (default 0: the measured width constrains instead)")
    ap.add_argument("--quick", action="store_true",
                    help="a tiny budget (2 width targets, 40 steps) to check the tool runs")
    ap.add_argument("--out", default=str(ROOT / "out/design_array"),
                    help="output folder for layouts, results.json and pictures "
                    "(default out/design_array; the shipped soundmap32.json is never written)")
    ap.add_argument("--docs", action="store_true",
                    help="also write docs/array_pareto.png and docs/beam_patterns.png")
    args = ap.parse_args()
    RMS_RADIUS_MIN = args.rms_radius_min
    out = Path(args.out)
    if out.resolve() == SHIPPED.parent.resolve():
        raise SystemExit(f"--out {out}: that is the shipped arrays folder; pick another")
    (out / "layouts").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    ref_xy = load_xy(SHIPPED)[0]
    ref = measure("soundmap32", "shipped", np.inf, ref_xy, [])
    uca_xy = np.stack([0.3 * np.cos(np.arange(32) * np.pi / 16),
                       0.3 * np.sin(np.arange(32) * np.pi / 16)], -1)
    uca = measure("uca32", "reference", np.inf, uca_xy, [])
    for m in (ref, uca):
        print(f"{m.name}: {m.figure_db:.2f} dB mean side-lobe gain 700-3000 Hz; 700 Hz "
              f"half-power width {m.width_db3:.1f} deg, null-to-null {m.width_nulls:.1f} deg; "
              f"rms radius {m.rms_radius:.3f} m; 3-8 kHz {m.high_figure_db:.2f} dB")

    iters = 40 if args.quick else args.iterations
    if args.quick:
        args.families = args.families[:2]
    if args.widths is not None:
        targets = sorted(w if w > 0 else np.inf for w in args.widths)
    elif args.quick:
        targets = [round(ref.width_db3, 1), 70.0]
    else:
        targets = sorted({36.0, 40.0, 44.0, 48.0, round(ref.width_db3, 1), 56.0, 62.0, 70.0,
                          80.0, 100.0, np.inf})
    results: list[Measured] = []
    ref_half = np.stack([np.linalg.norm(ref_xy[0::2], axis=1),
                         np.arctan2(ref_xy[0::2, 1], ref_xy[0::2, 0])], -1)
    for fi, fam in enumerate(args.families):
        prev: list[np.ndarray] = [ref_half] if fam == "free" else []
        inner_half, inner_radius, label = None, 0.0, "free"
        if fam != "free":
            try:
                pairs_s, radius_s = fam.split(":")
                pairs, inner_radius = int(pairs_s), float(radius_s)
            except ValueError:
                raise SystemExit(f"--families {fam}: expected 'free' or PAIRS:RADIUS") from None
            if not 0 < pairs < 16 or not 0 < inner_radius < BODY_RADIUS:
                raise SystemExit(f"--families {fam}: need 0 < PAIRS < 16, 0 < RADIUS < 0.3")
            inner_half = design_inner(np.random.default_rng([args.seed, fi, 99]), pairs,
                                      inner_radius, iters)
            label = f"nested{2 * pairs}_r{round(inner_radius * 1000)}"
        for ti, target in enumerate(targets):
            rng = np.random.default_rng([args.seed, fi, ti])
            half = search_one(rng, target, iters, inner_half, inner_radius, prev)
            if half is None:
                print(f"{label}, width <= {_fmt_target(target)} deg: no feasible start")
                continue
            prev = [half] + ([ref_half] if fam == "free" else [])
            xy = to_xy(half)
            inner = [] if inner_half is None else list(range(2 * len(inner_half)))
            name = f"{label}_w{_fmt_target(target)}"
            m = measure(name, label, target, xy, inner)
            m.file = str(out / "layouts" / f"{name}.json")
            write_layout(Path(m.file), name, xy, m, args.seed)
            results.append(m)
            print(f"{name}: {m.figure_db:.2f} dB, width {m.width_db3:.1f} deg "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)

    everyone = results + [ref, uca]
    for i in pareto_front([(m.width_db3, m.figure_db) for m in everyone]):
        everyone[i].on_front = True
    print("\nMeasured layouts (fine grid; * = on the Pareto front of figure vs 700 Hz width):")
    print(f"  {'layout':<18} {'target':>7} {'figure dB':>9} {'-3dB w':>7} {'nulls w':>8} "
          f"{'rms m':>6} {'3-8k dB':>8} {'inner 3-8k':>10} {'outer only':>10}")
    for m in sorted(everyone, key=lambda m: m.width_db3):
        inner = "" if m.inner_high_figure_db is None else f"{m.inner_high_figure_db:.2f}"
        outer = "" if m.outer_figure_db is None else f"{m.outer_figure_db:.2f}"
        print(f"{'*' if m.on_front else ' '} {m.name:<18} {_fmt_target(m.width_target):>7} "
              f"{m.figure_db:9.2f} {m.width_db3:7.1f} {m.width_nulls:8.1f} {m.rms_radius:6.3f} "
              f"{m.high_figure_db:8.2f} {inner:>10} {outer:>10}")

    # The comparison the issue asks for: >= 16 dB at today's width?
    at_ref = [m for m in results if m.width_db3 <= ref.width_db3 + 0.05]
    best = max(at_ref, key=lambda m: m.figure_db) if at_ref else None
    nested = [m for m in at_ref if m.inner_mics]
    best_nested = max(nested, key=lambda m: m.figure_db) if nested else None
    if best is not None:
        verdict = "reaches" if best.figure_db >= 16 else "does not reach"
        print(f"\nbest at soundmap32's width (<= {ref.width_db3:.1f} deg): {best.name} "
              f"{best.figure_db:.2f} dB: {verdict} 16 dB (soundmap32 {ref.figure_db:.2f} dB)")

    beams: list[tuple[str, np.ndarray]] = [("soundmap32 (shipped)", ref_xy)]
    if best_nested is not None:
        nxy = load_xy(Path(best_nested.file))[0]
        beams += [(f"{best_nested.name} (all 32)", nxy),
                  (f"{best_nested.name} inner {len(best_nested.inner_mics)}",
                   nxy[best_nested.inner_mics])]
    table = beam_table(beams)
    print("\nBeam patterns: mean main lobe / highest side-lobe (dB) and half-power width (deg)")
    for label, _ in beams:
        cells = [f"{r['freq']:.0f} Hz {r['gain_db']:5.1f} dB " + (
            f"{r['width_db3']:5.1f} deg" if r["width_db3"] <= 180 else " >180 deg")
                 for r in table if r["array"] == label]
        print(f"  {label:<30} " + " | ".join(cells))

    png_dir = ROOT / "docs" if args.docs else out
    plot_pareto(results, ref, uca, png_dir / "array_pareto.png")
    plot_beams(beams, png_dir / "beam_patterns.png")
    (out / "results.json").write_text(json.dumps(_jsonable(
        {"seed": args.seed, "iterations": iters, "quick": args.quick,
         "reference": asdict(ref), "uca": asdict(uca),
         "layouts": [asdict(m) for m in results], "beam_table": table}), indent=1) + "\n")
    print(f"\nwrote {out}/results.json, {len(results)} layouts under {out}/layouts, "
          f"{png_dir}/array_pareto.png, {png_dir}/beam_patterns.png "
          f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
