"""Catheter TOML loading (CONVENTIONS.md): happy path, unit conversion, and every error."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cathsense.io import ConfigError, load_config

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "catheter-3d.toml"

GOOD = """
[fiber]
core_angles_deg = [0.0, 120.0, 240.0]
core_radius_um = 35.0
strain_sensitivity = 0.78
grating_count = 39
grating_spacing_mm = 14.0

[tracker]
sensor_s_mm = [0.0, 266.0, 532.0]
"""


def _write(tmp_path, text, name="cat.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_example_config_is_the_3d_stylet_of_the_paper():
    """Ha et al. 2023, III-B: 4 cores, 39 gratings 14 mm apart (532 mm), sensors at 1, 20, 39."""
    cfg = load_config(EXAMPLE)
    assert cfg.fiber.n_cores == 4
    assert cfg.fiber.n_gratings == 39
    assert cfg.fiber.sensed_length_mm == pytest.approx(532.0)
    np.testing.assert_allclose(cfg.tracker.sensor_s_mm, cfg.fiber.grating_s_mm[[0, 19, 38]])
    assert cfg.source == str(EXAMPLE)


def test_units_are_converted(tmp_path):
    cfg = load_config(_write(tmp_path, GOOD))
    np.testing.assert_allclose(cfg.fiber.core_angles_rad, np.deg2rad([0, 120, 240]), atol=1e-15)
    assert cfg.fiber.core_radius_mm == pytest.approx(0.035)  # 35 um
    assert cfg.fiber.strain_sensitivity == 0.78
    np.testing.assert_allclose(cfg.fiber.grating_s_mm, 14.0 * np.arange(39))
    assert cfg.fiber.has_central_core


def test_explicit_grating_positions_and_no_central_core(tmp_path):
    text = """
[fiber]
core_angles_deg = [10, 100, 190, 280]
core_radius_um = 50
strain_sensitivity = 0.8
grating_s_mm = [5.0, 20.0, 40.0]
central_core = false
"""
    cfg = load_config(_write(tmp_path, text))
    np.testing.assert_allclose(cfg.fiber.grating_s_mm, [5, 20, 40])
    assert not cfg.fiber.has_central_core
    assert cfg.fiber.n_cores == 4
    assert cfg.tracker.n_sensors == 0  # [tracker] is optional


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        (
            "core_radius_um = 35.0",
            "core_radius_um = -3",
            r"cat\.toml: key fiber\.core_radius_um: expected a positive number, got -3",
        ),
        (
            "core_radius_um = 35.0",
            'core_radius_um = "35"',
            r"key fiber\.core_radius_um: expected a number, got '35'",
        ),
        (
            "core_radius_um = 35.0",
            "core_radius_um = true",
            r"key fiber\.core_radius_um: expected a number, got True",
        ),
        (
            "core_radius_um = 35.0",
            "core_radius_um = nan",
            r"key fiber\.core_radius_um: expected a finite number, got nan",
        ),
        (
            "strain_sensitivity = 0.78",
            "strain_sensitivity = 0",
            r"key fiber\.strain_sensitivity: expected a positive number, got 0",
        ),
        (
            "core_angles_deg = [0.0, 120.0, 240.0]",
            "core_angles_deg = [0.0, 120.0]",
            r"key fiber\.core_angles_deg: expected a list of at least 3 numbers, got 2",
        ),
        (
            "core_angles_deg = [0.0, 120.0, 240.0]",
            "core_angles_deg = [0.0, 120.0, 360.0]",
            r"key fiber\.core_angles_deg: expected distinct core angles \(modulo 360\)",
        ),
        (
            "core_angles_deg = [0.0, 120.0, 240.0]",
            'core_angles_deg = [0.0, "a", 240.0]',
            r"key fiber\.core_angles_deg: expected a finite number at index 1, got 'a'",
        ),
        (
            "core_angles_deg = [0.0, 120.0, 240.0]",
            "core_angles_deg = 120",
            r"key fiber\.core_angles_deg: expected a list of numbers, got 120",
        ),
        (
            "grating_count = 39",
            "grating_count = 1",
            r"key fiber\.grating_count: expected an integer >= 2, got 1",
        ),
        (
            "grating_count = 39",
            "grating_count = 39.5",
            r"key fiber\.grating_count: expected an integer >= 2, got 39\.5",
        ),
        (
            "grating_spacing_mm = 14.0",
            "grating_spacing_mm = 0.0",
            r"key fiber\.grating_spacing_mm: expected a positive number, got 0\.0",
        ),
        ("grating_count = 39", "", r"key fiber\.grating_count: missing required key"),
        ("strain_sensitivity = 0.78", "", r"key fiber\.strain_sensitivity: missing required key"),
        (
            "grating_count = 39",
            "grating_count = 39\ngrating_s_mm = [0.0, 1.0]",
            r"key fiber\.grating_s_mm: expected either grating_s_mm or grating_count with "
            r"grating_spacing_mm, got both",
        ),
        (
            "core_radius_um = 35.0",
            "core_radius_um = 35.0\ncentral_core = 1",
            r"key fiber\.central_core: expected true or false, got 1",
        ),
        (
            "core_radius_um = 35.0",
            "core_radius_mm = 0.035",
            r"key fiber\.core_radius_mm: unknown key \(did you mean 'core_radius_um'\?\)",
        ),
        (
            "grating_count = 39",
            "grating_cont = 39",
            r"key fiber\.grating_cont: unknown key \(did you mean 'grating_count'\?\)",
        ),
        (
            "sensor_s_mm = [0.0, 266.0, 532.0]",
            "sensor_s_mm = [0.0, 266.0, 600.0]",
            r"key tracker\.sensor_s_mm: expected every sensor within the grating range \[0, 532\] "
            r"mm, got 600 mm at index 2",
        ),
        (
            "sensor_s_mm = [0.0, 266.0, 532.0]",
            "sensor_s_mm = [0.0, 532.0, 266.0]",
            r"key tracker\.sensor_s_mm: expected strictly increasing values, got 266 at index 2 "
            r"after 532",
        ),
        (
            "sensor_s_mm = [0.0, 266.0, 532.0]",
            "sensor_s_mm = []",
            r"key tracker\.sensor_s_mm: expected a list of at least 1 numbers, got 0",
        ),
        (
            "sensor_s_mm = [0.0, 266.0, 532.0]",
            "",
            r"key tracker\.sensor_s_mm: missing required key",
        ),
        (
            "[tracker]",
            "[trackers]",
            r"key trackers: unknown table \[trackers\] \(did you mean 'tracker'\?\)",
        ),
    ],
)
def test_bad_values_name_file_key_expected_and_found(tmp_path, old, new, match):
    assert old in GOOD
    path = _write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(ConfigError, match=match) as info:
        load_config(path)
    assert info.value.path == str(path)
    assert "\n" not in str(info.value)


def test_grating_positions_must_increase(tmp_path):
    text = GOOD.replace(
        "grating_count = 39\ngrating_spacing_mm = 14.0", "grating_s_mm = [0.0, 10.0, 10.0, 30.0]"
    )
    text = text.replace("[0.0, 266.0, 532.0]", "[0.0, 30.0]")
    with pytest.raises(
        ConfigError,
        match=r"key fiber\.grating_s_mm: expected strictly "
        r"increasing values, got 10 at index 2 after 10",
    ):
        load_config(_write(tmp_path, text))


def test_missing_fiber_table(tmp_path):
    with pytest.raises(ConfigError, match=r"cat\.toml: key fiber: missing required table"):
        load_config(_write(tmp_path, "[tracker]\nsensor_s_mm = [0.0]\n"))


def test_table_must_be_a_table(tmp_path):
    with pytest.raises(ConfigError, match=r"key fiber: expected a table \[fiber\], got 3"):
        load_config(_write(tmp_path, "fiber = 3\n"))


def test_syntax_error_names_the_file(tmp_path):
    with pytest.raises(ConfigError, match=r"cat\.toml: expected valid TOML, got a syntax error"):
        load_config(_write(tmp_path, "[fiber\ncore_radius_um = 3"))


def test_missing_file():
    with pytest.raises(FileNotFoundError, match=r"nope\.toml: configuration file not found"):
        load_config("nope.toml")
