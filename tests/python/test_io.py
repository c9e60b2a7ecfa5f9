import json

import numpy as np
import pytest
import soundfile as sf

from soundmap import InputError
from soundmap.io import ArrayGeometry, Poses, read_audio, read_poses, write_audio


def test_shipped_arrays_load():
    g = ArrayGeometry.load("circular8")
    assert g.size == 8
    assert np.allclose(np.linalg.norm(g.mics[:, :2], axis=1), 0.1)
    assert ArrayGeometry.load("planar16").size == 16


def test_array_duplicate_and_missing_mics(tmp_path):
    p = tmp_path / "a.json"
    p.write_text(json.dumps({"name": "x", "mics": [[0, 0, 0], [0.1, 0, 0], [0.1, 0, 0]]}))
    with pytest.raises(InputError, match="mics 1 and 2 are at the same position"):
        ArrayGeometry.from_json(p)
    p.write_text(json.dumps({"name": "x"}))
    with pytest.raises(InputError, match="needs a \"mics\" list"):
        ArrayGeometry.from_json(p)
    p.write_text(json.dumps({"name": "x", "mics": [[0, 0, 0], [0.1, 0]]}))
    with pytest.raises(InputError, match=r"mics\[1\] must be \[x, y, z\]"):
        ArrayGeometry.from_json(p)


def test_audio_roundtrip_and_checks(tmp_path, rng):
    x = (0.1 * rng.standard_normal((4, 1600))).astype(np.float32)
    p = tmp_path / "a.wav"
    write_audio(p, x, 16000)
    a = read_audio(p, channels=4)
    assert a.sample_rate == 16000 and a.samples.shape == (4, 1600)
    assert np.allclose(a.samples, x)
    with pytest.raises(InputError, match="4 channels but the array has 32 mics"):
        read_audio(p, channels=32)
    empty = tmp_path / "e.wav"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        read_audio(empty)
    bad = x.copy()
    bad[2, 100] = np.nan
    sf.write(tmp_path / "n.wav", bad.T, 16000, subtype="FLOAT")
    with pytest.raises(InputError, match="channel 2, sample 100"):
        read_audio(tmp_path / "n.wav")
    with pytest.raises(InputError, match="at most 8 channels"):
        write_audio(tmp_path / "b.flac", np.zeros((9, 10)), 16000)


def test_audio_resampled_or_refused(tmp_path):
    t = np.arange(4800) / 48000
    sf.write(tmp_path / "h.wav", np.sin(2 * np.pi * 440 * t), 48000)
    a = read_audio(tmp_path / "h.wav")
    assert a.sample_rate == 16000 and a.samples.shape == (1, 1600)
    with pytest.raises(InputError, match="48000 Hz"):
        read_audio(tmp_path / "h.wav", resample=False)


def test_split_flac_channels_stack(tmp_path, rng):
    x = (0.1 * rng.standard_normal((12, 800))).astype(np.float32)
    write_audio(tmp_path / "a.flac", x[:8], 16000)
    write_audio(tmp_path / "b.flac", x[8:], 16000)
    a = read_audio([tmp_path / "a.flac", tmp_path / "b.flac"], channels=12)
    assert np.allclose(a.samples, x, atol=1e-5)


def test_poses_unsorted_refused_and_interpolated(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("t,x,y,theta\n0,0,0,3.1\n1,1,0,-3.1\n0.5,2,0,0\n")
    with pytest.raises(InputError, match="row 3 .* is not after row 2"):
        read_poses(p)
    p.write_text("t,x,y,theta\n0,0,0,3.1\n1,1,0,-3.1\n")
    poses = read_poses(p)
    q = poses.interpolate(np.array([0.5]))
    assert q[0, 0] == pytest.approx(0.5)
    # Heading crosses +-pi the short way round, not through zero.
    assert abs(abs(q[0, 2]) - np.pi) < 1e-6
    with pytest.raises(InputError, match="poses cover"):
        poses.interpolate(np.array([2.0]))
    with pytest.raises(InputError, match="no rows"):
        Poses(np.array([]), np.array([]), np.array([]), np.array([]))
