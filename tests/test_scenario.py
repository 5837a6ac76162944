"""Scenario presets, validation, TOML round trip and the parameter table."""

import dataclasses
from pathlib import Path

import pytest

import uavopt
from uavopt import ScenarioError, load_scenario
from uavopt.scenario import FIELDS, parameter_table

ROOT = Path(__file__).resolve().parents[1]


def test_presets_follow_spec_section_11():
    cal, pap = load_scenario("calibrated-v1"), load_scenario("paper-v1")
    assert (cal.interference, cal.noise) == ("orthogonal", "psd")
    assert (pap.interference, pap.noise) == ("coverage", "power")
    differ = {f for f in FIELDS if getattr(cal, f) != getattr(pap, f)}
    assert differ == {"name", "interference", "noise"}
    assert load_scenario() == cal  # calibrated-v1 is the default
    table = dict(
        n_uav=3, n_mt=10, area_side=1000.0, horizon=200, dt=1.0, z_min=60.0, z_max=120.0,
        v_max=50.0, d_min=10.0, carrier_freq=2e9, noise_dbm=-174.0, p_mt=0.1, p_uav=0.5,
        f_mt=1e9, f_uav=5e9, kappa=1e-28, c_com=1000.0, c_enc=500.0, c_dec=200.0,
        delta_th=0.8, abg_g1=0.92, abg_g2=2.08, abg_g3=7.28, abg_g4=0.97, p0=79.86,
        p1=88.63, u_tip=120.0, v0=4.03, air_density=1.225, rotor_area=0.503,
        rotor_solidity=0.05, e_batt=5e5, pen_collision=0.5, pen_boundary=0.5,
        pen_battery=1.0, pen_semantic=2.0, los_a=9.61, los_b=0.16, path_loss_exp=2.3,
        eta_los=1.0, eta_nlos=20.0, r_u2u=500.0, r_u2m=500.0, bw_uav=20e6, d0=0.6,
        bw_a2a=10e6, rho_sem=0.2, recon_ratio=1.0, task_bits_min=2e6, task_bits_max=6e6,
        gm_alpha=0.8, mt_speed_mean=2.0, mt_speed_std=0.5, mt_heading_std=0.3,
        noise_dbm_per_hz=-174.0, eta_unit="linear",
    )  # fmt: skip
    for key, value in table.items():
        assert getattr(pap, key) == value, key
    assert pap.w_latency == pap.w_energy == pap.w_similarity == 1 / 3


def test_overrides_by_documented_names():
    sc = load_scenario("calibrated-v1", n_mt=14)
    assert sc.n_mt == 14 and sc.name == "calibrated-v1+custom"
    assert load_scenario("paper-v1", dt=2).dt == 2.0  # ints accepted for floats


@pytest.mark.parametrize(
    "overrides,match",
    [
        ({"n_mtt": 3}, r"unknown scenario parameter\(s\) 'n_mtt'"),
        ({"n_mt": 2.5}, r"'n_mt' must be an integer"),
        ({"n_mt": 0}, r"'n_mt' must be an integer in \[1, 1024\], got 0"),
        ({"dt": -1.0}, r"'dt' must be a number in \(0.0, inf\)"),
        ({"noise": "thermal"}, r"'noise' must be one of 'power', 'psd'"),
        ({"similarity_clip": 1}, r"'similarity_clip' must be true or false"),
        ({"z_min": 200.0}, r"z_min must be below z_max"),
        ({"delta_th": 1.5}, r"'delta_th' must be a number in \[0.0, 1.0\]"),
        ({"v_max": float("nan")}, r"'v_max' must be finite"),
        ({"d_min": 900.0}, r"'d_min'=900.0 is too large"),
    ],
)
def test_bad_values_name_the_key(overrides, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenario("calibrated-v1", **overrides)


def test_unknown_preset_and_bad_files(tmp_path):
    with pytest.raises(ScenarioError, match="unknown scenario 'nope'"):
        load_scenario("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text("n_mt = [1, 2\n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(bad)
    bad.write_text('base = "paper-v9"\n')
    with pytest.raises(ScenarioError, match="'base' must be one of"):
        load_scenario(bad)
    bad.write_text("[channel]\nn_mt = 3\n")
    with pytest.raises(ScenarioError, match="tables are not allowed"):
        load_scenario(bad)
    bad.write_text("n_mt = 3.0\n")
    with pytest.raises(ScenarioError, match="'n_mt' must be an integer"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "missing.toml")


@pytest.mark.parametrize("name", ["calibrated-v1", "paper-v1"])
def test_dump_loads_back_identically(tmp_path, name):
    sc = load_scenario(name, n_mt=14, eta_unit="db", kappa=3.3e-29)
    path = tmp_path / "s.toml"
    path.write_text(uavopt.dump_scenario(sc))
    assert load_scenario(path) == sc
    plain = load_scenario(name)
    path.write_text(uavopt.dump_scenario(plain))
    assert load_scenario(path) == plain


def test_partial_file_starts_from_its_base(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('base = "paper-v1"\nn_mt = 6\n')
    sc = load_scenario(path)
    assert sc.n_mt == 6 and sc.interference == "coverage" and sc.name == "custom"


def test_scenario_is_frozen():
    sc = load_scenario()
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.n_mt = 3  # type: ignore[misc]


def test_every_field_has_unit_and_doc():
    for f in FIELDS.values():
        assert f.metadata["unit"] and f.metadata["doc"] and f.metadata["spec"], f.name


def test_docs_parameter_table_is_current():
    """docs/parameters.md holds the output of `uavopt scenario table`."""
    doc = (ROOT / "docs" / "parameters.md").read_text()
    assert parameter_table() in doc, "regenerate: uavopt scenario table"
