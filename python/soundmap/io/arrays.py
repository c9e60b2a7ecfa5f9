"""Array geometry files: ``{"name": ..., "mics": [[x, y, z], ...]}`` in metres, robot frame
(x forward, y left, z up). Channel i of a recording is mic i of the file."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from soundmap.errors import InputError
from soundmap.io.text import read_text
from soundmap.limits import MAX_CHANNELS

MAX_APERTURE = 5.0  # m: a robot's array is far smaller; more is a unit mistake


@dataclass(frozen=True)
class ArrayGeometry:
    """Microphone positions, shape (M, 3), metres, robot frame."""

    name: str
    mics: np.ndarray

    def __post_init__(self) -> None:
        mics = np.asarray(self.mics, dtype=float)
        if mics.ndim != 2 or mics.shape[1] != 3:
            raise InputError(f"array '{self.name}': mics must be a list of [x, y, z]")
        if len(mics) < 2:
            raise InputError(f"array '{self.name}' needs at least 2 mics, got {len(mics)}")
        if not np.all(np.isfinite(mics)):
            raise InputError(f"array '{self.name}' has a non-finite mic coordinate")
        if len(mics) > MAX_CHANNELS:
            raise InputError(f"array '{self.name}' has {len(mics)} mics, more than the limit "
                             f"of {MAX_CHANNELS} (a repeated list?)")
        d = np.linalg.norm(mics[:, None, :] - mics[None, :, :], axis=-1)
        i, j = np.nonzero(np.triu(d < 1e-3, k=1))
        if len(i):
            raise InputError(
                f"array '{self.name}': mics {i[0]} and {j[0]} are at the same position "
                f"{mics[i[0]].tolist()} (duplicate entry?)"
            )
        aperture = float(d.max())
        if aperture > MAX_APERTURE:
            raise InputError(
                f"array '{self.name}': mics are {aperture:.4g} m apart (more than "
                f"{MAX_APERTURE:g} m): coordinates in mm or cm? They are metres")
        object.__setattr__(self, "mics", mics)

    @property
    def size(self) -> int:
        return len(self.mics)

    @classmethod
    def from_json(cls, path: str | Path) -> ArrayGeometry:
        p = Path(path)
        try:
            data = json.loads(read_text(p, "array file"))
        except (json.JSONDecodeError, RecursionError) as e:
            raise InputError(f"{p}: not valid JSON ({e})") from e
        if not isinstance(data, dict) or "mics" not in data:
            raise InputError(f"{p}: needs a \"mics\" list of [x, y, z] positions in metres")
        mics = data["mics"]
        if not isinstance(mics, list) or not mics:
            raise InputError(f"{p}: \"mics\" must be a non-empty list of [x, y, z]")
        for k, m in enumerate(mics):
            if (
                not isinstance(m, list)
                or len(m) != 3
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in m)
            ):
                raise InputError(f"{p}: mics[{k}] must be [x, y, z] in metres, got {m!r}")
        name = str(data.get("name", p.stem))
        try:
            name.encode("utf-8")
        except UnicodeEncodeError as e:  # a lone surrogate ("\ud800") from JSON
            raise InputError(f"{p}: \"name\" is not valid text ({e})") from e
        try:
            return cls(name, np.array(mics, dtype=float))
        except InputError as e:
            raise InputError(f"{p}: {e}") from e
        except OverflowError as e:  # an integer beyond any float
            raise InputError(f"{p}: a mic coordinate is too large a number ({e}); they are "
                             "metres") from e

    @classmethod
    def load(cls, name_or_path: str | Path) -> ArrayGeometry:
        """A shipped array by name (``soundmap32``, ``circular8``, ``planar16``) or a file."""
        from soundmap.data import array_path

        return cls.from_json(array_path(str(name_or_path)))

    def to_json(self, path: str | Path, description: str = "") -> None:
        data: dict[str, object] = {"name": self.name}
        if description:
            data["description"] = description
        data["mics"] = [[round(float(v), 6) for v in m] for m in self.mics]
        Path(path).write_text(json.dumps(data, indent=1) + "\n")

    def to_core(self):  # -> soundmap._core.ArrayGeometry
        from soundmap import _core

        return _core.ArrayGeometry(self.name, self.mics.T.copy())
