import numpy as np
import pytest

from soundmap import _core
from soundmap.io import ArrayGeometry


def test_stft_matches_numpy(rng):
    stft = _core.Stft(3)
    x = rng.standard_normal((3, 1024)).astype(np.float32)
    got = stft.forward(x)
    ref = np.fft.rfft(x * stft.window[None, :].astype(np.float64), axis=1)
    assert got.shape == (3, 513) and got.dtype == np.complex64
    assert np.allclose(got, ref, rtol=1e-4, atol=1e-3)
    with pytest.raises(ValueError, match="expects 3 x 1024"):
        stft.forward(np.zeros((2, 1024), np.float32))


def test_core_geometry_matches_python():
    g = ArrayGeometry.load("planar16")
    c = g.to_core()
    assert c.size == 16
    assert c.horizontal_radius() == pytest.approx(np.hypot(0.12, 0.12))
