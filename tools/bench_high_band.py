"""Issue #15, acceptance 3, measured: a high-pitched target among other sources in the demo room.

Targets (one per scene):
- tone: a synthetic alarm-like beep, 3.2 kHz with its 6.4 kHz harmonic at -12 dB, 0.2 s on /
  0.2 s off (5 ms ramps);
- bell: the demo's "bell" clip, bell/test/5d930cce_alarm-clock-elapsed_00.wav, an alarm clock
  whose spectrum peaks at 7.81 kHz (99 % of its energy above 3 kHz, none in 700-3000 Hz).
Scene: the paper's demo room (paper-mapping.toml: 18 x 10 x 3 m, RT 0.15 s, diffuse pink noise at
15 dB SNR plus sensor noise at 40 dB, as `soundmap sim` renders it), soundmap32 static at one of
a few positions (heading 0), the target 2-4 m away and 3 other library test clips (voices,
music, dog, duck, ...) 1.5-5 m away at the same level at the array. pyroomacoustics shoebox
(Eyring absorption, image order 10). The same scenes also in a drier room (RT 0.05 s) and in
free field, to tell the room's share from the band's.

Scoring per 64-ms frame (hop 32 ms) of the front-end's detections:
- active frames of a source: its own noise-free image at the mics (pyroomacoustics premix) has a
  frame energy within 20 dB of its loudest frame;
- found: a detection within 5 deg of the source's azimuth; false: a frame with a detection
  within 5 deg of no source (% of all frames);
- onset frames: active frames whose energy rose >= 3 dB over the previous frame; steady: the
  rest. peak/med: the spatial spectrum's power at the target (max within +-2 deg) over its
  median over azimuth, mean over the frames (how far the target stands out before MLF).
Front-ends, through the config schema only: paper (700-3000 Hz, 6 subbands, the default), high
(3000-7900 Hz, 6 subbands) and wide (700-7900 Hz, 12 subbands); and, as a diagnosis, high with
the per-bin whitening halved (0.5) and off (0), which tell whether steady tone frames are lost to
the room's reflections or to the whitening (a sustained tone fills a few of the band's ~310 bins,
and whitening weighs every bin alike; an onset's transient spreads over many bins).
--oracle adds, per target, a single band of the target's own +-100 Hz (whitening 1 and 0): the
best any per-bin or per-band weighting could give it, since no other bin can drown or bias it.
Target (issue #15): the target found in >= 90 % of its active frames. About 1 min by default.

    PYTHONPATH=python .venv/bin/python tools/bench_high_band.py [--seeds 3] [--seconds 3] [--oracle]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
FS = 16000
HOP, FRAME = 512, 1024
ROOM = (18.0, 10.0, 3.0)
# Array positions (room coordinates, origin at a corner): on the demo robot's tour, clear of walls.
ARRAY_POSITIONS = ((4.0, 5.0), (9.0, 5.5), (14.0, 4.5))
ARRAY_HEIGHT = 0.8
BELL = "bell/test/5d930cce_alarm-clock-elapsed_00.wav"
OTHERS = ("female_voice", "male_voice", "classical_music", "dog", "duck", "running_water")
CONDITIONS = {"room RT 0.15 s": 0.15, "room RT 0.05 s": 0.05, "free field": None}
ACTIVE_DB, ONSET_DB, TOL_DEG = 20.0, 3.0, 5.0


def alarm_tone(seconds: float, rng: np.random.Generator) -> np.ndarray:
    """A smoke-alarm-like beep: 3.2 kHz + 6.4 kHz at -12 dB, 0.2 s on / 0.2 s off."""
    t = np.arange(int(seconds * FS)) / FS
    x = np.sin(2 * np.pi * 3200 * t) + 10 ** (-12 / 20) * np.sin(2 * np.pi * 6400 * t + 1.0)
    phase = (t + rng.uniform(0, 0.4)) % 0.4
    ramp = 0.005
    gate = np.clip(np.minimum(phase, 0.2 - phase) / ramp, 0.0, 1.0)  # 0 in the off half
    return x * 0.5 * (1 - np.cos(np.pi * gate))


def clip(path: Path, seconds: float, rng: np.random.Generator) -> np.ndarray:
    """A library clip from a random start, looped to `seconds`."""
    import soundfile as sf

    x, fs = sf.read(path, dtype="float64", always_2d=True)
    if fs != FS:
        raise SystemExit(f"{path}: {fs} Hz, expected {FS}")
    x = x.mean(axis=1)
    n = int(seconds * FS)
    return np.resize(np.roll(x, -int(rng.integers(len(x)))), n)


def unit_rms(x: np.ndarray) -> np.ndarray:
    """Unit RMS over the louder half of 32-ms blocks, so pauses do not inflate the level."""
    blocks = x[: len(x) // HOP * HOP].reshape(-1, HOP)
    e = np.mean(blocks**2, axis=1)
    return x / math.sqrt(float(np.mean(e[e >= np.median(e)])) + 1e-20)


@dataclass
class Scene:
    samples: np.ndarray  # (M, N) float32
    images: np.ndarray  # (n_src, M, N) noise-free image of each source; source 0 = the target
    azimuths: np.ndarray  # deg, array frame (heading 0)


def place(rng: np.random.Generator, centre: np.ndarray, lo: float, hi: float,
          taken: list[float]) -> tuple[np.ndarray, float]:
    """A source position lo-hi m from the array, inside the room (0.5 m margin), >= 20 deg from
    the azimuths taken (so that 'found' is unambiguous within 5 deg)."""
    while True:
        az = rng.uniform(0, 360)
        d = rng.uniform(lo, hi)
        p = centre[:2] + d * np.array([math.cos(math.radians(az)), math.sin(math.radians(az))])
        inside = 0.5 <= p[0] <= ROOM[0] - 0.5 and 0.5 <= p[1] <= ROOM[1] - 0.5
        if inside and all(abs((az - a + 180) % 360 - 180) >= 20 for a in taken):
            taken.append(az)
            return np.array([p[0], p[1], rng.uniform(0.8, 1.2)]), az


def simulate(geo, target: str, rt60: float | None, seed: int, seconds: float,
             n_others: int) -> Scene:
    import pyroomacoustics as pra

    from soundmap.io.library import library_root
    from soundmap.sim import acoustics as ac

    # The scene (positions, clips) depends on the seed and target only, not on the condition.
    rng = np.random.default_rng([seed, 0 if target == "tone" else 1])
    lib = library_root()
    centre = np.array([*ARRAY_POSITIONS[seed % len(ARRAY_POSITIONS)], ARRAY_HEIGHT])
    taken: list[float] = []
    sig = alarm_tone(seconds, rng) if target == "tone" else clip(lib / BELL, seconds, rng)
    sources = [(sig, *place(rng, centre, 2.0, 4.0, taken))]
    for label in rng.choice(OTHERS, n_others, replace=False):
        files = sorted((lib / str(label) / "test").glob("*.wav"))
        sources.append((clip(files[int(rng.integers(len(files)))], seconds, rng),
                        *place(rng, centre, 1.5, 5.0, taken)))
    if rt60 is None:
        room = pra.AnechoicRoom(3, fs=FS)
    else:
        v = ROOM[0] * ROOM[1] * ROOM[2]
        s = 2 * (ROOM[0] * ROOM[1] + ROOM[0] * ROOM[2] + ROOM[1] * ROOM[2])
        alpha = 1 - math.exp(-0.161 * v / (s * rt60))  # Eyring, as tests/python/frontend_scenes
        room = pra.ShoeBox(list(ROOM), fs=FS, materials=pra.Material(alpha), max_order=10)
    for x, pos, _ in sources:
        # Same direct-path level at the array for every source (1/r spreading undone).
        room.add_source(pos, signal=unit_rms(x) * 0.05 * np.linalg.norm(pos - centre))
    room.add_microphone_array(pra.MicrophoneArray((geo.mics - geo.mics.mean(0) + centre).T, FS))
    n = int(seconds * FS)
    premix = room.simulate(return_premix=True)[:, :, :n]
    clean = premix.sum(axis=0)
    p_sig = float(np.mean(clean**2))
    # Diffuse pink noise at 15 dB SNR and sensor noise at 40 dB, as soundmap.sim.render does.
    nrng = np.random.default_rng([seed, 202])
    nfft = 512
    f = np.arange(nfft // 2 + 1) * FS / nfft
    noise = ac.coherent_noise(ac.diffuse_mixing(geo.mics, nfft, FS), n, nrng,
                              1.0 / np.sqrt(np.maximum(f, 50.0)))
    noise *= math.sqrt(p_sig / 10 ** 1.5 / float(np.mean(noise**2)))
    sensor = nrng.standard_normal(clean.shape) * math.sqrt(p_sig / 1e4)
    return Scene((clean + noise + sensor).astype(np.float32), premix.astype(np.float32),
                 np.array([a for _, _, a in sources]))


def frame_energy(image: np.ndarray) -> np.ndarray:
    """Mean energy over the mics of each front-end frame (frame i: [512 i, 512 i + 1024))."""
    n = (image.shape[1] - FRAME) // HOP + 1
    e = np.array([np.mean(image[:, i * HOP:i * HOP + FRAME] ** 2) for i in range(n)])
    return 10 * np.log10(e + 1e-30)


def angle_error(a, b) -> np.ndarray:
    return np.abs((np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0)


def score(fe, scene: Scene) -> dict[str, float]:
    """Counts of one scene (summed over scenes by the caller)."""
    results = fe.process_recording(scene.samples)
    energy = [frame_energy(im) for im in scene.images]
    grid = np.asarray(results[0].spectrum.azimuths)
    c = dict.fromkeys(("frames", "false", "act", "hit", "on", "on_hit", "st", "st_hit",
                       "on_pm", "st_pm", "oth", "oth_hit"), 0.0)
    for i, r in enumerate(results):
        if i == 0:
            continue  # no previous frame to tell an onset
        est = np.array([d.azimuth_deg for d in r.detections])
        near = [bool(len(est)) and bool(np.any(angle_error(est, a) <= TOL_DEG))
                for a in scene.azimuths]
        c["frames"] += 1
        if len(est):
            far = np.all(angle_error(est[:, None], scene.azimuths[None]) > TOL_DEG, axis=1)
            c["false"] += bool(far.any())
        for s, e in enumerate(energy):
            if e[i] < e.max() - ACTIVE_DB:
                continue
            if s > 0:
                c["oth"] += 1
                c["oth_hit"] += near[s]
                continue
            p = np.asarray(r.spectrum.power)
            at = p[angle_error(grid, scene.azimuths[0]) <= 2.0].max() / np.median(p)
            kind = "on" if e[i] - e[i - 1] >= ONSET_DB else "st"
            c["act"] += 1
            c["hit"] += near[0]
            c[kind] += 1
            c[kind + "_hit"] += near[0]
            c[kind + "_pm"] += at
    return c


# The target's own frequencies (bell: 97 % of its energy within 100 Hz of 7809 Hz).
TARGET_HZ = {"tone": 3200.0, "bell": 7809.0}


def configs(target: str | None = None, oracle: bool = False):
    from soundmap.config import Config

    base = Config().frontend
    rows = {
        "paper 700-3000 Hz, 6 bands": base,
        "high 3000-7900 Hz, 6 bands": dataclasses.replace(base, f_min=3000.0, f_max=7900.0),
        "wide 700-7900 Hz, 12 bands": dataclasses.replace(base, f_max=7900.0, subbands=12),
        # Diagnosis, not candidates: per-bin whitening gives a tone's few bins the weight of
        # every noise bin; these rows tell that from the room's reflections.
        "high, whitening 0.5": dataclasses.replace(base, f_min=3000.0, f_max=7900.0,
                                                   whitening=0.5),
        "high, whitening 0": dataclasses.replace(base, f_min=3000.0, f_max=7900.0,
                                                 whitening=0.0),
    }
    if oracle and target is not None:
        # The ceiling of any bin weighting: only the target's own bins (+-100 Hz around its
        # frequency, known here from the clip), so no other bin can drown or bias it. What
        # this misses, the room and the other sources in those bins take.
        f0 = TARGET_HZ[target]
        lo, hi = f0 - 100.0, min(f0 + 100.0, 7950.0)
        for w in (1.0, 0.0):
            rows[f"oracle {lo:.0f}-{hi:.0f} Hz, w {w:g}"] = dataclasses.replace(
                base, f_min=lo, f_max=hi, subbands=1, whitening=w)
    return rows


def pct(a: float, b: float) -> str:
    return f"{100 * a / b:5.1f}" if b else "  -  "


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3,
                    help="scenes per (target, condition); seed k puts the array at position "
                         "k mod 3 (default 3)")
    ap.add_argument("--seconds", type=float, default=3.0, help="seconds per scene (default 3)")
    ap.add_argument("--others", type=int, default=3, choices=range(0, 5),
                    help="other sources beside the target (default 3; 0: the target alone)")
    ap.add_argument("--targets", default="tone,bell", help="comma list of tone, bell")
    ap.add_argument("--conditions", default=",".join(CONDITIONS),
                    help=f"comma list of {', '.join(repr(k) for k in CONDITIONS)}")
    ap.add_argument("--oracle", action="store_true",
                    help="also the diagnosis rows 'oracle': a single band of the target's own "
                         "+-100 Hz (the best any per-bin weighting could give it)")
    ap.add_argument("--seed-offset", type=int, default=0,
                    help="first scene seed (default 0; use e.g. 100 for development scenes "
                         "that the reported seeds never see)")
    args = ap.parse_args()
    from soundmap.frontend import Frontend
    from soundmap.io import ArrayGeometry

    geo = ArrayGeometry.load("soundmap32")
    targets = [t for t in args.targets.split(",") if t]
    conds = [k for k in args.conditions.split(",") if k]
    for t in targets:
        if t not in ("tone", "bell"):
            raise SystemExit(f"unknown target {t!r}")
    for k in conds:
        if k not in CONDITIONS:
            raise SystemExit(f"unknown condition {k!r}")
    print(f"soundmap32 static, {args.seeds} scene(s) of {args.seconds:g} s per (target, "
          f"condition), {args.others} other source(s) at the target's level, 15 dB SNR pink "
          f"diffuse noise; active: within {ACTIVE_DB:g} dB of the loudest frame, onset: "
          f">= {ONSET_DB:g} dB rise; found: within {TOL_DEG:g} deg")
    names = {"tone": "3.2 kHz alarm-like tone", "bell": "demo bell (alarm clock, 7.8 kHz)"}
    for t in targets:
        fes = {name: Frontend(geo, cfg) for name, cfg in configs(t, args.oracle).items()}
        print(f"\n{names[t]}")
        print(f"{'condition':15s} {'front-end':27s} {'active':>6s} {'found%':>6s} "
              f"{'onset':>5s} {'on%':>5s} {'steady':>6s} {'st%':>5s} {'pk/med on':>9s} "
              f"{'pk/med st':>9s} {'others%':>7s} {'false%':>6s}")
        for k in conds:
            tot = {n: dict.fromkeys(("frames",), 0.0) for n in fes}
            for seed in range(args.seed_offset, args.seed_offset + args.seeds):
                scene = simulate(geo, t, CONDITIONS[k], seed, args.seconds, args.others)
                for n, fe in fes.items():
                    for key, v in score(fe, scene).items():
                        tot[n][key] = tot[n].get(key, 0.0) + v
            for n, c in tot.items():
                pm_on = c["on_pm"] / c["on"] if c["on"] else float("nan")
                pm_st = c["st_pm"] / c["st"] if c["st"] else float("nan")
                print(f"{k:15s} {n:27s} {int(c['act']):6d} {pct(c['hit'], c['act']):>6s} "
                      f"{int(c['on']):5d} {pct(c['on_hit'], c['on'])} {int(c['st']):6d} "
                      f"{pct(c['st_hit'], c['st'])} {pm_on:9.2f} {pm_st:9.2f} "
                      f"{pct(c['oth_hit'], c['oth']):>7s} {pct(c['false'], c['frames']):>6s}",
                      flush=True)
    print(f"\ntarget (issue #15): found >= 90 % of the target's active frames; others%: "
          f"(other source, active frame) pairs found; false%: frames with a detection "
          f"{TOL_DEG:g} deg from every source")
    return 0


if __name__ == "__main__":
    sys.exit(main())
