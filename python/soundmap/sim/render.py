"""Rendering a scenario: a moving array in a reverberant room (per-pose RIRs, block convolution
with overlap-add crossfade), diffuse background and sensor noise; outputs audio.wav, poses.csv and
truth.json, cached by content hash (bounded in size, least recently used entries evicted first).

Motion: RIRs are computed at key poses (a new one when any mic has moved ``pose_step_m`` or
``pose_step_s`` has passed). Key k's output s * h_k is weighted by a hat function that is 1 at its
time and 0 at its neighbours', so the weights sum to one and a robot standing still gets exactly
the static convolution (pyroomacoustics' static simulation). Convolution is overlap-save on
blocks of B samples with one FFT size for all keys; the sum over loudspeakers is done in the
frequency domain, so per block and key only M inverse FFTs are paid.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import fft as sfft

from soundmap.errors import InputError
from soundmap.io import ArrayGeometry, Poses, read_audio, read_poses, write_audio, write_poses
from soundmap.progress import progress
from soundmap.sim import acoustics as ac
from soundmap.sim import trajectory as tj
from soundmap.sim.scenario import SAMPLE_RATE, Scenario

CACHE_MAX_GB = 4.0  # default size bound of the render cache ($SOUNDMAP_SIM_CACHE_MAX_GB)
CACHE_KEY = re.compile(r"[0-9a-f]{24}")  # a render_key (Scenario.digest: 24 lowercase hex)
SOURCE_RMS = 0.05  # playback level of every loudspeaker signal (before gain_db)
CLIP_GAP_S = 0.25  # silence between consecutive library clips


@dataclass
class SimResult:
    """audio (M, N) float32 at sample_rate; poses: true array poses (map frame); truth: the
    truth.json content; out_dir: where the files are (None when neither a cache nor an out_dir
    kept them: the result is then in memory only); sources: (S, N) loudspeaker signals."""

    audio: np.ndarray
    sample_rate: int
    poses: Poses
    truth: dict
    out_dir: Path | None
    sources: np.ndarray | None = None


# ---- inputs -----------------------------------------------------------------------------------

def build_trajectory(scn: Scenario) -> tj.Trajectory:
    t = scn.trajectory
    if t["kind"] == "timed":
        return tj.timed(np.array(t["poses"]))
    if t["kind"] == "polyline":
        wp = np.array(t["waypoints"])
        if t.get("loop"):
            # round the closed tour as often as the duration needs
            lap = np.vstack([wp, wp[:1]])
            length = float(np.sum(np.linalg.norm(np.diff(lap, axis=0), axis=1)))
            need = t["speed"] * max(0.0, scn.duration - t["start_time"])
            laps = max(1, int(np.ceil(need / max(length, 1e-9))))
            wp = np.concatenate([lap] + [lap[1:]] * (laps - 1))
        return tj.polyline(wp, t["speed"], t["start_time"],
                           t["heading_smoothing"], initial_heading=t["initial_heading"])
    return tj.planned(scn.map, np.array(t["start"]), np.array(t["goals"]), t["planning"],
                      scn.base_dir)


def sound_files(scn: Scenario) -> list[list[Path]]:
    """The files each loudspeaker plays: its sound file, or its label's library test clips."""
    out: list[list[Path]] = []
    for i, sp in enumerate(scn.speakers):
        if sp.sound is not None:
            out.append([sp.sound])
            continue
        try:
            from soundmap.io import library
        except ImportError as e:
            raise InputError(
                f"speakers[{i}].label = {sp.label!r} needs the sound library (soundmap.library), "
                f"which is not available ({e}); give sound = \"file.wav\" instead") from e
        try:
            classes = library.classes()
        except Exception as e:  # the library reports 'not prepared' its own way
            raise InputError(f"speakers[{i}].label: the sound library is not prepared ({e}); "
                             "run `soundmap data prepare`") from e
        if sp.label not in classes:
            known = ", ".join(classes) or "(none: run soundmap data prepare)"
            raise InputError(f"speakers[{i}].label {sp.label!r} is not a sound-library class; "
                             f"classes: {known}")
        try:
            clips = [Path(c) for c in library.clips(sp.label, split="test")]
        except Exception as e:
            raise InputError(f"speakers[{i}].label {sp.label!r}: cannot list its test clips ({e});"
                             " run `soundmap data prepare`") from e
        if not clips:
            raise InputError(f"speakers[{i}].label {sp.label!r} has no test clips; run "
                             "`soundmap data prepare`")
        out.append(sorted(clips))
    return out


def source_signals(scn: Scenario, files: list[list[Path]], n: int, fs: int) -> np.ndarray:
    """(S, n) float32 loudspeaker signals: clips looped (library clips in a seeded order with
    short gaps), RMS SOURCE_RMS * gain, gated by the on/off intervals with 10 ms ramps."""
    out = np.zeros((len(scn.speakers), n), dtype=np.float32)
    for i, (sp, fl) in enumerate(zip(scn.speakers, files, strict=True)):
        rng = np.random.default_rng([scn.seed, 101, sp.id])
        clips = [read_audio(f, sample_rate=fs).samples.mean(axis=0) for f in fl]
        parts, total, k = [], 0, 0
        order = rng.permutation(len(clips))
        gap = np.zeros(int(CLIP_GAP_S * fs) if len(clips) > 1 else 0, dtype=np.float32)
        while total < n:
            c = clips[order[k % len(clips)]]
            if not np.any(c):
                raise InputError(f"speakers[{i}]: sound {fl[order[k % len(clips)]]} is silent")
            parts += [c, gap]
            total += len(c) + len(gap)
            k += 1
            if k % len(clips) == 0:
                order = rng.permutation(len(clips))
        sig = np.concatenate(parts)[:n].astype(np.float64)
        rms = float(np.sqrt(np.mean(sig**2)))
        if rms > 0:
            sig *= SOURCE_RMS * 10 ** (sp.gain_db / 20) / rms
        if sp.active is not None:
            t = np.arange(n) / fs
            env = np.zeros(n)
            ramp = 0.01
            for t0, t1 in sp.active:
                up = np.clip((t - t0) / ramp, 0, 1)
                down = np.clip((t1 - t) / ramp, 0, 1)
                env = np.maximum(env, np.minimum(up, down))
            sig *= env
        out[i] = sig.astype(np.float32)
    return out


def active_intervals(sp, duration: float) -> list[list[float]]:
    if sp.active is None:
        return [[0.0, duration]]
    return [[a, min(b, duration)] for a, b in sp.active if a < duration]


# ---- room and array -----------------------------------------------------------------------------

def reverb_model(scn: Scenario, fs: int = SAMPLE_RATE) -> ac.ReverbModel:
    r = scn.room
    src = np.array([s.position - r.origin for s in scn.speakers])
    h = scn.array_height - r.origin[2]
    if r.absorption is not None:
        model = ac.ReverbModel(r.absorption, r.max_order, None)
        mean, mn, mx = ac.measure_rt20(r.size, src, model, fs, h, scn.seed)
        model.rt20_s, model.rt20_range = mean, (mn, mx)
        return model
    assert r.rt20 is not None
    return ac.calibrate(r.size, src, r.rt20, fs, max_order=r.max_order,
                        hybrid=r.reverb == "hybrid", early_distance=r.early_distance, height=h,
                        seed=scn.seed)


def mic_positions(geo: ArrayGeometry, poses: np.ndarray, height: float) -> np.ndarray:
    """(P, M, 3) map-frame mic positions for poses (P, 3): robot frame rotated by theta, the
    array origin at (x, y, height)."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    mx, my, mz = geo.mics[:, 0], geo.mics[:, 1], geo.mics[:, 2]
    x = poses[:, 0:1] + c[:, None] * mx - s[:, None] * my
    y = poses[:, 1:2] + s[:, None] * mx + c[:, None] * my
    z = np.broadcast_to(height + mz, x.shape)
    return np.stack([x, y, z], axis=-1)


def key_times(traj: tj.Trajectory, geo: ArrayGeometry, scn: Scenario, duration: float,
              fs: int) -> np.ndarray:
    """Sample indices of the key poses: a new one when any mic moved pose_step_m since the last
    key or pose_step_s passed (a robot standing still reuses the same RIRs)."""
    rate = 200.0
    t = np.arange(int(math.floor(duration * rate)) + 1) / rate
    mics = mic_positions(geo, traj.at(t), scn.array_height)
    keys = [0]
    for i in range(1, len(t)):
        disp = float(np.max(np.linalg.norm(mics[i] - mics[keys[-1]], axis=-1)))
        if disp >= scn.pose_step_m or t[i] - t[keys[-1]] >= scn.pose_step_s - 1e-9:
            keys.append(i)
    n_keys = np.unique(np.round(t[keys] * fs).astype(np.int64))
    return n_keys


def check_inside(scn: Scenario, traj: tj.Trajectory, geo: ArrayGeometry, duration: float) -> None:
    t = np.linspace(0, duration, max(2, int(duration * 20) + 1))
    mics = mic_positions(geo, traj.at(t), scn.array_height)
    lo, hi = scn.room.origin, scn.room.origin + scn.room.size
    bad = np.any((mics < lo + 0.01) | (mics > hi - 0.01), axis=(1, 2))
    if bad.any():
        k = int(np.argmax(bad))
        p = traj.at(t[k:k + 1])[0]
        raise InputError(f"trajectory: at t = {t[k]:.2f} s the array (pose {p[0]:.2f}, "
                         f"{p[1]:.2f}) has mics outside the room ({scn.room.bounds_text()})")


# ---- the renderer -------------------------------------------------------------------------------

def convolve_moving(signals: np.ndarray, key_n: np.ndarray, rir_at, length: int, n_out: int,
                    n_mics: int, desc: str = "sim", show: bool | None = None,
                    step: int = 4000, start: int = 0) -> np.ndarray:
    """y[m] = sum_k w_k * (sum_s signals[s] * h_k[s, m]), hat weights w_k at key samples key_n.

    rir_at(k) -> (S, M, length) float32 RIRs of key k (called once per distinct key, in order;
    it may return the previous array object to mean 'same pose'). Blocks run from key to key
    (split to at most nfft - length + 1 samples), so each block sees only its two keys.
    ``start``: compute only output samples [start, n_out) (returned as (M, n_out - start)); the
    reverberation of everything the loudspeakers played before ``start`` is included, since
    each block reads its length - 1 samples of signal history (the causal renderer's segments)."""
    nfft = sfft.next_fast_len(max(2048, step + length - 1), real=True)
    block = nfft - length + 1
    out = np.zeros((n_mics, n_out - start), dtype=np.float32)
    key_n = np.asarray(key_n, dtype=np.int64)
    prev_n = np.concatenate([[-(2**62)], key_n[:-1]])
    next_n = np.concatenate([key_n[1:], [2**62]])
    group: dict[int, int] = {}  # key -> spectrum id (keys at the same pose share one)
    spectra: dict[int, np.ndarray] = {}
    last_rir: np.ndarray | None = None
    last_gid = -1
    pad = np.zeros((signals.shape[0], length - 1), dtype=np.float32)
    xs = np.concatenate([pad, signals], axis=1)
    edges = [start] + [int(v) for v in key_n if start < v < n_out] + [n_out]
    starts: list[tuple[int, int]] = []
    for e0, e1 in zip(edges[:-1], edges[1:], strict=True):
        starts += [(a, min(e1, a + block)) for a in range(e0, e1, block)]
    for a, b in progress(starts, desc=desc, total=len(starts), enabled=show, unit="block"):
        act = np.nonzero((prev_n < b) & (next_n > a))[0]
        for k in [k for k in group if k < act[0]]:
            del group[k]
        for g in [g for g in spectra if g not in group.values()]:
            del spectra[g]
        spec_x = sfft.rfft(xs[:, a:b + length - 1], n=nfft, axis=-1, workers=2)
        nb = np.arange(a, b)
        weights: dict[int, np.ndarray] = {}
        for k in act:
            k = int(k)
            if k not in group:
                h = rir_at(k)
                if h is last_rir and last_gid in spectra:
                    group[k] = last_gid
                else:
                    group[k] = k
                    spectra[k] = sfft.rfft(h, n=nfft, axis=-1, workers=2)
                last_rir, last_gid = h, group[k]
            onehot = np.zeros(len(key_n))
            onehot[k] = 1.0
            w = np.interp(nb, key_n, onehot)  # hat: 1 at key k, 0 at its neighbours
            g = group[k]
            weights[g] = weights[g] + w if g in weights else w
        for g, w in weights.items():
            if not np.any(w):
                continue
            spec_h = spectra[g]
            spec_y = spec_x[0][None, :] * spec_h[0]  # sum over loudspeakers (5x einsum's speed)
            for i in range(1, len(spec_x)):
                spec_y += spec_x[i][None, :] * spec_h[i]
            y = sfft.irfft(spec_y, n=nfft, axis=-1, workers=2)[:, length - 1:length - 1 + b - a]
            out[:, a - start:b - start] += (y * w[None, :]).astype(np.float32)
    return out


def direct_paths(signals: np.ndarray, traj: tj.Trajectory, geo: ArrayGeometry, height: float,
                 points: list[tuple[np.ndarray, np.ndarray]], origin: np.ndarray, n_out: int,
                 fs: int, up: int = 4) -> np.ndarray:
    """(M, n_out) direct sound (and the nearest images) of every loudspeaker at the moving mics;
    points[s] = (positions (P, 3) pyroomacoustics frame, damping (P,)). Delay and gain/r vary
    sample by sample (the pose interpolated at 200 Hz): the source is oversampled
    ``up`` times (polyphase) and read by linear interpolation (-0.06 dB at 3 kHz, -0.45 dB at
    8 kHz). Crossfading RIRs between key poses 0.1 m apart would sum two copies of the direct
    sound up to 0.3 ms apart: a comb notch near 1.7 kHz at every crossfade midpoint. The delay
    includes pyroomacoustics' fractional-delay offset so it lines up with the reflections."""
    from scipy.signal import resample_poly

    rate = 200.0
    tg = np.arange(int(np.ceil(n_out / fs * rate)) + 2) / rate
    mics = mic_positions(geo, traj.at(tg), height) - origin  # (G, M, 3)
    pts = np.concatenate([p for p, _ in points])  # (Q, 3)
    gains = np.concatenate([g for _, g in points]).astype(np.float32)
    owner = np.concatenate([np.full(len(p), i) for i, (p, _) in enumerate(points)])
    dist = np.linalg.norm(mics[:, None, :, :] - pts[None, :, None, :], axis=-1)  # (G, Q, M)
    off = ac.FDL // 2
    # zeros in front of the oversampled source so every read index is valid
    pad = int(np.ceil((float(dist.max()) * fs / ac.C_SOUND + off) * up)) + 4
    # on the 200 Hz grid: read offset (oversampled samples, pad folded in) and gain / r
    lag = (pad - (dist * (fs / ac.C_SOUND) + off) * up).astype(np.float32)
    inv = (gains[None, :, None] / dist).astype(np.float32)
    dlag, dinv = np.diff(lag, axis=0), np.diff(inv, axis=0)
    su = resample_poly(signals, up, 1, axis=1).astype(np.float32)
    su = np.concatenate([np.zeros((len(points), pad), np.float32), su,
                         np.zeros((len(points), 4), np.float32)], axis=1)
    out_t = np.zeros((n_out, geo.size), dtype=np.float32)  # (time, mic): contiguous adds
    chunk = 8192  # float32 read positions within a chunk stay exact to ~0.002 sample
    for a in range(0, n_out, chunk):
        b = min(n_out, a + chunk)
        relu = (np.arange(b - a, dtype=np.float32) * np.float32(up))[:, None]
        g = np.arange(a, b) * (rate / fs)
        gi = np.minimum(g.astype(np.int64), len(tg) - 2)
        gf = (g - gi).astype(np.float32)[:, None]
        for q in range(len(pts)):
            pos = relu + (lag[gi, q] + dlag[gi, q] * gf)  # >= 0 thanks to pad
            i0 = pos.astype(np.int32)  # floor for positive values
            fr = pos - i0
            idx = i0 + a * up
            row = su[owner[q]]
            lo = row[idx]
            out_t[a:b] += (lo + fr * (row[idx + 1] - lo)) * (inv[gi, q] + dinv[gi, q] * gf)
    return np.ascontiguousarray(out_t.T)


def code_version() -> str:
    h = hashlib.sha256()
    for p in sorted(Path(__file__).parent.glob("*.py")):
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def cache_root() -> Path | None:
    v = os.environ.get("SOUNDMAP_SIM_CACHE")
    if v and v.lower() in ("0", "off", "no", "false"):
        return None
    return Path(v) if v else Path.home() / ".cache" / "soundmap" / "sim"


def cache_max_bytes() -> int:
    """The render cache's size bound in bytes: $SOUNDMAP_SIM_CACHE_MAX_GB gigabytes (10^9 bytes;
    a positive number, fractions allowed; unset or empty: CACHE_MAX_GB)."""
    name = "SOUNDMAP_SIM_CACHE_MAX_GB"
    v = os.environ.get(name, "").strip()
    if not v:
        return int(CACHE_MAX_GB * 1e9)
    try:
        gb = float(v)
    except ValueError:
        gb = math.nan
    if not (math.isfinite(gb) and gb > 0):
        raise InputError(f'{name} must be a positive number of gigabytes (got "{v}"): set it '
                         f"to e.g. 4 or 0.5, or unset it for the default {CACHE_MAX_GB:g}; to "
                         "turn the cache off, set SOUNDMAP_SIM_CACHE=off")
    return max(1, int(gb * 1e9))


def _touch(entry: Path) -> None:
    """Mark a cache entry used: its folder's mtime is its last use. The folder's mtime rather
    than a `.used` file in it: an entry is never changed after its atomic rename, so nothing
    else moves that mtime; a hit costs one metadata call and writes no file (an entry keeps
    exactly audio.wav, poses.csv and truth.json, and nothing is created in a folder that a
    concurrent eviction may be renaming away). atime is no use: noatime/relatime mounts."""
    try:
        os.utime(entry)
    except OSError:  # evicted meanwhile, or a read-only shared cache: still usable
        pass


def _tree_size(d: Path) -> int:
    size = 0
    with os.scandir(d) as it:
        for e in it:
            if e.is_dir(follow_symlinks=False):
                size += _tree_size(Path(e.path))
            else:
                size += e.stat(follow_symlinks=False).st_size
    return size


def _cache_entries(root: Path) -> list[tuple[int, str, int]]:
    """(last use in ns, key, bytes) of the complete entries: folders named like a render key
    that hold truth.json. Writers' `.<key>.<pid>.<ns>` temp folders, `.evict-...` folders and
    anything else in the folder are not the cache's to count or delete."""
    out = []
    try:
        listing = list(os.scandir(root))
    except OSError:
        return out
    for e in listing:
        if not CACHE_KEY.fullmatch(e.name) or not e.is_dir(follow_symlinks=False):
            continue
        d = Path(e.path)
        try:
            if not (d / "truth.json").is_file():
                continue
            out.append((e.stat(follow_symlinks=False).st_mtime_ns, e.name, _tree_size(d)))
        except OSError:  # evicted meanwhile by another process
            continue
    return out


def _evict(root: Path, keep: str, limit: int) -> None:
    """Remove least recently used complete entries (never ``keep``, the one just written) until
    the complete entries total at most ``limit`` bytes. Each is first renamed to a `.evict-`
    name (atomic: a reader finds the whole entry or none; one that already opened its files
    reads on), then removed."""
    entries = _cache_entries(root)
    total = sum(size for _, _, size in entries)
    for _, name, size in sorted(entries):
        if total <= limit:
            break
        if name == keep:
            continue
        doomed = root / f".evict-{name}.{os.getpid()}.{time.monotonic_ns()}"
        try:
            os.rename(root / name, doomed)
        except FileNotFoundError:  # another process evicted it first
            total -= size
            continue
        except OSError:  # in use (Windows) or not ours to move: leave it
            continue
        total -= size
        shutil.rmtree(doomed, ignore_errors=True)


def _store(root: Path, key: str, work: Path, limit: int) -> None:
    """Put the rendered folder ``work`` into the cache as ``key``, then bound the cache."""
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".{key}.{os.getpid()}.{time.monotonic_ns()}"
    shutil.copytree(work, tmp, dirs_exist_ok=True)
    try:
        os.replace(tmp, root / key)  # atomic: a reader sees the whole entry or none
    except OSError:  # a concurrent render got there first (same content)
        shutil.rmtree(tmp, ignore_errors=True)
    _touch(root / key)
    _evict(root, key, limit)


def render_key(scn: Scenario, files: list[list[Path]]) -> str:
    h = hashlib.sha256()
    for fl in files:
        for f in fl:
            h.update(hashlib.sha256(Path(f).read_bytes()).digest())
    geo_p = Path(scn.array) if Path(scn.array).is_file() else None
    from soundmap.data import array_path

    ap = geo_p or array_path(scn.array)
    if ap.is_file():
        h.update(ap.read_bytes())
    h.update(code_version().encode())
    return scn.digest(h.digest())


def render(scenario: Scenario | str | Path, out_dir: str | Path | None = None,
           duration: float | None = None, *, cache: bool = True,
           show_progress: bool | None = None) -> SimResult:
    """Render a scenario (or its name/path); reuse the cached result of identical content."""
    scn = scenario if isinstance(scenario, Scenario) else Scenario.load(scenario)
    scn = scn.with_duration(duration)
    files = sound_files(scn)
    key = render_key(scn, files)
    root = cache_root() if cache else None
    limit = cache_max_bytes() if root is not None else 0  # a bad value fails before rendering
    if root is not None and (root / key / "truth.json").is_file():
        entry = root / key
        _touch(entry)  # used now: a concurrent eviction takes the older entries first
        try:
            res = _load(entry)
            if out_dir is not None:
                _copy(entry, Path(out_dir))
                res.out_dir = Path(out_dir)
            return res
        except (OSError, InputError):  # a vanished file is InputError from read_audio/poses
            if (entry / "truth.json").is_file():
                raise  # the entry is there: a real problem, not an eviction
            # evicted by another process between the check and the load: render afresh
    # A fresh render is returned as read back from its files, exactly as a cached one is (the
    # poses as poses.csv holds them): the same scene gives the same numbers whether or not it
    # was in the cache.
    work = Path(tempfile.mkdtemp(prefix="soundmap-sim-"))
    try:
        res = _render(scn, files, work, show_progress)
        if root is None and out_dir is None:
            # Nothing asked to keep the files: read them back and remove the folder (it used to
            # be left to the caller, and every such render leaked its audio into the temp dir).
            kept = _reloaded(work, res)
            kept.out_dir = None
            return kept
        if root is not None:
            _store(root, key, work, limit)
        if out_dir is None:
            # read from the working folder (the entry's very files): a concurrent render's
            # eviction may already have taken the entry
            kept = _reloaded(work, res)
            kept.out_dir = root / key  # type: ignore[operator]
            return kept
        _copy(work, Path(out_dir))
        return _reloaded(Path(out_dir), res)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _reloaded(d: Path, fresh: SimResult) -> SimResult:
    """The result as read from folder d, with the loudspeaker signals of the fresh render."""
    res = _load(d)
    res.sources = fresh.sources
    return res


def _finite(v):
    """JSON-safe copy: numpy scalars to Python, NaN/Inf to null (strict JSON readers)."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return float(v) if math.isfinite(float(v)) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def _copy(src: Path, dst: Path) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    for name in ("audio.wav", "poses.csv", "truth.json"):
        shutil.copyfile(src / name, dst / name)


def _load(d: Path) -> SimResult:
    truth = json.loads((d / "truth.json").read_text())
    audio = read_audio(d / "audio.wav", sample_rate=None)
    return SimResult(audio.samples, audio.sample_rate, read_poses(d / "poses.csv"), truth, d)


def _render(scn: Scenario, files: list[list[Path]], out: Path, show: bool | None) -> SimResult:
    t_start = time.perf_counter()
    fs = SAMPLE_RATE
    n = int(round(scn.duration * fs))
    geo = ArrayGeometry.load(scn.array)
    traj = build_trajectory(scn)
    check_inside(scn, traj, geo, scn.duration)
    model = reverb_model(scn, fs)
    r = scn.room
    src = np.array([s.position - r.origin for s in scn.speakers])
    acou = ac.ShoeboxAcoustics(r.size, src, model, fs, scn.seed, highpass=r.highpass)
    tails = acou.tails(geo.mics)
    signals = source_signals(scn, files, n, fs)
    key_n = key_times(traj, geo, scn, scn.duration, fs)
    key_pose = traj.at(key_n / fs)
    key_mics = mic_positions(geo, key_pose, scn.array_height) - r.origin
    moving = bool(np.ptp(key_pose, axis=0).max() > 1e-9) if len(key_pose) > 1 else False
    separate_direct = moving and scn.direct == "interpolated"
    state: dict[str, object] = {"pose": None, "rir": None}

    def rir_at(k: int) -> np.ndarray:
        p = key_pose[k]
        if state["pose"] is not None and np.allclose(p, state["pose"], atol=1e-9):
            return state["rir"]  # type: ignore[return-value]
        h = acou.ism_rirs(key_mics[k], direct=not separate_direct,
                          exclude_within=scn.interpolate_within) + tails
        state["pose"], state["rir"] = p.copy(), h
        return h

    h0 = acou.ism_rirs(key_mics[0]) + tails
    rt_render = [ac.schroeder_rt20(h0[i, 0], fs) for i in range(len(src))]
    clean = convolve_moving(signals, key_n, rir_at, acou.length, n, geo.size,
                            desc=f"sim {scn.name}", show=show,
                            step=int(scn.pose_step_s * fs))
    if separate_direct:
        clean += direct_paths(signals, traj, geo, scn.array_height,
                              acou.near_images(scn.interpolate_within), r.origin, n, fs)
    p_sig = float(np.mean(clean.astype(np.float64) ** 2))
    audio = clean
    if p_sig <= 0:
        raise InputError("the loudspeakers are silent over the whole render (check active)")
    if math.isfinite(scn.snr_db):
        rng = np.random.default_rng([scn.seed, 202])
        nfft = 512
        mix = ac.diffuse_mixing(geo.mics, nfft, fs)
        f = np.arange(nfft // 2 + 1) * fs / nfft
        shape = None
        if scn.noise_color == "pink":
            shape = 1.0 / np.sqrt(np.maximum(f, 50.0))
        noise = ac.coherent_noise(mix, n, rng, shape)
        noise *= math.sqrt(p_sig / 10 ** (scn.snr_db / 10) / float(np.mean(noise**2)))
        audio = audio + noise
    if math.isfinite(scn.sensor_snr_db):
        rng = np.random.default_rng([scn.seed, 303])
        sensor = rng.standard_normal(audio.shape, dtype=np.float32)
        audio = audio + sensor * np.float32(math.sqrt(p_sig / 10 ** (scn.sensor_snr_db / 10)))
    peak = float(np.max(np.abs(audio)))
    gain = 0.99 / peak if peak > 0.99 else 1.0
    audio = (audio * np.float32(gain)).astype(np.float32)
    poses = traj.resampled(scn.poses_rate_hz, scn.duration)
    write_audio(out / "audio.wav", audio, fs)
    write_poses(out / "poses.csv", poses)
    lo, hi = r.origin, r.origin + r.size
    truth = {
        "scenario": scn.name,
        "description": scn.description,
        "seed": scn.seed,
        "sample_rate": fs,
        "duration_s": scn.duration,
        "room": {"kind": "shoebox", "x": [lo[0], hi[0]], "y": [lo[1], hi[1]],
                 "z": [lo[2], hi[2]], "reverb": r.reverb, "absorption": model.absorption,
                 "max_order": model.max_order, "tail_t60_s": model.tail_t60,
                 "early_distance_m": model.early_distance},
        "rt20_s": model.rt20_s,
        "rt20_range_s": list(model.rt20_range),
        "rt20_target_s": r.rt20,
        "rt20_first_pose_s": [round(v, 4) for v in rt_render],  # mic 0, each speaker, t = 0
        "snr_db": scn.snr_db if math.isfinite(scn.snr_db) else None,
        "sensor_snr_db": scn.sensor_snr_db if math.isfinite(scn.sensor_snr_db) else None,
        "noise_color": scn.noise_color,
        "array": {"name": geo.name, "mics": geo.size, "height": scn.array_height},
        "map": scn.map,
        "trajectory_kind": scn.trajectory["kind"],
        "speakers": [
            {"id": sp.id, "label": sp.label, "x": float(sp.position[0]),
             "y": float(sp.position[1]), "z": float(sp.position[2]),
             "sound": str(sp.sound) if sp.sound else f"library:{sp.label}",
             "files": [str(f) for f in fl], "active": active_intervals(sp, scn.duration),
             "gain_db": sp.gain_db}
            for sp, fl in zip(scn.speakers, files, strict=True)],
        "output_gain": gain,
        "key_poses": int(len(key_n)),
        "direct_path": "interpolated" if separate_direct else "in RIRs",
        "render_seconds": round(time.perf_counter() - t_start, 3),
        "code_version": code_version(),
    }
    truth = _finite(truth)
    (out / "truth.json").write_text(json.dumps(truth, indent=1, allow_nan=False) + "\n")
    return SimResult(audio, fs, poses, truth, out, signals)
