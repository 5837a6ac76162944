"""Scenario presets, validation, TOML round trip and the parameter table."""

import dataclasses
import math
from pathlib import Path

import numpy as np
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
        ({"dt": -1.0}, r"'dt' must be a number in \[0.001, 3600\], got -1.0"),
        ({"dt": 1e-300}, r"'dt' must be a number in \[0.001, 3600\]"),  # return -1.8e299
        ({"area_side": 1e300}, r"'area_side' must be a number in \[10, 100000\]"),  # overflow
        ({"area_side": 10**400}, r"'area_side' .* got an integer of 401 digits"),
        ({"horizon": 10**7}, r"'horizon' must be an integer in \[1, 1000000\]"),
        ({"kappa": float("inf")}, r"'kappa' must be a number in \[0, 1e-20\], got inf"),
        ({"noise": "thermal"}, r"'noise' must be one of 'power', 'psd'"),
        ({"similarity_clip": 1}, r"'similarity_clip' must be true or false"),
        ({"z_min": 200.0}, r"z_min must be below z_max"),
        ({"delta_th": 1.5}, r"'delta_th' must be a number in \[0, 1\]"),
        ({"v_max": float("nan")}, r"'v_max' must be a number in \[0.1, 500\], got nan"),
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


@pytest.mark.parametrize(
    "content,match",
    [
        (b"base = [1]\n", r"'base' must be one of 'calibrated-v1', 'paper-v1', got \[1\]"),
        (b"name = [1]\n", r"'name' must be a string, got \[1\]"),
        (b"\xff\xfe\x00n_mt = 3\n", r"is not UTF-8 text \(byte 0\)"),
        (b"area_side = 1e300\n", r"s.toml': scenario parameter 'area_side' must be a number in"),
        (b"dt = 1e-300\n", r"s.toml': scenario parameter 'dt' must be a number in"),
        (b"n_mt = 1e999\n", r"'n_mt' must be an integer"),
    ],
)
def test_unreadable_files_and_values_name_the_file(tmp_path, content, match):
    """Each a ScenarioError (one line from the CLI) naming the file, never a TypeError,
    UnicodeDecodeError or OverflowError."""
    path = tmp_path / "s.toml"
    path.write_bytes(content)
    with pytest.raises(ScenarioError, match=match) as exc:
        load_scenario(path)
    assert "\n" not in str(exc.value)


def test_a_folder_or_an_empty_name_is_no_scenario(tmp_path):
    (tmp_path / "x.toml").mkdir()
    with pytest.raises(ScenarioError, match=r"x.toml' is a folder, not a TOML file"):
        load_scenario(tmp_path / "x.toml")
    with pytest.raises(ScenarioError, match=r"unknown scenario ''"):
        load_scenario("")


def test_an_override_error_does_not_blame_the_file(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("n_mt = 6\n")
    with pytest.raises(ScenarioError, match=r"^scenario parameter 'dt'"):
        load_scenario(path, dt=0.0)


def test_every_number_has_a_finite_range_holding_both_presets():
    """No parameter is unbounded (dt=1e-300 gave a return of -1.8e299, area_side=1e300
    an OverflowError); both presets lie inside every range."""
    presets = [load_scenario(n) for n in ("calibrated-v1", "paper-v1")]
    for f in FIELDS.values():
        if f.type in (int, float):
            lo, hi = f.metadata["lo"], f.metadata["hi"]
            assert lo is not None and hi is not None and lo < hi, f.name
            assert all(lo <= getattr(p, f.name) <= hi for p in presets), f.name
            assert math.isfinite(lo) and math.isfinite(hi), f.name


def _corner(**ends: str) -> dict[str, float]:
    return {name: FIELDS[name].metadata[end] for name, end in ends.items()}


def test_the_energy_corner_of_the_ranges_stays_finite():
    """Every computing and energy parameter at the end of its range that makes the
    slot's numbers largest: cost and reward finite for every heuristic (no overflow
    inside the ranges)."""
    hi = ("kappa", "c_com", "c_enc", "c_dec", "task_bits_min", "task_bits_max", "p0", "p1",
          "d0", "air_density", "rotor_solidity", "rotor_area", "f_mt", "f_uav", "v_max",
          "mt_speed_mean", "w_latency", "w_energy", "pen_semantic")  # fmt: skip
    lo = ("dt", "v0", "u_tip", "bw_uav", "bw_a2a", "e_batt")
    sc = load_scenario(n_uav=2, n_mt=3, **_corner(**dict.fromkeys(hi, "hi")),
                       **_corner(**dict.fromkeys(lo, "lo")))  # fmt: skip
    state = uavopt.reset(sc, np.random.default_rng(0))
    for name, policy in uavopt.policies.POLICIES.items():
        m = uavopt.evaluate_slot(sc, state, policy(sc, state))
        assert np.isfinite(m.cost) and np.isfinite(m.reward), name


@pytest.mark.parametrize("over", [{"path_loss_exp": 6.0}, {"eta_nlos": 200.0, "eta_unit": "db"},
                                  _corner(carrier_freq="hi", path_loss_exp="hi", area_side="hi",
                                          r_u2m="hi", r_u2u="hi", z_max="hi")])  # fmt: skip
def test_a_dead_link_costs_inf_when_used_and_nothing_when_not(over):
    """Beyond ~280 dB of path loss the uplink rate underflows to 0: a task offloaded
    over it takes inf s, a local task its local latency (it gave 0 · inf = NaN)."""
    sc = load_scenario(**over)
    state = uavopt.reset(sc, np.random.default_rng(0))
    local = uavopt.evaluate_slot(sc, state, uavopt.policies.all_local(sc, state))
    assert np.all(np.isfinite(local.latency)) and np.isfinite(local.cost)
    sent = uavopt.evaluate_slot(sc, state, uavopt.policies.greedy(sc, state))
    assert not np.isnan(sent.cost) and not np.any(np.isnan(sent.latency))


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
