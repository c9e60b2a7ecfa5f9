import dataclasses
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


def test_unreadable_configs_are_named_not_tracebacks(tmp_path):
    p = tmp_path / "c.toml"
    p.write_bytes(b"[tracking]\nepsilon = 5 # \xff\xfe\n")
    with pytest.raises(InputError, match="not UTF-8"):
        Config.load(p)
    y = tmp_path / "c.yaml"
    y.write_text("tracking:\n  epsilon: [5\n")
    with pytest.raises(InputError, match=r"c\.yaml: cannot parse YAML"):
        Config.load(y)
    j = tmp_path / "c.json"
    j.write_text("{\"tracking\": ")
    with pytest.raises(InputError, match=r"c\.json: cannot parse JSON"):
        Config.load(j)


def test_source_map_section_is_the_cpp_struct(tmp_path):
    from soundmap import _core

    core = _core.SourceMapParams()
    c = Config()
    for f in dataclasses.fields(c.source_map):
        assert getattr(c.source_map, f.name) == getattr(core, f.name)
    p = tmp_path / "c.toml"
    p.write_text("[source_map]\ngate = 2.5\nmin_observations = 10\n")
    c = Config.load(p)
    assert c.source_map.gate == 2.5 and c.source_map.min_observations == 10
    p.write_text("[source_map]\ngates = 2.5\n")
    with pytest.raises(InputError, match="source_map.gates"):
        Config.load(p)
