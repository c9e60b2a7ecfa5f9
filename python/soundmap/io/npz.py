"""Reading a user's .npz archive (scans, PCMs models) without trusting its headers: numpy
allocates what an .npy header's shape claims before reading the data, so a damaged or hostile
header claiming 1e10 x 181 floats would allocate 14 TB. Each member's claimed size is checked
against what the archive holds and against soundmap.limits.MAX_NPZ_BYTES first."""

from __future__ import annotations

import lzma
import math
import zipfile
import zlib
from pathlib import Path

import numpy as np

from soundmap.errors import InputError
from soundmap.limits import MAX_NPZ_BYTES

# deflate cannot expand data more than ~1032:1; a member claiming more is not what it says
_DEFLATE_RATIO = 1100


def load_npz(path: str | Path, what: str) -> dict[str, np.ndarray]:
    """Every array of the .npz at path (no pickles), after checking each member's header.
    InputError names the file and the member for anything that is not a plain numeric .npz."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{what} {p} does not exist")
    try:
        with zipfile.ZipFile(p) as zf:
            members = [i for i in zf.infolist() if i.filename.endswith(".npy")]
            for info in members:
                _check_member(zf, info, p, what)
        with np.load(p, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except InputError:
        raise
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile, MemoryError,
            OverflowError, NotImplementedError, RuntimeError, zlib.error, lzma.LZMAError) as e:
        # NotImplementedError: a zip compression method Python lacks; RuntimeError: an
        # encrypted member
        raise InputError(f"{p}: the {what} is not a readable .npz archive ({type(e).__name__}: "
                         f"{e})") from e


def _check_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, p: Path, what: str) -> None:
    name = info.filename
    if info.compress_type != zipfile.ZIP_STORED and \
            info.file_size > _DEFLATE_RATIO * max(info.compress_size, 1) + 4096:
        raise InputError(f"{p}: {name} claims {info.file_size} bytes from {info.compress_size} "
                         f"compressed: a damaged {what}")
    with zf.open(info) as f:
        try:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, _fortran, dtype = np.lib.format.read_array_header_1_0(f)
            elif version in ((2, 0), (3, 0)):
                shape, _fortran, dtype = np.lib.format.read_array_header_2_0(f)
            else:
                raise ValueError(f"npy format version {version}")
        except Exception as e:  # noqa: BLE001 - numpy's header parser (ast, tokenize) on
            # whatever bytes a damaged header holds: ValueError, SyntaxError, TokenError, ...
            raise InputError(f"{p}: {name} in the {what} has a damaged .npy header "
                             f"({type(e).__name__}: {e})") from e
    if dtype.hasobject:
        raise InputError(f"{p}: {name} in the {what} holds Python objects; soundmap reads "
                         "numeric arrays only")
    claimed = math.prod(shape) * dtype.itemsize
    if claimed > MAX_NPZ_BYTES or claimed > info.file_size:
        raise InputError(f"{p}: {name} in the {what} claims shape {shape} of {dtype} "
                         f"({claimed} bytes) but the archive holds {info.file_size} bytes for "
                         f"it (limit {MAX_NPZ_BYTES}): a damaged file")
