"""Package data: arrays/, maps/, scenarios/, benchmark/ (shipped); library/ and models/ (made at
set-up)."""

from importlib import resources
from pathlib import Path


def data_dir() -> Path:
    """Folder of soundmap's package data."""
    return Path(str(resources.files("soundmap") / "data"))


def array_path(name: str) -> Path:
    """Path of a shipped array file by name (e.g. ``soundmap32``) or the path itself."""
    p = Path(name)
    if p.suffix == ".json" or p.exists():
        return p
    return data_dir() / "arrays" / f"{name}.json"
