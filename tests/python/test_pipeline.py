"""The whole chain (issue 7): online == offline, `soundmap run` contracts and errors."""

import csv
import json
from collections import Counter

import numpy as np
import pytest

from soundmap import Config, InputError
from soundmap.cli import main
from soundmap.io import ArrayGeometry, read_poses, write_audio
from soundmap.pipeline import GivenPoses, LocalizedPoses, Pipeline, remap


@pytest.fixture(scope="module")
def models():
    from soundmap.runner import load_models

    return load_models(None, Config())


def test_online_equals_offline_with_particle_filter(exp5, models):
    from soundmap.runner import localize_simulated
    from soundmap.sim import Scenario

    cfg = Config()
    scn = Scenario.load("paper-exp5")
    geo = ArrayGeometry.load(scn.array)
    # Offline: the whole recording and the whole sensor log at once; the room's walls are the
    # source map's reflectors (its reflection test is causal as well).
    provider, occ = localize_simulated(scn, exp5.poses, cfg)
    offline = Pipeline(geo, models, provider, cfg, occ).run(exp5.audio)
    # Online: sensor steps and audio hops arrive interleaved, as on the robot.
    provider2, _ = localize_simulated(scn, exp5.poses, cfg)
    steps = list(provider2._pending)
    online_loc = LocalizedPoses(provider2.localizer, [], start=provider2.estimates[0])
    pipe = Pipeline(geo, models, online_loc, cfg, occ)
    assert len(pipe.walls) >= 4
    hop = cfg.frontend.hop_length
    for k in range(exp5.audio.shape[1] // hop):
        t_end = (k + 1) * hop / exp5.sample_rate
        while steps and steps[0].t <= t_end:
            online_loc.add(steps.pop(0))
        pipe.push(exp5.audio[:, k * hop:(k + 1) * hop])
    online = pipe.record
    pipe.finish()
    assert len(offline.frame_times) == len(online.frame_times) > 150
    assert offline.final_map == online.final_map
    assert offline.estimates == online.estimates
    assert offline.observations == online.observations
    assert any(e.kind == "position" for e in offline.estimates)
    # The recorded detections replayed through the mapper give the run back ...
    labels = list(models.labels)
    assert remap(offline, cfg, labels, pipe.walls) == offline
    # ... and another map-label rule changes the labels only (streams and positions stay).
    plain = Config()
    plain.triangulation.label_min_votes, plain.triangulation.label_vote_ratio = 1, 1.0
    other = remap(offline, plain, labels, pipe.walls)
    assert other.observations == offline.observations
    assert [(e.t, e.stream_id, e.kind, e.x, e.y) for e in other.estimates] == [
        (e.t, e.stream_id, e.kind, e.x, e.y) for e in offline.estimates]
    # the streams' labels: the plain majority of the known votes
    for src in other.final_map["streams"] + other.final_map["history"]:
        known = {k: v for k, v in src["votes"].items() if k != "unknown"}
        assert (src["label"] in known and known[src["label"]] == max(known.values())
                ) if known else src["label"] == "unknown"
    # A rule no stream meets reads "unknown" for every stream's own vote: labels change, nothing
    # else. (This used to compare the plain-majority labels with the run's, which differed on
    # this scene until issue #15's weaker detections gave the streams votes enough for both
    # rules to agree.)
    strict = Config()
    strict.triangulation.label_min_votes = 10**6
    none = remap(offline, strict, labels, pipe.walls)
    assert [e.label for e in none.estimates] != [e.label for e in offline.estimates]
    assert none.observations == offline.observations
    assert [(e.t, e.stream_id, e.kind, e.x, e.y) for e in none.estimates] == [
        (e.t, e.stream_id, e.kind, e.x, e.y) for e in offline.estimates]


def test_run_writes_the_documented_files(exp5, tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["run", "--audio", str(exp5.out_dir / "audio.wav"), "--array", "soundmap32",
               "--poses", str(exp5.out_dir / "poses.csv"), "--out", str(out),
               "--truth", str(exp5.out_dir / "truth.json")])
    assert rc == 0
    header = (out / "estimates.csv").read_text().splitlines()[0]
    assert header == "t,stream_id,label,kind,x,y,bearing,source_id"
    m = json.loads((out / "map.json").read_text())
    assert {"sources", "history", "streams"} <= set(m)
    for s in m["history"] + m["streams"]:  # the raw streams
        assert {"id", "label", "kind", "votes", "source_id"} <= set(s)
        assert ("x" in s and "covariance" in s) if s["kind"] == "position" else "bearing" in s
    # the source map: one entry per sound (exp5: the two talkers)
    assert len(m["sources"]) == 2
    for s in m["sources"]:
        assert {"id", "label", "kind", "probabilities", "first_seen", "last_seen",
                "observations", "streams"} <= set(s)
        assert ("x" in s and "covariance" in s) if s["kind"] == "position" else (
            "bearing" in s and len(s["from"]) == 2)
        assert abs(sum(s["probabilities"].values()) - 1.0) < 1e-4
        assert s["streams"] and all(isinstance(v, int) for v in s["streams"])
    ids = {s["id"] for s in m["sources"]}
    rows = list(csv.DictReader((out / "estimates.csv").open()))
    assert {int(r["source_id"]) for r in rows} <= ids | {-1}
    assert sum(int(r["source_id"]) >= 0 for r in rows) > 0.5 * len(rows)
    assert "map_sources" in json.loads((out / "metrics.json").read_text())
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["recognition"]) == {"correct", "wrong", "unknown"}
    assert {"id", "label", "distance_error_mm", "correct", "wrong", "unknown", "mapped"} <= set(
        metrics["speakers"][0])
    assert (out / "map.png").stat().st_size > 10_000
    # evaluate on the same folder gives the same numbers (metrics.json removed first, so the
    # comparison fails if evaluate did not write it again)
    (out / "metrics.json").unlink()
    assert main(["evaluate", str(out), "--truth", str(exp5.out_dir / "truth.json")]) == 0
    assert json.loads((out / "metrics.json").read_text()) == metrics


def _run_error(args, capsys) -> str:
    assert main(args) == 1
    return capsys.readouterr().err


def test_run_refuses_mismatches_and_writes_nothing(exp5, tmp_path, capsys):
    wav = exp5.out_dir / "audio.wav"
    poses = str(exp5.out_dir / "poses.csv")
    out = tmp_path / "never"
    base = ["run", "--array", "soundmap32", "--out", str(out)]
    err = _run_error(base + ["--audio", str(wav), "--array", "circular8", "--poses", poses],
                     capsys)
    assert "32 channels but the array has 8 mics" in err
    short = tmp_path / "short.csv"
    p = read_poses(poses)
    keep = p.t < 3.0
    short.write_text("t,x,y,theta\n" + "".join(
        f"{a},{b},{c},{d}\n" for a, b, c, d in zip(p.t[keep], p.x[keep], p.y[keep],
                                                   p.theta[keep], strict=True)))
    err = _run_error(base + ["--audio", str(wav), "--poses", str(short)], capsys)
    assert "covers t = 0.000.." in err and "frames need" in err
    low = tmp_path / "low.wav"
    write_audio(low, exp5.audio[:, :48000:2] * 0.5, 8000)
    err = _run_error(base + ["--audio", str(low), "--poses", poses], capsys)
    assert "8000 Hz" in err and "16000 Hz" in err
    err = _run_error(base + ["--audio", str(wav)], capsys)
    assert "--poses" in err
    assert not out.exists()


def test_push_checks_its_input(exp5, models):
    pipe = Pipeline(ArrayGeometry.load("soundmap32"), models, GivenPoses(exp5.poses), Config())
    with pytest.raises(InputError, match="push expects 32 x 512"):
        pipe.push(np.zeros((31, 512), np.float32))
    bad = np.zeros((32, 512), np.float32)
    bad[3, 7] = np.nan
    with pytest.raises(InputError, match="NaN"):
        pipe.push(bad)


def test_exp5_talkers_tracked_through_the_crossing_with_their_labels(models):
    """Issue 7, acceptance 3: the paper's exp5 as shipped (seed 0; directions cross at ~5 s).
    Not yet robust over seeds: with scenario seeds 1-5, seeds 1 and 2 split one talker's stream
    at the crossing (measured 2026-12-13)."""
    import math
    from collections import Counter

    from soundmap.evaluate import load_truth
    from soundmap.runner import localize_simulated
    from soundmap.sim import Scenario, render

    cfg = Config()
    scn = Scenario.load("paper-exp5")
    sim = render(scn)  # the scenario as shipped (15 s)
    provider, _ = localize_simulated(scn, sim.poses, cfg)
    rec = Pipeline(ArrayGeometry.load(scn.array), models, provider, cfg).run(sim.audio)
    speakers = load_truth(sim.out_dir / "truth.json")
    times, poses = np.asarray(rec.frame_times), np.asarray(rec.frame_poses)
    owner: dict[int, Counter] = {s.id: Counter() for s in speakers}
    before_after = {s.id: set() for s in speakers}
    for o in rec.observations:
        k = int(np.searchsorted(times, o.t))
        x, y, th = poses[min(k, len(times) - 1)]
        b = [math.atan2(s.y - y, s.x - x) - th - math.radians(o.azimuth_deg) for s in speakers]
        d = np.degrees(np.abs(np.angle(np.exp(1j * np.array(b)))))
        if d.min() < 4.0 and np.sort(d)[1] > 10.0:  # clearly one talker, not at the crossing
            sid = speakers[int(np.argmin(d))].id
            owner[sid][o.stream_id] += 1
            if o.stream_id >= 0:
                before_after[sid].add((o.t > 5.5, o.stream_id))
    main_stream = {sid: c.most_common(1)[0][0] for sid, c in owner.items()}
    assert len(set(main_stream.values())) == 2, main_stream  # two distinct streams
    for s in speakers:
        sid = main_stream[s.id]
        # the same stream carries the talker before and after the crossing
        assert (False, sid) in before_after[s.id] and (True, sid) in before_after[s.id]
        assert owner[s.id][sid] >= 0.6 * sum(owner[s.id].values())
        labels = Counter(o.label for o in rec.observations
                         if o.stream_id == sid and o.label != "unknown")
        assert labels.most_common(1)[0][0] == s.label, labels


def _observations(out) -> list[dict]:
    return list(csv.DictReader((out / "observations.csv").open()))


def test_run_options_config_models_resample(exp5, tmp_path, capsys):
    """`run --config`, `--models` and `--resample` change what they say they change (issue #21:
    these options had no test)."""
    from scipy.signal import resample_poly

    from soundmap import library

    wav, poses = str(exp5.out_dir / "audio.wav"), str(exp5.out_dir / "poses.csv")
    base = ["run", "--array", "soundmap32", "--poses", poses]
    ref = tmp_path / "ref"
    assert main([*base, "--audio", wav, "--out", str(ref)]) == 0
    per_frame = Counter(r["t"] for r in _observations(ref))
    assert max(per_frame.values()) >= 2  # both talkers are detected in some frames
    # --config: one source per frame at most
    cfg = tmp_path / "one.toml"
    cfg.write_text("[frontend]\nmax_sources = 1\n")
    one = tmp_path / "one"
    assert main([*base, "--audio", wav, "--config", str(cfg), "--out", str(one)]) == 0
    assert max(Counter(r["t"] for r in _observations(one)).values()) == 1
    # --models: the clean models' labels (and a broken file is refused, nothing written)
    clean = tmp_path / "clean"
    models = library.default_models_path()
    assert main([*base, "--audio", wav, "--models", str(models), "--out", str(clean)]) == 0
    from soundmap.pcms import PcmsModelSet

    labels = set(PcmsModelSet.load(models).labels) | {"unknown"}
    got = {r["label"] for r in _observations(clean)}
    assert got <= labels and got != {"unknown"}
    bad = tmp_path / "bad.pcms"
    bad.write_bytes(b"junk")
    capsys.readouterr()
    assert main([*base, "--audio", wav, "--models", str(bad), "--out", str(tmp_path / "b")]) == 1
    assert "not a soundmap PCMs model" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()
    # --resample: the same scene at 48 kHz is refused without it and maps the same sources with
    # it (each map source within 0.3 m of the 16-kHz run's)
    hi = tmp_path / "hi.wav"
    write_audio(hi, resample_poly(exp5.audio.astype(np.float64), 3, 1, axis=1), 48000)
    assert main([*base, "--audio", str(hi), "--out", str(tmp_path / "r0")]) == 1
    assert "48000 Hz" in capsys.readouterr().err
    rs = tmp_path / "rs"
    assert main([*base, "--audio", str(hi), "--resample", "--out", str(rs)]) == 0
    a = json.loads((ref / "map.json").read_text())["sources"]
    b = json.loads((rs / "map.json").read_text())["sources"]
    pos = [(s["x"], s["y"]) for s in a if s["kind"] == "position"]
    pos_rs = [(s["x"], s["y"]) for s in b if s["kind"] == "position"]
    assert len(b) == len(a) and len(pos_rs) == len(pos) and pos
    for x, y in pos:
        assert min(np.hypot(x - u, y - v) for u, v in pos_rs) <= 0.3


def test_run_sensor_log_route(exp5, tmp_path, capsys):
    """`run --odometry --scans --map --start`: a sensor log simulated along the scene's true path
    (simulate_sensors on the paper room); the poses the run used match the truth and the source
    map is the one of the true-pose run (issue #21: this route had no test)."""
    from soundmap.robot import OccupancyMap, simulate_sensors

    room = OccupancyMap.paper_room()
    data = simulate_sensors(room, exp5.poses, seed=2)  # 10 Hz, from t = 0
    odo = tmp_path / "odom.csv"
    odo.write_text("t,dx,dy,dtheta\n" + "".join(
        f"{t:.3f},{a:.6f},{b:.6f},{c:.6f}\n" for t, (a, b, c) in zip(data.t, data.odometry,
                                                                     strict=True)))
    scans = tmp_path / "scans.npz"
    with open(scans, "wb") as fh:
        np.savez(fh, t=data.t, ranges=data.scans)
    mp = room.save(tmp_path / "room.yaml")
    x, y, th = data.truth[0]
    out = tmp_path / "log"
    assert main(["run", "--audio", str(exp5.out_dir / "audio.wav"), "--array", "soundmap32",
                 "--odometry", str(odo), "--scans", str(scans), "--map", str(mp),
                 f"--start={x},{y},{th}", "--truth", str(exp5.out_dir / "truth.json"),
                 "--out", str(out)]) == 0
    capsys.readouterr()
    used = read_poses(out / "poses.csv")
    true = exp5.poses.interpolate(used.t)
    err = np.hypot(used.x - true[:, 0], used.y - true[:, 1])
    # measured 0.44 cm (6 s); a route that ignored the log (or its start) is metres off
    assert len(used.t) > 150 and np.sqrt(np.mean(err**2)) <= 0.015, np.sqrt(np.mean(err**2))
    ms = json.loads((out / "metrics.json").read_text())["map_sources"]
    assert ms["matched"] == 2 and ms["false"] == 0 and ms["duplicates"] == 0, ms
    assert ms["mean_error_mm"] is None or ms["mean_error_mm"] <= 300.0  # measured 169 mm
