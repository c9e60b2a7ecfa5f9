"""Long recordings (issue #12): audio read in blocks and rows written as they are made give the
same files as the in-memory run; level checks of the audio."""

import numpy as np
import pytest

from soundmap import Config, InputError
from soundmap.io import ArrayGeometry, write_audio
from soundmap.io.audio import Audio, AudioStream, open_audio
from soundmap.pipeline import GivenPoses, Pipeline
from soundmap.runner import load_models, run_pipeline

FILES = ("map.json", "estimates.csv", "observations.csv", "poses.csv")


@pytest.fixture(scope="module")
def exp5(tmp_path_factory):
    """4 s of the paper's exp5 scene (two talkers), rendered by the simulator."""
    from soundmap.sim import Scenario, render

    return render(Scenario.load("paper-exp5"), out_dir=tmp_path_factory.mktemp("exp5"),
                  duration=4.0)


def test_streamed_run_writes_the_in_memory_run_files(exp5, tmp_path):
    cfg = Config()
    geo = ArrayGeometry.load("soundmap32")
    models = load_models(None, cfg)
    mem = run_pipeline(geo, models, GivenPoses(exp5.poses), Audio(exp5.audio, 16000), cfg)
    mem.write(tmp_path / "memory")
    assert len(mem.estimates) > 100 and len(mem.observations) > 100

    stream = open_audio(exp5.out_dir / "audio.wav", channels=geo.size)
    assert isinstance(stream, AudioStream) and stream.frames == exp5.audio.shape[1]
    rec = run_pipeline(geo, models, GivenPoses(exp5.poses), stream, cfg, out=tmp_path / "stream")
    # Nothing per frame is kept in memory: it went to the files.
    assert rec.estimates == [] and rec.observations == [] and rec.frame_times == []
    rec.write(tmp_path / "stream")
    for name in FILES:
        assert (tmp_path / "stream" / name).read_bytes() == \
            (tmp_path / "memory" / name).read_bytes(), name

    # Blocks of any length (not a multiple of the hop) give the same frames.
    odd = Pipeline(geo, models, GivenPoses(exp5.poses), cfg).run_blocks(
        np.array_split(exp5.audio, 37, axis=1))
    assert odd.estimates == mem.estimates and odd.observations == mem.observations
    assert odd.final_map == mem.final_map


def test_stream_refuses_what_read_audio_refuses(tmp_path):
    sig = np.zeros((4, 4000), np.float32)
    sig[:, ::7] = 0.1
    write_audio(tmp_path / "a.wav", sig, 16000)
    with pytest.raises(InputError, match="4 channels but the array has 32"):
        open_audio(tmp_path / "a.wav", channels=32)
    write_audio(tmp_path / "b.wav", sig, 8000)
    with pytest.raises(InputError, match="8000 Hz.*--resample"):
        open_audio(tmp_path / "b.wav", channels=4)
    assert isinstance(open_audio(tmp_path / "b.wav", channels=4, resample=True), Audio)
    bad = sig.copy()
    bad[2, 3000] = np.nan
    import soundfile as sf

    sf.write(str(tmp_path / "nan.wav"), bad.T, 16000, subtype="FLOAT")
    s = open_audio(tmp_path / "nan.wav", channels=4)
    with pytest.raises(InputError, match=r"channel 2, sample 3000, t = 0\.188 s"):
        for _ in s.blocks(1000):
            pass
    (tmp_path / "empty.wav").write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        open_audio(tmp_path / "empty.wav", channels=4)


def test_levels_refuse_silence_and_warn_of_clipping_and_scale():
    from soundmap.io.audio import AudioLevels

    quiet = AudioLevels()
    quiet.add(np.zeros((4, 1000), np.float32))
    with pytest.raises(InputError, match="all zeros"):
        quiet.check("the recording")

    clipped = AudioLevels()
    x = np.full((4, 1000), 0.2, np.float32)
    x[:, :50] = 1.0  # 5 % of the samples at full scale
    clipped.add(x)
    (msg,) = clipped.check("the recording")
    assert "5.0 % of the samples are at full scale" in msg

    fine = AudioLevels()
    x[:, :50] = 0.5
    fine.add(x)
    assert fine.check("the recording") == []

    loud = AudioLevels()
    loud.add(x * 3000.0)
    assert any("far beyond full scale" in m for m in loud.check("the recording"))
    faint = AudioLevels()
    faint.add(x * 1e-5)
    assert any("dBFS" in m for m in faint.check("the recording"))
