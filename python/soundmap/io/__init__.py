"""Readers and writers of soundmap's file formats (arrays, audio, poses); all validate input."""

from soundmap.io.arrays import ArrayGeometry
from soundmap.io.audio import Audio, read_audio, write_audio
from soundmap.io.poses import Poses, read_poses, write_poses

__all__ = [
    "ArrayGeometry",
    "Audio",
    "read_audio",
    "write_audio",
    "Poses",
    "read_poses",
    "write_poses",
]
