"""The study config: schema defaults, --set overrides, ConfigError naming the key, docs."""

from __future__ import annotations

import json

import pytest
from jsonschema import Draft202012Validator

from gcrflow.config import (
    CONFIG_DOC,
    SCHEMA_PATH,
    ConfigError,
    config_doc_table,
    config_markdown,
    load_config,
    schema_keys,
)


def test_schema_is_valid_draft_2020_12_and_every_key_documented():
    schema = json.loads(SCHEMA_PATH.read_text())
    Draft202012Validator.check_schema(schema)
    for key, sub in schema_keys(schema):
        assert sub.get("description"), key
        assert "units" in sub, key
        assert "default" in sub, key


def test_docs_table_is_generated_from_schema():
    assert config_doc_table(CONFIG_DOC.read_text()) == config_markdown()


def test_defaults_and_derived_values():
    c = load_config()
    assert c["seed"] == 0 and c["demo"]["particles"] == 300  # existing keys kept
    assert c["prep"]["stress"] == 1000.0 and c["prep"]["friction_factor"] == 0.95
    assert (c["sample"]["width"], c["sample"]["height"]) == (0.100, 0.200)
    assert c["contact"]["ks"] == c["contact"]["kn"] / 2
    cbr = load_config(overrides=["sample.geometry=cbr", "contact.kn=2e8"])
    assert (cbr["sample"]["width"], cbr["sample"]["height"]) == (0.1524, 0.1164)
    assert cbr["contact"]["kn"] == 2e8 and cbr["contact"]["ks"] == 1e8


@pytest.mark.parametrize("override, key, value", [
    ("prep.stress=-5", "prep.stress", "-5"),
    ("sample.base_diameter=0.01", "sample.base_diameter", "0.01"),
    ("sample.geometry=round", "sample.geometry", "round"),
    ("contact.friction=abc", "contact.friction", "abc"),
    ("prep.target_porosity=.nan", "prep.target_porosity", "nan"),
    ("prep.strss=1000", "prep.strss", ""),
    ("seed=1.5", "seed", "1.5"),
])
def test_bad_key_or_value_names_it(override, key, value):
    with pytest.raises(ConfigError) as info:
        load_config(overrides=[override])
    message = str(info.value)
    assert "config.yaml" in message and key in message and value in message


def test_bad_file(tmp_path):
    bad = tmp_path / "c.yaml"
    bad.write_text("prep:\n  friction_factor: 1.5\n")
    with pytest.raises(ConfigError, match=r"c\.yaml.*prep\.friction_factor = 1\.5"):
        load_config(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.yaml")
