"""Config keys reach their stage or are refused, never silently ignored (issues #12, #14):
[pcms] in a run's config."""

import pytest

from soundmap import Config, InputError
from soundmap.runner import load_models


def test_given_keys_are_the_ones_the_file_set(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[pcms]\nmin_margin = 4.0\n[tracking]\nwindow = 3.0\n")
    assert Config.load(p).given_keys == {"pcms.min_margin", "tracking.window"}
    assert Config().given_keys == frozenset()


def test_run_applies_pcms_decision_keys_and_refuses_training_keys(tmp_path):
    shipped = load_models(None, Config())
    p = tmp_path / "decision.toml"
    p.write_text("[pcms]\nmin_margin = 4.0\nunknown_scale = 1.25\n")
    m = load_models(None, Config.load(p))
    assert (m.config.min_margin, m.config.unknown_scale) == (4.0, 1.25)
    assert (m.config.min_margin, m.config.unknown_scale) != (
        shipped.config.min_margin, shipped.config.unknown_scale)
    # A training key with the models' own value is harmless ...
    same = tmp_path / "same.toml"
    same.write_text(f"[pcms]\nbands = {shipped.config.bands}\n")
    assert load_models(None, Config.load(same)).config == shipped.config
    # ... another value would be ignored by a run: refused, naming the key and both values.
    other = tmp_path / "other.toml"
    other.write_text("[pcms]\nbands = 24\nclusters = 10\n")
    with pytest.raises(InputError, match=r"pcms\.bands = 24 but the models have 32.*"
                       r"pcms\.clusters = 10 but the models have 15.*pcms train --config"):
        load_models(None, Config.load(other))


def test_config_dump_reads_back_to_the_defaults_and_the_same_run(tmp_path, capsys):
    import sys
    from pathlib import Path

    from soundmap.cli import main

    assert main(["config", "dump"]) == 0
    text = capsys.readouterr().out
    assert "[frontend]" in text and "[source_map]" in text and "# [pcms]" in text
    assert "bearing_sigma_deg = 2.0  # Bearing noise" in text  # docs from the C++ header
    dumped = tmp_path / "c.toml"
    dumped.write_text(text)
    cfg = Config.load(dumped)
    assert cfg == Config()
    assert not any(k.startswith("pcms.") for k in cfg.given_keys)
    # The default run and the run with the dumped config write the same files.
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))
    from bad_inputs import make_base, run_args

    make_base(tmp_path / "base")
    d = tmp_path / "base"
    assert main(run_args(d, **{"--out": str(tmp_path / "a")})) == 0
    assert main([*run_args(d, **{"--out": str(tmp_path / "b")}), "--config", str(dumped)]) == 0
    for name in ("map.json", "estimates.csv", "observations.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
