"""One configuration object with the paper's parameters as defaults.

Each pipeline stage owns one section. ``Config.load(path)`` reads TOML, YAML or JSON; any key not
in a section is refused with its dotted name, so a typo never silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from soundmap.errors import InputError


@dataclass
class FrontendConfig:
    """DSBF, MLF and FBS (paper III-A, V-B)."""

    sample_rate: int = 16000  # Hz (paper V-B)
    frame_length: int = 1024  # samples, 64 ms
    hop_length: int = 512  # samples, 32 ms
    f_min: float = 700.0  # Hz, DSBF band (paper V-B)
    f_max: float = 3000.0  # Hz
    azimuth_step_deg: float = 1.0  # spatial-spectrum grid (must divide 360)
    focus_distance: float | None = None  # m; None = far field
    subbands: int = 6  # log-spaced DSBF sub-bands; MLF fits its main-lobe model per band
    whitening: float = 1.0  # per-bin weight (M/|X|^2)^w: 1 = PHAT-like, 0 = plain DSBF power
    max_sources: int = 6  # MLF stops after this many detections per frame
    power_floor_db: float = 7.0  # MLF: peaks below (strongest - this) dB must also...
    weak_max_fit_residual: float = 0.1  # ...fit the main lobe this well (clean lobe)...
    weak_floor_db: float = 7.0  # ...and be above (strongest - this) dB; 7 = tier off: in
    # reverberant rooms wall reflections are clean lobes too (12 dB raised spurious to 18 %)
    max_fit_residual: float = 0.2  # MLF rejects peaks whose normalised misfit exceeds this
    min_separation_deg: float = 8.0  # no two detections of one frame closer than this
    min_peak_to_background: float = 2.0  # MLF: lobe height / background under it (reverb)
    max_window_deg: float = 20.0  # MLF fit window half-width cap (the 700 Hz lobe is wide)
    max_candidates: int = 16  # peaks MLF examines per frame (accepted or rejected)


@dataclass
class PcmsConfig:
    """Pitch-Cluster-Maps identification (paper III-B, VI-A: K = 15 per model)."""

    clusters: int = 15
    seed: int = 0
    f_min: float = 100.0  # Hz, band of the binarized spectrum
    f_max: float = 8000.0
    unknown_scale: float = 1.0  # multiplies each model's distance threshold


@dataclass
class TrackingConfig:
    """Sound streams, eq. (2)-(3) of the paper (IV-C-1)."""

    epsilon: float = 20.0  # deg/s bonus for a matching label in J_n
    d_threshold: float = 60.0  # deg/s, D_thld: join if J_p < D_thld
    time_limit: float = 0.5  # s; a stream not observed this long ends
    window: float = 2.0  # s of observations kept for mapping (paper VI-A)


@dataclass
class TriangulationConfig:
    """RANSAC motion triangulation, Table I of the paper (IV-C-2)."""

    window: float = 2.0  # s of bearings used (paper VI-A)
    min_bearing_spread_deg: float = 5.0  # below this the bearings are 'nearly parallel'
    min_pair_angle_deg: float = 3.0  # cross points of pairs closer than this are dropped
    min_baseline: float = 0.15  # m between the two robot positions of a pair
    max_range: float = 15.0  # m; cross points further away are dropped
    seed: int = 0


@dataclass
class LocalizationConfig:
    """MRPT particle filter (paper IV-A)."""

    min_particles: int = 1000
    max_particles: int = 3000
    kld_epsilon: float = 0.02
    laser_rays: int = 181
    laser_max_range: float = 8.0  # m
    laser_noise_std: float = 0.01  # m
    seed: int = 0


@dataclass
class PlanningConfig:
    """A* path and curvature-polynomial trajectories (paper IV-B, VI-A)."""

    robot_radius: float = 0.3  # m, obstacle inflation
    subgoal_distance: float = 5.0  # m along the global path
    mean_speed: float = 0.4  # m/s (paper VI-A)
    max_speed: float = 1.1  # m/s
    max_angular_speed: float = 1.3  # rad/s
    rate_hz: float = 20.0  # trajectory sample rate


@dataclass
class Config:
    """All of soundmap's parameters; ``Config()`` is the paper's set-up."""

    frontend: FrontendConfig = field(default_factory=FrontendConfig)
    pcms: PcmsConfig = field(default_factory=PcmsConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    triangulation: TriangulationConfig = field(default_factory=TriangulationConfig)
    localization: LocalizationConfig = field(default_factory=LocalizationConfig)
    planning: PlanningConfig = field(default_factory=PlanningConfig)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Config:
        """Build from nested mappings; unknown sections or keys raise InputError."""
        return _build(cls, data, "")

    @classmethod
    def load(cls, path: str | Path) -> Config:
        """Read a TOML (.toml), YAML (.yaml/.yml) or JSON (.json) file."""
        p = Path(path)
        if not p.is_file():
            raise InputError(f"config file {p} does not exist")
        text = p.read_text()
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
        except (tomllib.TOMLDecodeError, json.JSONDecodeError, ValueError) as e:
            if isinstance(e, InputError):
                raise
            raise InputError(f"{p}: cannot parse: {e}") from e
        if not isinstance(data, dict):
            raise InputError(f"{p}: expected a mapping of sections at the top level")
        try:
            return cls.from_dict(data)
        except InputError as e:
            raise InputError(f"{p}: {e}") from e

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _build(cls: type, data: Any, prefix: str) -> Any:
    if not isinstance(data, dict):
        raise InputError(f"'{prefix.rstrip('.') or 'config'}' must be a table/mapping")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        names = ", ".join(prefix + u for u in unknown)
        raise InputError(f"unknown config key(s) {names}; known: {', '.join(sorted(fields))}")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        f = fields[name]
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default):
            kwargs[name] = _build(type(default), value, f"{prefix}{name}.")
        else:
            kwargs[name] = _coerce(value, default, prefix + name)
    return cls(**kwargs)


def _coerce(value: Any, default: Any, name: str) -> Any:
    if default is None or value is None:
        return value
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
        return float(value)
    return value
