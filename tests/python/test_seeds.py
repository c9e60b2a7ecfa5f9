"""End-to-end over several scenario seeds (issue #21): every other pipeline test runs paper-exp5
seed 0. Here exp5 (15 s, as shipped) is rendered with seeds 0-2 and run through the chain with
the true poses (the `soundmap run --poses` route: Pipeline + evaluate, without the pictures), and
the metrics are asserted. Known failures are strict xfails with the measured numbers, so a fix
flips them. Seeds 3-5 are left out to keep the suite's time (~8-10 s per seed here; measured
seeds 3-5: sources 2/0/0 at 88, 124, 66 mm; per-stream 135, 164, 242 mm). Plus the first 20 s
of paper-mapping (11 loudspeakers), the only accuracy check of that scenario in the suite."""

from __future__ import annotations

import dataclasses

import pytest

SEEDS = (0, 1, 2)
_cache: dict[int, dict] = {}


@pytest.fixture(scope="module")
def metrics(tmp_path_factory):
    from soundmap import Config
    from soundmap.evaluate import evaluate, load_truth
    from soundmap.io import ArrayGeometry
    from soundmap.pipeline import GivenPoses, Pipeline
    from soundmap.runner import load_models
    from soundmap.sim import Scenario, render

    cfg = Config()
    models = load_models(None, cfg)

    def get(seed: int) -> dict:
        if seed not in _cache:
            scn = dataclasses.replace(Scenario.load("paper-exp5"), seed=seed)
            out = tmp_path_factory.mktemp(f"exp5-seed{seed}")
            # through the session's simulator cache: seed 0 is test_pipeline's shipped scene
            sim = render(scn, out_dir=out)
            rec = Pipeline(ArrayGeometry.load(scn.array), models, GivenPoses(sim.poses),
                           cfg).run(sim.audio)
            _cache[seed] = evaluate(rec, load_truth(out / "truth.json")).to_json()
        return _cache[seed]

    return get


@pytest.mark.parametrize("seed", SEEDS)
def test_exp5_source_map_over_seeds(metrics, seed):
    """Both talkers in the source map, nothing false or doubled, within 0.2 m (measured 50, 124,
    122 mm for seeds 0-2)."""
    ms = metrics(seed)["map_sources"]
    assert (ms["matched"], ms["missed"], ms["false"], ms["duplicates"]) == (2, 0, 0, 0), ms
    assert ms["mean_error_mm"] <= 200.0, ms


_STREAM_XFAIL = {
    0: "seed 0: the male voice's stream estimates sit 1.4 m off (per-stream mean 705 mm, "
       "measured 2026-12-16); the source map is right (50 mm)",
    1: "seed 1: the male voice is never positioned by a stream, the female's estimates are "
       "940 mm off, map labels 56.8 / 18.5 % correct / wrong (measured 2026-12-16)",
}


@pytest.mark.parametrize("seed", [
    pytest.param(s, marks=pytest.mark.xfail(strict=True, reason=_STREAM_XFAIL[s]))
    if s in _STREAM_XFAIL else s for s in SEEDS])
def test_exp5_stream_estimates_and_map_labels_over_seeds(metrics, seed):
    """Table II readings: per-stream mean distance error <= 300 mm with both talkers positioned,
    map labels >= 80 % correct and <= 5 % wrong (measured seed 2: 174 mm, 88.4 / 1.5 %)."""
    m = metrics(seed)
    assert all(s["mapped"] for s in m["speakers"]), m["speakers"]
    assert m["mean_distance_error_mm"] <= 300.0
    assert m["map_recognition"]["correct"] >= 0.80 and m["map_recognition"]["wrong"] <= 0.05


def test_paper_mapping_first_20_s(tmp_path):
    """20 s of the paper's 11-loudspeaker room with the true poses: the source map holds the
    speakers heard so far, nothing false or doubled, positioned ones within 150 mm, no wrong
    label. Measured: 7 matched (4 not reached yet), 0 false, 0 duplicates, 5 positioned at 60 mm,
    labels 4 correct / 0 wrong / 3 unknown; frame labels 21.3 / 2.7 % correct / wrong; per-stream
    Table II error 615 mm (young streams, not asserted)."""
    from soundmap import Config
    from soundmap.evaluate import evaluate, load_truth
    from soundmap.io import ArrayGeometry
    from soundmap.pipeline import GivenPoses, Pipeline
    from soundmap.runner import load_models
    from soundmap.sim import Scenario, render

    cfg = Config()
    scn = Scenario.load("paper-mapping").with_duration(20.0)
    sim = render(scn, out_dir=tmp_path / "sim", cache=False)
    rec = Pipeline(ArrayGeometry.load(scn.array), load_models(None, cfg), GivenPoses(sim.poses),
                   cfg).run(sim.audio)
    m = evaluate(rec, load_truth(tmp_path / "sim" / "truth.json")).to_json()
    ms = m["map_sources"]
    assert ms["matched"] >= 6 and ms["false"] == 0 and ms["duplicates"] == 0, ms
    assert ms["positioned"] >= 4 and ms["mean_error_mm"] <= 150.0, ms
    assert ms["labels"]["wrong"] == 0 and ms["labels"]["correct"] >= 3, ms
    assert m["recognition"]["wrong"] <= 0.05
