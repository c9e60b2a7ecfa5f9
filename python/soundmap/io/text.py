"""Reading a user's text file: UTF-8 (a leading byte-order mark is accepted, as spreadsheet
programs write it), with every decoding or OS failure turned into the project's error naming the
file and what to fix."""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path

from soundmap.errors import InputError


def _check_file(p: Path, what: str) -> None:
    if not p.exists():
        raise InputError(f"{what} {p} does not exist")
    if not p.is_file():
        raise InputError(f"{what} {p} is not a file")


def iter_text_lines(path: str | Path, what: str) -> Iterator[str]:
    """The lines of the `what` file at path, one at a time with their line ends (universal
    newlines, as ``io.StringIO(text, newline="")`` splits them), so that reading a long run's
    CSV does not hold the file in memory. The same checks and errors as ``read_text``, raised
    when the bad line is reached."""
    p = Path(path)
    _check_file(p, what)
    try:
        raw = p.open("rb")
    except OSError as e:
        raise InputError(f"{p}: cannot read the {what} ({e.strerror})") from e
    n = 0
    with io.TextIOWrapper(raw, encoding="utf-8-sig", errors="strict", newline="") as f:
        try:
            for n, line in enumerate(f, 1):
                if "\x00" in line:
                    raise InputError(f"{p}: the {what} holds NUL bytes (line {n}): not a text "
                                     "file (binary data or a damaged copy?)")
                yield line
        except UnicodeDecodeError as e:
            raise InputError(f"{p}: the {what} is not UTF-8 text (byte "
                             f"0x{e.object[e.start]:02x} at or after line {n + 1}); save it "
                             "as UTF-8") from e
        except OSError as e:
            raise InputError(f"{p}: cannot read the {what} ({e.strerror})") from e


def read_text(path: str | Path, what: str) -> str:
    """The content of the `what` file at path (e.g. "poses file"); InputError when it is
    missing, not a file, unreadable or not UTF-8 text."""
    p = Path(path)
    _check_file(p, what)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise InputError(f"{p}: cannot read the {what} ({e.strerror})") from e
    if b"\x00" in data:
        raise InputError(f"{p}: the {what} holds NUL bytes: not a text file (binary data or a "
                         "damaged copy?)")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise InputError(f"{p}: the {what} is not UTF-8 text (byte {e.start}: "
                         f"0x{data[e.start]:02x}); save it as UTF-8") from e
