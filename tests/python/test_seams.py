"""The seams of issue #14: a spatial-spectrum method and a global planner chosen by a config key
from a registry; each registered implementation passes the C++ contract tests
(tests/cpp/test_spatial_spectrum.cpp, test_planning.cpp). Here: the keys reach the stages."""

from dataclasses import replace

import numpy as np
import pytest

from soundmap import Config, InputError, _core, _robot
from soundmap.config import FrontendConfig, PlanningConfig
from soundmap.frontend import Frontend
from soundmap.io import ArrayGeometry
from soundmap.robot import OccupancyMap, plan_trajectory


def test_registries_list_the_paper_method_first():
    assert _core.spatial_spectrum_methods()[:2] == ["dsbf", "srp-phat"]
    assert _robot.global_planners()[:2] == ["astar", "rrt-connect"]


@pytest.mark.parametrize("method", _core.spatial_spectrum_methods())
def test_spatial_spectrum_key_reaches_the_front_end(method):
    geo = ArrayGeometry.load("soundmap32")
    fe = Frontend(geo, replace(FrontendConfig(), spatial_spectrum=method))
    assert fe._core.spatial_spectrum == method
    # A far-field source at 140 deg with a random spectrum, plus noise: detected by every method.
    rng = np.random.default_rng(2)
    d = fe._core.dsbf
    a = np.asarray(d.point_source(140.0))
    x = a * (rng.normal(size=a.shape[1]) + 1j * rng.normal(size=a.shape[1]))[None, :]
    x = x + 0.1 * (rng.normal(size=a.shape) + 1j * rng.normal(size=a.shape))
    r = fe._core.process_spectra(x.astype(np.complex64))
    assert r.detections and abs((r.detections[0].azimuth_deg - 140.0 + 180) % 360 - 180) < 1.0


def test_the_methods_differ_where_they_should():
    """SRP-PHAT normalizes each mic: a strong low band cannot lift the spectrum, DSBF's per-bin
    whitening of the mic sum keeps mic-level differences. Same grid, different numbers."""
    geo = ArrayGeometry.load("soundmap32")
    rng = np.random.default_rng(4)
    cores = [Frontend(geo, replace(FrontendConfig(), spatial_spectrum=m))._core
             for m in ("dsbf", "srp-phat")]
    a = np.asarray(cores[0].dsbf.point_source(60.0))
    gains = rng.uniform(0.2, 3.0, size=(a.shape[0], 1))  # uneven mic gains
    x = (a * gains + 0.3 * (rng.normal(size=a.shape) + 1j * rng.normal(size=a.shape)))
    s = [np.asarray(c.process_spectra(x.astype(np.complex64)).spectrum.power) for c in cores]
    assert s[0].shape == s[1].shape
    assert not np.allclose(s[0], s[1], rtol=1e-3)


def test_unknown_names_are_refused_with_the_known_ones():
    with pytest.raises(InputError, match="srp-phat"):
        Frontend(ArrayGeometry.load("soundmap32"),
                 replace(FrontendConfig(), spatial_spectrum="music"))
    with pytest.raises(InputError, match="rrt-connect"):
        plan_trajectory(OccupancyMap.paper_room(), (-7.5, -3.5, 0.0), [(7.5, 3.0)],
                        replace(PlanningConfig(), global_planner="dijkstra"))
    cfg = Config.from_dict({"frontend": {"spatial_spectrum": "srp-phat"},
                            "planning": {"global_planner": "rrt-connect"}})
    assert (cfg.frontend.spatial_spectrum, cfg.planning.global_planner) == ("srp-phat",
                                                                            "rrt-connect")


@pytest.mark.parametrize("planner", _robot.global_planners())
def test_global_planner_key_reaches_the_planner(planner):
    m = OccupancyMap.paper_room()
    cfg = replace(PlanningConfig(), global_planner=planner)
    tr = plan_trajectory(m, (-7.0, -3.5, 0.0), [(-1.5, -2.5), (5.0, 0.5)], cfg)
    inflated = m.inflated(cfg.robot_radius)
    assert all(inflated.is_free(x, y) for x, y in zip(tr.x[::5], tr.y[::5], strict=True))
    assert np.hypot(tr.x[-1] - 5.0, tr.y[-1] - 0.5) < 0.01
    assert tr.length <= 1.10 * tr.grid_path_length
    # Which planner ran shows under a time limit too short for sampling: RRTConnect gives up,
    # A* does not sample.
    hurried = replace(cfg, planner_time_limit=1e-7)
    if planner == "rrt-connect":
        with pytest.raises(InputError, match="RRTConnect found no path"):
            plan_trajectory(m, (-7.5, -3.5, 0.0), [(7.5, 3.0)], hurried)
    else:
        plan_trajectory(m, (-7.5, -3.5, 0.0), [(7.5, 3.0)], hurried)
