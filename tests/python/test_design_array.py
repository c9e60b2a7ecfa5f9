"""tools/design_array.py (issue #15, acceptance 5): its quick mode runs on a tiny budget, writes
only under --out (never the shipped soundmap32.json), its Pareto front is one, its layouts keep
the body's constraints, and the figure of merit it computes for soundmap32 is the README's."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.special import j0

from soundmap.io import ArrayGeometry

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "python/soundmap/data/arrays/soundmap32.json"


@pytest.fixture(scope="module")
def tool() -> ModuleType:
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import design_array
    finally:
        sys.path.pop(0)
    return design_array


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("design_array")
    before = SHIPPED.read_bytes()
    p = subprocess.run([sys.executable, str(ROOT / "tools/design_array.py"), "--quick",
                        "--out", str(out)], capture_output=True, text=True, timeout=600,
                       env=dict(os.environ, PYTHONPATH=str(ROOT / "python"), MPLBACKEND="Agg",
                                OMP_NUM_THREADS="1"))
    assert p.returncode == 0, p.stderr[-2000:]
    assert SHIPPED.read_bytes() == before, "the design tool rewrote the shipped array"
    return out, json.loads((out / "results.json").read_text())


def test_soundmap32_numbers_are_the_readmes(quick: tuple[Path, dict]) -> None:
    readme = (ROOT / "README.md").read_text()
    fig = re.search(r"soundmap32 reaches \*\*([0-9.]+) dB\*\*", readme)
    width = re.search(r"soundmap32's 700 Hz main lobe is ([0-9.]+)° wide", readme)
    assert fig and width, "the README no longer states soundmap32's figure and width as expected"
    ref = quick[1]["reference"]
    assert abs(ref["figure_db"] - float(fig.group(1))) <= 0.1
    assert abs(ref["width_db3"] - float(width.group(1))) <= 0.1


def test_pareto_front_is_non_dominated_and_complete(quick: tuple[Path, dict]) -> None:
    res = quick[1]
    pts = res["layouts"] + [res["reference"], res["uca"]]
    assert len(res["layouts"]) >= 2

    def dominates(a: dict, b: dict) -> bool:
        return (a["width_db3"] <= b["width_db3"] and a["figure_db"] >= b["figure_db"]
                and (a["width_db3"] < b["width_db3"] or a["figure_db"] > b["figure_db"]))

    front = [p for p in pts if p["on_front"]]
    assert front
    for p in pts:
        beaten = [q["name"] for q in pts if q is not p and dominates(q, p)]
        assert bool(beaten) != p["on_front"], (p["name"], p["on_front"], beaten)


def test_layouts_keep_the_constraints_and_are_as_measured(quick: tuple[Path, dict],
                                                          tool: ModuleType) -> None:
    out, res = quick
    for m in res["layouts"]:
        path = Path(m["file"])
        assert path.parent == out / "layouts"
        geo = ArrayGeometry.from_json(path)  # the package's own reader takes it
        xy = geo.mics[:, :2]
        assert geo.size == 32 and np.all(geo.mics[:, 2] == 0)
        assert np.allclose(xy[1::2], -xy[0::2], atol=1e-5), "not 16 antipodal pairs"
        assert np.linalg.norm(xy, axis=1).max() <= tool.BODY_RADIUS + 1e-5
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(32)
        assert d.min() >= tool.MIN_SPACING - 1e-5
        inner = json.loads(path.read_text()).get("inner_mics", [])
        assert inner == m["inner_mics"]
        if inner:
            radius = float(m["family"].split("_r")[1]) / 1000
            assert np.linalg.norm(xy[inner], axis=1).max() <= radius + 1e-5
            outer = np.setdiff1d(np.arange(32), inner)
            assert np.linalg.norm(xy[outer], axis=1).min() >= radius
    # What the table says is what the written file measures (rounded to 10 um in the file).
    m = res["layouts"][0]
    xy = ArrayGeometry.from_json(m["file"]).mics[:, :2]
    assert abs(tool.figure(xy, fine=True)[0] - m["figure_db"]) < 0.02
    assert abs(tool.lobe_widths(xy)[0] - m["width_db3"]) < 0.05
    for name in ("array_pareto.png", "beam_patterns.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_paired_fast_path_is_the_plain_array_factor(tool: ModuleType) -> None:
    xy = ArrayGeometry.load("soundmap32").mics[:, :2]
    shuffled = xy[np.random.default_rng(0).permutation(32)]  # no longer paired 2i, 2i+1
    assert tool._paired(xy) and not tool._paired(shuffled)
    freqs, steer = np.array([700.0, 2900.0]), np.deg2rad([0.0, 40.0])
    dtheta = np.deg2rad(np.arange(0, 360, 1.0))
    np.testing.assert_allclose(tool.patterns(xy, freqs, steer, dtheta),
                               tool.patterns(shuffled, freqs, steer, dtheta), atol=1e-12)


def test_half_power_width_of_a_circle_is_the_bessel_one(tool: ModuleType) -> None:
    """32 mics on a 0.3 m circle sample the ring densely at 700 Hz, whose pattern is
    J0(2 k R sin(delta / 2))^2: half power at J0 = 1 / sqrt(2)."""
    a = np.arange(32) * np.pi / 16
    xy = 0.3 * np.stack([np.cos(a), np.sin(a)], -1)
    x = brentq(lambda v: j0(v) - 2**-0.5, 0.5, 2.0)
    k = 2 * np.pi * 700.0 / tool.C
    expected = 4 * np.rad2deg(np.arcsin(x / (2 * k * 0.3)))
    assert abs(tool.lobe_widths(xy)[0] - expected) < 0.05
