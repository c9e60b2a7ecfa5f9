"""Stated limits on every number that sizes an allocation or a loop (issue #12: no input or
parameter makes soundmap allocate more than 2 GB or loop for more than 60 s before a clear
error). Each limit is checked before anything is allocated, with a message naming the key or
file, the value and the limit. docs/robustness.md lists them with what each one bounds; the C++
constructors check the same bounds (cpp/src: dsbf, triangulation, occupancy_map).

The bounds are far outside what the method uses (the paper's 1-degree grid, 1000-3000
particles, a 190 x 115-cell map at 0.1 m, 60-s scenes), so they only refuse typos and hostile
input: a step of 0.001 deg, 1e9 particles, a 100000 x 100000 map image, a 1e9-s scene.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from soundmap.errors import InputError


@dataclass(frozen=True)
class Limit:
    lo: float | None  # inclusive bounds; None = unbounded on that side
    hi: float | None
    why: str  # what the number sizes


# Config keys (dotted) that size an allocation or a loop, with their bounds.
CONFIG: dict[str, Limit] = {
    # front-end: steering vectors are mics x bins x azimuths complex floats per frame
    "frontend.azimuth_step_deg": Limit(0.1, 90.0, "the spatial-spectrum grid (3600 azimuths "
                                                  "at most)"),
    "frontend.subbands": Limit(1, 64, "DSBF sub-bands (a main-lobe model each)"),
    "frontend.max_sources": Limit(1, 64, "MLF detections per frame"),
    "frontend.max_candidates": Limit(1, 1024, "MLF peaks examined per frame"),
    "frontend.max_window_deg": Limit(None, 180.0, "the MLF fit window"),
    # channel health: sample and cross-spectrum buffers
    "health.window": Limit(None, 60.0, "the level / clipping window (s of samples kept)"),
    "health.delay_window": Limit(None, 600.0, "the delay estimate's averaging window (s)"),
    "health.every": Limit(1, 100000, "frames between level checks"),
    "health.delay_every": Limit(1, 100000, "frames between delay checks"),
    # streams and triangulation
    "tracking.window": Limit(None, 600.0, "observations kept per stream (s)"),
    "tracking.prediction_window": Limit(None, 600.0, "bearings fitted per prediction (s)"),
    "tracking.time_limit": Limit(None, 3600.0, "how long a silent stream lives (s)"),
    "tracking.occlusion_time_limit": Limit(None, 3600.0, "how long an occluded stream waits"),
    "tracking.min_observations": Limit(None, 1_000_000, "observations before a stream maps"),
    "triangulation.window": Limit(None, 600.0, "bearings per triangulation (s)"),
    "triangulation.max_bearings": Limit(2, 1000, "N: N(N-1)/2 cross points per estimate"),
    "triangulation.ransac_starts": Limit(1, 1000, "RANSAC starts per estimate"),
    "triangulation.min_cross_points": Limit(None, 1_000_000, "cross points per position"),
    "triangulation.fusion_interval": Limit(None, 3600.0, "s between fused estimates"),
    "triangulation.fusion_max_windows": Limit(2, 4096, "window estimates per stream (consensus: "
                                              "their square each step)"),
    "source_map.max_chunks": Limit(4, 100_000, "bearing chunks kept per map source"),
    "source_map.chunk_keep": Limit(2, 100_000, "bearings kept per chunk"),
    "source_map.min_observations": Limit(None, 1_000_000, "bearings before a source maps"),
    "source_map.first_chunk_bearings": Limit(None, 100_000, "bearings of a first chunk"),
    "source_map.min_chunk_bearings": Limit(2, 100_000, "bearings of a chunk"),
    "source_map.chunk_duration": Limit(None, 3600.0, "s of bearings per chunk"),
    # particle filter: MRPT keeps a pose and a weight per particle and weighs each per ray; 1e6
    # particles took 49 CPU-s for the prior and one step here (277 MB), 2e5 4.2 s (160 MB)
    "localization.min_particles": Limit(1, 200_000, "particles (KLD lower bound)"),
    "localization.max_particles": Limit(1, 200_000, "particles (KLD upper bound)"),
    "localization.global_particles": Limit(1, 200_000, "particles of the uniform prior"),
    "localization.recovery_particles": Limit(1, 200_000, "particles after an injection"),
    "localization.laser_rays": Limit(2, 10_000, "rays per scan"),
    "localization.lf_decimation": Limit(1, 10_000, "every n-th ray weighs the particles"),
    "localization.refine_iterations": Limit(0, 1000, "Gauss-Newton iterations per step"),
    "localization.rate_hz": Limit(None, 1000.0, "filter steps per second"),
    "localization.kld_bin_xy": Limit(0.001, None, "KLD histogram bins (m)"),
    "localization.kld_bin_phi_deg": Limit(0.01, None, "KLD histogram bins (deg)"),
    "localization.laser_max_range": Limit(None, 1000.0, "ray casting (m)"),
    "localization.lf_max_corr_distance": Limit(None, 10.0, "likelihood-field reach (m)"),
    # planning: trajectory samples = duration x rate; inflation disc of robot_radius
    "planning.rate_hz": Limit(None, 1000.0, "trajectory samples per second"),
    "planning.robot_radius": Limit(None, 10.0, "the obstacle inflation disc (m)"),
    "planning.path_clearance": Limit(None, 10.0, "extra inflation (m)"),
    "planning.mean_speed": Limit(0.01, None, "the trajectory's duration (length / speed)"),
    "planning.max_speed": Limit(0.01, None, "the trajectory's duration"),
    "planning.max_accel": Limit(0.01, None, "the velocity profile's duration (speed / accel)"),
    "planning.max_angular_speed": Limit(0.01, None, "the in-place turns' duration"),
    "planning.max_angular_accel": Limit(0.01, None, "the in-place turns' duration"),
    "planning.max_curvature_rate": Limit(0.001, None, "the curvature polynomials' length"),
    "planning.planner_time_limit": Limit(None, 60.0, "s a sampling planner runs per leg"),
    "planning.subgoal_distance": Limit(0.01, None, "subgoals along the path"),
    "planning.min_subgoal_distance": Limit(0.01, None, "subgoals along the path"),
    # PCMs training
    "pcms.clusters": Limit(1, 1000, "codewords per model"),
    "pcms.bands": Limit(1, 1024, "mel bands (bits per plane)"),
    "pcms.pitch_lags": Limit(1, 4096, "pitch lags"),
    "pcms.multi_condition": Limit(0, 100, "copies of every training signal"),
    "pcms.augment_copies": Limit(0, 100, "copies of every training signal"),
    "pcms.augment_gain_db": Limit(0, 60, "dB of random gain"),
    "pcms.augment_tilt_db_per_octave": Limit(0, 24, "dB per octave of random tilt"),
    "pcms.augment_eq_db": Limit(0, 40, "dB of random EQ"),
    "pcms.augment_pitch_semitones": Limit(0, 12, "semitones of random pitch shift"),
    "pcms.augment_stretch": Limit(0, 0.5, "random tempo change (fraction)"),
    "pcms.augment_noise_min_snr_db": Limit(-20, 80, "dB SNR of added noise"),
    "pcms.augment_noise_max_snr_db": Limit(0, 80, "dB SNR of added noise (0: none)"),
    "pcms.room_scenes": Limit(0, 1000, "simulated training rooms"),
    "pcms.room_validation_scenes": Limit(0, 1000, "simulated validation rooms"),
}
MAX_TUPLE = 64  # pcms.levels_db / pitch_levels entries (a bit plane each)
INT32 = 2**31 - 1  # C++ ints: an integer config key outside +-INT32 cannot reach its stage

# Files and headers.
MAX_MAP_CELLS = 1_000_000  # width x height of an occupancy map (1000 x 1000 cells); the
# filter works on a 4x supersampled copy (16x the cells) with a distance field per cell
MIN_MAP_RESOLUTION = 0.01  # m per cell: a finer grid makes the 0.3-m robot disc and the
# likelihood field's 0.3-m reach hundreds of cells wide
MAX_MAP_RESOLUTION = 100.0
MAX_INFLATION_CELLS = 500  # robot radius / resolution (the inflation disc's radius in cells)
MIN_SAMPLE_RATE = 4000  # Hz: resampling to 16 kHz multiplies the samples by 16000 / rate
MAX_SAMPLE_RATE = 384_000
MAX_CHANNELS = 1024
MAX_READ_SAMPLES = 2**28  # samples (1 GiB of float32) a whole-file read may hold: 8.7 min of
# 32 channels at 16 kHz; `soundmap run` streams recordings (and bags) of any length in blocks
MAX_BAG_GAP_S = 3600.0  # s of silence one gap in a bag's audio stamps may be filled with: more
# is a wrong stamp, not a recording (it would only cost the run time: silence is streamed too)
MAX_NPZ_BYTES = 2**30  # one array of a user's .npz (scans, PCMs models), by its header
MAX_SIM_SECONDS = 600.0  # a simulated scene (the simulator renders all of it in memory)
MAX_ROOM_SIZE = 200.0  # m, each dimension of a simulated room
MAX_RT20 = 10.0  # s
MAX_SPEAKERS = 256
MAX_BATCH_JOBS = 10_000  # jobs a batch manifest expands to (sweep combinations x seeds)
MAX_EXPLORE_SECONDS = 3600.0


def check_number(name: str, value: Any, limit: Limit, where: str = "") -> None:
    """InputError unless lo <= value <= hi (a non-finite value is refused too)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    v = float(value)
    lo, hi = limit.lo, limit.hi
    if math.isnan(v) or (lo is not None and v < lo) or (hi is not None and v > hi):
        rng = (f"{lo:g}..{hi:g}" if lo is not None and hi is not None else
               f">= {lo:g}" if lo is not None else f"<= {hi:g}")
        raise InputError(f"{where}{name} = {value!r} is outside soundmap's limit ({rng}): it "
                         f"sizes {limit.why}")


def check_config(cfg: Any, given: set[str] | frozenset[str] | None = None) -> None:
    """Every sizing key of a Config within its limit, and every integer key within 32 bits
    (C++ ints). ``given``: check only these dotted keys (the ones a file set)."""
    import dataclasses

    for section in dataclasses.fields(cfg):
        sec = getattr(cfg, section.name)
        if not dataclasses.is_dataclass(sec):
            continue
        for f in dataclasses.fields(sec):
            key = f"{section.name}.{f.name}"
            if given is not None and key not in given:
                continue
            v = getattr(sec, f.name)
            if isinstance(v, int) and not isinstance(v, bool) and abs(v) > INT32:
                raise InputError(f"{key} = {v} does not fit a 32-bit integer (limit "
                                 f"+-{INT32})")
            if isinstance(v, tuple) and len(v) > MAX_TUPLE:
                raise InputError(f"{key} has {len(v)} entries; at most {MAX_TUPLE}")
            if key in CONFIG:
                check_number(key, v, CONFIG[key])


def check_map_size(where: str, width: int, height: int, resolution: float | None = None) -> None:
    """An occupancy map's image size (and resolution) within the limits, before its cells are
    allocated."""
    if width * height > MAX_MAP_CELLS:
        raise InputError(f"{where}: a {width} x {height}-cell map is larger than soundmap's "
                         f"limit of {MAX_MAP_CELLS} cells (e.g. 1000 x 1000): crop it or use "
                         "coarser cells")
    if resolution is not None and not MIN_MAP_RESOLUTION <= resolution <= MAX_MAP_RESOLUTION:
        raise InputError(f"{where}: resolution {resolution:g} m per cell is outside "
                         f"{MIN_MAP_RESOLUTION:g}..{MAX_MAP_RESOLUTION:g} m (it is metres per "
                         "pixel: 0.05 or 0.1 in ROS maps)")


def check_audio_header(where: str, rate: float, channels: int) -> None:
    if not MIN_SAMPLE_RATE <= rate <= MAX_SAMPLE_RATE:
        raise InputError(f"{where}: a sample rate of {rate:g} Hz is outside "
                         f"{MIN_SAMPLE_RATE}..{MAX_SAMPLE_RATE} Hz (a damaged header?)")
    if not 1 <= channels <= MAX_CHANNELS:
        raise InputError(f"{where}: {channels} channels is outside 1..{MAX_CHANNELS} (a "
                         "damaged header?)")


def check_read_samples(where: str, frames: int, channels: int) -> None:
    """A whole-file read of frames x channels samples within MAX_READ_SAMPLES."""
    if frames * channels > MAX_READ_SAMPLES:
        raise InputError(f"{where}: {frames} frames x {channels} channels is more than "
                         f"{MAX_READ_SAMPLES} samples, the limit of a recording read whole "
                         "(`soundmap run` reads recordings of any length in blocks; cut the "
                         "file for this command)")
