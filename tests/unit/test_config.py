"""Config: defaults from Table 1, file loading, and errors naming the file and the field."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from schemas.config import Config, G, load_config
from schemas.errors import ConfigError


def test_table1_defaults() -> None:
    c = Config()
    assert (c.robot.inertia, c.robot.mass0, c.robot.body_radius) == (0.056, 5.4, 0.11)
    assert (c.robot.half_track, c.robot.wheel_radius) == (0.17, 0.029)
    r = c.reference
    assert (r.c_phi, r.c_v, r.alpha, r.beta, r.n, r.m) == (3.0, 10.0, 4.0, 10.0, 4, 2)


def test_accel_limit_is_eq19() -> None:
    c = Config()
    tip = G / math.tan(math.radians(75.0))
    assert c.accel_limit == pytest.approx(min(0.6 * G, tip))
    assert c.accel_limit == pytest.approx(2.6286, abs=1e-4)


def test_full_sticks_can_tip_the_object() -> None:
    # DESIGN §4: full sticks from rest with M0 must accelerate harder than g cot δ.
    c = Config()
    assert 2 * c.reference.stick_force / c.robot.mass0 > c.object.tip_accel


@pytest.mark.parametrize("suffix", [".toml", ".yaml"])
def test_partial_file_overrides(tmp_path: Path, suffix: str) -> None:
    p = tmp_path / f"c{suffix}"
    if suffix == ".toml":
        p.write_text("[reference]\nc_phi = 4.5\n[object]\ndelta_deg = 70\n")
    else:
        p.write_text("reference:\n  c_phi: 4.5\nobject:\n  delta_deg: 70\n")
    c = load_config(p)
    assert c.reference.c_phi == 4.5
    assert c.object.delta_deg == 70
    assert c.robot.inertia == 0.056


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("[reference]\nc_phi = -1\n", "reference.c_phi"),
        ("[reference]\nbogus = 1\n", "reference.bogus"),
        ("[nothing]\nx = 1\n", "nothing"),
        ("[reference]\nc_phi = nan\n", "reference.c_phi"),
        ("[reference]\nc_phi = inf\n", "reference.c_phi"),
        ("[reference]\nsensor_angles_deg = [40.0]\n", "reference"),
        ("[reference]\nsensor_angles_deg = [40.0, 95.0]\n", "reference"),
        ("[object]\ndelta_deg = 90\n", "object.delta_deg"),
        ("[sensors]\nrange_min = 0.5\n", "sensors"),
        ("[plant]\nencoder_ppr = 0\n", "plant.encoder_ppr"),
        ("reference = 3\n", "reference"),
        ("this is = = not toml", "<syntax>"),
    ],
)
def test_bad_toml_names_file_and_field(tmp_path: Path, text: str, field: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(p)
    assert err.value.field == field
    assert str(p) in str(err.value)


def test_bad_yaml(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("reference: [1, 2\n")
    with pytest.raises(ConfigError) as err:
        load_config(p)
    assert err.value.field == "<syntax>"
    p.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError) as err:
        load_config(p)
    assert err.value.field == "<root>"


def test_missing_and_unknown_format(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "absent.toml")
    p = tmp_path / "c.ini"
    p.write_text("x")
    with pytest.raises(ConfigError, match="unknown format"):
        load_config(p)


def test_defaults_when_no_file() -> None:
    assert load_config(None) == Config()
