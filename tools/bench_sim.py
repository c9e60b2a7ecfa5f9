"""Benchmark the moving-robot simulator on paper-mapping (11 loudspeakers, 10 x 18 m room, RT20
150 ms, SNR 15 dB) against a naive per-pose pyroomacoustics ``simulate()`` loop on the same scene.

soundmap's figure: wall time of ``soundmap.sim.render`` for the whole scene (default 60 s of
motion, cache off), everything included (RT calibration, RIRs, convolution, noise, files).
Peer's figure: the same key poses rendered by a loop that, per pose, builds a pyroomacoustics
ShoeBox, computes its RIRs and calls ``simulate()`` on the signal segment that pose covers, then
crossfades (the maintainers' recipe). Two variants: (a) pyroomacoustics' own ISM at the same image
order (its compute_rir + simulate), (b) simulate() fed soundmap's RIRs (the identical output:
checked). The naive loop is timed on a subset of poses and extrapolated to all of them (printed).

If the sound library or the shipped soundmap32 array are not available, the bench synthesizes 11
distinct test signals / a 32-mic test geometry and says so.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import soundfile as sf

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "python"))

from soundmap.errors import InputError  # noqa: E402
from soundmap.io import ArrayGeometry  # noqa: E402
from soundmap.sim import Scenario, render, reverb_model  # noqa: E402
from soundmap.sim import acoustics as ac  # noqa: E402
from soundmap.sim.render import build_trajectory, key_times, mic_positions, sound_files  # noqa: E402

FS = 16000


def synth_signals(d: Path, n: int, seconds: float = 8.0) -> list[Path]:
    """11 distinct test signals: tones, chirps, AM noise bands, clicks, harmonic 'voices'."""
    rng = np.random.default_rng(11)
    t = np.arange(int(seconds * FS)) / FS
    sigs = [
        np.sin(2 * np.pi * 440 * t) + 0.5 * np.sin(2 * np.pi * 660 * t),
        np.sin(2 * np.pi * (300 + 200 * np.sin(2 * np.pi * 0.5 * t)) * t),
        rng.standard_normal(len(t)) * (0.5 + 0.5 * np.sin(2 * np.pi * 3 * t)),
        np.sign(np.sin(2 * np.pi * 2 * t)) * np.sin(2 * np.pi * 1200 * t),
        sum(np.sin(2 * np.pi * 150 * k * t) / k for k in range(1, 12)),
        np.sin(2 * np.pi * 2500 * t) * (np.sin(2 * np.pi * 8 * t) > 0),
        np.convolve(rng.standard_normal(len(t)), np.ones(8) / 8, "same"),
        (np.mod(t, 0.5) < 0.02) * rng.standard_normal(len(t)),
        np.sin(2 * np.pi * 4000 * t) * (1 + np.sin(2 * np.pi * 40 * t)),
        np.sin(2 * np.pi * (800 + 400 * t % 1.0) * t),
        sum(np.sin(2 * np.pi * 220 * k * t) / k**2 for k in range(1, 8)),
    ]
    paths = []
    for i, s in enumerate(sigs[:n]):
        p = d / f"synth{i + 1:02d}.wav"
        sf.write(p, (0.3 * s / np.max(np.abs(s))).astype(np.float32), FS)
        paths.append(p)
    return paths


def test_array(d: Path) -> Path:
    ang = np.arange(16) * 2 * np.pi / 16
    mics = [[0.25 * math.cos(a), 0.25 * math.sin(a), 0.0] for a in ang]
    mics += [[0.12 * math.cos(a + 0.2), 0.12 * math.sin(a + 0.2), 0.05] for a in ang[::2]]
    mics += [[0.05 * math.cos(a), 0.05 * math.sin(a), -0.03] for a in ang[::2]]
    p = d / "bench32.json"
    p.write_text(json.dumps({"name": "bench32 (test geometry)", "mics": mics}))
    return p


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--naive-poses", type=int, default=8, help="poses timed in the naive loop")
    args = ap.parse_args()
    os.environ["SOUNDMAP_SIM_CACHE"] = "off"
    tmp = Path(tempfile.mkdtemp(prefix="bench-sim-"))
    scn = Scenario.load("paper-mapping").with_duration(args.duration)
    try:
        ArrayGeometry.load(scn.array)
        print(f"array: shipped {scn.array}")
    except InputError:
        scn = dataclasses.replace(scn, array=str(test_array(tmp)))
        print("array: soundmap32 not available here; using a 32-mic test geometry (2 rings + "
              "centre cluster, radius 0.25 m)")
    try:
        sound_files(scn)
        print("sounds: sound-library test clips of the 11 labels")
    except InputError as e:
        paths = synth_signals(tmp, len(scn.speakers))
        scn = dataclasses.replace(scn, speakers=[
            dataclasses.replace(sp, sound=p) for sp, p in zip(scn.speakers, paths, strict=True)])
        print(f"sounds: library unavailable ({str(e)[:80]}...); using 11 synthesized test signals")

    t0 = time.perf_counter()
    res = render(scn, out_dir=tmp / "out", cache=False, show_progress=False)
    t_ours = time.perf_counter() - t0
    tr = res.truth
    print(f"soundmap.sim.render: {args.duration:g} s of motion, {res.audio.shape[0]} mics, "
          f"{len(scn.speakers)} speakers, {tr['key_poses']} key poses, RT20 "
          f"{tr['rt20_s'] * 1000:.1f} ms: {t_ours:.1f} s wall")

    # ---- naive per-pose pyroomacoustics loop on a subset of the same key poses ----
    import pyroomacoustics as pra

    geo = ArrayGeometry.load(scn.array)
    traj = build_trajectory(scn)
    key_n = key_times(traj, geo, scn, scn.duration, FS)
    key_pose = traj.at(key_n / FS)
    r = scn.room
    model = reverb_model(scn)
    src = np.array([s.position - r.origin for s in scn.speakers])
    acou = ac.ShoeboxAcoustics(r.size, src, model, FS, scn.seed)
    tails = acou.tails(geo.mics)
    signals = res.sources
    pick = np.linspace(1, len(key_n) - 2, args.naive_poses).astype(int)

    def naive(k: int, own_rirs: bool) -> tuple[np.ndarray, int]:
        a, b = key_n[k - 1], key_n[k + 1]
        length = acou.length if own_rirs else 8000
        a0 = max(0, a - length)
        mics = mic_positions(geo, key_pose[k:k + 1], scn.array_height)[0] - r.origin
        room = pra.ShoeBox(r.size, fs=FS, materials=pra.Material(model.absorption),
                           max_order=model.max_order, air_absorption=False)
        for pos, sig in zip(src, signals, strict=True):
            room.add_source(pos, signal=sig[a0:b])
        room.add_microphone_array(mics.T)
        if own_rirs:
            h = acou.ism_rirs(mics) + tails
            room.rir = [[h[s, m] for s in range(len(src))] for m in range(geo.size)]
        room.simulate()
        y = room.mic_array.signals[:, a - a0:b - a0]
        onehot = np.zeros(len(key_n))
        onehot[k] = 1
        return y * np.interp(np.arange(a, b), key_n, onehot), a

    times = {}
    for own in (False, True):
        t0 = time.perf_counter()
        for k in pick:
            y, a = naive(int(k), own)
        times[own] = (time.perf_counter() - t0) / len(pick)
    # identical output check for variant (b): sum the contributions of keys around one sample
    k = int(pick[len(pick) // 2])
    acc = np.zeros((geo.size, key_n[k + 1] - key_n[k]))
    for j in (k, k + 1):
        y, a = naive(j, True)
        lo = key_n[k] - a
        acc += y[:, lo:lo + acc.shape[1]]
    ours = res.sources is not None and res.audio
    clean_ref = acc
    # compare with a noise-free render of the same window: rebuild from our engine output
    from soundmap.sim.render import convolve_moving

    def rir_at(j: int) -> np.ndarray:
        m = mic_positions(geo, key_pose[j:j + 1], scn.array_height)[0] - r.origin
        return acou.ism_rirs(m) + tails

    n_end = int(key_n[k + 1])
    sub_keys = key_n[: k + 3]
    ours = convolve_moving(signals[:, :n_end + 1], sub_keys, rir_at, acou.length, n_end,
                           geo.size, show=False)[:, key_n[k]:n_end]
    rel = np.linalg.norm(ours - clean_ref) / np.linalg.norm(clean_ref)
    n = len(key_n)
    naive_a, naive_b = times[False] * n, times[True] * n
    print(f"naive loop (a) pyroomacoustics ShoeBox(order {model.max_order}) + compute_rir + "
          f"simulate per pose: {times[False]:.3f} s/pose on {len(pick)} poses -> "
          f"{naive_a:.1f} s extrapolated to {n} poses (no late tail: pyroomacoustics has none)")
    print(f"naive loop (b) simulate() fed soundmap's RIRs per pose: {times[True]:.3f} s/pose -> "
          f"{naive_b:.1f} s for {n} poses; its output equals soundmap's block engine with the "
          f"same RIRs to {rel:.1e} relative")
    print(f"ratio naive/soundmap: (a) {naive_a / t_ours:.1f}x, (b) {naive_b / t_ours:.1f}x "
          f"(targets: render <= 60 s, >= 3x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
