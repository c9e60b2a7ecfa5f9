"""Pitch-Cluster-Maps sound identification (paper III-B; VI-A: 16 models, K = 15 each).

``PcmsModelSet.train({label: [mono 16 kHz signals]}, config)`` binarizes every 64-ms frame's
spectrum, runs k-means (k-means++ seeding, fixed seed) per model and sets each model's unknown
threshold from its own spread; ``identify(spectrum)`` takes the 513-bin spectrum of a Hann-windowed
1024-sample frame (complex, as ``soundmap._core.Stft`` and the front-end's FBS give, or
magnitudes) and returns an ``Identification`` (label ``"unknown"`` when rejected). The numeric work
is in C++ (cpp/include/soundmap/pcms.hpp), which documents the binarization and distance.

Model file (``.pcms``): a NumPy ``.npz`` archive (no pickles) holding
  ``format`` = "soundmap-pcms", ``version`` = 1,
  ``labels`` (M,) str, ``codebooks`` (M, K, D) float32 bit probabilities,
  ``thresholds``, ``spread_mean``, ``spread_std`` (M,) float32,
  ``settings`` a JSON string: sample_rate, frame_length, hop_length, window, binarizer settings
  (f_min, f_max, bands, levels_db, slope_plane, peak_reference, marginalize_missing,
  pitch_*), decision settings
  (threshold_sigmas, min_margin, probability_floor, unknown_scale), silence_floor_db, clusters,
  seed, dims.
Files of another format/version, with inconsistent shapes or for other analysis settings are
refused with a message saying what differs.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from soundmap.augment import AugmentSettings, augment
from soundmap.config import PcmsConfig, core_params
from soundmap.errors import InputError

FORMAT = "soundmap-pcms"
VERSION = 1
SAMPLE_RATE = 16000
FRAME = 1024
HOP = 512
BINS = FRAME // 2 + 1
UNKNOWN = "unknown"


def _core():
    from soundmap import _core

    return _core


def hann() -> np.ndarray:
    """The periodic Hann window of soundmap._core.Stft."""
    n = np.arange(FRAME)
    return (0.5 - 0.5 * np.cos(2 * np.pi * n / FRAME)).astype(np.float32)


def frame_spectra(signal: np.ndarray) -> np.ndarray:
    """(n, 513) complex64 spectra of a mono 16 kHz signal: frame i covers samples
    [512 i, 512 i + 1024), Hann (periodic) windowed, unnormalised rfft (= soundmap._core.Stft)."""
    x = np.asarray(signal, dtype=np.float32).ravel()
    n = (len(x) - FRAME) // HOP + 1
    if n <= 0:
        return np.zeros((0, BINS), np.complex64)
    idx = np.arange(FRAME)[None, :] + HOP * np.arange(n)[:, None]
    return np.fft.rfft(x[idx] * hann(), axis=1).astype(np.complex64)


def frame_times(n: int) -> np.ndarray:
    """Frame-centre times (s) of frames 0..n-1."""
    return (HOP * np.arange(n) + HOP) / SAMPLE_RATE


def spectrum_level_db(spectra: np.ndarray) -> np.ndarray:
    """Frame RMS level in dBFS from its Hann-windowed spectrum (Parseval; Hann mean power 3/8)."""
    p = np.abs(np.atleast_2d(spectra)) ** 2
    energy = (p[:, 0] + p[:, -1] + 2 * p[:, 1:-1].sum(axis=1)) / FRAME
    return 10 * np.log10(energy / (FRAME * 0.375) + 1e-20)


@dataclass
class Identification:
    """One frame's decision: label (or "unknown"), distance to the nearest model (nats of the
    Bernoulli codeword distance), margin = how much farther the runner-up model is (nats, a
    log-likelihood ratio), and the nearest model even when rejected."""

    label: str
    distance: float
    margin: float
    nearest: str = ""


def _magnitudes(spectra: np.ndarray) -> np.ndarray:
    a = np.asarray(spectra)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != BINS:
        raise InputError(f"PCMs identification expects spectra of {BINS} bins (a Hann-windowed "
                         f"{FRAME}-sample frame); got shape {np.asarray(spectra).shape}")
    m = np.abs(a) if np.iscomplexobj(a) else a
    if not np.all(np.isfinite(m)):
        raise InputError("spectrum contains NaN or Inf")
    return np.ascontiguousarray(m, dtype=np.float32)


def _settings(cfg: PcmsConfig, dims: int) -> dict:
    return {"sample_rate": SAMPLE_RATE, "frame_length": FRAME, "hop_length": HOP,
            "window": "hann-periodic", "f_min": cfg.f_min, "f_max": cfg.f_max,
            "bands": cfg.bands, "levels_db": list(cfg.levels_db),
            "slope_plane": cfg.slope_plane, "peak_reference": cfg.peak_reference,
            "marginalize_missing": cfg.marginalize_missing, "pitch_f_min": cfg.pitch_f_min,
            "pitch_f_max": cfg.pitch_f_max, "pitch_lags": cfg.pitch_lags,
            "pitch_levels": list(cfg.pitch_levels), "threshold_sigmas": cfg.threshold_sigmas,
            "min_margin": cfg.min_margin, "probability_floor": cfg.probability_floor,
            "unknown_scale": cfg.unknown_scale, "silence_floor_db": cfg.silence_floor_db,
            "clusters": cfg.clusters, "seed": cfg.seed, "dims": dims,
            "multi_condition": cfg.multi_condition, "room_scenes": cfg.room_scenes,
            **{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)
               if f.name.startswith("augment_")},
            "room_validation_scenes": cfg.room_validation_scenes,
            "calibrate_max_wrong": cfg.calibrate_max_wrong,
            "calibrate_min_open_unknown": cfg.calibrate_min_open_unknown}


def room_noise_copy(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A reverberant, noisy version of a signal for multi-condition training: convolution with
    an exponentially decaying noise response (RT60 0.15-0.4 s, direct path kept) and white noise
    at 10-25 dB SNR; peak-normalised."""
    from scipy.signal import fftconvolve

    x = np.asarray(x, dtype=np.float64)
    n = int(rng.uniform(0.15, 0.4) * SAMPLE_RATE)
    h = rng.standard_normal(n) * np.exp(-6.9 * np.arange(n) / n)  # -60 dB at the end
    h[0] = 3.0
    y = fftconvolve(x, h)[: len(x)]
    y *= np.std(x) / (np.std(y) + 1e-12)
    y += rng.standard_normal(len(y)) * np.std(y) * 10 ** (-rng.uniform(10, 25) / 20)
    return (0.9 * y / (np.max(np.abs(y)) + 1e-12)).astype(np.float32)


def _binarizer_params(cfg: PcmsConfig):  # type: ignore[valid-type]
    p = core_params(cfg, "BinarizerParams")
    p.sample_rate, p.frame_length = SAMPLE_RATE, FRAME
    return p


def _decision_params(cfg: PcmsConfig):  # type: ignore[valid-type]
    return core_params(cfg, "DecisionParams")


@dataclass
class PcmsModelSet:
    """Sound models (one PitchClusterMap per label) and the identification decision."""

    labels: list[str]
    codebooks: np.ndarray  # (M, K, D) float32
    thresholds: np.ndarray  # (M,)
    spread_mean: np.ndarray
    spread_std: np.ndarray
    config: PcmsConfig = field(default_factory=PcmsConfig)
    # How the decision was calibrated (validation rates, frames), None when it was not.
    calibration: dict | None = None

    def __post_init__(self) -> None:
        c = _core()
        try:
            binp = _binarizer_params(self.config)
            dims = c.SpectrumBinarizer(binp).dims
        except (ValueError, RuntimeError) as e:
            raise InputError(f"invalid PCMs binarizer settings: {e}") from e
        m, k, d = self.codebooks.shape
        if d != dims:
            raise InputError(f"PCMs codewords have {d} bits but the settings make {dims}")
        maps = []
        for i, label in enumerate(self.labels):
            pm = c.PitchClusterMap()
            pm.label = label
            pm.codebook = np.ascontiguousarray(self.codebooks[i], dtype=np.float32)
            pm.threshold = float(self.thresholds[i])
            pm.spread_mean = float(self.spread_mean[i])
            pm.spread_std = float(self.spread_std[i])
            maps.append(pm)
        self._impl = c.PcmsModelSet(binp, maps, _decision_params(self.config))

    # ------------------------------------------------------------------ training

    @classmethod
    def train(cls, clips: Mapping[str, Sequence[np.ndarray]],
              config: PcmsConfig | None = None,
              groups: Mapping[str, Sequence[str]] | None = None,
              frames: Mapping[str, np.ndarray] | None = None,
              validation_frames: Mapping[str, np.ndarray] | None = None) -> PcmsModelSet:
        """clips: {label: [mono 16 kHz float signals]}. Frames below the silence floor are left
        out. Raises InputError for an empty class or one with fewer frames than clusters.

        groups: {label: [source-file key per clip]} so that clips cut from one recording stay
        together when the decision is calibrated (config.calibrate_max_wrong > 0); without it
        every clip counts as its own source file.

        frames: {label: (n, 513) magnitude spectra} added to that class's training frames as
        they are (e.g. FBS-separated spectra from simulated rooms, soundmap.room_training), drawn
        from the source files split_by_source keeps for fitting. validation_frames: spectra of
        the held-out source files in the same condition; when given, the decision is calibrated
        on them instead of on the held-out clean clips, and the final models train on both.

        With config.room_scenes > 0 the room frames must be given: the recipe that simulates
        them is soundmap.room_training.train_models (datasets layer, above this one).
        """
        cfg = config or PcmsConfig()
        calibration = None
        if cfg.room_scenes > 0 and frames is None:
            raise InputError(
                f"pcms.room_scenes = {cfg.room_scenes} needs the simulated rooms' frames: train "
                "with soundmap.room_training.train_models (as `soundmap pcms train` and `data "
                "prepare` do), or set room_scenes = 0")
        fit, val = (split_by_source(clips, groups) if cfg.calibrate_max_wrong > 0
                    else (dict(clips), {}))
        frames = dict(frames or {})
        for label in [*frames, *(validation_frames or {})]:
            if label not in clips:
                raise InputError(f"frames given for '{label}', which has no training clips")
        if cfg.calibrate_max_wrong > 0 and (validation_frames or len(val) >= 2):
            trial = cls._fit(fit, cfg, frames)
            if validation_frames:
                labels = {n: i for i, n in enumerate(trial.labels)}
                spectra = np.concatenate([np.asarray(v) for v in validation_frames.values()])
                truth = np.concatenate([np.full(len(v), labels[k])
                                        for k, v in validation_frames.items()])
                us, margin, calibration = calibrate_decision_frames(
                    trial, spectra, truth, cfg.calibrate_max_wrong,
                    cfg.calibrate_min_open_unknown)
            else:
                us, margin, calibration = calibrate_decision(
                    trial, val, cfg.calibrate_max_wrong, cfg.calibrate_min_open_unknown)
            cfg = dataclasses.replace(cfg, unknown_scale=us, min_margin=margin)
        for label, v in (validation_frames or {}).items():
            frames[label] = np.concatenate([frames[label], v]) if label in frames else v
        models = cls._fit(clips, cfg, frames)
        models.calibration = calibration
        return models

    @classmethod
    def _fit(cls, clips: Mapping[str, Sequence[np.ndarray]], cfg: PcmsConfig,
             frames: Mapping[str, np.ndarray] | None = None) -> PcmsModelSet:
        if not clips:
            raise InputError("no classes to train: give at least one label with audio")
        c = _core()
        binz = c.SpectrumBinarizer(_binarizer_params(cfg))
        training = core_params(cfg, "PcmsTrainingParams")
        labels, books, thr, mu, sd = [], [], [], [], []
        rng = np.random.default_rng(cfg.seed)
        aug = AugmentSettings.from_config(cfg)
        # its own stream: models trained without augmentation stay as they were
        aug_rng = np.random.default_rng([cfg.seed, 16])
        for i, (label, signals) in enumerate(clips.items()):
            signals = list(signals)
            signals += [room_noise_copy(s, rng) for s in signals for _ in range(cfg.multi_condition)
                        if np.any(s)]
            if cfg.augment_copies > 0 and aug.active:
                signals += [augment(s, aug, aug_rng) for s in list(signals)
                            for _ in range(cfg.augment_copies) if np.any(s)]
            spectra = [frame_spectra(s) for s in signals]
            spectra = [s[spectrum_level_db(s) > cfg.silence_floor_db] for s in spectra if len(s)]
            if frames and label in frames and len(frames[label]):
                spectra.append(_magnitudes(frames[label]))
            mags = np.abs(np.concatenate(spectra)) if spectra else np.zeros((0, BINS))
            try:
                pm = c.train_class_model(label, i, np.ascontiguousarray(mags, dtype=np.float32),
                                         binz, training, cfg.probability_floor)
            except ValueError as e:
                raise InputError(str(e)) from None
            labels.append(label)
            books.append(np.asarray(pm.codebook, dtype=np.float32))
            thr.append(pm.threshold)
            mu.append(pm.spread_mean)
            sd.append(pm.spread_std)
        return cls(labels, np.stack(books), np.array(thr, np.float32), np.array(mu, np.float32),
                   np.array(sd, np.float32), dataclasses.replace(cfg))

    # ------------------------------------------------------------------ identification

    def identify(self, spectrum: np.ndarray) -> Identification:
        """One frame's 513-bin spectrum (complex or magnitude) -> Identification."""
        mag = _magnitudes(spectrum)[0]
        model, nearest, dist, _second, margin = self._impl.identify(mag)
        return Identification(self.labels[model] if model >= 0 else UNKNOWN, float(dist),
                              float(margin), self.labels[nearest] if nearest >= 0 else "")

    def identify_arrays(self, spectra: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(n, 513) -> (model index or -1, nearest index, distance, margin) arrays."""
        model, nearest, dist, margin = self._impl.identify_batch(_magnitudes(spectra))
        return np.asarray(model), np.asarray(nearest), np.asarray(dist), np.asarray(margin)

    def identify_batch(self, spectra: np.ndarray) -> list[Identification]:
        model, nearest, dist, margin = self.identify_arrays(spectra)
        return [Identification(self.labels[m] if m >= 0 else UNKNOWN, float(d), float(g),
                               self.labels[n] if n >= 0 else "")
                for m, n, d, g in zip(model, nearest, dist, margin, strict=True)]

    def distances(self, spectra: np.ndarray) -> np.ndarray:
        """(n, M) distance of every frame to every model."""
        return np.asarray(self._impl.distances(_magnitudes(spectra)))

    def with_decision(self, *, unknown_scale: float | None = None,
                      min_margin: float | None = None) -> PcmsModelSet:
        cfg = dataclasses.replace(
            self.config,
            unknown_scale=self.config.unknown_scale if unknown_scale is None else unknown_scale,
            min_margin=self.config.min_margin if min_margin is None else min_margin)
        return PcmsModelSet(self.labels, self.codebooks, self.thresholds, self.spread_mean,
                            self.spread_std, cfg, self.calibration)

    # ------------------------------------------------------------------ files

    def save(self, path: str | Path) -> None:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        settings = _settings(self.config, int(self.codebooks.shape[2]))
        settings["calibration"] = self.calibration
        with open(p, "wb") as f:
            np.savez_compressed(
                f, format=np.array(FORMAT), version=np.array(VERSION),
                labels=np.array(self.labels), codebooks=self.codebooks.astype(np.float32),
                thresholds=self.thresholds.astype(np.float32),
                spread_mean=self.spread_mean.astype(np.float32),
                spread_std=self.spread_std.astype(np.float32),
                settings=np.array(json.dumps(settings)))

    @classmethod
    def load(cls, path: str | Path) -> PcmsModelSet:
        p = Path(path)
        if not p.is_file():
            raise InputError(f"PCMs model file {p} does not exist (make one with "
                             "`soundmap pcms train DATA_DIR -o MODELS` or `soundmap data prepare`)")
        if not zipfile.is_zipfile(p):
            raise InputError(f"{p} is not a soundmap PCMs model file (not an .npz archive; "
                             "corrupt or another format)")
        from soundmap.io.npz import load_npz

        try:
            data = load_npz(p, "PCMs model file")
        except InputError as e:
            raise InputError(f"{p} is not a soundmap PCMs model file (corrupt or another "
                             f"format: {e})") from e
        need = ("format", "version", "labels", "codebooks", "thresholds", "spread_mean",
                "spread_std", "settings")
        missing = [k for k in need if k not in data]
        if missing:
            raise InputError(
                f"{p} is not a soundmap PCMs model file (missing {', '.join(missing)})")
        try:
            if str(data["format"]) != FORMAT:
                raise InputError(f"{p} has format {str(data['format'])!r}, expected {FORMAT!r}")
            if int(data["version"]) != VERSION:
                raise InputError(f"{p} is PCMs model format version {int(data['version'])}; this "
                                 f"soundmap reads version {VERSION} - retrain with "
                                 "`soundmap pcms train`")
            try:
                s = json.loads(str(data["settings"]))
            except (json.JSONDecodeError, RecursionError) as e:
                raise InputError(f"{p}: settings are not valid JSON ({e})") from e
            if not isinstance(s, dict):
                raise InputError(f"{p}: settings must be a JSON object")
            for key, want in (("sample_rate", SAMPLE_RATE), ("frame_length", FRAME),
                              ("hop_length", HOP), ("window", "hann-periodic")):
                if s.get(key) != want:
                    raise InputError(f"{p} was trained for {key} = {s.get(key)!r}; soundmap "
                                     f"analyses with {key} = {want!r} - retrain the models")
            labels = [str(x) for x in data["labels"]]
            books = np.asarray(data["codebooks"], dtype=np.float32)
            m = len(labels)
            if books.ndim != 3 or books.shape[0] != m or any(
                    np.asarray(data[k]).shape != (m,) for k in ("thresholds", "spread_mean",
                                                              "spread_std")):
                raise InputError(f"{p}: inconsistent shapes (labels {m}, codebooks {books.shape})")
            if not np.all(np.isfinite(books)) or books.min() < 0 or books.max() > 1:
                raise InputError(f"{p}: codewords must be bit probabilities in [0, 1]")
            for k in ("thresholds", "spread_mean", "spread_std"):
                v = np.asarray(data[k], np.float64)
                if not np.all(np.isfinite(v)) or v.min(initial=0.0) < 0:
                    raise InputError(f"{p}: model {k} must be finite and >= 0 (got "
                                     f"{v.tolist()}); retrain with `soundmap pcms train`")

            if books.shape[2] != s.get("dims"):
                raise InputError(f"{p}: codewords have {books.shape[2]} bits, settings say "
                                 f"{s.get('dims')}")
            fields = {f.name for f in dataclasses.fields(PcmsConfig)}
            kwargs = {k: (tuple(v) if isinstance(v, list) else v) for k, v in s.items()
                      if k in fields}
            try:
                cfg = PcmsConfig(**kwargs)
            except TypeError as e:
                raise InputError(f"{p}: bad settings ({e})") from e
            return cls(labels, books, np.asarray(data["thresholds"], np.float32),
                       np.asarray(data["spread_mean"], np.float32),
                       np.asarray(data["spread_std"], np.float32), cfg, s.get("calibration"))

        except InputError:
            raise
        except (ValueError, TypeError, AttributeError, KeyError, OverflowError) as e:
            # odd field types (a string where a number belongs, settings that are not a
            # mapping, ...): the file is not one soundmap wrote
            raise InputError(f"{p} is not a valid soundmap PCMs model file ({type(e).__name__}: "
                             f"{e}); retrain with `soundmap pcms train`") from e

# ---------------------------------------------------------------------- decision calibration


def split_by_source(clips: Mapping[str, Sequence[np.ndarray]],
                    groups: Mapping[str, Sequence[str]] | None = None
                    ) -> tuple[dict[str, list[np.ndarray]], dict[str, list[np.ndarray]]]:
    """Training data -> (fit, validation), cut by source file: per class the source files are
    ordered by length (longest first) and every third one from the second on (1, 4, 7, ...) is
    held out, the way the library cuts train/test. A class with one source file stays whole in
    fit (it then has no validation frames)."""
    fit: dict[str, list[np.ndarray]] = {}
    val: dict[str, list[np.ndarray]] = {}
    for label, sigs in clips.items():
        sigs = list(sigs)
        keys = list(groups[label]) if groups is not None else [str(i) for i in range(len(sigs))]
        if len(keys) != len(sigs):
            raise InputError(f"class '{label}': {len(keys)} source keys for {len(sigs)} clips")
        length: dict[str, int] = {}
        for s, k in zip(sigs, keys, strict=True):
            length[k] = length.get(k, 0) + len(s)
        order = sorted(length, key=lambda k: (-length[k], k))
        held = set(order[1::3]) if len(order) > 1 else set()
        fit[label] = [s for s, k in zip(sigs, keys, strict=True) if k not in held]
        if held:
            val[label] = [s for s, k in zip(sigs, keys, strict=True) if k in held]
    return fit, val


def counted_fraction(cfg: PcmsConfig, spectra: np.ndarray) -> np.ndarray:
    """Per frame, the fraction of binarizer bits that are not missing (pcms.hpp: a band with no
    non-zero bin is missing, with its level bits and the slope bits next to it)."""
    mags = _magnitudes(spectra)
    if not cfg.marginalize_missing:
        return np.ones(len(mags))

    def mel(f):
        return 2595.0 * np.log10(1.0 + f / 700.0)

    pts = 700.0 * (10 ** (np.linspace(mel(cfg.f_min), mel(cfg.f_max), cfg.bands + 2) / 2595.0)
                   - 1.0)
    f = np.arange(BINS) * SAMPLE_RATE / FRAME
    present = np.stack([(mags[:, (f > pts[b]) & (f < pts[b + 2])] > 0).any(axis=1)
                        for b in range(cfg.bands)], axis=1)
    dims = _core().SpectrumBinarizer(_binarizer_params(cfg)).dims
    missing = (~present).sum(axis=1) * len(cfg.levels_db)
    if cfg.slope_plane:
        missing += (~(present[:, 1:] & present[:, :-1])).sum(axis=1)
    return (dims - missing) / dims


def calibrate_decision(models: PcmsModelSet, val: Mapping[str, Sequence[np.ndarray]],
                       max_wrong: float, min_open_unknown: float = 0.0
                       ) -> tuple[float, float, dict]:
    """The (unknown_scale, min_margin) maximising correct frames of `val` (clips of the models'
    classes that they were not trained on) subject to wrong <= max_wrong and, as an open-set
    proxy, to the same frames coming out unknown >= min_open_unknown of the time when their own
    class's model is struck out (what a class left out of training meets). Grid 0.6-3.0 x
    0-30 nats; when both bounds cannot hold together, only the wrong bound is kept. Returns the
    pair and a record of the validation rates."""
    labels = {n: i for i, n in enumerate(models.labels)}
    spectra, truth = [], []
    for c, sigs in val.items():
        for sig in sigs:
            sp = frame_spectra(sig)
            sp = sp[spectrum_level_db(sp) > models.config.silence_floor_db] if len(sp) else sp
            spectra.append(sp)
            truth.append(np.full(len(sp), labels[c]))
    return calibrate_decision_frames(models, np.concatenate(spectra), np.concatenate(truth),
                                     max_wrong, min_open_unknown)


def calibrate_decision_frames(models: PcmsModelSet, spectra: np.ndarray, truth: np.ndarray,
                              max_wrong: float, min_open_unknown: float = 0.0
                              ) -> tuple[float, float, dict]:
    """calibrate_decision on given validation frames: (n, 513) spectra (complex or magnitude,
    e.g. FBS-separated) and the model index of each frame's true class."""
    truth = np.asarray(truth, dtype=int)
    d = models.distances(spectra).astype(np.float64)
    # A frame with missing bands (FBS zeroed all their bins) is judged against thresholds
    # shrunk to the fraction of bits it still has, as PcmsModelSet::identify does.
    thr = models.thresholds.astype(np.float64)
    frac = counted_fraction(models.config, spectra)

    def decision_inputs(dist: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        order = np.argsort(dist, axis=1)[:, :2]
        rows = np.arange(len(dist))
        best, second = dist[rows, order[:, 0]], dist[rows, order[:, 1]]
        return order[:, 0], best / (thr[order[:, 0]] * frac), second - best

    nearest, ratio, margin = decision_inputs(d)
    open_d = d.copy()
    open_d[np.arange(len(d)), truth] = np.inf  # as if the frame's class had no model
    _, open_ratio, open_margin = decision_inputs(open_d)
    right = nearest == truth
    scales = np.round(np.arange(0.6, 3.0001, 0.05), 2)
    margins = np.arange(0.0, 30.0001, 0.5)
    grid = []
    for us in scales:
        close, open_close = ratio <= us, open_ratio <= us
        for g in margins:
            acc = close & (margin >= g)
            open_unknown = 1.0 - float(np.mean(open_close & (open_margin >= g)))
            grid.append((float(np.mean(acc & right)), float(np.mean(acc & ~right)),
                         open_unknown, float(us), float(g)))
    feasible = [r for r in grid if r[1] <= max_wrong and r[2] >= min_open_unknown]
    both = bool(feasible)
    if not feasible:
        feasible = [r for r in grid if r[1] <= max_wrong] or [min(grid, key=lambda r: r[1])]
    ok, wr, op, us, g = max(feasible, key=lambda r: (r[0], r[2]))
    return us, g, {"validation_frames": int(len(truth)), "validation_correct": ok,
                   "validation_wrong": wr, "validation_open_unknown": op,
                   "max_wrong": max_wrong, "min_open_unknown": min_open_unknown,
                   "open_set_bound_met": both, "unknown_scale": us, "min_margin": g}


# ---------------------------------------------------------------------- evaluation


@dataclass
class Rates:
    correct: float
    wrong: float
    unknown: float
    frames: int

    def as_dict(self) -> dict:
        return {"correct": self.correct, "wrong": self.wrong, "unknown": self.unknown,
                "frames": self.frames}


def _rates(pred: np.ndarray, truth: np.ndarray) -> Rates:
    n = len(pred)
    if n == 0:
        return Rates(0.0, 0.0, 0.0, 0)
    unk = pred < 0
    ok = (pred == truth) & ~unk
    return Rates(float(ok.mean()), float((~ok & ~unk).mean()), float(unk.mean()), n)


@dataclass
class Evaluation:
    """Per-frame evaluation on labelled audio (64-ms frames, clean)."""

    labels: list[str]  # model labels
    classes: list[str]  # evaluated classes (may include ones not in the models: open set)
    truth: np.ndarray  # class index per frame (into classes)
    predicted: np.ndarray  # model index or -1 per frame
    nearest: np.ndarray
    distance: np.ndarray
    margin: np.ndarray
    clip: np.ndarray  # clip index per frame
    clip_class: list[int]
    silent: dict[str, int]  # frames below the silence floor, per class

    def _truth_model(self) -> np.ndarray:
        idx = {n: i for i, n in enumerate(self.labels)}
        return np.array([idx.get(self.classes[t], -2) for t in self.truth], dtype=int)

    def overall(self) -> Rates:
        return _rates(self.predicted, self._truth_model())

    def per_class(self) -> dict[str, Rates]:
        tm = self._truth_model()
        return {c: _rates(self.predicted[self.truth == i], tm[self.truth == i])
                for i, c in enumerate(self.classes)}

    def confusion(self) -> np.ndarray:
        """(classes, models + 1) frame counts; last column = unknown."""
        m = np.zeros((len(self.classes), len(self.labels) + 1), dtype=int)
        for t, p in zip(self.truth, self.predicted, strict=True):
            m[t, p if p >= 0 else len(self.labels)] += 1
        return m

    def clip_accuracy(self) -> tuple[float, int]:
        """Majority label over each clip's identified frames (unknown frames abstain)."""
        tm = {n: i for i, n in enumerate(self.labels)}
        ok = n = 0
        for ci, cls in enumerate(self.clip_class):
            sel = (self.clip == ci) & (self.predicted >= 0)
            n += 1
            if sel.any():
                votes = np.bincount(self.predicted[sel], minlength=len(self.labels))
                ok += int(np.argmax(votes) == tm.get(self.classes[cls], -3))
        return (ok / n if n else 0.0), n

    def rejection_curve(self, models: PcmsModelSet) -> np.ndarray:
        """(n, 3): rejected fraction, accuracy on accepted frames, wrong fraction, as the
        margin threshold sweeps 0..30 nats (distance thresholds kept)."""
        tm = self._truth_model()
        ok_dist = self.distance <= models.thresholds[np.clip(self.nearest, 0, None)] * \
            models.config.unknown_scale
        rows = []
        for g in np.linspace(0, 30, 61):
            acc = ok_dist & (self.margin >= g) & (self.nearest >= 0)
            rej = 1 - acc.mean()
            right = (self.nearest == tm) & acc
            rows.append((rej, right.sum() / max(1, acc.sum()), (acc & ~right).mean()))
        return np.array(rows)

    def to_json(self) -> dict:
        per = self.per_class()
        clip_acc, n_clips = self.clip_accuracy()
        return {"overall": self.overall().as_dict(),
                "classes": {c: r.as_dict() for c, r in per.items()},
                "silent_frames": self.silent,
                "clips": {"accuracy": clip_acc, "count": n_clips},
                "labels": self.labels,
                "confusion": {"rows": self.classes, "columns": [*self.labels, UNKNOWN],
                              "counts": self.confusion().tolist()}}


def evaluate(models: PcmsModelSet, data: Mapping[str, Sequence[np.ndarray]]) -> Evaluation:
    """Identify every 64-ms frame of every clip; frames below the silence floor are counted apart.
    Classes not in the models are allowed (their correct answer is "unknown": open set)."""
    classes = list(data)
    spectra, truth, clip, clip_class = [], [], [], []
    silent = {c: 0 for c in classes}
    k = 0
    for ci, c in enumerate(classes):
        for sig in data[c]:
            s = frame_spectra(sig)
            loud = spectrum_level_db(s) > models.config.silence_floor_db if len(s) else \
                np.zeros(0, bool)
            silent[c] += int((~loud).sum())
            s = s[loud]
            spectra.append(s)
            truth.append(np.full(len(s), ci))
            clip.append(np.full(len(s), k))
            clip_class.append(ci)
            k += 1
    allspec = np.concatenate(spectra) if spectra else np.zeros((0, BINS), np.complex64)
    if len(allspec) == 0:
        raise InputError("no frame above the silence floor to evaluate")
    model, nearest, dist, margin = models.identify_arrays(allspec)
    return Evaluation(models.labels, classes, np.concatenate(truth), model, nearest, dist,
                      margin, np.concatenate(clip), clip_class, silent)


def format_table(ev: Evaluation) -> str:
    lines = [f"{'class':18s} {'frames':>7s} {'correct':>8s} {'wrong':>7s} {'unknown':>8s}"]
    for c, r in ev.per_class().items():
        lines.append(f"{c:18s} {r.frames:7d} {100 * r.correct:7.1f}% {100 * r.wrong:6.1f}% "
                     f"{100 * r.unknown:7.1f}%")
    o = ev.overall()
    lines.append(f"{'overall':18s} {o.frames:7d} {100 * o.correct:7.1f}% {100 * o.wrong:6.1f}% "
                 f"{100 * o.unknown:7.1f}%")
    acc, n = ev.clip_accuracy()
    lines.append(f"clip-level majority: {100 * acc:.1f}% of {n} clips; silent frames left out: "
                 f"{sum(ev.silent.values())}")
    return "\n".join(lines)


def read_class_folders(data_dir: str | Path) -> dict[str, list[np.ndarray]]:
    """DATA_DIR/<class>/**.{wav,flac,ogg} -> {class: [mono 16 kHz signals]} (resampled, mixed
    to mono). Empty class folders and unreadable audio raise InputError. ``library:train`` and
    ``library:test`` name the built-in library's splits."""
    from soundmap.io.audio import read_audio

    if str(data_dir) in ("library:train", "library:test"):
        from soundmap.io import library

        split = str(data_dir).split(":")[1]
        return {c: [read_audio(f).samples.mean(axis=0) for f in library.clips(c, split)]
                for c in library.classes()}

    root = Path(data_dir)
    if not root.is_dir():
        raise InputError(f"data folder {root} does not exist")
    out: dict[str, list[np.ndarray]] = {}
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        files = sorted(f for f in d.rglob("*") if f.suffix.lower() in (".wav", ".flac", ".ogg"))
        if not files:
            raise InputError(f"class folder {d} holds no WAV/FLAC/OGG files; add audio or "
                             "remove the folder")
        out[d.name] = [read_audio(f).samples.mean(axis=0) for f in files]
    if not out:
        raise InputError(f"{root} has no class sub-folders (expected DATA_DIR/<class>/*.wav)")
    return out
