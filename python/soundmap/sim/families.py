"""Scenario families: seeded generators of whole scenes (``soundmap.sim.Scenario.from_dict``).

``intermittent-SEED`` (e.g. ``soundmap demo --scenario intermittent-3``): the paper's room and
map, 6-8 loudspeakers of distinct library classes (their held-out TEST clips) that play with a
30-70 % duty cycle (on 1-6 s, pauses up to 5 s), while the robot circles a loop twice. A sound
is heard in separate pieces: the source map must tie them together. The bell class is left out:
its held-out recording lies above the DSBF band (README, 'why the bell is never mapped').

``randroom-SEED`` (e.g. ``soundmap explore --scenario randroom-2``): a random shoebox room
(12-20 x 8-12 m, RT20 0.12-0.25 s) with 3-6 furniture blocks in its occupancy map, 6-10
loudspeakers of distinct library classes (always on; some may stand on furniture, i.e. inside
an obstacle of the map) and a fixed tour: a loop through the room's free middle that the
furniture keeps clear of. The map is written once per seed (PGM + YAML) under the system's
temporary folder (``soundmap-maps/``); its content depends only on the seed.
"""

from __future__ import annotations

import math
import re

import numpy as np

FAMILIES = ("intermittent", "randroom")
_NAME = re.compile(r"^(intermittent|randroom)-(\d{1,6})$")

# A loop in the free middle of paper_room (checked against the map's inflated free space in the
# test), 2 laps at 0.4 m/s.
_LOOP = [[-5.0, -0.3], [-2.0, -1.2], [2.0, -1.2], [4.8, -0.3], [2.0, 0.7], [-2.0, 0.7]]
_SPEED = 0.4


def loop_length() -> float:
    pts = np.asarray(_LOOP + _LOOP[:1], float)
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def is_family_name(name: str) -> bool:
    return bool(_NAME.match(str(name)))


def family_scene(name: str) -> dict:
    """The scenario dict of a family member by name (``intermittent-SEED``)."""
    m = _NAME.match(str(name))
    if not m:
        raise ValueError(f"{name!r} is not a scenario family member (e.g. intermittent-0)")
    if m.group(1) == "randroom":
        return randroom_scene(int(m.group(2)))
    return intermittent_scene(int(m.group(2)))


def intermittent_scene(seed: int, classes: list[str] | None = None) -> dict:
    """Scene ``seed`` of the intermittent family (module docstring). A draw whose loudspeaker
    layout the simulator cannot bring to the room's RT20 is drawn again (the next attempt of the
    same seed), so every seed is a scene that renders."""
    from soundmap.errors import InputError
    from soundmap.sim.render import reverb_model
    from soundmap.sim.scenario import Scenario

    for attempt in range(20):
        d = _draw(seed, attempt, classes)
        try:
            reverb_model(Scenario.from_dict(d, default_name=d["name"]))
        except InputError:
            continue
        return d
    raise InputError(f"intermittent-{seed}: no layout in 20 draws reaches the room's RT20")


def _draw(seed: int, attempt: int, classes: list[str] | None) -> dict:
    from soundmap.io import library

    rng = np.random.default_rng([seed, 9017, attempt])
    pool = sorted(c for c in (classes or library.classes()) if c != "bell")
    n = int(rng.integers(6, 9))
    chosen = rng.choice(pool, size=min(n, len(pool)), replace=False).tolist()
    laps = 2
    duration = round(laps * loop_length() / _SPEED, 1)
    speakers, placed = [], []
    for j, label in enumerate(chosen):
        for _ in range(1000):
            # Around the loop, off the robot's lane, apart from each other (>= 1.5 m).
            p = [float(rng.uniform(-8.0, 8.0)), float(rng.uniform(-4.2, 4.2)),
                 float(rng.uniform(0.8, 1.2))]
            lane = -2.0 < p[1] < 1.5 and -6.0 < p[0] < 6.0
            if not lane and all(math.hypot(p[0] - q[0], p[1] - q[1]) >= 1.5 for q in placed):
                break
        placed.append(p)
        duty = float(rng.uniform(0.3, 0.7))
        active, t = [], float(rng.uniform(0.0, 3.0))
        while t < duration:
            on = float(rng.uniform(1.0, 6.0))
            # mean off = on * (1 - duty) / duty, capped at the family's 5-s pause
            off = float(min(rng.uniform(0.5, 1.5) * on * (1.0 - duty) / duty, 5.0))
            active.append([round(t, 2), round(min(t + on, duration), 2)])
            t += on + max(off, 0.3)
        speakers.append({"id": j + 1, "position": p, "label": label, "active": active,
                         "gain_db": float(rng.uniform(-3.0, 3.0))})
    return {
        "name": f"intermittent-{seed}",
        "description": f"intermittent family, seed {seed}: {len(speakers)} loudspeakers with "
                       "pauses, the robot circling twice",
        "seed": int(seed), "duration": duration, "map": "paper_room",
        "room": {"size": [18.0, 10.0, 3.0], "origin": [-9.0, -5.0, 0.0], "rt20": 0.15},
        "array": {"name": "soundmap32", "height": 0.8},
        "noise": {"snr_db": 15.0},
        "speakers": speakers,
        "trajectory": {"kind": "polyline", "waypoints": _LOOP, "loop": True, "speed": _SPEED,
                       "heading_smoothing": 0.5},
    }


# ---- randroom ---------------------------------------------------------------------------------

_MAP_RES = 0.1  # m per cell
_WALL = 0.2  # m of wall drawn around the room in the map


def randroom_scene(seed: int, classes: list[str] | None = None) -> dict:
    """Scene ``seed`` of the randroom family (module docstring); redrawn like intermittent_scene
    when the simulator cannot reach the drawn RT20."""
    from soundmap.errors import InputError
    from soundmap.sim.render import reverb_model
    from soundmap.sim.scenario import Scenario

    for attempt in range(20):
        d, furniture = _draw_room(seed, attempt, classes)
        try:
            reverb_model(Scenario.from_dict(d, default_name=d["name"]))
        except InputError:
            continue
        d["map"] = str(_write_room_map(d, furniture))
        return d
    raise InputError(f"randroom-{seed}: no layout in 20 draws reaches the room's RT20")


def _lane(w: float, h: float) -> list[list[float]]:
    """The fixed tour of a w x h room centred at 0: a hexagon through the free middle."""
    ax, ay = 0.32 * w, 0.22 * h
    return [[-ax, 0.0], [-0.45 * ax, -ay], [0.45 * ax, -ay], [ax, 0.0], [0.45 * ax, ay],
            [-0.45 * ax, ay]]


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    u = float(np.clip(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + u * ab)))


def _lane_dist(p, lane: list[list[float]]) -> float:
    pts = np.asarray(lane + lane[:1], float)
    q = np.asarray(p[:2], float)
    return min(_seg_dist(q, pts[i], pts[i + 1]) for i in range(len(pts) - 1))


def _draw_room(seed: int, attempt: int, classes: list[str] | None) -> tuple[dict, list]:
    from soundmap.io import library

    rng = np.random.default_rng([seed, 7731, attempt])
    w = round(float(rng.uniform(12.0, 20.0)), 1)
    h = round(float(rng.uniform(8.0, 12.0)), 1)
    rt20 = round(float(rng.uniform(0.12, 0.25)), 3)
    lane = _lane(w, h)
    furniture: list[list[float]] = []  # [x0, y0, x1, y1]
    for _ in range(int(rng.integers(3, 7))):
        for _ in range(200):
            fw, fh = float(rng.uniform(0.6, 2.0)), float(rng.uniform(0.6, 2.0))
            cx = float(rng.uniform(-w / 2 + fw / 2, w / 2 - fw / 2))
            cy = float(rng.uniform(-h / 2 + fh / 2, h / 2 - fh / 2))
            corners = [[cx + sx * fw / 2, cy + sy * fh / 2] for sx in (-1, 0, 1)
                       for sy in (-1, 0, 1)]
            # the tour keeps 1.0 m from every block (robot radius + path clearance + margin)
            if min(_lane_dist(c, lane) for c in corners) >= 1.0 + 0.5 * min(fw, fh):
                furniture.append([round(cx - fw / 2, 2), round(cy - fh / 2, 2),
                                  round(cx + fw / 2, 2), round(cy + fh / 2, 2)])
                break
    pool = sorted(c for c in (classes or library.classes()) if c != "bell")
    n = int(rng.integers(6, 11))
    chosen = rng.choice(pool, size=min(n, len(pool)), replace=False).tolist()
    speakers, placed = [], []
    for j, label in enumerate(chosen):
        for _ in range(2000):
            p = [float(rng.uniform(-w / 2 + 0.4, w / 2 - 0.4)),
                 float(rng.uniform(-h / 2 + 0.4, h / 2 - 0.4)), float(rng.uniform(0.8, 1.2))]
            if (_lane_dist(p, lane) >= 1.2
                    and all(math.hypot(p[0] - q[0], p[1] - q[1]) >= 1.5 for q in placed)):
                break
        placed.append(p)
        speakers.append({"id": j + 1, "position": [round(v, 3) for v in p], "label": label,
                         "gain_db": round(float(rng.uniform(-3.0, 3.0)), 2)})
    d = {
        "name": f"randroom-{seed}",
        "description": f"randroom family, seed {seed}: {w:g} x {h:g} m, RT20 {rt20 * 1000:.0f} "
                       f"ms, {len(furniture)} furniture blocks, {len(speakers)} loudspeakers; "
                       "the robot drives the fixed tour",
        "seed": int(seed), "duration": 120.0, "map": "paper_room",
        "room": {"size": [w, h, 3.0], "origin": [-w / 2, -h / 2, 0.0], "rt20": rt20},
        "array": {"name": "soundmap32", "height": 0.8},
        "noise": {"snr_db": 15.0},
        "speakers": speakers,
        "trajectory": {"kind": "polyline", "waypoints": lane, "loop": True, "speed": _SPEED,
                       "heading_smoothing": 0.5},
    }
    return d, furniture


def _write_room_map(d: dict, furniture: list[list[float]]):
    """The occupancy map of a randroom scene (map_server PGM + YAML: free 254, occupied 0,
    unknown 205), written once per content."""
    import hashlib
    import json
    import tempfile
    from pathlib import Path

    from PIL import Image

    w, h = d["room"]["size"][:2]
    ox, oy = d["room"]["origin"][:2]
    margin = 0.5
    nx = int(round((w + 2 * margin) / _MAP_RES))
    ny = int(round((h + 2 * margin) / _MAP_RES))
    x0, y0 = ox - margin, oy - margin
    xc = x0 + (np.arange(nx) + 0.5) * _MAP_RES
    yc = y0 + (np.arange(ny) + 0.5) * _MAP_RES
    gx, gy = np.meshgrid(xc, yc)  # row 0 = lowest y
    inside = (gx > ox) & (gx < ox + w) & (gy > oy) & (gy < oy + h)
    wall = ((gx > ox - _WALL) & (gx < ox + w + _WALL) & (gy > oy - _WALL)
            & (gy < oy + h + _WALL) & ~inside)
    img = np.full((ny, nx), 205, np.uint8)
    img[inside] = 254
    img[wall] = 0
    for fx0, fy0, fx1, fy1 in furniture:
        img[(gx > fx0) & (gx < fx1) & (gy > fy0) & (gy < fy1)] = 0
    key = hashlib.sha256(json.dumps([d["room"], furniture]).encode()).hexdigest()[:12]
    folder = Path(tempfile.gettempdir()) / "soundmap-maps"
    folder.mkdir(parents=True, exist_ok=True)
    yaml_path = folder / f"{d['name']}-{key}.yaml"
    if not yaml_path.is_file():
        pgm = yaml_path.with_suffix(".pgm")
        Image.fromarray(img[::-1]).save(pgm)
        tmp = yaml_path.with_suffix(".yaml.tmp")
        tmp.write_text(f"image: {pgm.name}\nresolution: {_MAP_RES}\n"
                       f"origin: [{x0}, {y0}, 0.0]\nnegate: 0\n"
                       "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
        tmp.replace(yaml_path)
    return yaml_path
