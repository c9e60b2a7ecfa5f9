import os

import numpy as np
import pytest

# pytest-xdist (pyproject's addopts: -n auto --dist loadgroup). A test that uses a module- or
# class-scoped fixture runs on the worker of its module's other such tests (the fixture is made
# once), except in the modules below, whose module fixtures are cheap or come from the session's
# simulator cache; every other test goes to whichever worker is free. No test reads what
# another one wrote, so none depends on which worker or in what order it runs.
SPREAD = {"test_bad_inputs.py", "test_frontend.py", "test_pipeline.py", "test_robot.py",
          "test_health.py", "test_streaming.py", "test_outputs.py"}
# Started first, longest first (CPU seconds measured 2026-12-17 under load): test_batch's tests
# on its batch folder (~65 s), test_tools_run (~40), test_rosbag (~25), test_seeds (~20),
# test_localization_health (~17). A long unit started last would end the suite alone.
FIRST = ("test_batch.py", "test_tools_run.py", "test_rosbag.py", "test_seeds.py",
         "test_localization_health.py")


@pytest.fixture(scope="session", autouse=True)
def _own_simulation_cache(tmp_path_factory):
    """The simulator's render cache of this test session, not the user's (~/.cache): no test
    reads a render an earlier run or another checkout left behind (renders are content-hashed,
    so tests sharing one within the session do not depend on their order). With pytest-xdist
    the session's workers share it (a cache entry is created by an atomic rename, so two workers
    rendering one scene at once both get the whole entry)."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the session's folder, above each worker's own
    cache = root / "sim-cache"
    cache.mkdir(exist_ok=True)
    old = os.environ.get("SOUNDMAP_SIM_CACHE")
    os.environ["SOUNDMAP_SIM_CACHE"] = str(cache)
    yield
    if old is None:
        os.environ.pop("SOUNDMAP_SIM_CACHE", None)
    else:
        os.environ["SOUNDMAP_SIM_CACHE"] = old


def _shares_a_fixture(item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return True  # not a plain test function: keep it with its module
    return any(fd.scope in ("module", "class", "package")
               for defs in info.name2fixturedefs.values() for fd in defs)


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist: the xdist_group of each test that shares a module fixture, and
    FIRST's tests first (a stable reorder: every worker collects the same order)."""
    if not config.pluginmanager.hasplugin("xdist"):
        return
    for item in items:
        if item.path.name not in SPREAD and _shares_a_fixture(item):
            item.add_marker(pytest.mark.xdist_group(item.path.name))
    rank = {name: k for k, name in enumerate(FIRST)}
    items.sort(key=lambda it: rank.get(it.path.name, len(FIRST)))


@pytest.fixture(scope="session")
def exp5(tmp_path_factory, _own_simulation_cache):
    """6 s of the paper's exp5 scene (two talkers, Fig. 10), rendered by the simulator once per
    worker (the session's render cache makes the other workers' renders cheap)."""
    from soundmap.sim import Scenario, render

    return render(Scenario.load("paper-exp5"), out_dir=tmp_path_factory.mktemp("exp5"),
                  duration=6.0)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
