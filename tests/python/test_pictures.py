"""The map picture's content (issue #21): other tests check only that map.png exists and is big
enough. Here the figure plot_map draws is captured before it is closed and its artists are
counted against the run's map.json-style sources: a plot that drew nothing, dropped the ellipses
or labels, or cropped the room fails."""

from __future__ import annotations

import math

import numpy as np
from matplotlib.patches import Ellipse
from PIL import Image

from soundmap import viz
from soundmap.evaluate import Speaker
from soundmap.results import EstimateRow, RunRecord

SOURCES = [
    {"id": 4, "kind": "position", "label": "duck", "x": 1.0, "y": 3.0,
     "covariance": [[0.01, 0.0], [0.0, 0.04]], "probabilities": {"duck": 0.9, "unknown": 0.1}},
    {"id": 7, "kind": "position", "label": "unknown", "x": -2.5, "y": -2.0,
     "covariance": [[0.02, 0.005], [0.005, 0.02]],
     "probabilities": {"dog": 0.3, "bell": 0.1, "unknown": 0.6}},
    {"id": 9, "kind": "direction", "label": "bell", "from": [4.0, 0.0], "bearing": math.pi / 2,
     "probabilities": {"bell": 0.7, "unknown": 0.3}},
]


def _record() -> RunRecord:
    rec = RunRecord()
    for k in range(60):
        t = 0.1 * (k + 1)
        rec.frame_times.append(t)
        rec.frame_poses.append((-4.0 + 0.15 * k, 0.2 * math.sin(k / 10), 0.0))
        rec.estimates.append(EstimateRow(t, 1, "duck", "position", 1.0 + 0.01 * math.sin(k),
                                         3.0, math.nan))
    rec.final_map = {"sources": SOURCES, "history": [], "streams": []}
    return rec


def test_map_picture_draws_every_source_with_its_label_and_ellipse(tmp_path, monkeypatch):
    captured = []
    close = viz.plt.close

    def keep(fig=None):
        captured.append(fig)
        close(fig)

    monkeypatch.setattr(viz.plt, "close", keep)
    speakers = [Speaker(1, "duck", 1.1, 3.0, []), Speaker(2, "dog", -2.4, -2.0, []),
                Speaker(3, "bell", 4.0, 4.0, [])]
    out = viz.plot_map(_record(), tmp_path / "map.png", speakers=speakers)
    assert len(captured) == 1
    ax = captured[0].axes[0]
    ellipses = [p for p in ax.patches if isinstance(p, Ellipse)]
    n_pos = sum(s["kind"] == "position" for s in SOURCES)
    assert len(ellipses) == n_pos  # one 2-sigma ellipse per positioned source
    for e, s in zip(ellipses, [s for s in SOURCES if s["kind"] == "position"], strict=True):
        assert e.center == (s["x"], s["y"])
        vals = np.linalg.eigvalsh(np.array(s["covariance"]))
        assert sorted([e.width, e.height]) == [4 * math.sqrt(vals[0]), 4 * math.sqrt(vals[1])]
    texts = [t.get_text() for t in ax.texts]
    assert "#4 duck 0.90" in texts
    assert "#7 unknown (dog? 0.30)" in texts  # an unknown source says what it is most like
    assert "#9 bell 0.70" in texts
    assert sum(t.startswith("#") for t in texts) == len(SOURCES)  # one label per map source
    assert {"1:duck", "2:dog", "3:bell"} <= set(texts)  # the true speakers
    arrows = [t for t in ax.texts if getattr(t, "arrow_patch", None) is not None]
    assert len(arrows) == sum(s["kind"] == "direction" for s in SOURCES)
    # the axes cover the robot path, every source, speaker and the ray's tip
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    pts = [(-4.0, 0.0), (4.85, 0.0), (1.0, 3.0), (-2.5, -2.0), (4.0, 3.0), (4.0, 4.0)]
    assert all(x0 <= x <= x1 and y0 <= y <= y1 for x, y in pts), (ax.get_xlim(), ax.get_ylim())
    # and the PNG holds the drawing: the source markers' blue is there
    img = np.asarray(Image.open(out).convert("RGB")).astype(int)
    blue = (abs(img[..., 0] - 31) < 20) & (abs(img[..., 1] - 119) < 20) & (
        abs(img[..., 2] - 180) < 20)
    assert blue.sum() > 50
