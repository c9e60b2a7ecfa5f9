"""One configuration object with the paper's parameters as defaults.

Each pipeline stage owns one section. ``Config.load(path)`` reads TOML, YAML or JSON; any key not
in a section is refused with its dotted name, so a typo never silently falls back to a default,
and a value outside its allowed range is refused naming the key and the range.

The sections of the C++-backed stages (frontend, tracking, triangulation, source_map,
localization, planning and the identification part of pcms) are generated from the C++ params
structs' descriptions (cpp/include/soundmap/params.hpp: each field's name, type, default, config
key, unit, range and doc, stated once in the struct's header, exposed as ``_core.<Struct>.schema``);
``core_params`` copies a section back into its structs. Only Python's own settings (health, the
training options of pcms, the localization rate) are declared here, as dataclass fields.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from soundmap import _core
from soundmap.errors import InputError

# ---- sections generated from the C++ params structs' descriptions ---------------------------

@dataclass(frozen=True)
class Param:
    """One config key of a generated section, as the C++ description states it."""

    key: str  # within the section
    core: str  # the _core params struct it belongs to
    path: tuple[str, ...]  # member path inside that struct (nested structs first)
    unit: str
    doc: str
    min: float | None  # allowed range, inclusive; None = unbounded
    max: float | None


def _core_params_of(core_type: str, prefix: str = "", path: tuple[str, ...] = (),
                    root: str | None = None) -> list[tuple[Param, Any]]:
    """(Param, default) of every config key of a C++ params struct, nested structs expanded
    in place (their keys prefixed by the nesting field's key, their path inside `root`)."""
    root = root or core_type
    out: list[tuple[Param, Any]] = []
    for e in getattr(_core, core_type).schema:
        if e["nested"]:
            out += _core_params_of(e["type"], prefix + e["key"], (*path, e["name"]), root)
        elif e["key"] is not None:
            out.append((Param(prefix + e["key"], root, (*path, e["name"]), e["unit"],
                              e["doc"], e["min"], e["max"]), e["default"]))
    return out


def _section_from_core(name: str, core_types: tuple[str, ...], doc: str,
                       extra: type | None = None,
                       nullable: frozenset[str] = frozenset()) -> type:
    """A config section whose keys, defaults, units, ranges and docs are those of C++ params
    structs (their headers declare each field once), followed by the Python-only fields of the
    dataclass `extra`. Keys in `nullable` default to None (config: null), which copies as the
    C++ default (e.g. frontend.focus_distance: far field)."""
    fields: list[tuple[str, Any, Any]] = []
    for core_type in core_types:
        for param, default in _core_params_of(core_type):
            if isinstance(default, list):  # std::vector: an immutable default
                default = tuple(default)
            typ: Any = type(default)
            if param.key in nullable:
                typ, default = typ | None, None
            fields.append((param.key, typ,
                           field(default=default, metadata={"param": param})))
    for f in dataclasses.fields(extra) if extra else ():
        fields.append((f.name, f.type, field(default=f.default)))
    cls = dataclasses.make_dataclass(name, fields)
    cls.__doc__ = doc
    cls.__module__ = __name__
    cls._core_types = core_types  # type: ignore[attr-defined]
    cls._extra = extra  # type: ignore[attr-defined]
    return cls


def params_of(section: Any) -> dict[str, Param]:
    """The C++-described keys of a section (empty for a Python-only one)."""
    if not dataclasses.is_dataclass(section):
        return {}
    return {f.name: f.metadata["param"] for f in dataclasses.fields(section)
            if "param" in f.metadata}


def _to_core_value(value: Any, default: Any) -> Any:
    if isinstance(value, tuple):
        return list(value)
    if isinstance(default, bool) or isinstance(value, bool):
        return value
    if isinstance(default, float) and isinstance(value, int):
        return float(value)
    if isinstance(default, int) and isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def core_structs(section: Any) -> dict[str, Any]:
    """The C++ params structs of a generated section, by _core type name: every described key
    copied into its member (a None copies as the struct's default)."""
    out = {t: getattr(_core, t)() for t in type(section)._core_types}
    for key, param in params_of(section).items():
        value = getattr(section, key)
        if value is None:
            continue
        target, chain = out[param.core], []
        for member in param.path[:-1]:
            chain.append((target, member))
            target = getattr(target, member)
        setattr(target, param.path[-1], _to_core_value(value, getattr(target, param.path[-1])))
        for outer, member in reversed(chain):  # a nested struct may be a copy: put it back
            setattr(outer, member, target)
            target = outer
    return out


def core_params(section: Any, core_type: str | None = None) -> Any:
    """The C++ params struct of a generated section (`core_type` when it spans several)."""
    structs = core_structs(section)
    if core_type is None:
        if len(structs) != 1:
            raise ValueError(f"{type(section).__name__} spans {', '.join(structs)}: name one")
        return next(iter(structs.values()))
    return structs[core_type]


def check_ranges(cfg: Any, given: set[str] | frozenset[str] | None = None) -> None:
    """InputError naming the dotted key and its allowed range (from the C++ description) for
    every described number outside it; ``given``: check only these dotted keys."""
    import math

    for section in dataclasses.fields(cfg):
        sec = getattr(cfg, section.name)
        for key, p in params_of(sec).items():
            dotted = f"{section.name}.{key}"
            v = getattr(sec, key)
            if (given is not None and dotted not in given) or isinstance(v, bool) \
                    or not isinstance(v, (int, float)):
                continue
            if math.isnan(v) or (p.min is not None and v < p.min) or \
                    (p.max is not None and v > p.max):
                raise InputError(f"{dotted} = {v!r} is outside its allowed range "
                                 f"{_range_text(p)}: {p.doc}")


def _range_text(p: Param) -> str:
    """'lo..hi unit', '>= lo unit', '<= hi unit' or 'any'."""
    def num(v: float) -> str:
        return str(int(v)) if v.is_integer() and abs(v) < 1e15 else f"{v:g}"

    unit = f" {p.unit}" if p.unit else ""
    if p.min is not None and p.max is not None:
        return f"{num(p.min)}..{num(p.max)}{unit}"
    if p.min is not None:
        return f">= {num(p.min)}{unit}"
    if p.max is not None:
        return f"<= {num(p.max)}{unit}"
    return "any"


FrontendConfig = _section_from_core(
    "FrontendConfig", ("FrontEndParams",),
    "DSBF, MLF and FBS (paper III-A, V-B).", nullable=frozenset({"focus_distance"}))


@dataclass
class _PcmsTraining:
    """The Python-side training options of PCMs (multi-condition copies, simulated rooms and the
    decision's calibration); the core's are PcmsTrainingParams (pcms.hpp)."""

    # Multi-condition training: this many seeded copies of every training signal, convolved with
    # a random exponentially decaying room response (RT 0.15-0.4 s) plus white noise (10-25 dB
    # SNR), are added to the clean frames, so models also fit reverberant, noisy, separated
    # sound (paper VI: identification after FBS in a real room). 0 = clean training only.
    # Off by default: it cost clean accuracy on every check measured (README 'PCMs').
    multi_condition: int = 0  # seeded reverberant, noisy copies of every training signal
    # Room-condition training (soundmap.room_training): this many simulated rooms whose
    # loudspeakers play the fit part of the training clips; the front-end's separated spectra
    # of their detections join the training frames, and room_validation_scenes rooms playing the
    # held-out part calibrate the decision. 0 = none (clean frames only).
    room_scenes: int = 0  # simulated training rooms (soundmap.room_training); 0 = none
    room_validation_scenes: int = 0  # simulated rooms that calibrate the decision
    calibrate_max_wrong: float = 0.04  # 0 = keep unknown_scale / min_margin as given
    # ... and, held-out frames with their own class's model struck out (open-set proxy), at
    # least this fraction must come out unknown (when both bounds can hold together).
    calibrate_min_open_unknown: float = 0.6  # open-set bound of the calibration
    # Augmentation (soundmap.augment, issue #16): this many seeded, perturbed copies of every
    # training signal join the clean frames, each drawing every perturbation whose range is
    # > 0 below. All off by default: chosen on a validation split of the training files
    # (tools/augment_pcms.py), each kept only if it helped (docs/benchmark.md 'Augmentation').
    augment_copies: int = 0  # perturbed copies of every training signal; 0 = none
    augment_gain_db: float = 0.0  # +- dB
    augment_tilt_db_per_octave: float = 0.0  # +- dB per octave about 1 kHz
    augment_eq_db: float = 0.0  # +- dB at each octave centre 125 Hz ... 8 kHz
    augment_pitch_semitones: float = 0.0  # +- semitones, duration kept
    augment_stretch: float = 0.0  # tempo 1 +- this, pitch kept
    augment_noise_min_snr_db: float = 0.0  # white noise SNR range (dB) ...
    augment_noise_max_snr_db: float = 0.0  # ... off while this is 0


PcmsConfig = _section_from_core(
    "PcmsConfig", ("BinarizerParams", "DecisionParams", "PcmsTrainingParams"),
    """Pitch-Cluster-Maps identification (paper III-B, VI-A: K = 15 per model).

    Binarization (see cpp/include/soundmap/pcms.hpp): `bands` mel-spaced triangular bands on
    [f_min, f_max]; bits for band level > frame mean level + each of levels_db, a slope plane
    (level rises from the band below), and an optional pitch plane (autocorrelation at f0 lags in
    pitch_f_min..pitch_f_max above each of pitch_levels; off when pitch_levels is empty).
    Decision: nearest model; unknown when its distance exceeds the model's threshold (mean +
    threshold_sigmas * std of its own training frames' distances, times unknown_scale) or when
    the runner-up model is less than min_margin nats farther. multi_condition adds reverberant,
    noisy copies of the training audio. With calibrate_max_wrong > 0, training first holds out
    every third source file of each class (by source file, within the TRAIN data only), fits
    models on the rest and picks the (unknown_scale, min_margin) pair that maximises correct
    frames on the held-out part subject to wrong <= calibrate_max_wrong; the final models are
    then trained on all training data with that decision. calibrate_min_open_unknown adds an
    open-set bound (see soundmap.pcms.calibrate_decision).
    """, extra=_PcmsTraining)


@dataclass
class HealthConfig:
    """Channel health (soundmap.health): dead, noisy, delayed and clipped microphones.

    Gates are far outside what a healthy array shows (mics of the 0.5-m array differ by < 3 dB
    at a source 1 m away; a hop has ~0.2 % of its samples at its own peak): dead/noisy/delayed
    channels are excluded from the front-end and restored after a healthy window."""

    enabled: bool = True
    window: float = 2.0  # s over which levels, clipping and cross-spectra are averaged
    dead_db: float = 30.0  # dB below the median mic: dead or unplugged
    noisy_db: float = 10.0  # dB above the median mic: noisy
    clip_fraction: float = 0.01  # share of samples at the hop's own peak: clipped (warned)
    # |extra delay| (samples) against the beam of the other mics, the frame's near-field bend
    # taken out: delayed (excluded; restored below half of it). Chosen on intermittent-150..152
    # (not the demo; docs/robustness.md): at every check there healthy mics read <= 0.15,
    # 1-sample delays >= 0.93 (median 0.98-1.03), 2-sample ones >= 1.93.
    delay_samples: float = 0.6
    every: int = 8  # frames between level and clipping checks (0.26 s)
    delay_every: int = 16  # frames between cross-spectrum updates and delay checks (cost)
    delay_window: float = 10.0  # s over which the delay's cross-spectra are averaged
    delay_f_min: float = 500.0  # Hz, band of the delay estimate
    delay_f_max: float = 6000.0

TrackingConfig = _section_from_core(
    "TrackingConfig", ("TrackingParams",),
    """Sound streams, eq. (2)-(3) of the paper (IV-C-1).

    J_n = |theta_m - theta_hat_n| / dt + epsilon * (1 - L): a label that differs from the stream's
    majority label costs epsilon (an 'unknown' label costs nothing), so a matching label makes
    joining easier. dt is the stream's gap clamped to [frame_period, max_dt]. With 3 deg bearing
    noise at 32 ms frames the angle term alone is ~100 deg/s per sigma, hence D_thld = 600 deg/s
    (a 19 deg gate at one frame) and epsilon = 150 deg/s (worth ~5 deg at one frame); chosen on
    the exp4/exp5 crossings (seeds 0-199: 3 of 400 runs with a swap or split, vs 7 at 450).
    """)

TriangulationConfig = _section_from_core(
    "TriangulationConfig", ("TriangulationParams", "FusionParams", "LabelVoteParams"),
    "RANSAC motion triangulation, Table I of the paper (IV-C-2), and position reliability.")

SourceMapConfig = _section_from_core(
    "SourceMapConfig", ("SourceMapParams",),
    "The source map above the streams: one entry per physical sound over the whole run "
    "(cpp/include/soundmap/source_map.hpp documents every key).")


@dataclass
class _LocalizationRate:
    """The localization rate (Python only: it paces the simulated sensors and the filter)."""

    rate_hz: float = 10.0  # localization steps per second (odometry + scan pairs)


LocalizationConfig = _section_from_core(
    "LocalizationConfig", ("LocalizationConfig",),
    "MRPT particle filter (paper IV-A, V-A); defaults are the tuned values (soundmap.robot).",
    extra=_LocalizationRate)

PlanningConfig = _section_from_core(
    "PlanningConfig", ("PlanningConfig",),
    "A* path and curvature-polynomial trajectories (paper IV-B, VI-A).")


@dataclass
class Config:
    """All of soundmap's parameters; ``Config()`` is the paper's set-up."""

    frontend: FrontendConfig = field(default_factory=FrontendConfig)  # type: ignore[valid-type]
    pcms: PcmsConfig = field(default_factory=PcmsConfig)  # type: ignore[valid-type]
    health: HealthConfig = field(default_factory=HealthConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)  # type: ignore[valid-type]
    triangulation: TriangulationConfig = field(  # type: ignore[valid-type]
        default_factory=TriangulationConfig)
    source_map: SourceMapConfig = field(default_factory=SourceMapConfig)  # type: ignore[valid-type]
    localization: LocalizationConfig = field(  # type: ignore[valid-type]
        default_factory=LocalizationConfig)
    planning: PlanningConfig = field(default_factory=PlanningConfig)  # type: ignore[valid-type]

    # The dotted keys a file or mapping set explicitly (from_dict / load), e.g. "pcms.bands":
    # settings that must reach their stage or be refused, never silently fall back.
    given_keys: ClassVar[frozenset[str]] = frozenset()

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Config:
        """Build from nested mappings; unknown sections or keys raise InputError."""
        from soundmap.limits import check_config

        given: set[str] = set()
        cfg = _build(cls, data, "", given)
        cfg.given_keys = frozenset(given)
        check_config(cfg, cfg.given_keys)  # sizing keys within soundmap.limits' bounds
        check_ranges(cfg, cfg.given_keys)  # described keys within their allowed ranges
        return cfg

    @classmethod
    def load(cls, path: str | Path) -> Config:
        """Read a TOML (.toml), YAML (.yaml/.yml) or JSON (.json) file."""
        p = Path(path)
        try:
            is_file = p.is_file()
        except (OSError, ValueError) as e:  # a name too long for the file system, a NUL byte
            raise InputError(f"config file {str(p)[:200]}: not a usable file name ({e})") from e
        if not is_file:
            raise InputError(f"config file {p} does not exist")
        try:
            text = p.read_text(encoding="utf-8")
        except UnicodeDecodeError as e:
            raise InputError(f"{p}: not UTF-8 text (byte {e.start}): save the config as "
                             "UTF-8") from e
        except OSError as e:
            raise InputError(f"{p}: cannot read the config file ({e.strerror})") from e
        try:
            if p.suffix == ".toml":
                data = tomllib.loads(text)
            elif p.suffix in (".yaml", ".yml"):
                import yaml

                data = yaml.safe_load(text) or {}
            elif p.suffix == ".json":
                data = json.loads(text)
            else:
                raise InputError(f"{p}: config files are .toml, .yaml/.yml or .json")
        except InputError:
            raise
        except Exception as e:  # TOML, JSON and YAML syntax errors (yaml.YAMLError is not a
            # ValueError): one message naming the file, whatever the parser
            raise InputError(f"{p}: cannot parse {p.suffix[1:].upper()}: "
                             f"{str(e).strip().splitlines()[0] if str(e).strip() else e!r}"
                             ) from e
        if not isinstance(data, dict):
            raise InputError(f"{p}: expected a mapping of sections at the top level")
        try:
            return cls.from_dict(data)
        except InputError as e:
            raise InputError(f"{p}: {e}") from e

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _build(cls: type, data: Any, prefix: str, given: set[str]) -> Any:
    if not isinstance(data, dict):
        raise InputError(f"'{prefix.rstrip('.') or 'config'}' must be a table/mapping")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted((k for k in data if k not in fields), key=str)  # YAML keys may be any type
    if unknown:
        names = ", ".join(prefix + str(u) for u in unknown)
        raise InputError(f"unknown config key(s) {names}; known: {', '.join(sorted(fields))}")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        f = fields[name]
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default):
            kwargs[name] = _build(type(default), value, f"{prefix}{name}.", given)
        else:
            kwargs[name] = _coerce(value, default, prefix + name)
            given.add(prefix + name)
    return cls(**kwargs)


def _coerce(value: Any, default: Any, name: str) -> Any:
    if default is None:
        return value
    if value is None:  # YAML/JSON null: only keys whose default is null take it
        raise InputError(f"'{name}' must be set to a value (null is not one), default "
                         f"{default!r}")
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise InputError(f"'{name}' must be true or false, got {value!r}")
        return value
    if isinstance(default, int) and not isinstance(default, bool):
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"'{name}' must be an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"'{name}' must be a number, got {value!r}")
        try:
            return float(value)
        except OverflowError as e:  # an integer beyond any float
            raise InputError(f"'{name}' must be a number a float can hold, got an integer of "
                             f"{len(str(value))} digits") from e
    return value


# ---- config dump: every parameter with its default and doc, as a valid config file ----------

def _field_docs(cls: type) -> dict[str, str]:
    """Each key's doc: for a key described in C++, its doc with unit and allowed range; for a
    Python field, its trailing comment in the dataclass source."""
    import inspect
    import re

    docs: dict[str, str] = {}
    for source in (cls, getattr(cls, "_extra", None)):
        try:
            src = inspect.getsource(source) if source is not None else ""
        except (OSError, TypeError):
            src = ""
        for line in src.splitlines():
            m = re.match(r"\s+(\w+): [^=]+=.*?#\s*(.+)$", line)
            if m:
                docs[m.group(1)] = m.group(2).strip()
    for f in dataclasses.fields(cls):
        p = f.metadata.get("param")
        if p is not None:
            rng = _range_text(p)
            tag = rng if rng != "any" else p.unit
            docs[f.name] = f"{p.doc} [{tag}]" if tag else p.doc
    return docs


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(str(v))


# Sections a run takes from elsewhere: the PCMs models carry the settings they were trained
# with, so [pcms] is dumped as comments (it configures `soundmap pcms train --config`).
_COMMENTED_SECTIONS = {"pcms"}


def dump_toml(cfg: Config | None = None) -> str:
    """Every parameter of cfg (default: the paper's set-up) with its doc, as TOML that
    Config.load reads back to the same configuration."""
    cfg = cfg or Config()
    out = ["# soundmap configuration: every parameter with its default (soundmap config dump).",
           "# Give it to a command with --config FILE; keep only the keys you change.", ""]
    for f in dataclasses.fields(cfg):
        section = getattr(cfg, f.name)
        cls = type(section)
        doc = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
        commented = f.name in _COMMENTED_SECTIONS
        prefix = "# " if commented else ""
        out.append(f"# {doc}")
        if commented:
            out.append("# (how PCMs models are trained: `soundmap pcms train --config`; a run "
                       "uses its models' own settings and takes only pcms.unknown_scale and "
                       "pcms.min_margin)")
        out.append(f"{prefix}[{f.name}]")
        docs = _field_docs(cls)
        for sf in dataclasses.fields(section):
            v = getattr(section, sf.name)
            d = docs.get(sf.name, "")
            if v is None:
                out.append(f"# {sf.name} = (unset{': ' + d if d else ''})")
                continue
            line = f"{prefix}{sf.name} = {_toml_value(v)}"
            out.append(f"{line}  # {d}" if d else line)
        out.append("")
    return "\n".join(out)
