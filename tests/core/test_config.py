"""Configuration: the paper's values are the defaults, and bad overrides are refused by key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from workbench.core.config import TABLE_I, Config, config_from_dict, load_config
from workbench.core.errors import ConfigError


def test_defaults_are_the_papers_tables() -> None:
    cfg = Config()
    v = cfg.vehicle
    assert (v.mass_kg, v.gauge_m, v.body_width_m, v.chassis_length_m) == (450, 1.0, 1.25, 1.2)
    assert (v.track_contact_length_m, v.track_height_m, v.v_max_mps, v.max_climb_deg) == (0.881, 0.331, 2.8, 30)
    assert cfg.soil.cohesion_pa == pytest.approx(1040.0)
    assert cfg.soil.friction_angle_deg == 28
    assert cfg.soil.shear_modulus_m == pytest.approx(0.025)
    assert cfg.soil.stiffness_n_per_m3 == pytest.approx(4.7613e5)
    assert cfg.expert.trigger_distance_m == 1.5 and cfg.expert.safety_margin_m == 0.2
    assert round(cfg.drive_wheel_radius_m, 4) == 0.1636
    assert v.paper_track_width_m == pytest.approx(3.25)
    assert v.kinematic_track_width_m == pytest.approx(3.25)


def test_table_i_centre_speed_is_the_mean_of_the_tracks() -> None:
    assert len(TABLE_I) == 15
    for row in TABLE_I:
        assert row.omega_o == pytest.approx(0.5 * (row.omega_l + row.omega_r), abs=1e-9)
        assert (row.theta_m_deg < 0) == (row.omega_l > row.omega_r)  # right turns speed up the left track


def test_toml_overrides_any_value(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text(
        '[vehicle]\nmass_kg = 500\neffective_track_width_m = 1.15\n[sensors.sonar.c]\nmax_range_m = 4.0\n[stability]\nslope_factor = "literal"\n'
    )
    cfg = load_config(f)
    assert cfg.vehicle.mass_kg == 500.0
    assert cfg.vehicle.kinematic_track_width_m == 1.15
    assert cfg.sensors.sonar.c.max_range_m == 4.0
    assert cfg.sensors.sonar.a.max_range_m == 5.0
    assert cfg.stability.slope_factor == "literal"
    assert cfg.digest() != Config().digest()


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"vehicle": {"mas_kg": 3}}, "vehicle.mas_kg"),
        ({"vehicle": {"mass_kg": -3}}, "mass_kg"),
        ({"vehicle": {"mass_kg": "heavy"}}, "vehicle.mass_kg"),
        ({"stability": {"weights": [0.5, 0.5, 0.5, 0, 0, 0]}}, "weights"),
        ({"stability": {"weights": [0.5, 0.5]}}, "stability.weights"),
        ({"sensors": {"sonar": {"a": {"min_range_m": 9.0}}}}, "min_range_m"),
        ({"expert": {"derate_factor": 2.0}}, "derate_factor"),
        ({"vehicle": 3}, "vehicle"),
        ({"nonsense": {}}, "nonsense"),
    ],
)
def test_bad_values_are_rejected_naming_the_key(table: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        config_from_dict(table)
    assert key in str(err.value)
    assert "\n" not in str(err.value)


def test_invalid_toml_names_the_file(tmp_path: Path) -> None:
    f = tmp_path / "broken.toml"
    f.write_text("[vehicle\nmass_kg = 1\n")
    with pytest.raises(ConfigError, match=r"broken\.toml"):
        load_config(f)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")


def test_to_dict_holds_the_derived_values() -> None:
    d = Config().to_dict()
    assert math.isclose(d["derived"]["dse_critical"], 7.26)
    assert math.isclose(d["derived"]["drive_wheel_radius_m"], 0.9 / 5.5)
