"""Benchmark of the array front-end (issue 2, acceptance 6): one simulated 60-s 32-channel
recording (pyroomacoustics, the paper's 10 x 18 x 3 m room at RT 0.15 s, three speech-like
sources, 15 dB SNR), processed one 64-ms frame at a time by soundmap (DSBF+MLF+FBS) and by
pyroomacoustics' SRP-PHAT and MUSIC (pra.doa, same 360-point grid, same 700-3000 Hz band,
told the true source count). Prints accuracy (each source within 5 deg), per-frame time, the
speed ratio and soundmap's real-time factor on one core.

    PYTHONPATH=python /work/devenv/bin/python tools/bench_frontend.py [--seconds 60]
"""

from __future__ import annotations

import os

# One core for everyone: set before numpy/BLAS load.
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import re  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "python"))

from frontend_scenes import angle_error, simulate  # noqa: E402
from soundmap.frontend import Frontend  # noqa: E402
from soundmap.io import ArrayGeometry, write_audio  # noqa: E402

AZIMUTHS = np.array([30.0, 110.0, 250.0])
FS, N, HOP = 16000, 1024, 512


def score(per_frame: list[np.ndarray], valid: np.ndarray) -> tuple[np.ndarray, float]:
    """Per-source rate of frames with an estimate within 5 deg; spurious share."""
    hits = np.zeros(len(AZIMUTHS))
    total = spurious = 0
    n = 0
    for est, ok in zip(per_frame, valid, strict=True):
        if not ok:
            continue
        n += 1
        for i, a in enumerate(AZIMUTHS):
            hits[i] += bool(len(est)) and angle_error(est, a).min() <= 5.0
        total += len(est)
        spurious += sum(angle_error(e, AZIMUTHS).min() > 5.0 for e in est)
    return hits / max(n, 1), spurious / max(total, 1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--peer-frames", type=int, default=150,
                    help="the peers take ~0.2-0.6 s per frame: run them on this many frames "
                    "spread evenly over the recording (default 150; 0 = all)")
    args = ap.parse_args()
    import pyroomacoustics as pra

    geo = ArrayGeometry.load("soundmap32")
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    sc = simulate(geo, AZIMUTHS, rng=rng, seconds=args.seconds, rt60=0.15,
                  room=(10.0, 18.0, 3.0), distance=2.5)
    x = sc.samples
    print(f"simulated {args.seconds:.0f} s x {x.shape[0]} ch, sources at {AZIMUTHS} deg, "
          f"RT 0.15 s, 15 dB SNR ({time.perf_counter() - t0:.1f} s)")
    n_frames = (x.shape[1] - N) // HOP + 1
    starts = np.arange(n_frames) * HOP
    valid = starts >= sc.onset

    fe = Frontend(geo)
    stft = fe.stft
    spectra = [stft.forward(np.ascontiguousarray(x[:, s:s + N])) for s in starts]

    # soundmap, whole recording in the C++ loop (STFT included), and per frame from spectra.
    c0 = time.process_time()
    res = fe._core.process_recording(x)
    t_rec = (time.process_time() - c0) / n_frames
    c0 = time.process_time()
    for s in spectra:
        fe._core.process_spectra(s)
    t_spec = (time.process_time() - c0) / n_frames
    sm_est = [np.array([d.azimuth_deg for d in r.detections]) for r in res]
    sm_rates, sm_spur = score(sm_est, valid)
    # The spatial-spectrum seam's second method: SRP-PHAT under the same MLF and FBS.
    from dataclasses import replace

    from soundmap.config import FrontendConfig

    fe_srp = Frontend(geo, replace(FrontendConfig(), spatial_spectrum="srp-phat"))
    c0 = time.process_time()
    srp_res = [fe_srp._core.process_spectra(s) for s in spectra]
    t_srp = (time.process_time() - c0) / n_frames
    srp_rates, srp_spur = score([np.array([d.azimuth_deg for d in r.detections])
                                 for r in srp_res], valid)

    n_peer = n_frames if args.peer_frames <= 0 else min(args.peer_frames, n_frames)
    peer_idx = np.unique(np.linspace(0, n_frames - 1, n_peer).round().astype(int))
    sm_peer_rates, _ = score([sm_est[i] for i in peer_idx], valid[peer_idx])
    grid = np.deg2rad(np.arange(360.0))
    mics2d = (geo.mics - geo.mics.mean(axis=0))[:, :2].T
    peers = {}
    for name in ("SRP", "MUSIC"):
        doa = pra.doa.algorithms[name](mics2d, FS, N, c=343.0, num_src=len(AZIMUTHS),
                                       azimuth=grid)
        est = []
        c0 = time.process_time()
        for i in peer_idx:
            s = spectra[i]
            doa.locate_sources(s[:, :, None], num_src=len(AZIMUTHS), freq_range=[700.0, 3000.0])
            est.append(np.rad2deg(np.asarray(doa.azimuth_recon)) % 360.0)
        t = (time.process_time() - c0) / len(peer_idx)
        rates, spur = score(est, valid[peer_idx])
        peers[name] = (t, rates, spur)

    print(f"\n{n_frames} frames of 64 ms (hop 32 ms), one frame at a time, one core; peers on "
          f"{len(peer_idx)} frames spread over the recording (soundmap on those same frames: "
          f"{np.round(sm_peer_rates, 3)})")
    print(f"{'method':<28}{'within 5 deg (per source)':<30}{'spurious':>9}{'ms/frame':>10}")
    print(f"{'soundmap DSBF+MLF+FBS':<28}{str(np.round(sm_rates, 3)):<30}{sm_spur:>9.3f}"
          f"{1e3 * t_spec:>10.3f}")
    print(f"{'soundmap SRP-PHAT+MLF+FBS':<28}{str(np.round(srp_rates, 3)):<30}{srp_spur:>9.3f}"
          f"{1e3 * t_srp:>10.3f}")
    for name, (t, rates, spur) in peers.items():
        label = "pra SRP-PHAT" if name == "SRP" else "pra MUSIC"
        print(f"{label + ' (oracle count)':<28}{str(np.round(rates, 3)):<30}{spur:>9.3f}"
              f"{1e3 * t:>10.3f}")
    for name, (t, _, _) in peers.items():
        print(f"speed ratio {name} / soundmap per frame: {t / t_spec:.0f}x")
    print(f"soundmap real-time factor on one core (hop 32 ms / time per frame): "
          f"{0.032 / t_spec:.0f}x from spectra (DSBF+MLF+FBS), {0.032 / t_rec:.0f}x with STFT "
          f"(process_recording, Python conversion of results included)")

    exe = ROOT / "build-dev" / "cpp" / "examples" / "localize_wav"
    if exe.exists():
        with tempfile.TemporaryDirectory() as tmp:
            wav = Path(tmp) / "rec.wav"
            write_audio(wav, x / np.abs(x).max() * 0.9, FS)
            p = subprocess.run([str(exe), str(ROOT / "python/soundmap/data/arrays/soundmap32.json"),
                                str(wav), str(Path(tmp) / "o.csv")], capture_output=True,
                               text=True, check=True)
            line = p.stderr.strip().splitlines()[-1]
            print(f"C++ localize_wav stage timing: {line}")
            m = re.search(r"DSBF\+MLF\+FBS ([0-9.]+) ms", line)
            if m:
                print(f"  -> DSBF+MLF+FBS {float(m.group(1)):.3f} ms per 32-ms hop in C++ "
                      f"({32.0 / float(m.group(1)):.0f}x real time; target >= 100x)")
    else:
        print(f"(build {exe} for the C++ per-stage timing)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
