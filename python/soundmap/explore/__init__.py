"""Exploration (issue #18, the paper's VII): the robot changes its motion to localize what it
hears. ``run_exploration(scenario, ExploreSettings(...))`` runs the closed loop in the simulator
(causal rendering, particle filter, audition chain, decisions on the source map);
``write_exploration`` writes its run folder."""

from soundmap.explore.loop import ExploreResult, ExploreSettings, run_exploration
from soundmap.explore.outputs import OUTPUTS, write_exploration
from soundmap.explore.policy import Explorer

__all__ = ["OUTPUTS", "ExploreResult", "ExploreSettings", "Explorer", "run_exploration",
           "write_exploration"]
