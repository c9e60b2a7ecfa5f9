import os

import numpy as np
import pytest


@pytest.fixture(scope="session", autouse=True)
def _own_simulation_cache(tmp_path_factory):
    """The simulator's render cache of this test session, not the user's (~/.cache): no test
    reads a render an earlier run or another checkout left behind (renders are content-hashed,
    so tests sharing one within the session do not depend on their order)."""
    old = os.environ.get("SOUNDMAP_SIM_CACHE")
    os.environ["SOUNDMAP_SIM_CACHE"] = str(tmp_path_factory.mktemp("sim-cache"))
    yield
    if old is None:
        os.environ.pop("SOUNDMAP_SIM_CACHE", None)
    else:
        os.environ["SOUNDMAP_SIM_CACHE"] = old


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
