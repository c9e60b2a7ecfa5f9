"""One parameter schema (issue #14, acceptance 3): the C++ params structs describe each field
once; the bindings, the config sections, their range checks and `soundmap config dump` come
from that description. (A run with the dumped config writing the default run's files byte for
byte: tests/python/test_config_reaches_stages.py.)"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from soundmap import Config, InputError, _core
from soundmap.config import core_structs, dump_toml, params_of

PARAMS = ("StftParams", "DsbfParams", "MlfParams", "FrontEndParams", "TrackingParams",
          "TriangulationParams", "FusionParams", "LabelVoteParams", "SourceMapParams",
          "BinarizerParams", "DecisionParams", "LaserConfig", "LocalizationConfig",
          "PlanningConfig", "ChainParams")
SCHEMA_KEYS = {"name", "key", "type", "nested", "default", "unit", "doc", "min", "max"}

# Config keys that differ from their C++ member: the public names stay (README config docs).
RENAMED = {
    "triangulation.fuse": True, "triangulation.fusion_interval": 2.0,
    "triangulation.fusion_max_windows": 32, "triangulation.label_min_votes": 2,
    "triangulation.label_vote_ratio": 1.5, "localization.laser_rays": 181,
    "localization.laser_fov_deg": 180.0, "localization.laser_max_range": 20.0,
    "localization.laser_noise_std": 0.01, "localization.laser_outlier_rate": 0.01,
    "frontend.focus_distance": None, "frontend.hop_length": 512,
    "frontend.max_candidates": 16, "frontend.spatial_spectrum": "dsbf", "pcms.bands": 32,
    "pcms.levels_db": (-15.0, -10.0, -5.0, 0.0, 5.0, 10.0, 15.0), "pcms.pitch_levels": (),
    "localization.rate_hz": 10.0, "pcms.clusters": 15,
}


@pytest.mark.parametrize("name", PARAMS)
def test_every_bound_field_is_described_once(name: str) -> None:
    cls = getattr(_core, name)
    schema = cls.schema
    names = [e["name"] for e in schema]
    assert len(names) == len(set(names))
    assert all(set(e) == SCHEMA_KEYS and e["doc"] for e in schema), name
    inst = cls()
    bound = {n for n in dir(inst) if not n.startswith("_") and n != "schema"}
    assert bound == set(names)  # every read-write attribute comes from the description
    for e in schema:
        if not e["nested"]:
            assert getattr(inst, e["name"]) == e["default"]
        if e["min"] is not None and e["max"] is not None:
            assert e["min"] <= e["max"]


def test_sections_keep_their_public_keys() -> None:
    c = Config()
    for dotted, want in RENAMED.items():
        section, key = dotted.split(".")
        got = getattr(getattr(c, section), key)
        assert got == want and type(got) is type(want), dotted
    # the C++ defaults are the section defaults, renamed and nested keys included
    tri = core_structs(c.triangulation)
    assert tri["FusionParams"].enabled is True and tri["LabelVoteParams"].min_votes == 2
    loc = core_structs(c.localization)["LocalizationConfig"]
    assert loc.laser.rays == 181
    for section in ("frontend", "tracking", "triangulation", "source_map", "localization",
                    "planning", "pcms"):
        sec = getattr(c, section)
        for key, p in params_of(sec).items():
            if getattr(sec, key) is None:
                continue
            obj = core_structs(sec)[p.core]
            for member in p.path:
                obj = getattr(obj, member)
            v = getattr(sec, key)
            assert (list(v) if isinstance(v, tuple) else v) == obj, f"{section}.{key}"


def test_a_copy_reaches_the_cpp_struct() -> None:
    c = Config.from_dict({"triangulation": {"fuse": False, "label_min_votes": 3},
                          "localization": {"laser_rays": 91},
                          "frontend": {"focus_distance": 1.5, "max_sources": 2}})
    tri = core_structs(c.triangulation)
    assert tri["FusionParams"].enabled is False and tri["LabelVoteParams"].min_votes == 3
    assert core_structs(c.localization)["LocalizationConfig"].laser.rays == 91
    fe = core_structs(c.frontend)["FrontEndParams"]
    assert fe.dsbf.focus_distance == 1.5 and fe.mlf.max_sources == 2
    assert core_structs(Config().frontend)["FrontEndParams"].dsbf.focus_distance == 0.0


@pytest.mark.parametrize("section,key,value,expect", [
    ("triangulation", "trim", 2.0, "triangulation.trim = 2.0 is outside its allowed range 0..1"),
    ("frontend", "whitening", -0.5, "frontend.whitening = -0.5 is outside its allowed range 0..1"),
    ("tracking", "epsilon", -1.0, r"tracking.epsilon = -1.0 is outside its allowed range >= 0 "
                                  "deg/s"),
    ("localization", "laser_outlier_rate", 1.5,
     "localization.laser_outlier_rate = 1.5 is outside its allowed range 0..1"),
    ("source_map", "min_probability", 2.0, "source_map.min_probability = 2.0 is outside"),
    ("pcms", "probability_floor", 0.7, r"pcms.probability_floor = 0.7 is outside its allowed "
                                       r"range 0..0.5"),
    ("planning", "spin_threshold_deg", 400.0,
     "planning.spin_threshold_deg = 400.0 is outside its allowed range 0..360 deg"),
])
def test_out_of_range_names_the_key_and_range(tmp_path: Path, section: str, key: str,
                                              value: float, expect: str) -> None:
    p = tmp_path / "c.toml"
    p.write_text(f"[{section}]\n{key} = {value}\n")
    with pytest.raises(InputError, match=expect):
        Config.load(p)


def test_limits_still_hold_first(tmp_path: Path) -> None:
    """A sizing key past soundmap.limits' bound keeps its limit message."""
    p = tmp_path / "c.toml"
    p.write_text("[triangulation]\nmax_bearings = 100000\n")
    with pytest.raises(InputError, match="outside soundmap's limit"):
        Config.load(p)


def test_dump_documents_every_key_and_loads_back(tmp_path: Path) -> None:
    text = dump_toml()
    p = tmp_path / "c.toml"
    p.write_text(text)
    assert Config.load(p) == Config()
    c = Config()
    for f in dataclasses.fields(c):
        for key in (sf.name for sf in dataclasses.fields(getattr(c, f.name))):
            assert f"{key} = " in text, f"{f.name}.{key}"
    assert "epsilon = 150.0  # eq. (2) label weight" in text
    assert "[>= 0 deg/s]" in text and "[0..1]" in text
    assert "# focus_distance = (unset" in text
    changed = Config.from_dict({"tracking": {"epsilon": 120.0},
                                "frontend": {"focus_distance": 2.0}})
    p.write_text(dump_toml(changed))
    assert Config.load(p) == changed
