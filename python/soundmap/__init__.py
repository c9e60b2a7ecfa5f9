"""soundmap: where does the sound come from, and what is it — from a moving robot.

The pipeline follows Fig. 1 of the seed paper: DSBF -> MLF -> FBS -> PCMs per frame, then
sound streams (eq. 2-3) and RANSAC triangulation (Table I) in the robot's map frame.
"""

from soundmap.config import Config
from soundmap.errors import InputError, SoundmapError

__all__ = ["Config", "SoundmapError", "InputError"]
__version__ = "0.1.0"
