"""Reading a user's text file: UTF-8 (a leading byte-order mark is accepted, as spreadsheet
programs write it), with every decoding or OS failure turned into the project's error naming the
file and what to fix."""

from __future__ import annotations

from pathlib import Path

from soundmap.errors import InputError


def read_text(path: str | Path, what: str) -> str:
    """The content of the `what` file at path (e.g. "poses file"); InputError when it is
    missing, not a file, unreadable or not UTF-8 text."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{what} {p} does not exist")
    if not p.is_file():
        raise InputError(f"{what} {p} is not a file")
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
