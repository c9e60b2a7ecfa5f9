"""Progress bars for long work (tqdm on a terminal, quiet when not interactive unless asked)."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")


def progress_bar(*, desc: str, total: int | None = None, enabled: bool | None = None,
                 unit: str = "it") -> tqdm:
    """A progress bar on stderr to ``update()`` by hand; ``enabled=None`` means 'if a terminal'."""
    if enabled is None:
        enabled = sys.stderr.isatty()
    return tqdm(desc=desc, total=total, unit=unit, disable=not enabled, dynamic_ncols=True,
                leave=False)


def progress(it: Iterable[T], *, desc: str, total: int | None = None,
             enabled: bool | None = None, unit: str = "it") -> Iterator[T]:
    """Wrap an iterable in a progress bar on stderr; ``enabled=None`` means 'if a terminal'."""
    bar = progress_bar(desc=desc, total=total, enabled=enabled, unit=unit)
    try:
        for x in it:
            yield x
            bar.update(1)
    finally:
        bar.close()
