"""Generate python/soundmap/data/maps/paper_room.{yaml,pgm}: the paper's 10 x 18 m room (Fig. 4/5)
as a 190 x 115 px grid at 0.1 m covering x in [-9.5, 9.5], y in [-5.75, 5.75] (paper room frame:
room x in [-9, 9], y in [-5, 5]). Walls 0.2 m thick outside the room, a 1 m doorway in the north
wall opening onto a short vestibule, and furniture blocks that break the room's symmetry (so global
localization has a unique answer). Outside the walls is unknown, as in a laser-built map.

    PYTHONPATH=python python tools/make_paper_room_map.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from soundmap.robot.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap

RES = 0.1
X0, Y0 = -9.5, -5.75
W, H = 190, 115

# (x0, x1, y0, y1) in metres, map frame.
FURNITURE = [
    (-4.6, -3.4, 1.1, 1.9),   # table
    (1.0, 3.0, -5.0, -4.6),   # shelf along the south wall
    (3.0, 4.0, 1.5, 2.5),     # cabinet block
    (-9.0, -8.4, -2.0, -0.5), # cupboard on the west wall
    (5.8, 6.2, -1.7, -1.3),   # pillar
    (-1.0, 0.2, 3.8, 5.0),    # desk against the north wall
    (7.2, 9.0, -5.0, -3.8),   # corner bench
]
DOOR = (6.0, 7.0)  # x range of the doorway in the north wall (y = 5)


def build() -> OccupancyMap:
    xs = X0 + (np.arange(W) + 0.5) * RES
    ys = Y0 + (np.arange(H) + 0.5) * RES
    X, Y = np.meshgrid(xs, ys)
    cells = np.full((H, W), UNKNOWN, dtype=np.int8)
    inside = (np.abs(X) < 9.0) & (np.abs(Y) < 5.0)
    wall = (np.abs(X) < 9.2) & (np.abs(Y) < 5.2) & ~inside
    cells[wall] = OCCUPIED
    cells[inside] = FREE
    # Doorway and a 0.5 m deep vestibule behind it, closed by walls.
    door = (X > DOOR[0]) & (X < DOOR[1]) & (Y >= 5.0) & (Y < 5.5)
    cells[door] = FREE
    vest_wall = ((X > DOOR[0] - 0.2) & (X < DOOR[1] + 0.2) & (Y >= 5.0) & (Y < 5.7)) & ~door
    cells[vest_wall] = OCCUPIED
    for x0, x1, y0, y1 in FURNITURE:
        cells[(X > x0) & (X < x1) & (Y > y0) & (Y < y1)] = OCCUPIED
    assert (cells == FREE).any()
    return OccupancyMap(cells, RES, (X0, Y0))


def main() -> None:
    out = Path(__file__).resolve().parents[1] / "python/soundmap/data/maps/paper_room.yaml"
    build().save(out)
    print(f"wrote {out} and {out.with_suffix('.pgm')}")


if __name__ == "__main__":
    main()
