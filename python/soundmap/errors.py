"""Errors that tell the user what to fix."""


class SoundmapError(Exception):
    """Base class for soundmap errors; the CLI prints these without a traceback."""


class InputError(SoundmapError, ValueError):
    """A file or argument the user gave is wrong; the message says what and how to fix it."""


def warn(message: str) -> None:
    """A problem the run can go on with, printed on stderr (e.g. clipped audio)."""
    import sys

    print(f"soundmap: warning: {message}", file=sys.stderr, flush=True)
