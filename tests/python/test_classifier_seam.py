"""The frame-classifier seam (soundmap.classify): every registered model format loads into an
object the chain can use, and passes one contract on frames it was trained on."""

import numpy as np
import pytest

from soundmap.classify import CLASSIFIER_FORMATS, FrameClassifier, load_classifier, model_format
from soundmap.config import PcmsConfig
from soundmap.pcms import PcmsModelSet, frame_spectra


def _tone(f0: float, seconds: float, rng) -> np.ndarray:
    t = np.arange(int(seconds * 16000)) / 16000
    x = sum(np.sin(2 * np.pi * f0 * k * t) / k for k in (1, 2, 3))
    return (0.3 * x + 0.01 * rng.normal(size=t.size)).astype(np.float32)


TRAINERS = {"soundmap-pcms": lambda clips: PcmsModelSet.train(clips, PcmsConfig(clusters=4))}


def test_every_format_has_a_contract_trainer():
    assert set(CLASSIFIER_FORMATS) == set(TRAINERS)


@pytest.mark.parametrize("fmt", sorted(CLASSIFIER_FORMATS))
def test_registered_classifier_contract(fmt, tmp_path):
    rng = np.random.default_rng(1)
    clips = {"low": [_tone(220.0, 2.0, rng)], "high": [_tone(1100.0, 2.0, rng)]}
    trained = TRAINERS[fmt](clips)
    path = tmp_path / "m.model"
    trained.save(path)
    assert model_format(path) == fmt
    models = load_classifier(path)
    assert isinstance(models, FrameClassifier)
    assert sorted(models.labels) == ["high", "low"]
    for name in ("low", "high"):
        spectra = frame_spectra(_tone(220.0 if name == "low" else 1100.0, 0.5, rng))
        ids = models.identify_batch(spectra)
        dist = models.distances(spectra)
        assert len(ids) == len(spectra) and dist.shape == (len(spectra), len(models.labels))
        assert {i.label for i in ids} <= set(models.labels) | {"unknown"}
        # The nearest model of its own class's frames: the class (distances and labels agree).
        nearest = np.asarray(models.labels)[np.argmin(dist, axis=1)]
        assert np.mean(nearest == name) >= 0.9
        assert np.mean([i.label == name for i in ids]) >= 0.5


def test_a_file_of_no_known_format_goes_to_the_pcms_loader(tmp_path):
    from soundmap import InputError

    bad = tmp_path / "x.pcms"
    bad.write_bytes(b"not an archive")
    assert model_format(bad) is None
    with pytest.raises(InputError, match="x.pcms"):
        load_classifier(bad)
    other = tmp_path / "y.pcms"
    with other.open("wb") as f:  # np.savez(path) would append .npz
        np.savez(f, format=np.array("someone-elses-classifier"))
    assert model_format(other) == "someone-elses-classifier"
    with pytest.raises(InputError, match="someone-elses-classifier"):
        load_classifier(other)
