"""Acceptance 3 of issue 3: PCMs identification after the front-end's FBS separation.

Two held-out library clips of different classes play at once in a simulated 18 x 10 x 3 m room
(pyroomacoustics, image sources), 3 m from the robot's array at two azimuths, with white sensor
noise at 15 dB SNR. soundmap.frontend (DSBF -> MLF -> FBS, issue 2) gives per frame the detections
and their separated 513-bin spectra; each detection within TOL_DEG of a true source is identified
with the default PCMs models and scored against that source's label (correct / wrong / unknown).
Frames where the source's dry signal is below the PCMs silence floor are not scored. Detections
matching no source are counted apart.

Needs soundmap.frontend (Frontend, FrontendConfig) as documented in HELPERS.md; without it this
script says so and exits with status 2. ``--interim`` instead runs a stand-in (NOT the
front-end): delay-and-sum beams steered at the TRUE source azimuths (oracle directions, no MLF)
on a 32-mic circle of radius 0.25 m, then frequency band selection (each bin goes to the beam
where it is stronger), to check the PCMs side until the front-end lands.

    PYTHONPATH=python python tools/eval_pcms_separated.py [--pairs 8] [--seconds 4]
"""

from __future__ import annotations

import argparse
import itertools
import sys

import numpy as np
import soundfile as sf

from soundmap import library, pcms

TOL_DEG = 10.0
FS = 16000


def simulate(geometry, sources: list[np.ndarray], azimuths: list[float], snr_db: float,
             rng: np.random.Generator, distance: float = 3.0) -> np.ndarray:
    """(M, N) mic signals; the array centre at the paper room's map origin (0, 0, 0.8)."""
    import pyroomacoustics as pra

    pra.constants.set("rir_hpf_enable", False)
    room_dim = [18.0, 10.0, 3.0]  # paper room x in [-9, 9], y in [-5, 5] -> shifted by (9, 5)
    centre = np.array([9.0, 5.0, 0.8])
    room = pra.ShoeBox(room_dim, fs=FS, materials=pra.Material(0.45), max_order=6)
    for sig, az in zip(sources, azimuths, strict=True):
        a = np.deg2rad(az)
        pos = centre + [distance * np.cos(a), distance * np.sin(a), 0.4]
        room.add_source(pos.tolist(), signal=sig)
    mics = geometry.mics - geometry.mics.mean(axis=0) + centre
    room.add_microphone_array(pra.MicrophoneArray(mics.T, FS))
    room.simulate()
    y = room.mic_array.signals[:, : max(len(s) for s in sources)]
    noise = rng.standard_normal(y.shape)
    p_sig = np.mean(y ** 2)
    y = y + noise * np.sqrt(p_sig / 10 ** (snr_db / 10))
    return (0.5 * y / np.max(np.abs(y))).astype(np.float32)


def interim_separation(y: np.ndarray, mics: np.ndarray, azimuths: list[float]
                       ) -> list[np.ndarray]:
    """Oracle-direction DSBF + FBS stand-in: per source, (frames, 513) complex spectra."""
    spec = np.stack([pcms.frame_spectra(ch) for ch in y])  # (M, frames, 513)
    f = np.fft.rfftfreq(pcms.FRAME, 1 / FS)
    rel = mics - mics.mean(axis=0)
    beams = []
    for az in azimuths:
        u = np.array([np.cos(np.deg2rad(az)), np.sin(np.deg2rad(az)), 0.0])
        tau = -(rel @ u) / 343.0  # a far-field wave reaches mic m tau_m later than the centre
        steer = np.exp(2j * np.pi * f[None, :] * tau[:, None])  # (M, 513) undo the delays
        beams.append((spec * steer[:, None, :]).mean(axis=0))
    power = np.stack([np.abs(b) for b in beams])
    winner = power.argmax(axis=0)
    return [np.where(winner == s, b, 0).astype(np.complex64) for s, b in enumerate(beams)]


def run_interim(args: argparse.Namespace) -> int:
    from soundmap.io.arrays import ArrayGeometry

    library.prepare(verbose=False)
    models = pcms.PcmsModelSet.load(args.models or library.default_models_path())
    ang = 2 * np.pi * np.arange(32) / 32
    mics = np.stack([0.25 * np.cos(ang), 0.25 * np.sin(ang), np.zeros(32)], axis=1)
    geo = ArrayGeometry("interim-circle32", mics)
    classes = library.classes()
    tally = {c: np.zeros(3, int) for c in classes}
    for labs, az, y, active_frames in _scenes(args, geo, classes, models):
        sep = interim_separation(y, geo.mics, az)
        for j, s in enumerate(sep):
            active = active_frames[j]
            m = min(len(active), len(s))
            res = models.identify_batch(s[:m][active[:m]]) if active[:m].any() else []
            for r in res:
                col = 2 if r.label == pcms.UNKNOWN else (0 if r.label == labs[j] else 1)
                tally[labs[j]][col] += 1
        print(f"scene {labs[0]}@{az[0]:.0f} + {labs[1]}@{az[1]:.0f}")
    return _report(tally, unmatched=None, label="INTERIM oracle-direction DSBF+FBS stand-in")


def _scenes(args: argparse.Namespace, geo, classes: list[str], models: pcms.PcmsModelSet):
    """The two-source scenes both paths score, drawn in one seeded order: per scene the two
    labels, their azimuths, the simulated mic signals and, per source, which
    64-ms frames of its dry signal are above the PCMs silence floor."""
    rng = np.random.default_rng(0)
    n = int(args.seconds * FS)
    pairs = list(itertools.combinations(range(len(classes)), 2))
    rng.shuffle(pairs)
    for a, b in pairs[: args.pairs]:
        labs = [classes[a], classes[b]]
        sigs = _scene_signals(labs, n, rng)
        az = [float(rng.uniform(0, 360))]
        az.append((az[0] + rng.uniform(60, 300)) % 360)
        y = simulate(geo, sigs, az, args.snr, rng)
        active = [pcms.spectrum_level_db(pcms.frame_spectra(s / np.max(np.abs(s)) * 0.9))
                  > models.config.silence_floor_db for s in sigs]
        yield labs, az, y, active


def _scene_signals(labs: list[str], n: int, rng: np.random.Generator) -> list[np.ndarray]:
    sigs = []
    for c in labs:
        clips = library.clips(c, "test")
        x = sf.read(str(clips[int(rng.integers(len(clips)))]), dtype="float32")[0]
        x = np.tile(x, int(np.ceil(n / len(x))))[:n]
        sigs.append(x / (np.std(x) + 1e-9) * 0.1)
    return sigs


def _report(tally: dict, unmatched: int | None, label: str) -> int:
    total = sum(tally.values())
    print(f"\n{label}")
    print(f"{'class':18s} {'frames':>7s} {'correct':>8s} {'wrong':>7s} {'unknown':>8s}")
    for c, t in tally.items():
        if t.sum():
            print(f"{c:18s} {t.sum():7d} " + " ".join(f"{100 * v / t.sum():7.1f}%" for v in t))
    if total.sum() == 0:
        print("no frame scored")
        return 1
    r = total / total.sum()
    print(f"{'overall':18s} {total.sum():7d} {100 * r[0]:7.1f}% {100 * r[1]:6.1f}% "
          f"{100 * r[2]:7.1f}%   (target >= 75% correct, <= 8% wrong)")
    if unmatched is not None:
        print(f"detections matching no source (> {TOL_DEG} deg): {unmatched}")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", type=int, default=8, help="number of two-source scenes")
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--array", default="soundmap32")
    ap.add_argument("--snr", type=float, default=15.0)
    ap.add_argument("--models", default=None, help="model file (default: the library's)")
    ap.add_argument("--interim", action="store_true",
                    help="oracle-direction DSBF+FBS stand-in instead of soundmap.frontend")
    args = ap.parse_args()
    if args.interim:
        return run_interim(args)
    try:
        from soundmap.frontend import Frontend, FrontendConfig
    except ImportError as e:
        print(f"soundmap.frontend is not available ({e}); acceptance 3 needs the front-end "
              "(issue 2). Nothing measured.", file=sys.stderr)
        return 2
    from soundmap.io.arrays import ArrayGeometry

    library.prepare(verbose=False)
    models = pcms.PcmsModelSet.load(args.models or library.default_models_path())
    geo = ArrayGeometry.load(args.array)
    classes = library.classes()
    label_idx = {c: i for i, c in enumerate(models.labels)}
    tally = {c: np.zeros(3, int) for c in classes}  # correct, wrong, unknown
    unmatched = 0
    for labs, az, y, active in _scenes(args, geo, classes, models):
        fe = Frontend(geo, FrontendConfig())
        results = fe.process_recording(y)
        for i, fr in enumerate(results):
            for k, det in enumerate(fr.detections):
                err = [abs((det.azimuth_deg - t + 180) % 360 - 180) for t in az]
                j = int(np.argmin(err))
                if err[j] > TOL_DEG:
                    unmatched += 1
                    continue
                if i >= len(active[j]) or not active[j][i]:
                    continue
                r = models.identify(fr.separated[k])
                truth = labs[j]
                col = 2 if r.label == pcms.UNKNOWN else (0 if r.label == truth else 1)
                if truth not in label_idx and r.label == pcms.UNKNOWN:
                    col = 0
                tally[truth][col] += 1
        print(f"scene {labs[0]}@{az[0]:.0f} + {labs[1]}@{az[1]:.0f}: {len(results)} frames")
    return _report(tally, unmatched, label="soundmap.frontend (DSBF -> MLF -> FBS)")


if __name__ == "__main__":
    sys.exit(main())
