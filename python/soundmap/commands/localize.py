"""``soundmap localize``: directions (and separated signals) of the sound sources in a
multichannel recording, frame by frame (paper III-A: DSBF -> MLF -> FBS)."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from soundmap.errors import InputError

DESCRIPTION = """\
Localize every sound source in each 64-ms frame (1024 samples, hop 512, 16 kHz) of a
multichannel recording with the array front-end: delay-and-sum beamforming over azimuth
(DSBF, 700-3000 Hz, 1-degree grid), main-lobe fitting (MLF) and frequency band selection (FBS).

Inputs:
  --audio   WAV (any channel count) or FLAC (<= 8 channels per file; give several FLAC files
            to stack their channels in order). Channel i is mic i of the array file. Other
            sample rates are resampled to 16 kHz.
  --array   JSON {"name": ..., "mics": [[x, y, z], ...]} in metres, robot frame (x forward,
            y left, z up), or a shipped name: soundmap32 (default), circular8, planar16.

Outputs:
  --csv     header t,azimuth_deg,power,fit_residual; one row per detection, strongest first
            within a frame. t = frame centre (s) = (512 i + 512) / 16000; azimuth in degrees,
            robot frame, counter-clockwise from x, 0..360; power = DSBF output power toward
            the source (per-bin mean |Y|^2 over 700-3000 Hz); fit_residual = normalised misfit
            of the main-lobe model (0 = perfect; peaks above frontend.max_fit_residual are
            rejected).
  --separate DIR   one mono 16-kHz WAV per source track (detections of consecutive frames
            within 10 degrees are one track), FBS-separated and overlap-added:
            DIR/track_<k>_<azimuth>deg.wav, plus DIR/tracks.csv (track,azimuth_deg,t0,t1).
  --plot PNG       the spatial spectrum over time (azimuth x time) with the detections.
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "localize",
        help="directions of the sound sources in a multichannel recording (DSBF+MLF+FBS)",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--audio", required=True, nargs="+", metavar="REC",
                   help="multichannel WAV, or several FLAC files stacked in order")
    p.add_argument("--array", default="soundmap32", metavar="ARRAY",
                   help="array JSON file or shipped name (default soundmap32)")
    p.add_argument("--csv", required=True, metavar="OUT.csv", help="detections CSV to write")
    p.add_argument("--separate", metavar="DIR", help="write FBS-separated WAVs per track here")
    p.add_argument("--config", metavar="F",
                   help="TOML/YAML/JSON config; its [frontend] section overrides the paper's "
                   "defaults (max_sources 6, min_peak_to_floor 1.2, max_fit_residual 0.2, ...)")
    p.add_argument("--plot", metavar="PNG", help="spatial spectrum over time picture")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from soundmap.config import Config
    from soundmap.frontend import Frontend
    from soundmap.io import ArrayGeometry, read_audio
    from soundmap.progress import progress

    cfg = Config.load(args.config) if args.config else Config()
    geo = ArrayGeometry.load(args.array)
    audio = read_audio(args.audio, channels=geo.size, sample_rate=cfg.frontend.sample_rate)
    if audio.samples.shape[1] < cfg.frontend.frame_length:
        raise InputError(f"audio has {audio.samples.shape[1]} samples; one frame needs "
                         f"{cfg.frontend.frame_length} (64 ms)")
    fe = Frontend(geo, cfg.frontend)
    results = fe.process_recording(audio.samples)
    out = Path(args.csv)
    out.parent.mkdir(parents=True, exist_ok=True)
    n_det = 0
    with out.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "azimuth_deg", "power", "fit_residual"])
        for r in progress(results, desc="writing", unit="frame"):
            for d in r.detections:
                w.writerow([f"{r.t:.3f}", f"{d.azimuth_deg:.2f}", f"{d.power:.6g}",
                            f"{d.fit_residual:.4f}"])
                n_det += 1
    print(f"{len(results)} frames, {n_det} detections -> {out}")
    if args.separate:
        n = write_tracks(fe, results, audio.samples.shape[1], Path(args.separate))
        print(f"{n} separated track(s) -> {args.separate}")
    if args.plot:
        plot_spectrogram(results, Path(args.plot))
        print(f"spatial spectrum over time -> {args.plot}")
    return 0


def tracks(results, max_jump_deg: float = 10.0, max_gap: int = 3) -> list[dict]:
    """Greedy association of detections into tracks: a detection joins the nearest track seen
    within max_gap frames and max_jump_deg degrees, else starts a new one."""
    out: list[dict] = []
    for i, r in enumerate(results):
        taken: set[int] = set()
        for j, d in enumerate(r.detections):
            best, best_e = None, max_jump_deg
            for k, tr in enumerate(out):
                if k in taken or i - tr["last"] > max_gap:
                    continue
                e = abs((d.azimuth_deg - tr["az"] + 180.0) % 360.0 - 180.0)
                if e <= best_e:
                    best, best_e = k, e
            if best is None:
                out.append({"az": d.azimuth_deg, "last": i, "items": []})
                best = len(out) - 1
            tr = out[best]
            tr["az"], tr["last"] = d.azimuth_deg, i
            tr["items"].append((i, j))
            taken.add(best)
    return out


def write_tracks(fe, results, length: int, folder: Path) -> int:
    from soundmap.frontend import overlap_add
    from soundmap.io import write_audio

    folder.mkdir(parents=True, exist_ok=True)
    hop, fs = fe.config.hop_length, fe.config.sample_rate
    rows = []
    for k, tr in enumerate(tracks(results)):
        frames = [results[i].separated[j] for i, j in tr["items"]]
        starts = [i * hop for i, _ in tr["items"]]
        sig = overlap_add(fe.stft, frames, starts, length)
        peak = float(np.max(np.abs(sig))) if sig.size else 0.0
        if peak > 1.0:
            sig = sig / peak
        az = float(np.rad2deg(np.angle(np.mean(np.exp(1j * np.deg2rad(
            [results[i].detections[j].azimuth_deg for i, j in tr["items"]])))))) % 360.0
        write_audio(folder / f"track_{k}_{az:.0f}deg.wav", sig, fs)
        t0 = results[tr["items"][0][0]].t
        t1 = results[tr["items"][-1][0]].t
        rows.append([k, f"{az:.2f}", f"{t0:.3f}", f"{t1:.3f}"])
    with (folder / "tracks.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["track", "azimuth_deg", "t0", "t1"])
        w.writerows(rows)
    return len(rows)


def plot_spectrogram(results, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = np.stack([r.spectrum.power for r in results], axis=1)
    az = results[0].spectrum.azimuths
    t = np.array([r.t for r in results])
    fig, ax = plt.subplots(figsize=(10, 4.5))
    ax.imshow(10 * np.log10(np.maximum(spec, 1e-6)), aspect="auto", origin="lower",
              extent=[t[0], t[-1], az[0], az[-1]], cmap="magma")
    dt = [r.t for r in results for _ in r.detections]
    da = [d.azimuth_deg for r in results for d in r.detections]
    ax.scatter(dt, da, s=6, c="cyan", label="MLF detections")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("azimuth (deg, robot frame)")
    ax.set_title("DSBF spatial spectrum (dB) and detections")
    ax.legend(loc="upper right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
