"""Moving-robot acoustic scene simulator (paper section VI scenarios).

``Scenario.load(path_or_builtin)`` reads a TOML scenario (see soundmap.sim.scenario);
``render(scenario, out_dir=None, duration=None) -> SimResult`` renders it with a moving array
(per-pose image-source RIRs, overlap-add crossfade), a calibrated reverberation time and diffuse
noise, and writes audio.wav, poses.csv and truth.json (cached by content hash).
"""

from soundmap.sim.acoustics import ReverbModel, calibrate, measure_rt20, schroeder_rt20
from soundmap.sim.render import SimResult, render, reverb_model
from soundmap.sim.scenario import Scenario, builtin_names

__all__ = [
    "ReverbModel",
    "Scenario",
    "SimResult",
    "builtin_names",
    "calibrate",
    "measure_rt20",
    "render",
    "reverb_model",
    "schroeder_rt20",
]
