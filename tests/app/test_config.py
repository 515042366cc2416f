import dataclasses
import tomllib

import pytest

from app.config import EXAMPLE_CONFIG, SECTIONS, load_config, parse_config, section_class
from tracking.errors import ConfigError


def test_example_parses_and_documents_every_field():
    cfg = load_config(EXAMPLE_CONFIG)
    doc = tomllib.loads(EXAMPLE_CONFIG.read_text())
    for name in SECTIONS:
        cls = section_class(name)
        assert name in doc, f"example config lacks [{name}]"
        for f in dataclasses.fields(cls):
            assert f.name in doc[name], f"example config lacks [{name}] {f.name}"
        # The example states the defaults: parsing it changes nothing.
        assert cfg.sections[name] == cls()


def test_unknown_key_and_section_name_the_key(tmp_path):
    path = tmp_path / "rehabvr.toml"
    path.write_text("[fusion]\nparticels = 10\n")
    with pytest.raises(ConfigError, match=r"rehabvr.toml.*\[fusion\].*'particels'"):
        load_config(path)
    with pytest.raises(ConfigError, match=r"unknown section \[fuson\]"):
        parse_config({"fuson": {}})


def test_wrong_type_names_the_key():
    with pytest.raises(ConfigError, match=r"\[fusion\]\.particles must be an integer"):
        parse_config({"fusion": {"particles": "many"}})
    with pytest.raises(ConfigError, match="must be a number"):
        parse_config({"robot": {"mass": True}})


def test_sections_are_frozen():
    cfg = parse_config({})
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.fusion.particles = 3
