"""The audition chain in C++ (issue #14): soundmap._core.AuditionChain is the front-end, PCMs and
the sound map in one object, pushed once per hop; the model file is read the same in C++."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import soundmap
from soundmap import Config, InputError, _core
from soundmap.frontend import Frontend
from soundmap.io import ArrayGeometry
from soundmap.library import room_models_path
from soundmap.mapping import Observation, SoundMapper
from soundmap.pipeline import GivenPoses, Pipeline, _estimate_rows, chain_params
from soundmap.runner import load_models


@pytest.fixture(scope="module")
def models():
    return load_models(None, Config())


def test_the_chain_is_the_stages_wired_by_hand(exp5, models):
    """Every frame of the chain equals Frontend -> PCMs -> SoundMapper wired in Python on the
    same frame (what soundmap.pipeline did before the chain), to the bit."""
    cfg = Config()
    geo = ArrayGeometry.load("soundmap32")
    chain = _core.AuditionChain(geo.to_core(), chain_params(cfg), models._impl)
    fe = Frontend(geo, cfg.frontend)
    mapper = SoundMapper(cfg.tracking, cfg.triangulation, cfg.source_map, models.labels)
    poses = GivenPoses(exp5.poses)
    hop, frames, detections, both = cfg.frontend.hop_length, 0, 0, 0
    for k in range(exp5.audio.shape[1] // hop):
        t = chain.next_time
        pose = poses.pose_at(t) if not math.isnan(t) else (0.0, 0.0, 0.0)
        fr = chain.push(exp5.audio[:, k * hop:(k + 1) * hop], *pose)
        if math.isnan(t):
            assert fr is None
            continue
        ref = fe.process(np.array(chain.frame))
        ids = models.identify_batch(ref.separated) if ref.detections else []
        dist = models.distances(ref.separated) if ref.detections else np.zeros((0, 0))
        snap = mapper.update(t, pose, [Observation(d.azimuth_deg, i.label, d.power, dk)
                                       for d, i, dk in zip(ref.detections, ids, dist, strict=True)])
        assert fr.t == t
        assert [(d.azimuth_deg, d.power, d.fit_residual) for d in fr.detections] == \
            [(d.azimuth_deg, d.power, d.fit_residual) for d in ref.detections]
        assert fr.labels == [i.label for i in ids]
        assert [i.distance for i in fr.identifications] == [np.float32(i.distance) for i in ids]
        assert np.array_equal(np.array(fr.distances).reshape(dist.shape), dist)
        assert list(fr.stream_ids) == list(snap.assignments)
        assert np.array_equal(np.array(fr.spectrum.power), ref.spectrum.power)
        want = _estimate_rows(t, snap)
        assert [(e.stream_id, e.label, "position" if e.position else "direction", e.x, e.y,
                 e.source_id) for e in fr.estimates] == \
            [(e.stream_id, e.label, e.kind, e.x, e.y, e.source_id) for e in want]
        assert [e.bearing for e in fr.estimates if not e.position] == \
            [e.bearing for e in want if e.kind == "direction"]
        frames += 1
        detections += len(fr.detections)
        both += len(fr.detections) >= 2
    # the comparison covers many detections, frames with both talkers, and streams
    assert frames == chain.frames > 150 and detections > 100 and both > 10
    assert chain.map.map_sources


def test_an_untrusted_pose_keeps_the_detections_out_of_the_map(exp5, models):
    cfg = Config()
    geo = ArrayGeometry.load("soundmap32")
    chain = _core.AuditionChain(geo.to_core(), chain_params(cfg), models._impl)
    hop = cfg.frontend.hop_length
    seen = 0
    for k in range(exp5.audio.shape[1] // hop):
        fr = chain.push(exp5.audio[:, k * hop:(k + 1) * hop], 0.0, 0.0, 0.0, False)
        if fr is not None:
            seen += len(fr.detections)
            assert list(fr.stream_ids) == [-1] * len(fr.detections) and not fr.estimates
    assert seen > 0 and not chain.map.sources and not chain.map.map_sources


def test_left_out_mics_are_a_front_end_of_the_others(exp5, models):
    cfg = Config()
    geo = ArrayGeometry.load("soundmap32")
    chain = _core.AuditionChain(geo.to_core(), chain_params(cfg), models._impl)
    hop, out = cfg.frontend.hop_length, [0, 8, 16, 24]
    keep = [i for i in range(geo.size) if i not in out]
    sub = Frontend(ArrayGeometry("sub", geo.mics[keep]), cfg.frontend)
    chain.exclude(out)
    assert list(chain.mics) == keep
    checked = 0
    for k in range(40):
        fr = chain.push(exp5.audio[:, k * hop:(k + 1) * hop])
        if fr is not None:
            ref = sub.process(np.array(chain.frame)[keep])
            assert [d.azimuth_deg for d in fr.detections] == \
                [d.azimuth_deg for d in ref.detections]
            checked += 1
    assert checked == 39
    chain.exclude([])
    assert list(chain.mics) == list(range(geo.size))
    with pytest.raises(ValueError, match="fewer than 3 mics"):
        chain.exclude(list(range(30)))


def test_a_hop_with_nan_is_refused_and_leaves_the_buffer(exp5, models):
    pipe = Pipeline(ArrayGeometry.load("soundmap32"), models, GivenPoses(exp5.poses), Config())
    good = np.ascontiguousarray(exp5.audio[:, :512])
    pipe.push(good)
    before = np.array(pipe.chain.frame)
    bad = good.copy()
    bad[5, 100] = np.inf
    with pytest.raises(InputError, match="NaN or Inf"):
        pipe.push(bad)
    assert np.array_equal(np.array(pipe.chain.frame), before)


def test_the_model_file_reads_the_same_in_cpp(models):
    """map_recording --models reads .pcms files in C++: same models, same decisions."""
    core = _core.load_pcms_models(str(room_models_path()))
    rng = np.random.default_rng(0)
    f = np.arange(513)
    # harmonic spectra of random pitch and level plus noise: every model wins some
    mags = np.abs(rng.standard_normal((300, 513))) * 0.05
    for row, f0 in zip(mags, rng.uniform(4, 40, len(mags)), strict=True):
        row += np.exp(-0.5 * ((f % f0) / 0.7) ** 2) * rng.uniform(0.1, 10)
    mags = mags.astype(np.float32)
    py = models._impl
    for a, b in zip(core.identify_batch(mags), py.identify_batch(mags), strict=True):
        assert np.array_equal(a, b)
    assert np.array_equal(core.distances(mags), py.distances(mags))
    assert core.dims == py.dims and core.clusters == py.clusters
    not_models = Path(soundmap.__file__).parent / "data" / "arrays" / "soundmap32.json"
    with pytest.raises(RuntimeError, match="not a soundmap PCMs model file"):
        _core.load_pcms_models(str(not_models))


def test_a_frame_output_carries_the_map_of_its_frame_until_the_next_push(exp5, models):
    """FrameOutput.snapshot (the map at t, each observation's stream) is made from the chain on
    demand: in on_frame and by push's caller; once the chain has moved on it is refused."""
    pipe = Pipeline(ArrayGeometry.load("soundmap32"), models, GivenPoses(exp5.poses), Config())
    seen = []

    def frame(out):
        snap = out.snapshot
        assert snap.t == out.t
        assert snap.assignments == [r.stream_id for r in out.observations]
        assert [s.id for s in snap.sources] == [e.stream_id for e in out.estimates]
        seen.append(out)

    pipe.on_frame = frame
    pipe.run(exp5.audio)
    assert len(seen) == pipe.chain.frames and any(o.observations for o in seen)
    assert any(r.stream_id >= 0 for o in seen for r in o.observations)
    with pytest.raises(InputError, match="moved on"):
        _ = seen[-2].snapshot
    last = seen[-1].snapshot
    assert [(s.id, s.label, s.kind, s.x, s.y) for s in last.sources] == \
        [(s.id, s.label, s.kind, s.x, s.y) for s in pipe.snapshot().sources]


def test_a_classifier_without_a_cpp_model_set_is_refused_by_name(exp5, models):
    class Nearest:  # the Python classifier protocol (soundmap.classify), no C++ side
        labels = models.labels
        identify_batch = models.identify_batch
        distances = models.distances

    with pytest.raises(InputError, match="PCMs models .* got Nearest"):
        Pipeline(ArrayGeometry.load("soundmap32"), Nearest(), GivenPoses(exp5.poses), Config())
