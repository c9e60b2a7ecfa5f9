"""``soundmap info``: what an array file holds and the analysis grid the pipeline uses."""

from __future__ import annotations

import argparse

import numpy as np


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "info",
        help="describe an array file and the STFT/DSBF analysis grid",
        description="Print an array's mic count, aperture and the paper's analysis settings "
        "(1024-sample frames, hop 512, 16 kHz, DSBF band 700-3000 Hz).",
    )
    p.add_argument("--array", default="soundmap32",
                   help="array JSON file or shipped name (soundmap32, circular8, planar16)")
    p.add_argument("--config", help="TOML/YAML/JSON config overriding the paper's defaults")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from soundmap.config import Config
    from soundmap.io.arrays import ArrayGeometry

    cfg = Config.load(args.config) if args.config else Config()
    geo = ArrayGeometry.load(args.array)
    centre = geo.mics.mean(axis=0)
    radius = np.linalg.norm(geo.mics[:, :2] - centre[:2], axis=1).max()
    fe = cfg.frontend
    print(f"array {geo.name}: {geo.size} mics, horizontal radius {radius:.3f} m")
    print(
        f"frames {fe.frame_length} samples @ {fe.sample_rate} Hz "
        f"({1000 * fe.frame_length / fe.sample_rate:.0f} ms), hop {fe.hop_length}; "
        f"DSBF band {fe.f_min:.0f}-{fe.f_max:.0f} Hz, azimuth step {fe.azimuth_step_deg} deg"
    )
    return 0
