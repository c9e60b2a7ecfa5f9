"""The frame-classifier seam (issue #14): what the chain asks of an identification method, and
the model-file formats that choose one.

The chain (soundmap.pipeline) identifies every FBS-separated 64-ms spectrum with three members:

- ``labels``: the model names, in the order of ``distances``' columns;
- ``identify_batch(spectra)``: (n, 513) spectra -> one ``Identification`` per frame (a label or
  "unknown", the distance to the nearest model, the margin to the runner-up, the nearest model);
- ``distances(spectra)``: (n, len(labels)) distance of every frame to every model, in nats: the
  source map's label evidence (soundmap.mapping).

A model file names its format (an ``.npz`` member ``format``); ``load_classifier`` picks the
loader from CLASSIFIER_FORMATS, as pyroomacoustics' ``doa.algorithms`` picks a DOA method by name.
PCMs (paper III-B, soundmap.pcms) is the one registered today. To add a classifier: a class with
the three members above and a ``load(path)`` classmethod, its format string in its files, an
entry here; tests/python/test_classifier_seam.py runs every registered format through the same
contract. The pipeline's chain itself runs in C++ (soundmap._core.AuditionChain, issue #14) and
identifies with the C++ PcmsModelSet a PCMs model set holds; a classifier of another format also
needs its C++ side there before ``soundmap run`` can use it (Pipeline refuses it by name).
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from soundmap.errors import InputError
from soundmap.pcms import FORMAT as PCMS_FORMAT
from soundmap.pcms import Identification, PcmsModelSet


@runtime_checkable
class FrameClassifier(Protocol):
    """What the audition chain needs of an identification method (see the module docstring)."""

    labels: Sequence[str]

    def identify_batch(self, spectra: np.ndarray) -> list[Identification]: ...

    def distances(self, spectra: np.ndarray) -> np.ndarray: ...


# Model-file format -> loader.
CLASSIFIER_FORMATS: dict[str, Callable[[Path], FrameClassifier]] = {
    PCMS_FORMAT: PcmsModelSet.load,
}


def model_format(path: str | Path) -> str | None:
    """The ``format`` member of a model file (an .npz archive), or None when the file is not one
    that names its format (the PCMs loader then says what is wrong with it)."""
    try:
        with np.load(Path(path), allow_pickle=False) as z:
            return str(z["format"]) if "format" in z.files else None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None


def load_classifier(path: str | Path) -> FrameClassifier:
    """The classifier of a model file, chosen by its format; a file of no known format goes to
    the PCMs loader, whose errors name the file and what differs."""
    fmt = model_format(path)
    if fmt is not None and fmt not in CLASSIFIER_FORMATS:
        raise InputError(f"{path} holds models of format {fmt!r}; soundmap reads "
                         f"{', '.join(CLASSIFIER_FORMATS)}")
    return CLASSIFIER_FORMATS[fmt or PCMS_FORMAT](Path(path))
