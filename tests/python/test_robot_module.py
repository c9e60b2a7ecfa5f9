"""The robot is its own extension module (issue #14, acceptance 1's peak RSS): soundmap._core is
the audition chain and maps neither MRPT nor OMPL (with their GDAL, Qt5, assimp, ...); only
soundmap._robot does, and nothing imports it for a run with poses given."""

import json
import subprocess
import sys
import textwrap

from soundmap import _core

PROBE = textwrap.dedent("""
    import json, sys
    for name in sys.argv[1:]:
        __import__(name)
    libs = {l.split()[-1] for l in open("/proc/self/maps") if ".so" in l.split()[-1]}
    print(json.dumps({"robot_libs": sorted(l for l in libs if "libmrpt" in l or "libompl" in l),
                      "robot_module": "soundmap._robot" in sys.modules}))
""")


def probe(*modules: str) -> dict:
    flags = ["-S"] if sys.flags.no_site else []  # a worktree run: the child imports the same tree
    r = subprocess.run([sys.executable, *flags, "-c", PROBE, *modules], capture_output=True,
                       text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_the_chain_and_its_commands_do_not_map_mrpt_or_ompl():
    got = probe("soundmap", "soundmap._core", "soundmap.config", "soundmap.pipeline",
                "soundmap.runner", "soundmap.cli", "soundmap.commands.run",
                "soundmap.robot.localization", "soundmap.robot.planning")
    assert got == {"robot_libs": [], "robot_module": False}


def test_the_robot_module_maps_them():
    """The control: the probe sees MRPT and OMPL once soundmap._robot is imported."""
    got = probe("soundmap._robot")
    assert got["robot_module"]
    assert any("libmrpt" in p for p in got["robot_libs"])
    assert any("libompl" in p for p in got["robot_libs"])


def test_the_robot_takes_the_params_structs_bound_in_core():
    from soundmap import _robot

    cfg = _core.PlanningConfig()
    assert _robot.global_planners()[0] == cfg.global_planner == "astar"
    assert isinstance(_core.LocalizationConfig().laser, _core.LaserConfig)
    assert not hasattr(_core, "OccupancyMap") and not hasattr(_core, "plan_trajectory")
