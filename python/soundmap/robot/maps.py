"""Occupancy grid maps in the ROS ``map_server`` format (paper V-A, VI-A: binary grid, 0.1 m/px).

A map is a YAML file::

    image: paper_room.pgm      # PGM or PNG, relative to the YAML file
    resolution: 0.1            # metres per pixel
    origin: [-9.5, -5.75, 0.0] # map-frame x, y of the lower-left pixel corner; yaw must be 0
    negate: 0                  # 1 = white is occupied
    occupied_thresh: 0.65      # occupancy probability above this -> occupied
    free_thresh: 0.196         # below this -> free; in between -> unknown

In memory the grid is ``cells[iy, ix]`` with row 0 at the *lowest* y (the image's bottom row) and
the ROS OccupancyGrid values 0 free, 100 occupied, -1 unknown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from soundmap.errors import InputError
from soundmap.limits import MAX_MAP_RESOLUTION, MIN_MAP_RESOLUTION, check_map_size

FREE, OCCUPIED, UNKNOWN = 0, 100, -1


@dataclass
class OccupancyMap:
    """Grid map in the map frame; ``cells`` is (height, width) int8 with row 0 = lowest y."""

    cells: np.ndarray
    resolution: float
    origin: tuple[float, float]

    def __post_init__(self) -> None:
        cells = np.asarray(self.cells)
        if cells.ndim != 2 or cells.size == 0:
            raise InputError(f"map: cells must be a non-empty 2-D grid, got shape {cells.shape}")
        check_map_size("map", int(cells.shape[1]), int(cells.shape[0]))
        bad = ~np.isin(cells, (FREE, OCCUPIED, UNKNOWN))
        if bad.any():
            raise InputError("map: cell values must be 0 (free), 100 (occupied) or -1 (unknown)")
        self.cells = cells.astype(np.int8)
        if not (np.isfinite(self.resolution) and self.resolution > 0):
            raise InputError(f"map: resolution must be a positive number of metres per pixel, "
                             f"got {self.resolution!r}")
        self.resolution = float(self.resolution)
        if len(self.origin) != 2 or not np.all(np.isfinite(self.origin)):
            raise InputError(f"map: origin must be two finite numbers (x, y), got {self.origin!r}")
        self.origin = (float(self.origin[0]), float(self.origin[1]))

    # ---- geometry -------------------------------------------------------------------------
    @property
    def width(self) -> int:
        return int(self.cells.shape[1])

    @property
    def height(self) -> int:
        return int(self.cells.shape[0])

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) in metres."""
        x0, y0 = self.origin
        return (x0, x0 + self.width * self.resolution, y0, y0 + self.height * self.resolution)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """(ix, iy) of a map-frame point (may lie outside the grid)."""
        return (int(np.floor((x - self.origin[0]) / self.resolution)),
                int(np.floor((y - self.origin[1]) / self.resolution)))

    def is_free(self, x: float, y: float) -> bool:
        """True if the point lies in a known-free cell (outside the grid is not free)."""
        ix, iy = self.cell_of(x, y)
        return 0 <= ix < self.width and 0 <= iy < self.height and self.cells[iy, ix] == FREE

    def walls(self, min_length: float = 2.0) -> np.ndarray:
        """The straight reflectors of the room for the source map's reflection test: every
        axis-aligned run of occupied cells whose face borders free cells along at least
        ``min_length`` metres in all (it spans its first to last facing cell: a wall goes on
        behind what stands against it), as rows (ax, ay, bx, by, nx, ny): the face's segment
        a-b and its unit normal into the free side. Diagonal or curved walls (staircase faces
        shorter than ``min_length``) give none."""
        occ = self.cells == OCCUPIED
        free = self.cells == FREE
        res, (ox, oy) = self.resolution, self.origin
        need = max(1, int(math.ceil(min_length / res - 1e-9)))
        rows: list[tuple[float, float, float, float, float, float]] = []

        def runs(face: np.ndarray, solid: np.ndarray):
            # (line, first, end) per run of occupied cells along axis 1 whose cells face free
            # space along >= min_length in all: the face spans its first to last facing cell
            # (a wall goes on behind furniture that stands against it).
            for i in range(face.shape[0]):
                m = np.concatenate(([False], solid[i], [False]))
                d = np.flatnonzero(np.diff(m.astype(np.int8)))
                for a, b in zip(d[::2], d[1::2], strict=True):
                    k = np.flatnonzero(face[i, a:b])
                    if k.size >= need:
                        yield i, int(a + k[0]), int(a + k[-1] + 1)

        # Faces towards +y / -y (horizontal walls), then +x / -x (vertical ones).
        up = np.zeros_like(occ)
        up[:-1] = occ[:-1] & free[1:]
        down = np.zeros_like(occ)
        down[1:] = occ[1:] & free[:-1]
        for iy, a, b in runs(up, occ):
            y = oy + (iy + 1) * res
            rows.append((ox + a * res, y, ox + b * res, y, 0.0, 1.0))
        for iy, a, b in runs(down, occ):
            y = oy + iy * res
            rows.append((ox + a * res, y, ox + b * res, y, 0.0, -1.0))
        right = np.zeros_like(occ)
        right[:, :-1] = occ[:, :-1] & free[:, 1:]
        left = np.zeros_like(occ)
        left[:, 1:] = occ[:, 1:] & free[:, :-1]
        for ix, a, b in runs(right.T, occ.T):
            x = ox + (ix + 1) * res
            rows.append((x, oy + a * res, x, oy + b * res, 1.0, 0.0))
        for ix, a, b in runs(left.T, occ.T):
            x = ox + ix * res
            rows.append((x, oy + a * res, x, oy + b * res, -1.0, 0.0))
        return np.array(rows, np.float64).reshape(-1, 6)

    def inflated(self, radius: float) -> OccupancyMap:
        """Non-free space grown by a disc of ``radius`` m (a round robot's configuration space)."""
        return from_core(self.to_core().inflated(float(radius)))

    def to_core(self):  # -> soundmap._robot.OccupancyMap
        from soundmap import _robot

        return _robot.OccupancyMap(np.ascontiguousarray(self.cells), self.resolution,
                                  self.origin[0], self.origin[1])

    # ---- files ----------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path) -> OccupancyMap:
        """Read a map_server YAML and its PGM/PNG image; errors name the file and the fix."""
        return load_map(path)

    def save(self, path: str | Path) -> Path:
        """Write ``path`` (YAML) and a PGM beside it with the same stem (map_saver values)."""
        return save_map(self, path)

    @classmethod
    def paper_room(cls) -> OccupancyMap:
        """The built-in map of the paper's 10 x 18 m room (Fig. 5): 190 x 115 px at 0.1 m,
        room x in [-9, 9], y in [-5, 5], with walls, a doorway and furniture blocks."""
        from soundmap.data import data_dir

        return load_map(data_dir() / "maps" / "paper_room.yaml")


def from_core(m) -> OccupancyMap:  # m: soundmap._robot.OccupancyMap
    return OccupancyMap(np.array(m.cells, dtype=np.int8), m.resolution, (m.origin_x, m.origin_y))


def map_path(name: str | Path) -> Path:
    """A map YAML by path, or a shipped map by name (``paper_room``)."""
    p = Path(name)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    from soundmap.data import data_dir

    shipped = data_dir() / "maps" / f"{name}.yaml"
    if shipped.is_file():
        return shipped
    raise InputError(f"map {name!r}: not a YAML file path nor a shipped map (shipped: paper_room)")


def _number(p: Path, data: dict, key: str, default: float | None = None) -> float:
    if key not in data:
        if default is None:
            raise InputError(f"{p}: missing key '{key}' (map_server YAML needs image, resolution, "
                             f"origin)")
        return default
    v = data[key]
    try:
        ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
    except OverflowError:  # an integer beyond any float
        ok = False
    if not ok:
        raise InputError(f"{p}: '{key}' must be a number, got {str(v)[:40]}")
    return float(v)


def _check_png_chunks(img: Path) -> None:
    """Every chunk of a PNG fits in the file: PIL allocates what a chunk's length field says
    (2^31 bytes for a damaged one) before it reads."""
    import struct

    size = img.stat().st_size
    with img.open("rb") as f:
        if f.read(8) != b"\x89PNG\r\n\x1a\n":
            return  # not a PNG after all: PIL says what it is
        pos = 8
        while pos + 8 <= size:
            f.seek(pos)
            n, kind = struct.unpack(">I4s", f.read(8))
            if pos + 12 + n > size:
                raise InputError(f"{img}: PNG chunk {kind!r} at byte {pos} claims {n} bytes "
                                 f"but the file ends {size - pos - 12} bytes later: a damaged "
                                 "or truncated image")
            if kind == b"IEND":
                return
            pos += 12 + n


def _is_finite(v: float) -> bool:
    try:
        return math.isfinite(v)
    except OverflowError:  # an integer beyond any float
        return False


def load_map(path: str | Path) -> OccupancyMap:
    import yaml
    from PIL import Image, UnidentifiedImageError

    from soundmap.io.text import read_text

    p = map_path(path)
    text = read_text(p, "map file")
    try:
        data = yaml.safe_load(text)
    except (yaml.YAMLError, RecursionError, ValueError, OverflowError) as e:
        # ValueError / OverflowError: PyYAML's constructors (a timestamp like 2001-13-45)
        raise InputError(f"{p}: malformed YAML ({e}); expected map_server keys image, "
                         f"resolution, origin") from e
    if not isinstance(data, dict):
        raise InputError(f"{p}: expected a YAML mapping with image, resolution, origin")
    if "image" not in data or not isinstance(data["image"], str):
        raise InputError(f"{p}: missing key 'image' (the PGM/PNG file name)")
    res = _number(p, data, "resolution")
    if res <= 0:
        raise InputError(f"{p}: resolution must be > 0 metres per pixel, got {res}")
    if not MIN_MAP_RESOLUTION <= res <= MAX_MAP_RESOLUTION:
        raise InputError(f"{p}: resolution {res:g} m per pixel is outside soundmap's limits "
                         f"{MIN_MAP_RESOLUTION:g}..{MAX_MAP_RESOLUTION:g} m (0.05 or 0.1 in ROS "
                         "maps; a finer grid makes the robot's disc hundreds of cells wide)")
    origin = data.get("origin")
    if (not isinstance(origin, list) or len(origin) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in origin)
            or not all(_is_finite(v) for v in origin)):
        raise InputError(f"{p}: origin must be a list [x, y, yaw] of numbers, got {origin!r}")
    if abs(origin[2]) > 1e-9:
        raise InputError(f"{p}: rotated maps (origin yaw != 0) are not supported; set yaw to 0")
    negate = bool(_number(p, data, "negate", 0.0))
    occ_t = _number(p, data, "occupied_thresh", 0.65)
    free_t = _number(p, data, "free_thresh", 0.196)
    if not 0 <= free_t < occ_t <= 1:
        raise InputError(f"{p}: need 0 <= free_thresh < occupied_thresh <= 1, got "
                         f"{free_t}, {occ_t}")
    img_path = Path(data["image"])
    if not img_path.is_absolute():
        img_path = p.parent / img_path
    try:
        is_file = img_path.is_file()
    except (OSError, ValueError) as e:  # a name too long for the file system, a NUL byte
        raise InputError(f"{p}: 'image' is not a usable file name ({e})") from e
    if not is_file:
        raise InputError(f"{p}: image {img_path} does not exist (the 'image' key is relative to "
                         f"the YAML file)")
    if img_path.suffix.lower() == ".png":
        _check_png_chunks(img_path)
    try:
        with Image.open(img_path) as im:
            # the header's size, checked before the pixels are decoded (and allocated)
            check_map_size(str(img_path), im.size[0], im.size[1])
            gray = np.asarray(im.convert("L"), dtype=float) / 255.0
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError, EOFError, MemoryError,
            Image.DecompressionBombError) as e:  # PIL's parsers
        if isinstance(e, InputError):
            raise
        raise InputError(f"{img_path}: not a readable PGM/PNG image ({e})") from e
    occ = gray if negate else 1.0 - gray
    cells = np.full(gray.shape, UNKNOWN, dtype=np.int8)
    cells[occ > occ_t] = OCCUPIED
    cells[occ < free_t] = FREE
    if not np.any(cells == FREE):
        raise InputError(f"{img_path}: the map has no free cell (free_thresh {free_t}, negate "
                         f"{int(negate)}): the robot cannot be anywhere; is the image inverted?")
    return OccupancyMap(cells[::-1].copy(), res, (float(origin[0]), float(origin[1])))


def save_map(m: OccupancyMap, path: str | Path) -> Path:
    """Write YAML + PGM (free 254, occupied 0, unknown 205, like map_saver); returns the YAML."""
    from PIL import Image

    p = Path(path)
    if p.suffix not in (".yaml", ".yml"):
        raise InputError(f"{p}: a map is saved as a .yaml file (plus a .pgm beside it)")
    p.parent.mkdir(parents=True, exist_ok=True)
    img = np.full(m.cells.shape, 205, dtype=np.uint8)
    img[m.cells == FREE] = 254
    img[m.cells == OCCUPIED] = 0
    pgm = p.with_suffix(".pgm")
    Image.fromarray(img[::-1]).save(pgm)
    p.write_text(
        f"image: {pgm.name}\nresolution: {m.resolution}\n"
        f"origin: [{m.origin[0]}, {m.origin[1]}, 0.0]\nnegate: 0\n"
        f"occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    return p
