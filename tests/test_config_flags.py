"""stagegym.config_flags.parse_set: ``--set KEY=VALUE`` pairs typed, checked by the config itself, refused by name."""

from __future__ import annotations

import pytest

from stagegym.config_flags import parse_set
from stagegym.wrappers.teleop import TeleopConfig


def test_values_are_typed_from_json_else_kept_as_strings():
    out = parse_set(TeleopConfig, ["ensemble=3", "lr=1e-3", "lr_schedule=cosine", "max_seconds=null", "channels=[16, 32]"])
    assert out == {"ensemble": 3, "lr": 0.001, "lr_schedule": "cosine", "max_seconds": None, "channels": [16, 32]}
    assert type(out["ensemble"]) is int and parse_set(TeleopConfig, []) == {}
    assert type(parse_set(TeleopConfig, ["lr=1"])["lr"]) is float  # a float field given an integer


def test_bad_pairs_are_refused_by_name():
    with pytest.raises(ValueError, match=r"--set 'ensemble': expected KEY=VALUE"):
        parse_set(TeleopConfig, ["ensemble"])
    with pytest.raises(ValueError, match=r"--set no_such: not a TeleopConfig field; choose from \[.*'ensemble'"):
        parse_set(TeleopConfig, ["no_such=1"])
    with pytest.raises(ValueError, match=r"--set 'ensemble=x': TeleopConfig.ensemble is an integer"):
        parse_set(TeleopConfig, ["ensemble=x"])
    with pytest.raises(ValueError, match=r"--set 'ensemble=2.5': TeleopConfig.ensemble is an integer"):
        parse_set(TeleopConfig, ["ensemble=2.5"])
    with pytest.raises(ValueError, match=r"--set 'lr=fast': TeleopConfig.lr is a number"):
        parse_set(TeleopConfig, ["lr=fast"])
    with pytest.raises(ValueError, match=r"--set seed: not a TeleopConfig field this run leaves open \(the run's own\)"):
        parse_set(TeleopConfig, ["seed=1"], fixed=("seed",), fixed_why="the run's own")


def test_the_config_checks_the_values_validate_included():
    # TeleopConfig checks its ranges in validate(), not on construction: parse_set calls it
    with pytest.raises(ValueError, match=r"--set: TeleopConfig.ensemble must be in \[1, 16\]; got 40"):
        parse_set(TeleopConfig, ["ensemble=40"])
    with pytest.raises(ValueError, match=r"--set: TeleopConfig.lr_schedule must be 'constant' or 'cosine'"):
        parse_set(TeleopConfig, ["lr_schedule=linear"])
