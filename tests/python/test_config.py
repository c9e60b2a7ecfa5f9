import json

import pytest

from soundmap import Config, InputError


def test_defaults_are_the_papers():
    c = Config()
    assert (c.frontend.frame_length, c.frontend.hop_length, c.frontend.sample_rate) == (
        1024, 512, 16000)
    assert (c.frontend.f_min, c.frontend.f_max) == (700.0, 3000.0)
    assert c.pcms.clusters == 15
    assert c.triangulation.window == 2.0


@pytest.mark.parametrize("suffix", [".toml", ".yaml", ".json"])
def test_load_formats(tmp_path, suffix):
    p = tmp_path / f"c{suffix}"
    if suffix == ".toml":
        p.write_text("[tracking]\nepsilon = 5\n[frontend]\nmax_sources = 3\n")
    elif suffix == ".yaml":
        p.write_text("tracking:\n  epsilon: 5\nfrontend:\n  max_sources: 3\n")
    else:
        p.write_text(json.dumps({"tracking": {"epsilon": 5}, "frontend": {"max_sources": 3}}))
    c = Config.load(p)
    assert c.tracking.epsilon == 5.0 and isinstance(c.tracking.epsilon, float)
    assert c.frontend.max_sources == 3
    assert c.pcms.clusters == 15


def test_unknown_and_mistyped_keys_named(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[tracking]\nepsilonn = 5\n")
    with pytest.raises(InputError, match="tracking.epsilonn"):
        Config.load(p)
    p.write_text("[frontend]\nmax_sources = 'many'\n")
    with pytest.raises(InputError, match="frontend.max_sources' must be an integer"):
        Config.load(p)
    p.write_text("[nosuch]\n")
    with pytest.raises(InputError, match="nosuch"):
        Config.load(p)
