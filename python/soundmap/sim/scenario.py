"""Scenario files (TOML): the room, the loudspeakers and their sounds, the robot's array and path,
noise and seed. The loader is strict: an unknown key, a speaker outside the room, a missing sound
file or a wrong type raises InputError naming the field (e.g. ``speakers[3].position``).

```toml
name = "my-scene"            # default: file stem
description = "..."
seed = 0                     # noise, tails and clip order are drawn from it
duration = 30.0              # s (``--duration`` overrides)
map = "paper_room"           # optional occupancy map (robot stage), used by planned trajectories

[room]                       # shoebox; map-frame coordinates of its min corner in ``origin``
size = [18.0, 10.0, 3.0]     # m (x, y, z)
origin = [-9.0, -5.0, 0.0]   # the paper room spans x -9..9, y -5..5
rt20 = 0.15                  # s, calibrated on the simulator's own RIRs, or instead:
# absorption = 0.6           # uniform energy absorption, no calibration
reverb = "hybrid"            # "hybrid" (ISM early part + diffuse tail) or "ism"
max_order = 3                # image order of reverb = "ism"
early_distance = 10.0        # m, hybrid: specular images up to this path length
highpass = false             # pyroomacoustics' 10 Hz RIR high-pass (its rir_hpf_enable)

[array]
name = "soundmap32"          # shipped array name or JSON file (relative to this file)
height = 0.8                 # m, z of the array origin

[noise]
snr_db = 15.0                # speakers' mix at the mics / diffuse background noise (inf = none)
color = "pink"               # "pink" or "white" diffuse noise spectrum
sensor_snr_db = 40.0         # mix / independent sensor noise per channel (inf = none)

[[speakers]]
id = 1
position = [-5.0, 0.0, 1.0]  # m, map frame (z optional, default 1.0)
label = "female_voice"       # sound-library class (its test clips), and/or
# sound = "voice.wav"        # a sound file (relative to this file); label defaults to its stem
active = [[0.0, 20.0]]       # on/off intervals, s (default: always on)
gain_db = 0.0                # playback level relative to the others

[trajectory]
kind = "polyline"            # "polyline" | "timed" | "planned"
waypoints = [[-8, -4], [8, -4]]
speed = 0.4                  # m/s, polyline
start_time = 0.0             # s standing still before driving
heading_smoothing = 0.5      # m of arc length averaged for the heading
loop = false                 # true: drive back to the first waypoint and round again
# timed:   poses = [[t, x, y, theta], ...]   or   csv = "poses.csv"
# planned: start = [x, y, theta], goals = [[x, y], ...], [trajectory.planning] PlanningConfig keys

[render]
pose_step_m = 0.1            # new RIR when any mic moved this far ...
pose_step_s = 0.25           # ... or this much time passed
poses_rate_hz = 50.0         # rate of poses.csv
direct = "interpolated"      # moving array: direct sound with a per-sample delay ("interpolated")
                             # or crossfaded with the reflections between key poses ("crossfade")
interpolate_within = 0.0     # m: images this close to their source get it too (2.5: the floor
                             # reflection of a speaker on a stand; ~0.2 s per image per 10 s of
                             # 32-channel audio)
```
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from soundmap.errors import InputError
from soundmap.io.text import read_text
from soundmap.limits import MAX_ROOM_SIZE, MAX_RT20, MAX_SIM_SECONDS, MAX_SPEAKERS

SAMPLE_RATE = 16000
MIN_SPEED, MAX_SPEED = 0.01, 3.0  # m/s of a polyline drive (3: poses' plausibility bound)


def scenarios_dir() -> Path:
    from soundmap.data import data_dir

    return data_dir() / "scenarios"


def builtin_names() -> list[str]:
    return sorted(p.stem for p in scenarios_dir().glob("*.toml"))


# ---- small strict-schema helpers ------------------------------------------------------------

def _check_keys(d: Any, allowed: set[str], where: str) -> dict:
    if not isinstance(d, dict):
        raise InputError(f"{where} must be a table")
    unknown = sorted(set(d) - allowed)
    if unknown:
        names = ", ".join(f"{where}.{u}" if where else u for u in unknown)
        raise InputError(f"unknown key(s) {names}; allowed: {', '.join(sorted(allowed))}")
    return d


def _num(d: dict, key: str, where: str, default: Any = None, *, positive: bool = False,
         allow_inf: bool = False) -> Any:
    if key not in d:
        return default
    v = d[key]
    name = f"{where}.{key}" if where else key
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{name} must be a number, got {v!r}")
    try:
        v = float(v)
    except OverflowError as e:  # an integer beyond any float
        raise InputError(f"{name} must be finite, got an integer of {len(str(v))} digits") from e
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise InputError(f"{name} must be finite, got {v}")
    if positive and v <= 0:
        raise InputError(f"{name} must be > 0, got {v}")
    return v


def _finite(c: float) -> bool:
    try:
        return math.isfinite(c)
    except OverflowError:  # an integer beyond any float
        return False


def _vec(d: dict, key: str, where: str, lengths: tuple[int, ...], default: Any = None) -> Any:
    if key not in d:
        return default
    v = d[key]
    name = f"{where}.{key}" if where else key
    if (not isinstance(v, list) or len(v) not in lengths or
            not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in v) or
            not all(_finite(c) for c in v)):
        want = " or ".join(f"{n} numbers" for n in lengths)
        raise InputError(f"{name} must be a list of {want}, got {v!r}")
    return [float(c) for c in v]


def _rows(d: dict, key: str, where: str, width: int, min_rows: int = 1) -> np.ndarray | None:
    if key not in d:
        return None
    v = d[key]
    name = f"{where}.{key}"
    ok = isinstance(v, list) and len(v) >= min_rows
    if ok:
        for r in v:
            if (not isinstance(r, list) or len(r) != width or
                    not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in r)
                    or not all(_finite(c) for c in r)):
                ok = False
                break
    if not ok:
        raise InputError(f"{name} must be a list of at least {min_rows} [{width} numbers] rows, "
                         f"got {v!r}")
    arr = np.array(v, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} has a non-finite value")
    return arr


def _speed(t: dict) -> float:
    v = _num(t, "speed", "trajectory", 0.4, positive=True)
    if not MIN_SPEED <= v <= MAX_SPEED:
        raise InputError(f"trajectory.speed = {v:g} m/s is outside {MIN_SPEED:g}..{MAX_SPEED:g} "
                         "m/s (the limits: the drive's samples grow as length / speed)")
    return v


def _str(d: dict, key: str, where: str, default: Any = None, choices: tuple[str, ...] = ()) -> Any:
    if key not in d:
        return default
    v = d[key]
    name = f"{where}.{key}" if where else key
    if not isinstance(v, str) or not v:
        raise InputError(f"{name} must be a non-empty string, got {v!r}")
    if choices and v not in choices:
        raise InputError(f"{name} must be one of {', '.join(choices)}, got {v!r}")
    return v


# ---- the scenario -----------------------------------------------------------------------------

@dataclass
class RoomSpec:
    size: np.ndarray  # (3,) m
    origin: np.ndarray  # (3,) map frame of the min corner
    rt20: float | None
    absorption: float | None
    reverb: str
    max_order: int
    early_distance: float
    highpass: bool = False

    def contains(self, p: np.ndarray, margin: float = 0.0) -> bool:
        q = np.asarray(p, float) - self.origin[: len(p)]
        return bool(np.all(q >= margin) and np.all(q <= self.size[: len(p)] - margin))

    def bounds_text(self) -> str:
        lo, hi = self.origin, self.origin + self.size
        return (f"x {lo[0]:g}..{hi[0]:g}, y {lo[1]:g}..{hi[1]:g}, z {lo[2]:g}..{hi[2]:g} m")


@dataclass
class SpeakerSpec:
    id: int
    position: np.ndarray  # (3,) map frame
    label: str
    sound: Path | None  # file, or None = library clips of label
    active: list[tuple[float, float]] | None
    gain_db: float


@dataclass
class Scenario:
    """A parsed, validated scenario; ``raw`` is the TOML content it came from."""

    name: str
    description: str
    seed: int
    duration: float
    map: str | None
    room: RoomSpec
    array: str
    array_height: float
    snr_db: float
    noise_color: str
    sensor_snr_db: float
    speakers: list[SpeakerSpec]
    trajectory: dict
    pose_step_m: float
    pose_step_s: float
    poses_rate_hz: float
    base_dir: Path
    source: str = ""  # file it was read from
    raw: dict = field(default_factory=dict)
    direct: str = "interpolated"  # how a moving array gets the direct sound
    interpolate_within: float = 0.0  # m, images that get per-sample delays with it

    @classmethod
    def load(cls, path_or_name: str | Path) -> Scenario:
        """A scenario file, or a built-in by name (``soundmap sim list``)."""
        p = Path(path_or_name)
        from soundmap.sim.families import family_scene, is_family_name

        if not p.is_file() and is_family_name(str(path_or_name)):
            return cls.from_dict(family_scene(str(path_or_name)), default_name=str(path_or_name))
        if not p.is_file():
            cand = scenarios_dir() / f"{path_or_name}.toml"
            if cand.is_file():
                p = cand
            else:
                raise InputError(
                    f"scenario {path_or_name!s}: no such file and no built-in of that name; "
                    f"built-ins: {', '.join(builtin_names())}, or a family member such as "
                    "intermittent-0")
        try:
            data = tomllib.loads(read_text(p, "scenario file"))
        except (tomllib.TOMLDecodeError, RecursionError) as e:
            raise InputError(f"{p}: not valid TOML: {e}") from e
        try:
            return cls.from_dict(data, base_dir=p.parent, default_name=p.stem, source=str(p))
        except InputError as e:
            raise InputError(f"{p}: {e}") from e

    @classmethod
    def from_dict(cls, data: dict, base_dir: str | Path = ".", default_name: str = "scenario",
                  source: str = "") -> Scenario:
        base = Path(base_dir)
        _check_keys(data, {"name", "description", "seed", "duration", "map", "room", "array",
                           "noise", "speakers", "trajectory", "render"}, "")
        name = _str(data, "name", "", default_name)
        description = data.get("description", "")
        if not isinstance(description, str):
            raise InputError("description must be a string")
        seed = data.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise InputError(f"seed must be a non-negative integer, got {seed!r}")
        duration = _num(data, "duration", "", 30.0, positive=True)
        if duration > MAX_SIM_SECONDS:
            raise InputError(f"duration = {duration:g} s is more than the simulator's limit of "
                             f"{MAX_SIM_SECONDS:g} s (it renders the whole scene in memory; "
                             "longer recordings go through `soundmap run`)")
        map_name = _str(data, "map", "", None)

        # room
        r = _check_keys(data.get("room", {}), {"size", "origin", "rt20", "absorption", "reverb",
                                               "max_order", "early_distance", "highpass"}, "room")
        size = np.array(_vec(r, "size", "room", (3,), [18.0, 10.0, 3.0]))
        if np.any(size <= 0.5):
            raise InputError(f"room.size must be > 0.5 m in each dimension, got {size.tolist()}")
        if np.any(size > MAX_ROOM_SIZE):
            raise InputError(f"room.size {size.tolist()} m: each dimension must be at most "
                             f"{MAX_ROOM_SIZE:g} m (the limit: room responses grow with it)")
        origin = np.array(_vec(r, "origin", "room", (3,), [-size[0] / 2, -size[1] / 2, 0.0]))
        rt20 = _num(r, "rt20", "room", None, positive=True)
        if rt20 is not None and rt20 > MAX_RT20:
            raise InputError(f"room.rt20 = {rt20:g} s is more than the limit of {MAX_RT20:g} s "
                             "(it sizes every room response)")
        absorption = _num(r, "absorption", "room", None)
        if absorption is not None and not 0.0 < absorption <= 1.0:
            raise InputError(f"room.absorption must be in (0, 1], got {absorption}")
        if rt20 is None and absorption is None:
            rt20 = 0.15
        if rt20 is not None and absorption is not None:
            raise InputError("room: give either rt20 (calibrated) or absorption, not both")
        reverb = _str(r, "reverb", "room", "hybrid" if absorption is None else "ism",
                      ("hybrid", "ism"))
        if absorption is not None and reverb != "ism":
            raise InputError("room.absorption fixes a pure image-source room: use reverb = "
                             "\"ism\" with it (or give rt20 for the calibrated hybrid)")
        max_order = r.get("max_order", 3)
        if (isinstance(max_order, bool) or not isinstance(max_order, int)
                or not 0 <= max_order <= 30):
            raise InputError(f"room.max_order must be an integer 0..30, got {max_order!r}")
        early = _num(r, "early_distance", "room", 10.0, positive=True)
        if early > 1000.0:
            raise InputError(f"room.early_distance = {early:g} m is more than the limit of "
                             "1000 m (it sizes the image sources)")
        highpass = r.get("highpass", False)
        if not isinstance(highpass, bool):
            raise InputError(f"room.highpass must be true or false, got {highpass!r}")
        room = RoomSpec(size, origin, rt20, absorption, reverb, int(max_order), early, highpass)

        # array
        a = _check_keys(data.get("array", {}), {"name", "height"}, "array")
        array = _str(a, "name", "array", "soundmap32")
        cand = base / array
        if array.endswith(".json"):
            if not cand.is_file():
                raise InputError(f"array.name: file {cand} does not exist")
            array = str(cand.resolve())
        height = _num(a, "height", "array", 0.8, positive=True)
        if height >= size[2]:
            raise InputError(f"array.height {height} m is above the ceiling ({size[2]} m)")

        # noise
        n = _check_keys(data.get("noise", {}), {"snr_db", "color", "sensor_snr_db"}, "noise")
        snr = _num(n, "snr_db", "noise", 15.0, allow_inf=True)
        color = _str(n, "color", "noise", "pink", ("pink", "white"))
        sensor = _num(n, "sensor_snr_db", "noise", 40.0, allow_inf=True)

        # speakers
        sp = data.get("speakers")
        if not isinstance(sp, list) or not sp:
            raise InputError("speakers: need at least one [[speakers]] table")
        if len(sp) > MAX_SPEAKERS:
            raise InputError(f"speakers: {len(sp)} [[speakers]] tables, more than the limit of "
                             f"{MAX_SPEAKERS}")
        speakers: list[SpeakerSpec] = []
        for i, s in enumerate(sp):
            w = f"speakers[{i}]"
            _check_keys(s, {"id", "position", "label", "sound", "active", "gain_db"}, w)
            sid = s.get("id", i + 1)
            if isinstance(sid, bool) or not isinstance(sid, int):
                raise InputError(f"{w}.id must be an integer, got {sid!r}")
            if sid in {x.id for x in speakers}:
                raise InputError(f"{w}.id {sid} is used twice")
            if "position" not in s:
                raise InputError(f"{w}.position is missing ([x, y] or [x, y, z] in m, map frame)")
            pos = _vec(s, "position", w, (2, 3))
            if len(pos) == 2:
                pos.append(1.0)
            pos = np.array(pos)
            if not room.contains(pos, margin=0.05):
                raise InputError(f"{w}.position {pos.tolist()} is outside the room "
                                 f"({room.bounds_text()}, 5 cm from the walls)")
            label = _str(s, "label", w, None)
            sound = _str(s, "sound", w, None)
            sound_path = None
            if sound is not None:
                sound_path = Path(sound) if Path(sound).is_absolute() else base / sound
                if not sound_path.is_file():
                    raise InputError(f"{w}.sound: file {sound_path} does not exist")
                sound_path = sound_path.resolve()
                label = label or sound_path.stem
            if label is None:
                raise InputError(f"{w}: give label (a sound-library class) or sound (a file)")
            act = None
            if "active" in s:
                rows = _rows(s, "active", w, 2)
                assert rows is not None
                if np.any(rows[:, 1] <= rows[:, 0]) or np.any(rows[:, 0] < 0):
                    raise InputError(f"{w}.active: each [t_on, t_off] needs 0 <= t_on < t_off")
                act = [(float(a0), float(a1)) for a0, a1 in rows]
            gain = _num(s, "gain_db", w, 0.0)
            speakers.append(SpeakerSpec(int(sid), pos, label, sound_path, act, gain))

        # trajectory
        t = data.get("trajectory")
        if t is None:
            raise InputError("trajectory: missing [trajectory] table "
                             "(kind = polyline|timed|planned)")
        kind = _str(t if isinstance(t, dict) else {}, "kind", "trajectory", None,
                    ("polyline", "timed", "planned"))
        if kind is None:
            raise InputError("trajectory.kind is missing: polyline, timed or planned")
        if kind == "polyline":
            _check_keys(t, {"kind", "waypoints", "speed", "start_time", "heading_smoothing",
                            "initial_heading", "loop"}, "trajectory")
            loop = t.get("loop", False)
            if not isinstance(loop, bool):
                raise InputError(f"trajectory.loop must be true or false, got {loop!r}")
            wp = _rows(t, "waypoints", "trajectory", 2, 2)
            if wp is None:
                raise InputError("trajectory.waypoints is missing ([[x, y], ...], m)")
            closed = np.vstack([wp, wp[:1]]) if loop else wp
            d = np.diff(closed, axis=0)
            d = d[np.linalg.norm(d, axis=1) > 1e-9]
            ang = np.degrees(np.abs(np.angle(np.exp(1j * np.diff(np.arctan2(d[:, 1], d[:, 0]))))))
            if loop and len(d) > 1:
                ang = np.append(ang, np.degrees(abs(np.angle(np.exp(1j * (
                    np.arctan2(d[0, 1], d[0, 0]) - np.arctan2(d[-1, 1], d[-1, 0])))))))
            if len(ang) and ang.max() > 150:
                k = int(np.argmax(ang)) + 1
                raise InputError(f"trajectory.waypoints[{k % len(wp)}]: a {ang.max():.0f} deg turn "
                                 "is sharper than the polyline follower drives (150 deg); add a "
                                 "waypoint to round it")
            for k, p in enumerate(wp):
                if not room.contains(p, margin=0.2):
                    raise InputError(f"trajectory.waypoints[{k}] {p.tolist()} is outside the room "
                                     f"({room.bounds_text()}, 0.2 m from the walls)")
            traj = {"kind": kind, "waypoints": wp.tolist(),
                    "speed": _speed(t),
                    "start_time": _num(t, "start_time", "trajectory", 0.0),
                    "heading_smoothing": _num(t, "heading_smoothing", "trajectory", 0.5),
                    "initial_heading": _num(t, "initial_heading", "trajectory", None),
                    "loop": loop}
        elif kind == "timed":
            _check_keys(t, {"kind", "poses", "csv"}, "trajectory")
            rows = _rows(t, "poses", "trajectory", 4, 1)
            if ("csv" in t) == (rows is not None):
                raise InputError("trajectory (timed): give exactly one of poses or csv")
            if rows is None:
                cp = base / _str(t, "csv", "trajectory")
                if not cp.is_file():
                    raise InputError(f"trajectory.csv: file {cp} does not exist")
                from soundmap.io import read_poses

                pz = read_poses(cp)
                rows = np.stack([pz.t, pz.x, pz.y, pz.theta], axis=1)
            for k, p in enumerate(rows):
                if not room.contains(p[1:3], margin=0.0):
                    raise InputError(f"trajectory.poses[{k}] ({p[1]:g}, {p[2]:g}) is outside the "
                                     f"room ({room.bounds_text()})")
            from soundmap.sim.trajectory import timed

            timed(rows)  # validates ordering
            traj = {"kind": kind, "poses": rows.tolist()}
        else:
            _check_keys(t, {"kind", "start", "goals", "planning"}, "trajectory")
            start = _vec(t, "start", "trajectory", (3,))
            goals = _rows(t, "goals", "trajectory", 2, 1)
            if start is None or goals is None:
                raise InputError("trajectory (planned) needs start = [x, y, theta] and "
                                 "goals = [[x, y], ...]")
            planning = t.get("planning", {})
            if not isinstance(planning, dict):
                raise InputError("trajectory.planning must be a table of PlanningConfig keys")
            traj = {"kind": kind, "start": start, "goals": goals.tolist(), "planning": planning}

        rd = _check_keys(data.get("render", {}), {"pose_step_m", "pose_step_s", "poses_rate_hz",
                                                  "direct", "interpolate_within"}, "render")
        within = _num(rd, "interpolate_within", "render", 0.0)
        if within < 0:
            raise InputError(f"render.interpolate_within must be >= 0, got {within}")
        direct = _str(rd, "direct", "render", "interpolated", ("interpolated", "crossfade"))
        step_m = _num(rd, "pose_step_m", "render", 0.1, positive=True)
        step_s = _num(rd, "pose_step_s", "render", 0.25, positive=True)
        rate = _num(rd, "poses_rate_hz", "render", 50.0, positive=True)
        for key, v, lo, hi in (("pose_step_m", step_m, 0.001, None),
                               ("pose_step_s", step_s, 0.01, None),
                               ("poses_rate_hz", rate, None, 1000.0),
                               ("interpolate_within", within, None, 100.0)):
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                raise InputError(f"render.{key} = {v:g} is outside soundmap's limit ("
                                 f"{f'>= {lo:g}' if lo is not None else f'<= {hi:g}'}): it "
                                 "sizes the rendered poses and room responses")
        if rate < 10:
            raise InputError(f"render.poses_rate_hz must be >= 10, got {rate}")
        return cls(name, description, int(seed), float(duration), map_name, room, array,
                   float(height), float(snr), color, float(sensor), speakers, traj, float(step_m),
                   float(step_s), float(rate), base, source, data, direct, float(within))

    def with_duration(self, duration: float | None) -> Scenario:
        import copy

        if duration is None:
            return self
        if not 0 < duration <= MAX_SIM_SECONDS:
            raise InputError(f"--duration must be > 0 and at most {MAX_SIM_SECONDS:g} s (the "
                             f"simulator renders the whole scene in memory), got {duration}")
        s = copy.copy(self)
        s.duration = float(duration)
        return s

    def describe(self) -> dict:
        """Canonical content (paths resolved) used for hashing and truth.json."""
        r = self.room
        return {
            "name": self.name, "seed": self.seed, "duration": self.duration, "map": self.map,
            "room": {"size": r.size.tolist(), "origin": r.origin.tolist(), "rt20": r.rt20,
                     "absorption": r.absorption, "reverb": r.reverb, "max_order": r.max_order,
                     "early_distance": r.early_distance, "highpass": r.highpass},
            "array": self.array, "array_height": self.array_height,
            "noise": {"snr_db": self.snr_db, "color": self.noise_color,
                      "sensor_snr_db": self.sensor_snr_db},
            "speakers": [{"id": s.id, "position": s.position.tolist(), "label": s.label,
                          "sound": str(s.sound) if s.sound else None, "active": s.active,
                          "gain_db": s.gain_db} for s in self.speakers],
            "trajectory": self.trajectory,
            "render": {"pose_step_m": self.pose_step_m, "pose_step_s": self.pose_step_s,
                       "poses_rate_hz": self.poses_rate_hz, "direct": self.direct,
                       "interpolate_within": self.interpolate_within},
        }

    def digest(self, extra: bytes = b"") -> str:
        h = hashlib.sha256(json.dumps(self.describe(), sort_keys=True, default=str).encode())
        h.update(extra)
        return h.hexdigest()[:24]
