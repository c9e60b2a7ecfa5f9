"""Acceptance tests of the array front-end (issue 2): pyroomacoustics scenes, 15 dB SNR,
speech-like harmonic sources, single 64-ms frames, the shipped soundmap32 array.

The measured figures are printed (run with -s -n 0 to see them: -n 0 runs in one process)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from frontend_scenes import angle_error, frames, simulate, spread_azimuths
from soundmap import _core
from soundmap.cli import main
from soundmap.config import Config, FrontendConfig
from soundmap.errors import InputError
from soundmap.frontend import Frontend
from soundmap.io import ArrayGeometry, read_audio, write_audio

FRAMES_PER_SCENE = 4
PAPER_ROOM = (10.0, 18.0, 3.0)
WEAK_FOUND_MIN = 0.45  # measured 0.552 (0.344 with the acceptance tests of before issue #15)


@pytest.fixture(scope="module")
def geo() -> ArrayGeometry:
    return ArrayGeometry.load("soundmap32")


@pytest.fixture(scope="module")
def fe(geo) -> Frontend:
    return Frontend(geo)


def run_scenes(fe, geo, rng, n_scenes, make_azimuths, powers=None, **sim):
    """Per frame: (true azimuths, detected azimuths)."""
    out = []
    for _ in range(n_scenes):
        az = make_azimuths()
        sc = simulate(geo, az, powers, rng=rng, **sim)
        fe.reset()  # a new scene: MLF's background level is tracked over one stream's frames
        for f in frames(sc, FRAMES_PER_SCENE):
            r = fe.process(f)
            out.append((az, np.array([d.azimuth_deg for d in r.detections])))
    return out


def hit_rates(results) -> np.ndarray:
    """Fraction of frames in which each source (by index) has a detection within 5 deg."""
    n = len(results[0][0])
    hits = np.zeros(n)
    for az, det in results:
        for i, a in enumerate(az):
            hits[i] += bool(len(det)) and angle_error(det, a).min() <= 5.0
    return hits / len(results)


def test_dsbf_coarse_scan_matches_direct(geo, rng):
    d = _core.Dsbf(geo.to_core())
    x = (rng.standard_normal((32, 513)) + 1j * rng.standard_normal((32, 513))).astype(np.complex64)
    x += 3 * d.point_source(77.0)
    s = d.spectrum(x)
    ref = d.direct_band_power(x)
    assert np.max(np.abs(s.band_power - ref)) / ref.max() < 1e-4
    # Every band scans coarsely (a list `<` would compare only band 0: lexicographic).
    n_dirs = [d.scan_directions(b) for b in range(d.bands)]
    assert all(n < 360 for n in n_dirs), n_dirs


def test_one_source(fe, geo):
    rng = np.random.default_rng(11)
    res = run_scenes(fe, geo, rng, 25, lambda: rng.uniform(0, 360, 1))
    err = np.array([angle_error(det, az[0]).min() if len(det) else 180.0 for az, det in res])
    med, p95 = np.median(err), np.percentile(err, 95)
    print(f"\n[1] one source, {len(err)} frames: median error {med:.2f} deg, p95 {p95:.2f} deg, "
          f"max {err.max():.2f} deg")
    # Measured 0.10 / 0.24 deg (max 0.30). MLF's sub-grid fit is what gets there: peak picking on
    # the 1-degree grid has a uniform 0..0.5 deg rounding error (median 0.25, p95 0.475), so these
    # bounds catch "MLF returns the grid peak" as well as a front-end with no detections (180).
    assert med <= 0.2
    assert p95 <= 0.4


def test_two_sources_equal_power(fe, geo):
    rng = np.random.default_rng(12)
    res = run_scenes(fe, geo, rng, 25, lambda: spread_azimuths(rng, 2, 30.0, 90.0))
    rates = hit_rates(res)
    print(f"\n[2] two equal sources >= 30 deg apart, {len(res)} frames: within 5 deg {rates}")
    assert rates.min() >= 0.95


def test_two_sources_10db_apart(fe, geo):
    rng = np.random.default_rng(13)
    res = run_scenes(fe, geo, rng, 25, lambda: spread_azimuths(rng, 2, 30.0, 90.0),
                     powers=[0.0, -10.0])
    rates = hit_rates(res)
    print(f"\n[2] two sources 10 dB apart, {len(res)} frames: within 5 deg {rates} "
          "(strong, weak)")
    assert rates.min() >= 0.85


def test_two_sources_20deg_apart_report(fe, geo):
    """Not an acceptance threshold in the issue: report the rate and how often a merged peak
    (a detection between the two, > 5 deg from both) is reported."""
    rng = np.random.default_rng(14)
    res = run_scenes(fe, geo, rng, 15, lambda: (rng.uniform(0, 360) + np.array([0, 20])) % 360)
    rates = hit_rates(res)
    merged = 0
    for az, det in res:
        mid = az[0] + 10.0
        merged += any(angle_error(d, mid) < 7.0 and angle_error(d, az).min() > 5.0 for d in det)
    print(f"\n[2] two sources 20 deg apart, {len(res)} frames: within 5 deg {rates}, "
          f"merged-peak frames {merged / len(res):.3f}")
    assert merged / len(res) <= 0.10  # MLF exists to reject these
    # ... and a front-end that rejects by detecting nothing fails here: measured found rates
    # 0.52 / 0.77 (at least one of the two in most frames).
    assert rates.min() >= 0.35 and rates.max() >= 0.6, rates


def test_three_sources(fe, geo):
    rng = np.random.default_rng(15)
    res = run_scenes(fe, geo, rng, 25, lambda: spread_azimuths(rng, 3, 30.0, 120.0))
    rates = hit_rates(res)
    print(f"\n[3] three equal sources >= 30 deg apart, {len(res)} frames: within 5 deg {rates}")
    assert rates.min() >= 0.90


def test_reverberant_spurious(fe, geo):
    rng = np.random.default_rng(16)
    total = spurious = 0
    found = []
    for rt in (0.15, 0.25, 0.35):
        for n_src in (1, 2, 3):
            for _ in range(3):
                az = spread_azimuths(rng, n_src, 40.0, 120.0)
                sc = simulate(geo, az, rng=rng, rt60=rt, room=PAPER_ROOM,
                              distance=rng.uniform(1.5, 3.0))
                fe.reset()
                for f in frames(sc, FRAMES_PER_SCENE):
                    det = [d.azimuth_deg for d in fe.process(f).detections]
                    total += len(det)
                    spurious += sum(angle_error(d, az).min() > 5.0 for d in det)
                    found += [bool(det) and angle_error(det, a).min() <= 5 for a in az]
    rate = spurious / max(total, 1)
    print(f"\n[4] reverberant (RT 0.15-0.35 s, 10 x 18 x 3 m): {total} detections, spurious "
          f"{rate:.3f}; sources found within 5 deg {np.mean(found):.3f}")
    assert rate <= 0.10
    # measured 0.898: a front-end returning no detections has no spurious ones either
    assert np.mean(found) >= 0.80


PRESET = (Path(__file__).resolve().parents[2] / "python/soundmap/data/presets"
          / "background-detection.toml")


def test_weak_source_in_reverberation(geo):
    """Issue #15: a source 12 dB below its neighbour, RT 0.15 s, is found against the background
    level (tracked over each scene's frames), not dropped for being far below the strongest;
    frames with a detection near neither source stay rare."""
    rng = np.random.default_rng(18)
    # the background preset (python/soundmap/data/presets/background-detection.toml) against
    # the default acceptance tests (those of before issue #15)
    preset = Config.load(PRESET).frontend
    assert preset != FrontendConfig()
    fe, old = Frontend(geo, preset), Frontend(geo)
    n = 0
    weak = {"now": 0, "before": 0}
    false = 0
    for _ in range(8):
        az = spread_azimuths(rng, 2, 45.0, 90.0)
        sc = simulate(geo, az, [0.0, -12.0], rng=rng, seconds=1.0, rt60=0.15)
        fe.reset()
        old.reset()
        for f in frames(sc, 24):
            det = np.array([d.azimuth_deg for d in fe.process(f).detections])
            was = np.array([d.azimuth_deg for d in old.process(f).detections])
            n += 1
            weak["now"] += bool(len(det)) and angle_error(det, az[1]).min() <= 5.0
            weak["before"] += bool(len(was)) and angle_error(was, az[1]).min() <= 5.0
            false += bool(len(det)) and bool(np.any(
                (angle_error(det, az[0]) > 5.0) & (angle_error(det, az[1]) > 5.0)))
    print(f"\n[6] weaker at -12 dB, RT 0.15 s, {n} frames: found {weak['now'] / n:.3f} (before "
          f"issue #15 {weak['before'] / n:.3f}), false frames {false / n:.3f}")
    assert weak["now"] / n >= WEAK_FOUND_MIN
    assert weak["now"] >= weak["before"] + 0.15 * n  # the background test, not the old floor
    assert false / n <= 0.05


def test_fbs_sir_gain(fe, geo):
    """SIR of each FBS output (energy over 4 frames of a scene) against the best single mic's
    SIR for that source, in the DSBF band 700-3000 Hz (asserted) and 100-8000 Hz (reported)."""
    rng = np.random.default_rng(17)
    dsbf = _core.Dsbf(geo.to_core())
    stft = fe.stft
    bands = {"700-3000 Hz": slice(45, 193), "100-8000 Hz": slice(7, 513)}
    gains: dict[str, list[float]] = {k: [] for k in bands}
    for _ in range(8):
        az = spread_azimuths(rng, 2, 40.0, 120.0)
        sc = simulate(geo, az, rng=rng, seconds=0.5)
        acc = {k: np.zeros((2, 2)) for k in bands}  # [target i, component j] FBS output energy
        mic = {k: np.zeros((2, 32)) for k in bands}
        fe.reset()
        for n in range(4):
            seg = slice(sc.onset + 512 * n, sc.onset + 512 * n + 1024)
            r = fe.process(sc.samples[:, seg])
            imgs = [stft.forward(np.ascontiguousarray(im[:, seg])) for im in sc.images]
            for i, a in enumerate(az):
                d = [k for k, x in enumerate(r.detections) if angle_error(x.azimuth_deg, a) <= 5]
                assert d, "FBS test needs both sources detected"
                k = d[0]
                mask = np.abs(r.separated[k]) > 0
                assert mask[45:193].mean() >= 0.1, "FBS gave this source (almost) no bins"
                for j, x in enumerate(imgs):
                    y = np.abs(dsbf.enhance(x, [r.detections[k].azimuth_deg])[0] * mask) ** 2
                    for name, band in bands.items():
                        acc[name][i, j] += y[band].sum()
                        mic[name][j] += np.sum(np.abs(x[:, band]) ** 2, axis=1)
        for name in bands:
            for i in range(2):
                sir_out = 10 * np.log10(acc[name][i, i] / acc[name][i, 1 - i])
                sir_mic = 10 * np.log10(np.max(mic[name][i] / mic[name][1 - i]))
                gains[name].append(sir_out - sir_mic)
    for name, g in gains.items():
        g = np.array(g)
        print(f"\n[5] FBS SIR gain over the best single mic, {name}: mean {g.mean():.1f} dB, "
              f"min {g.min():.1f} dB ({len(g)} sources in 8 two-source scenes)")
    # np.min, not min(): the builtin skips a NaN that is not first, and a source that FBS gave
    # no bins has 0/0 = NaN SIR ("FBS gives every bin to one source" passed that way).
    g = np.array(gains["700-3000 Hz"])
    assert np.all(np.isfinite(g)) and g.min() >= 10.0, g


def test_separated_scale_and_overlap_add(fe, geo):
    """A lone source: the FBS spectrum has the scale of the mono signal's Stft at the centre."""
    rng = np.random.default_rng(18)
    sc = simulate(geo, [123.0], rng=rng, snr_db=40.0)
    seg = slice(sc.onset, sc.onset + 1024)
    r = fe.process(sc.samples[:, seg])
    assert len(r.detections) == 1 and r.separated.shape == (1, 513)
    # Reference: the noise-free image, delay-aligned to the array centre (the DSBF output).
    dsbf = _core.Dsbf(geo.to_core())
    ref = dsbf.enhance(fe.stft.forward(np.ascontiguousarray(sc.images[0][:, seg])), [123.0])[0]
    e_out = np.sum(np.abs(r.separated[0][45:193]) ** 2)
    e_ref = np.sum(np.abs(ref[45:193]) ** 2)
    assert 0.7 < e_out / e_ref < 1.3


def test_process_recording_times_and_speed_path(fe, geo):
    rng = np.random.default_rng(19)
    sc = simulate(geo, [10.0, 200.0], rng=rng, seconds=1.0)
    res = fe.process_recording(sc.samples)
    n = (sc.samples.shape[1] - 1024) // 512 + 1
    assert len(res) == n
    assert res[3].t == pytest.approx((512 * 3 + 512) / 16000)
    assert res[3].spectrum.power.shape == (360,) and res[3].spectrum.azimuths[1] == 1.0
    late = [d.azimuth_deg for r in res[5:] for d in r.detections]
    assert np.mean([angle_error(a, [10.0, 200.0]).min() <= 5 for a in late]) > 0.9
    # A recording is a stream of its own: the same as reset() then its frames one by one, even
    # after unrelated frames (a loud one here) raised the tracked background.
    def azimuths(results):
        return [[d.azimuth_deg for d in r.detections] for r in results]

    # The whitened spectrum ignores scale: a reverberant three-source frame raises the level.
    rev = simulate(geo, [0.0, 120.0, 240.0], rng=rng, seconds=0.5, rt60=0.35)
    fe.process(rev.samples[:, rev.onset:rev.onset + 1024])
    after = fe.process(sc.samples[:, -1024:]).background
    assert np.all(after >= res[-1].background) and after[0] > 1.5 * res[-1].background[0]
    assert azimuths(fe.process_recording(sc.samples)) == azimuths(res)
    fe.reset()
    assert azimuths([fe.process(sc.samples[:, 512 * i:512 * i + 1024]) for i in range(n)]) == \
        azimuths(res)


def test_near_field_focus(geo):
    fe = Frontend(geo, FrontendConfig(focus_distance=1.2))
    rng = np.random.default_rng(20)
    sc = simulate(geo, [250.0], rng=rng, distance=1.2)
    r = fe.process(sc.samples[:, sc.onset:sc.onset + 1024])
    assert angle_error(r.detections[0].azimuth_deg, 250.0) <= 2.0


def test_bad_input_errors(fe, geo, tmp_path):
    x = np.zeros((32, 1024), np.float32)
    with pytest.raises(InputError, match="8 channels but array 'soundmap32' has 32 mics"):
        fe.process(np.zeros((8, 1024), np.float32))
    bad = x.copy()
    bad[3, 100] = np.nan
    with pytest.raises(InputError, match="NaN or Inf .* channel 3, sample 100"):
        fe.process(bad)
    with pytest.raises(InputError, match="need at least 1024"):
        fe.process_recording(np.zeros((32, 500), np.float32))
    with pytest.raises(InputError, match="exactly 1024"):
        fe.process(np.zeros((32, 2048), np.float32))
    # Files: empty, truncated, NaN, wrong channel count, bad geometry.
    empty = tmp_path / "empty.wav"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        read_audio(empty, channels=32)
    good = tmp_path / "rec.wav"
    write_audio(good, np.random.default_rng(0).uniform(-0.5, 0.5, (32, 4000)), 16000)
    trunc = tmp_path / "trunc.wav"
    trunc.write_bytes(good.read_bytes()[:200000])
    with pytest.raises(InputError, match="truncated"):
        read_audio(trunc, channels=32)
    with pytest.raises(InputError, match="32 channels but the array has 8 mics"):
        read_audio(good, channels=8)
    nan = tmp_path / "nan.wav"
    y = np.zeros((32, 2000), np.float32)
    y[5, 7] = np.inf
    import soundfile as sf

    sf.write(str(nan), y.T, 16000, subtype="FLOAT")
    with pytest.raises(InputError, match="NaN or Inf"):
        read_audio(nan)
    dup = tmp_path / "dup.json"
    dup.write_text(json.dumps({"name": "d", "mics": [[0, 0, 0], [0.1, 0, 0], [0, 0, 0]]}))
    with pytest.raises(InputError, match="same position"):
        ArrayGeometry.from_json(dup)
    missing = tmp_path / "missing.json"
    missing.write_text(json.dumps({"name": "m", "mics": [[0, 0, 0], [0.1, 0]]}))
    with pytest.raises(InputError, match=r"mics\[1\] must be \[x, y, z\]"):
        ArrayGeometry.from_json(missing)
    nomics = tmp_path / "nomics.json"
    nomics.write_text(json.dumps({"name": "m"}))
    with pytest.raises(InputError, match="needs a \"mics\" list"):
        ArrayGeometry.from_json(nomics)
    # The CLI turns these into one-line errors (exit 1), no traceback.
    assert main(["localize", "--audio", str(good), "--array", "circular8",
                 "--csv", str(tmp_path / "o.csv")]) == 1
    assert main(["localize", "--audio", str(trunc), "--csv", str(tmp_path / "o.csv")]) == 1
    with pytest.raises(InputError, match="azimuth_step_deg must divide 360"):
        Frontend(geo, FrontendConfig(azimuth_step_deg=0.7))


def test_cli_localize(geo, tmp_path):
    rng = np.random.default_rng(21)
    sc = simulate(geo, [45.0, 160.0], rng=rng, seconds=0.8)
    wav = tmp_path / "rec.wav"
    write_audio(wav, sc.samples / np.abs(sc.samples).max() * 0.9, 16000)
    out = tmp_path / "out.csv"
    sep = tmp_path / "sep"
    png = tmp_path / "sp.png"
    assert main(["localize", "--audio", str(wav), "--array", "soundmap32", "--csv", str(out),
                 "--separate", str(sep), "--plot", str(png)]) == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "t,azimuth_deg,power,fit_residual"
    rows = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    assert np.mean([angle_error(a, [45.0, 160.0]).min() <= 5 for a in rows[:, 1]]) > 0.9
    assert rows[0, 0] == pytest.approx(0.032)
    tracks = (sep / "tracks.csv").read_text().splitlines()
    assert len(tracks) >= 3 and len(list(sep.glob("track_*.wav"))) == len(tracks) - 1
    assert png.stat().st_size > 1000


STATIC_PRESET = PRESET.with_name("static-array.toml")


def test_static_array_preset_averages_frames(geo):
    """frontend.spectrum_frames (the static-array preset: 4): MLF on the mean spatial spectrum of
    the last frames finds two equal sources in a reverberant room (RT 0.25 s) more often than
    the same tests on each frame alone, without more false frames."""
    static = Config.load(STATIC_PRESET).frontend
    single = Config.load(PRESET).frontend
    assert static.spectrum_frames == 4 and single.spectrum_frames == 1
    assert dataclasses.replace(static, spectrum_frames=1) == single  # only the averaging differs
    rng = np.random.default_rng(25)
    fes = {"static": Frontend(geo, static), "single": Frontend(geo, single)}
    found = dict.fromkeys(fes, 0)
    false = dict.fromkeys(fes, 0)
    n = 0
    for _ in range(6):
        az = spread_azimuths(rng, 2, 45.0, 90.0)
        sc = simulate(geo, az, [0.0, 0.0], rng=rng, seconds=1.0, rt60=0.25)
        for fe in fes.values():
            fe.reset()
        for f in frames(sc, 24):
            n += 1
            for name, fe in fes.items():
                det = np.array([d.azimuth_deg for d in fe.process(f).detections])
                for a in az:
                    found[name] += bool(len(det)) and angle_error(det, a).min() <= 5.0
                false[name] += bool(len(det)) and bool(np.any(
                    (angle_error(det, az[0]) > 5.0) & (angle_error(det, az[1]) > 5.0)))
    rate = {k: v / (2 * n) for k, v in found.items()}
    print(f"\n[7] two equal sources, RT 0.25 s, {n} frames: found {rate['static']:.3f} with 4 "
          f"frames averaged, {rate['single']:.3f} frame by frame; false frames "
          f"{false['static'] / n:.3f} / {false['single'] / n:.3f}")
    assert rate["static"] >= rate["single"] + 0.08
    assert false["static"] <= false["single"] + 0.01 * n
