"""Scenario families: seeded generators of whole scenes (``soundmap.sim.Scenario.from_dict``).

``intermittent-SEED`` (e.g. ``soundmap demo --scenario intermittent-3``): the paper's room and
map, 6-8 loudspeakers of distinct library classes (their held-out TEST clips) that play with a
30-70 % duty cycle (on 1-6 s, pauses up to 5 s), while the robot circles a loop twice. A sound
is heard in separate pieces: the source map must tie them together. The bell class is left out:
its held-out recording lies above the DSBF band (README, 'why the bell is never mapped').
"""

from __future__ import annotations

import math
import re

import numpy as np

FAMILIES = ("intermittent",)
_NAME = re.compile(r"^(intermittent)-(\d{1,6})$")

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
    from soundmap import library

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
