"""Simulator acceptance checks (issue 4): static == pyroomacoustics, calibrated RT20, TDOA along a
moving path, strict scenario errors; plus cache, determinism and noise level."""

from __future__ import annotations

import importlib
import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pyroomacoustics as pra
import pytest
import soundfile as sf

from soundmap.errors import InputError
from soundmap.io import ArrayGeometry, read_poses
from soundmap.sim import Scenario, render, reverb_model, schroeder_rt20
from soundmap.sim import acoustics as ac
from soundmap.sim.render import mic_positions

FS = 16000


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SOUNDMAP_SIM_CACHE", str(tmp_path / "cache"))


def write_sounds(d: Path) -> None:
    rng = np.random.default_rng(0)
    sf.write(d / "noise.wav", (0.1 * rng.standard_normal(FS)).astype(np.float32), FS)
    t = np.arange(int(0.7 * FS)) / FS
    sf.write(d / "tone.wav", (0.3 * np.sin(2 * np.pi * 440 * t)).astype(np.float32), FS)
    sf.write(d / "chirp.wav", (0.3 * np.sin(2 * np.pi * (200 + 900 * t) * t)).astype(np.float32),
             FS)


def write_array32(d: Path) -> Path:
    """A 32-mic test geometry: two rings and a centre cluster, radius <= 0.25 m."""
    ang = np.arange(16) * 2 * np.pi / 16
    mics = [[0.25 * math.cos(a), 0.25 * math.sin(a), 0.0] for a in ang]
    mics += [[0.12 * math.cos(a + 0.2), 0.12 * math.sin(a + 0.2), 0.05] for a in ang[::2]]
    mics += [[0.05 * math.cos(a), 0.05 * math.sin(a), -0.03] for a in ang[::2]]
    p = d / "test32.json"
    p.write_text(json.dumps({"name": "test32", "mics": mics}))
    ArrayGeometry.from_json(p)  # valid
    return p


def scene(d: Path, body: str, name: str = "scene.toml") -> Path:
    p = d / name
    p.write_text(body)
    return p


STATIC = """
duration = 1.2
[room]
size = [6.0, 4.0, 3.0]
absorption = 0.45
reverb = "ism"
max_order = 4
[array]
name = "{array}"
[noise]
snr_db = inf
sensor_snr_db = inf
[[speakers]]
position = [-1.5, 0.5, 1.2]
sound = "noise.wav"
[[speakers]]
position = [1.5, -1.0, 1.5]
sound = "chirp.wav"
active = [[0.2, 0.9]]
[trajectory]
kind = "timed"
poses = [[0.0, 0.3, 0.2, 0.5], [1.2, 0.3, 0.2, 0.5]]
"""


def pra_static(scn: Scenario, sources: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """pyroomacoustics' own static simulation of the same scene, its RIR high-pass on or off as
    the scenario's room.highpass."""
    pra.constants.set("rir_hpf_enable", scn.room.highpass)
    r = scn.room
    room = pra.ShoeBox(r.size, fs=FS, materials=pra.Material(r.absorption),
                       max_order=r.max_order, air_absorption=False)
    for sp, sig in zip(scn.speakers, sources, strict=True):
        room.add_source(sp.position - r.origin, signal=sig)
    geo = ArrayGeometry.load(scn.array)
    room.add_microphone_array((mic_positions(geo, pose[None], scn.array_height)[0] - r.origin).T)
    room.simulate()
    return room.mic_array.signals


@pytest.mark.parametrize("highpass", [False, True])
def test_acceptance1_static_equals_pyroomacoustics(tmp_path, highpass):
    write_sounds(tmp_path)
    arr = write_array32(tmp_path)
    body = STATIC.format(array=arr).replace("max_order = 4", f"max_order = 4\nhighpass = "
                                            f"{str(highpass).lower()}")
    scn = Scenario.load(scene(tmp_path, body))
    res = render(scn, cache=False)
    assert res.audio.shape == (32, int(1.2 * FS))
    ref = pra_static(scn, res.sources, np.array([0.3, 0.2, 0.5]))[:, : res.audio.shape[1]]
    y = res.audio / res.truth["output_gain"]
    rel = np.linalg.norm(y - ref) / np.linalg.norm(ref)
    print(f"acceptance 1: static vs pyroomacoustics (rir_hpf_enable={highpass}) relative error "
          f"{rel:.2e} (32 mics)")
    assert rel <= 1e-3
    # several key poses were crossfaded (pose_step_s) yet the output is the static one
    assert res.truth["key_poses"] >= 4


def test_static_with_hybrid_tail_is_plain_convolution(tmp_path):
    """With the calibrated tail, a static robot's output is the exact convolution with the
    simulator's RIRs (checked against pyroomacoustics' simulate() fed those RIRs)."""
    write_sounds(tmp_path)
    body = STATIC.format(array="circular8").replace(
        'absorption = 0.45\nreverb = "ism"\nmax_order = 4', "rt20 = 0.3")
    scn = Scenario.load(scene(tmp_path, body))
    res = render(scn, cache=False)
    model = reverb_model(scn)
    r = scn.room
    acou = ac.ShoeboxAcoustics(r.size, np.array([s.position - r.origin for s in scn.speakers]),
                               model, FS, scn.seed)
    geo = ArrayGeometry.load("circular8")
    mics = mic_positions(geo, np.array([[0.3, 0.2, 0.5]]), scn.array_height)[0] - r.origin
    h = acou.ism_rirs(mics) + acou.tails(geo.mics)
    room = pra.ShoeBox(r.size, fs=FS, max_order=0)
    for sp, sig in zip(scn.speakers, res.sources, strict=True):
        room.add_source(sp.position - r.origin, signal=sig)
    room.add_microphone_array(mics.T)
    room.rir = [[h[s, m] for s in range(h.shape[0])] for m in range(h.shape[1])]
    room.simulate()
    ref = room.mic_array.signals[:, : res.audio.shape[1]]
    rel = np.linalg.norm(res.audio - ref) / np.linalg.norm(ref)
    assert rel <= 1e-3


def test_acceptance2_rt20_calibrated_paper_room():
    """RT20 of the paper-mapping room, measured by Schroeder integration on the simulator's own
    RIRs (probe points and, independently, a 32-mic array's channels at two poses)."""
    scn = Scenario.load("paper-mapping")
    model = reverb_model(scn)
    print(f"acceptance 2: paper-mapping RT20 {model.rt20_s * 1000:.1f} ms (range "
          f"{model.rt20_range[0] * 1000:.1f}-{model.rt20_range[1] * 1000:.1f}), target 150 ms")
    # model.rt20_s within 15 % is the very condition reverb_model enforces before returning, so
    # it is not asserted here; the RIRs below are measured by two estimators, one of them
    # pyroomacoustics' measure_rt60 (independent of soundmap's schroeder_rt20).
    r = scn.room
    src = np.array([s.position - r.origin for s in scn.speakers])
    acou = ac.ShoeboxAcoustics(r.size, src, model, FS, scn.seed)
    ang = np.arange(32) * 2 * np.pi / 32
    local = np.stack([0.2 * np.cos(ang), 0.2 * np.sin(ang), np.zeros(32)], axis=1)
    tails = acou.tails(local)
    vals, pra_vals = [], []
    for pose in ([-4.0, 1.0, 0.3], [3.0, -1.0, 2.0]):
        mics = mic_positions(ArrayGeometry("t", local), np.array([pose]), 0.8)[0] - r.origin
        h = acou.ism_rirs(mics) + tails
        vals += [schroeder_rt20(h[s, m], FS) for s in range(len(src)) for m in (0, 16)]
        pra_vals += [pra.experimental.measure_rt60(h[s, m], FS, decay_db=20)
                     for s in range(len(src)) for m in (0, 16)]
    mean, pra_mean = float(np.nanmean(vals)), float(np.mean(pra_vals))
    print(f"array RIRs: RT20 {mean * 1000:.1f} ms (pyroomacoustics measure_rt60: "
          f"{pra_mean * 1000:.1f} ms, {min(pra_vals) * 1000:.0f}-{max(pra_vals) * 1000:.0f}) over "
          f"{len(vals)} RIRs")
    # Measured 150.4 / 151.1 ms (130-166 ms per RIR). Without the calibrated tail (image sources
    # only) the same RIRs measure 63 ms: a simulator that drops the reverberation fails.
    # (the bound is 15 %; this deterministic scene measures within 1 %)
    assert abs(mean - 0.15) <= 0.05 * 0.15
    assert abs(pra_mean - 0.15) <= 0.05 * 0.15


@pytest.mark.parametrize("t60", [0.08, 0.15, 0.3, 0.6])
def test_rt20_estimator_on_synthetic_decays_of_known_t60(t60):
    """schroeder_rt20 on exponentially decaying noise of known T60 (energy -60 dB at t60): the
    estimator every RT20 claim of the simulator rests on, checked against the construction and
    against pyroomacoustics' measure_rt60. Median of 9 realizations; measured within 2 %."""
    rng = np.random.default_rng(int(t60 * 1000))
    t = np.arange(int(2 * t60 * FS)) / FS
    ours, theirs = [], []
    for _ in range(9):
        h = rng.standard_normal(len(t)) * 10 ** (-3 * t / t60)
        ours.append(schroeder_rt20(h, FS))
        theirs.append(pra.experimental.measure_rt60(h, FS, decay_db=20))
    assert np.median(ours) == pytest.approx(t60, rel=0.04)
    assert np.median(theirs) == pytest.approx(t60, rel=0.04)
    assert np.allclose(ours, theirs, rtol=0.01)


def gcc_phat(a: np.ndarray, b: np.ndarray, max_lag: int) -> float:
    """Delay of b relative to a (samples), parabolic-interpolated GCC-PHAT peak."""
    n = 2 * len(a)
    spec = np.fft.rfft(b, n) * np.conj(np.fft.rfft(a, n))
    cc = np.fft.irfft(spec / (np.abs(spec) + 1e-12), n)
    cc = np.concatenate([cc[-max_lag:], cc[: max_lag + 1]])
    k = int(np.argmax(cc))
    if 0 < k < len(cc) - 1:
        y0, y1, y2 = cc[k - 1], cc[k], cc[k + 1]
        k = k + 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)
    return float(k - max_lag)


def test_acceptance3_tdoa_follows_motion(tmp_path):
    """Free field, white-noise source; the robot drives past it while turning. GCC-PHAT TDOA
    between two mics 0.5 m apart matches the geometry within one sample at every pose."""
    rng = np.random.default_rng(3)
    sf.write(tmp_path / "white.wav", (0.1 * rng.standard_normal(4 * FS)).astype(np.float32), FS)
    (tmp_path / "pair.json").write_text(json.dumps(
        {"name": "pair", "mics": [[0.25, 0.0, 0.0], [-0.25, 0.0, 0.0]]}))
    body = """
duration = 4.0
[room]
size = [10.0, 8.0, 3.0]
absorption = 0.5
reverb = "ism"
max_order = 0
[array]
name = "pair.json"
[noise]
snr_db = inf
sensor_snr_db = inf
[[speakers]]
position = [0.0, 1.5, 0.8]
sound = "white.wav"
[trajectory]
kind = "timed"
poses = [[0.0, -2.0, -1.0, 0.0], [4.0, 2.0, -1.0, -1.0]]
"""
    scn = Scenario.load(scene(tmp_path, body))
    res = render(scn, cache=False)
    geo = ArrayGeometry.load(tmp_path / "pair.json")
    win = 1024
    errs, taus = [], []
    src = scn.speakers[0].position
    for c in np.arange(0.2, 3.8, 0.1):
        n0 = int(c * FS) - win // 2
        a, b = res.audio[0, n0:n0 + win], res.audio[1, n0:n0 + win]
        est = gcc_phat(a, b, 30)
        pose = res.poses.interpolate(np.array([c]))
        mics = mic_positions(geo, pose, scn.array_height)[0]
        d = np.linalg.norm(mics - src, axis=1)
        true = (d[1] - d[0]) / ac.C_SOUND * FS
        errs.append(est - true)
        taus.append(true)
    errs = np.abs(np.array(errs))
    print(f"acceptance 3: TDOA {min(taus):.1f}..{max(taus):.1f} samples along the path, "
          f"max |error| {errs.max():.3f} samples over {len(errs)} poses")
    assert max(taus) - min(taus) > 10  # the motion really changes the TDOA
    # free field has no decay: truth.json says null (strict JSON), not NaN
    assert res.truth["rt20_s"] is None or math.isfinite(res.truth["rt20_s"])
    assert errs.max() <= 1.0


BAD = """
duration = 1.0
[room]
size = [6.0, 4.0, 3.0]
rt20 = 0.3
[array]
name = "circular8"
[[speakers]]
position = [0.0, 1.0]
sound = "tone.wav"
[trajectory]
kind = "polyline"
waypoints = [[-2.0, -1.0], [2.0, -1.0]]
"""


@pytest.mark.parametrize("edit, field", [
    (lambda s: s.replace("duration = 1.0", "duraton = 1.0"), "duraton"),
    (lambda s: s.replace('sound = "tone.wav"', 'sound = "tone.wav"\ncolour = "red"'),
     "speakers[0].colour"),
    (lambda s: s.replace("rt20 = 0.3", "rt20 = 0.3\nwalls = 2"), "room.walls"),
    (lambda s: s.replace("position = [0.0, 1.0]", "position = [0.0, 2.5]"),
     "speakers[0].position"),
    (lambda s: s.replace("position = [0.0, 1.0]", "position = [0.0, 1.0, 3.5]"),
     "speakers[0].position"),
    (lambda s: s.replace("tone.wav", "missing.wav"), "speakers[0].sound"),
    (lambda s: s.replace("[[-2.0, -1.0], [2.0, -1.0]]", "[[-2.0, -1.0], [9.0, -1.0]]"),
     "trajectory.waypoints[1]"),
    (lambda s: s.replace('kind = "polyline"', 'kind = "teleport"'), "trajectory.kind"),
    (lambda s: s.replace('name = "circular8"', 'name = "nope.json"'), "array.name"),
    (lambda s: s.replace("rt20 = 0.3", "rt20 = -1"), "room.rt20"),
    (lambda s: s.replace("[[-2.0, -1.0], [2.0, -1.0]]", "[[-2.0, -1.0], [2.0, -1.0], [0.0, -1.0]]"),
     "trajectory.waypoints[1]"),
])
def test_acceptance5_bad_scenarios_name_the_field(tmp_path, edit, field):
    write_sounds(tmp_path)
    p = scene(tmp_path, edit(BAD))
    with pytest.raises(InputError) as e:
        Scenario.load(p)
    print(f"acceptance 5: {e.value}")
    assert field in str(e.value)


def test_unknown_builtin_lists_names():
    with pytest.raises(InputError, match="paper-mapping"):
        Scenario.load("no-such-scenario")


def test_builtins_parse_and_follow_the_paper():
    names = {"paper-triangulation", "paper-exp4", "paper-exp5", "paper-mapping"}
    from soundmap.sim import builtin_names

    assert names <= set(builtin_names())
    m = Scenario.load("paper-mapping")
    labels = [s.label for s in m.speakers]
    assert len(labels) == 11 and len(set(labels)) == 11
    assert m.snr_db == 15.0 and m.room.rt20 == 0.15
    e4 = Scenario.load("paper-exp4")
    assert [s.position[:2].tolist() for s in e4.speakers] == [[-5.0, 0.0], [-5.0, -1.5]]
    # exp5: the two directions cross at about 5 s
    from soundmap.sim.render import build_trajectory

    e5 = Scenario.load("paper-exp5")
    traj = build_trajectory(e5)
    t = np.linspace(0, e5.duration, 1501)
    p = traj.at(t)
    bear = [np.unwrap(np.arctan2(s.position[1] - p[:, 1], s.position[0] - p[:, 0]))
            for s in e5.speakers]
    diff = np.abs(np.angle(np.exp(1j * (bear[0] - bear[1]))))
    assert abs(t[int(np.argmin(diff))] - 5.0) < 0.5 and diff.min() < np.radians(2)


def test_moving_render_outputs_cache_and_noise(tmp_path, monkeypatch):
    write_sounds(tmp_path)
    body = """
name = "small"
duration = 2.0
seed = 4
[room]
size = [6.0, 4.0, 3.0]
rt20 = 0.25
[array]
name = "circular8"
[noise]
snr_db = 10.0
sensor_snr_db = inf
[[speakers]]
id = 3
position = [0.0, 1.2]
sound = "tone.wav"
[[speakers]]
id = 5
position = [2.0, -1.2, 1.4]
sound = "chirp.wav"
active = [[0.5, 1.5]]
[trajectory]
kind = "polyline"
waypoints = [[-2.0, -0.5], [1.0, -0.5], [1.5, 0.5]]
speed = 1.0
"""
    p = scene(tmp_path, body)
    out = tmp_path / "out"
    res = render(p, out_dir=out)
    truth = json.loads((out / "truth.json").read_text())
    assert truth["scenario"] == "small" and truth["snr_db"] == 10.0
    # truth.json reports the model's RT20; measured independently on this room's RIRs with
    # pyroomacoustics' measure_rt60 (measured: see the print).
    scn = Scenario.load(p)
    model = reverb_model(scn)
    assert truth["rt20_s"] == pytest.approx(model.rt20_s, rel=1e-6)
    r = scn.room
    acou = ac.ShoeboxAcoustics(r.size, np.array([s.position - r.origin for s in scn.speakers]),
                               model, FS, scn.seed)
    geo = ArrayGeometry.load("circular8")
    mics = mic_positions(geo, np.array([[0.0, -0.5, 0.0]]), scn.array_height)[0] - r.origin
    h = acou.ism_rirs(mics) + acou.tails(geo.mics)
    rt = [pra.experimental.measure_rt60(h[s, m], FS, decay_db=20) for s in range(2)
          for m in range(0, 8, 2)]
    print(f"small room RIRs: RT20 (pyroomacoustics) {np.mean(rt) * 1000:.1f} ms, target 250")
    assert abs(np.mean(rt) - 0.25) <= 0.05 * 0.25  # measured 250.6 ms
    assert [s["id"] for s in truth["speakers"]] == [3, 5]
    assert truth["speakers"][1]["active"] == [[0.5, 1.5]]
    assert truth["speakers"][0]["z"] == 1.0
    poses = read_poses(out / "poses.csv")
    assert np.all(np.diff(poses.t) <= 0.1 + 1e-9) and poses.t[-1] == pytest.approx(2.0)
    assert poses.x[-1] > poses.x[0] + 1.9  # it moved (1 m/s for 2 s)
    a = sf.read(out / "audio.wav", always_2d=True)[0]
    assert a.shape == (2 * FS, 8)
    # cache hit: identical and instant; a different seed renders anew
    again = render(p, out_dir=tmp_path / "out2")
    assert np.array_equal(again.audio, res.audio)
    # the diffuse noise is at the requested SNR: compare with the same scene without noise
    quiet = render(scene(tmp_path, body.replace("snr_db = 10.0", "snr_db = inf"), "q.toml"))
    noise = res.audio / truth["output_gain"] - quiet.audio / quiet.truth["output_gain"]
    snr = 10 * np.log10(np.mean(quiet.audio.astype(float) ** 2) / np.mean(noise**2))
    assert snr == pytest.approx(10.0, abs=0.1)
    # diffuse: neighbouring mics are correlated at low frequency, not at high frequency
    from scipy.signal import coherence

    f, c = coherence(noise[0], noise[1], fs=FS, nperseg=512)
    assert c[f < 150].mean() > 0.8 and c[f > 4000].mean() < 0.2


def test_polyline_constant_speed_and_smooth_heading():
    from soundmap.sim.trajectory import polyline

    tr = polyline(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]]), speed=0.5, rate_hz=100)
    v = np.linalg.norm(np.diff(np.stack([tr.x, tr.y], 1), axis=0), axis=1) * 100
    assert np.all(v[:-1] <= 0.5 + 1e-6) and np.median(v) == pytest.approx(0.5)
    dth = np.abs(np.diff(np.unwrap(tr.theta))) * 100
    assert dth.max() < 1.3  # rad/s: turns through the corner, no pivot
    assert tr.theta[0] == pytest.approx(0.0) and tr.theta[-1] == pytest.approx(np.pi / 2)


def test_library_label_without_library_is_a_clear_error(tmp_path, monkeypatch):
    """Both outcomes pinned: no library -> the error names the field; the prepared library ->
    the label resolves to its class's test clips (the suite runs with the library prepared,
    as tools/setup.sh leaves it)."""
    from soundmap import library

    body = BAD.replace('sound = "tone.wav"', 'label = "duck"')
    write_sounds(tmp_path)
    scn = Scenario.load(scene(tmp_path, body))
    library.prepare(verbose=False)  # fast when already prepared
    res = render(scn, cache=False)
    files = res.truth["speakers"][0]["files"]
    assert res.truth["speakers"][0]["label"] == "duck" and files
    assert all(Path(f).parent.parent.name == "duck" and Path(f).parent.name == "test"
               for f in files), files
    assert np.abs(res.audio).max() > 0.01  # the clip is really played
    empty = tmp_path / "no-library"
    empty.mkdir()
    monkeypatch.setenv("SOUNDMAP_LIBRARY_DIR", str(empty))
    with pytest.raises(InputError, match=r"speakers\[0\]\.label"):
        render(Scenario.load(scene(tmp_path, body)), cache=False)


def test_cli_list_info_render(tmp_path, capsys):
    from soundmap.cli import main

    assert main(["sim", "list"]) == 0
    assert "paper-mapping" in capsys.readouterr().out
    assert main(["sim", "format"]) == 0
    assert "[[speakers]]" in capsys.readouterr().out
    assert main(["sim", "info", "paper-mapping"]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.startswith("RT20 measured"))
    print(f"acceptance 2 (soundmap sim info paper-mapping): {line}")
    rt = float(line.split(":")[1].split("ms")[0])
    # The command reports the model's measured RT20 (not the target): its accuracy is checked
    # independently (pyroomacoustics' measure_rt60) in test_acceptance2_rt20_calibrated_paper_room.
    assert rt == pytest.approx(reverb_model(Scenario.load("paper-mapping")).rt20_s * 1000,
                               abs=0.1)
    write_sounds(tmp_path)
    p = scene(tmp_path, BAD.replace("duration = 1.0", "duration = 0.5"))
    assert main(["sim", "render", str(p), "--out", str(tmp_path / "o")]) == 0
    assert (tmp_path / "o" / "audio.wav").is_file()
    assert (tmp_path / "o" / "poses.csv").is_file()
    truth = json.loads((tmp_path / "o" / "truth.json").read_text())
    assert truth["speakers"][0]["label"] == "tone" and truth["duration_s"] == 0.5
    assert main(["sim", "render", str(tmp_path / "nope.toml"), "--out", str(tmp_path)]) == 1
    assert "no such file" in capsys.readouterr().err


def test_planned_trajectory_needs_the_planner_or_uses_it(tmp_path):
    write_sounds(tmp_path)
    body = BAD.replace('kind = "polyline"\nwaypoints = [[-2.0, -1.0], [2.0, -1.0]]',
                       'kind = "planned"\nstart = [-2.0, -1.0, 0.0]\ngoals = [[2.0, -1.0]]')
    scn = Scenario.load(scene(tmp_path, body))
    assert scn.trajectory["kind"] == "planned"
    res = render(scn, cache=False)  # the robot stage plans on the paper room map
    assert res.poses.t[-1] == pytest.approx(scn.duration)
    assert (res.poses.x[0], res.poses.y[0]) == pytest.approx((-2.0, -1.0), abs=0.02)
    from soundmap.sim.render import build_trajectory

    end = build_trajectory(scn).at(np.array([30.0]))[0]  # the plan (1 s of it is rendered)
    assert end[:2] == pytest.approx([2.0, -1.0], abs=0.05)  # reaches the goal
    assert res.poses.x[-1] > -2.0 + 0.1  # and the render drives along it


@pytest.mark.parametrize("name", ["paper-triangulation", "paper-exp4", "paper-exp5",
                                  "paper-mapping"])
def test_builtin_paths_are_drivable(name):
    """Paper VI-A limits (max angular speed 1.3 rad/s, mean 0.4 m/s), >= 0.5 m from walls and
    loudspeakers; and free in the robot stage's paper_room map when that stage is present."""
    from soundmap.sim.render import build_trajectory

    s = Scenario.load(name).with_duration(120 if name == "paper-mapping" else None)
    tr = build_trajectory(s)
    t = np.arange(0, s.duration, 0.05)
    p = tr.at(t)
    omega = np.abs(np.diff(np.unwrap(p[:, 2]))) / 0.05
    speed = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1) / 0.05
    assert omega.max() <= 1.3 and speed.max() <= 0.4 + 1e-6
    assert np.all(9 - np.abs(p[:, 0]) >= 0.5) and np.all(5 - np.abs(p[:, 1]) >= 0.5)
    for sp in s.speakers:
        assert np.hypot(p[:, 0] - sp.position[0], p[:, 1] - sp.position[1]).min() >= 0.5
    from soundmap.robot.maps import OccupancyMap

    grid = OccupancyMap.paper_room()
    ring = 0.3 * np.exp(1j * np.linspace(0, 2 * np.pi, 16, endpoint=False))  # robot radius
    blocked = [(round(x, 2), round(y, 2)) for x, y in p[::10, :2]
               if not all(grid.is_free(x + d.real, y + d.imag) for d in np.append(ring, 0))]
    assert not blocked, f"{name}: path crosses obstacles of paper_room at {blocked[:5]}"


def test_moving_direct_sound_matches_fine_steps(tmp_path):
    """The interpolated direct sound at the default 0.1 m key step equals a 1 cm-step crossfade
    render in the DSBF band (free field), while crossfading at 0.1 m does not (comb notches)."""
    from scipy.signal import butter, sosfilt

    rng = np.random.default_rng(5)
    sf.write(tmp_path / "w.wav", (0.1 * rng.standard_normal(3 * FS)).astype(np.float32), FS)
    body = """
duration = 1.5
[room]
size = [10.0, 8.0, 3.0]
absorption = 0.5
reverb = "ism"
max_order = 0
[array]
name = "circular8"
[noise]
snr_db = inf
sensor_snr_db = inf
[[speakers]]
position = [3.5, 0.5, 1.0]
sound = "w.wav"
[trajectory]
kind = "polyline"
waypoints = [[-3.0, 0.0], [3.0, 0.0]]
speed = 0.8
[render]
pose_step_s = 10.0
"""
    def run(name: str, extra: str) -> np.ndarray:
        return render(Scenario.load(scene(tmp_path, body + extra, name)), cache=False).audio

    ref = run("ref.toml", 'pose_step_m = 0.01\ndirect = "crossfade"\n')
    interp = run("interp.toml", "pose_step_m = 0.1\n")
    xfade = run("xfade.toml", 'pose_step_m = 0.1\ndirect = "crossfade"\n')
    sos = butter(6, [700, 3000], "bandpass", fs=FS, output="sos")

    def err(y):
        r = sosfilt(sos, ref[:, 4000:])
        return float(np.linalg.norm(sosfilt(sos, y[:, 4000:]) - r) / np.linalg.norm(r))

    print(f"moving direct sound, 700-3000 Hz error vs 1 cm steps: interpolated {err(interp):.4f},"
          f" crossfaded at 0.1 m {err(xfade):.4f}")
    assert err(interp) < 0.05 and err(xfade) > 0.3


def test_interpolated_floor_reflection_keeps_static_energy(tmp_path):
    """interpolate_within moves the floor image from the RIRs to the per-sample renderer: the
    output stays the same scene (1 cm-step crossfade reference, DSBF band)."""
    from scipy.signal import butter, sosfilt

    rng = np.random.default_rng(6)
    sf.write(tmp_path / "w.wav", (0.1 * rng.standard_normal(2 * FS)).astype(np.float32), FS)
    body = """
duration = 0.6
[room]
size = [10.0, 8.0, 3.0]
absorption = 0.4
reverb = "ism"
max_order = 1
[array]
name = "circular8"
[noise]
snr_db = inf
sensor_snr_db = inf
[[speakers]]
position = [2.0, 1.0, 1.0]
sound = "w.wav"
[trajectory]
kind = "polyline"
waypoints = [[-2.0, 0.0], [2.0, -1.0]]
speed = 0.8
[render]
pose_step_s = 10.0
"""
    ref = render(Scenario.load(scene(tmp_path, body + 'pose_step_m = 0.01\ndirect = "crossfade"\n',
                                     "r.toml")), cache=False).audio
    extra = "pose_step_m = 0.01\ninterpolate_within = 2.5\n"
    y = render(Scenario.load(scene(tmp_path, body + extra, "y.toml")), cache=False).audio
    sos = butter(6, [700, 3000], "bandpass", fs=FS, output="sos")
    r = sosfilt(sos, ref[:, 2000:])
    err = float(np.linalg.norm(sosfilt(sos, y[:, 2000:]) - r) / np.linalg.norm(r))
    assert err < 0.05


def test_a_render_leaves_nothing_in_the_temp_dir(tmp_path, monkeypatch):
    """Neither a render kept only in memory (no cache, no out_dir) nor a cached or copied one
    leaves its working folder behind: each used to leave the scene's audio in /tmp."""
    write_sounds(tmp_path)
    scn = Scenario.load(scene(tmp_path, STATIC.format(array="circular8")))
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr("tempfile.tempdir", str(tmp))
    mem = render(scn, cache=False)
    assert mem.out_dir is None and mem.audio.shape == (8, int(1.2 * FS))
    assert mem.poses.t.size > 0 and mem.truth["speakers"]
    kept = render(scn, out_dir=tmp_path / "out", cache=False)
    cached = render(scn)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["audio.wav", "poses.csv",
                                                                     "truth.json"]
    assert cached.out_dir is not None and (cached.out_dir / "audio.wav").is_file()
    np.testing.assert_array_equal(mem.audio, kept.audio)
    np.testing.assert_array_equal(mem.audio, cached.audio)
    assert list(tmp.iterdir()) == []


def _tree_bytes(d: Path) -> int:
    return sum(f.stat().st_size for f in d.rglob("*") if f.is_file())


def seeded(d: Path, seed: int) -> Scenario:
    return Scenario.load(scene(d, f"seed = {seed}\n" + STATIC.format(array="circular8"),
                               f"seed{seed}.toml"))


def test_the_cache_is_bounded_least_recently_used_first(tmp_path, monkeypatch):
    """Storing an entry evicts the least recently used complete entries until they fit
    $SOUNDMAP_SIM_CACHE_MAX_GB; a hit counts as a use; the entry just written, a writer's temp
    folder and whatever the cache did not write stay (the cache used to grow without bound)."""
    write_sounds(tmp_path)
    root = tmp_path / "cache"
    scns = [seeded(tmp_path, s) for s in (1, 2, 3)]
    a = render(scns[0])
    assert a.out_dir is not None and a.out_dir.parent == root
    entry_a = a.out_dir
    size = _tree_bytes(entry_a)
    monkeypatch.setenv("SOUNDMAP_SIM_CACHE_MAX_GB", repr(2.5 * size / 1e9))  # two entries fit
    # Not the cache's, and older than any entry: were they counted, the bound would evict
    # every entry; were they taken for entries, they would go first.
    notes = root / "notes.txt"
    notes.write_bytes(b"x" * (3 * size))
    no_truth = root / ("0" * 24)  # a key's name but no truth.json
    no_truth.mkdir()
    (no_truth / "audio.wav").write_bytes(b"x")
    mine = root / "mine"  # an entry's files under a name that is no key
    shutil.copytree(entry_a, mine)
    writer = root / f".{'1' * 24}.123.456"  # a concurrent writer's temp folder
    shutil.copytree(entry_a, writer)
    for p in (notes, no_truth, mine, writer):
        os.utime(p, (1e9, 1e9))
    b = render(scns[1])
    assert b.out_dir is not None and b.out_dir.parent == root and b.out_dir != entry_a
    assert entry_a.is_dir() and b.out_dir.is_dir()
    truth_mtime = (entry_a / "truth.json").stat().st_mtime_ns
    hit = render(scns[0])  # a hit: A is used now, so B is the least recently used
    assert hit.out_dir == entry_a and hit.truth == a.truth
    assert (entry_a / "truth.json").stat().st_mtime_ns == truth_mtime  # not rendered again
    c = render(scns[2])
    assert c.out_dir is not None and c.out_dir.parent == root
    assert not b.out_dir.exists()
    assert entry_a.is_dir() and c.out_dir.is_dir()
    assert sorted(p.name for p in root.iterdir()) == sorted(
        [entry_a.name, c.out_dir.name, notes.name, no_truth.name, mine.name, writer.name])
    assert notes.stat().st_size == 3 * size and (no_truth / "audio.wav").is_file()
    assert _tree_bytes(mine) == _tree_bytes(writer) == size
    assert _tree_bytes(entry_a) + _tree_bytes(c.out_dir) <= 2.5 * size
    np.testing.assert_array_equal(render(scns[0]).audio, a.audio)


@pytest.mark.parametrize("value", ["abc", "0", "-2", "nan", "inf", "4GB"])
def test_a_bad_cache_bound_is_an_input_error(tmp_path, monkeypatch, value):
    """SOUNDMAP_SIM_CACHE_MAX_GB must be a positive number of gigabytes; anything else is
    refused before rendering, with the variable's name and what to set it to."""
    write_sounds(tmp_path)
    monkeypatch.setenv("SOUNDMAP_SIM_CACHE_MAX_GB", value)
    with pytest.raises(InputError, match="SOUNDMAP_SIM_CACHE_MAX_GB must be a positive number "
                                         "of gigabytes") as err:
        render(seeded(tmp_path, 1))
    assert f'(got "{value}")' in str(err.value) and "set it to" in str(err.value)
    assert not (tmp_path / "cache").exists()


def test_a_hit_evicted_before_it_loads_renders_afresh(tmp_path, monkeypatch):
    """An entry another process evicts between render()'s check and its load is rendered
    afresh (the load of the vanished entry used to fail)."""
    write_sounds(tmp_path)
    scn = seeded(tmp_path, 1)
    first = render(scn)
    assert first.out_dir is not None
    mod = importlib.import_module("soundmap.sim.render")
    real_load = mod._load
    evicted: list[Path] = []

    def load_after_eviction(d: Path):
        if not evicted:  # the hit's load: another process evicts the entry just before
            evicted.append(d)
            doomed = d.parent / f".evict-{d.name}.1.1"
            os.rename(d, doomed)
            shutil.rmtree(doomed)
        return real_load(d)

    monkeypatch.setattr(mod, "_load", load_after_eviction)
    again = render(scn)
    assert evicted == [first.out_dir]
    np.testing.assert_array_equal(again.audio, first.audio)
    assert again.out_dir == first.out_dir and (first.out_dir / "truth.json").is_file()
