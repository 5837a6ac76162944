"""The position bound (solvers.position_bound): its pieces against brute force, the
bound against the enumerated optimum and against decisions at reachable positions,
and the horizon bound with it below every achieved episode."""

from dataclasses import replace

import numpy as np
import pytest

import uavopt
from solvers.horizon_bound import horizon_lower_bound, uplink_sinr_bound
from solvers.planner import PlannerConfig, mpc
from solvers.position_bound import bandwidth_value, cpu_value, position_slot_bound
from solvers.slot import enumerate_slot, solve_slot
from solvers.slot_problem import flight_energy_term
from uavopt.channel import channel_state
from uavopt.rollout import run_episode

PRESETS = ["paper-v1", "calibrated-v1"]


def test_share_minima_are_at_most_the_brute_force_minimum_and_close():
    rng = np.random.default_rng(0)
    x = np.linspace(1e-6, 1.0, 400_001)
    for _ in range(40):
        a, lam = 10 ** rng.uniform(-6, -1), rng.choice([0.0, 10 ** rng.uniform(-5, -1)])
        brute = float(np.min(a / x + lam * x))
        got = float(bandwidth_value(a, lam))
        assert got <= brute + 1e-15 and brute - got <= 1e-6 * max(1.0, brute)
        c, e = 10 ** rng.uniform(-6, -2), 10 ** rng.uniform(-6, -1)
        brute = float(np.min(c / x + e * x**2 + lam * x))
        got = float(cpu_value(c, e, lam))
        assert got <= brute + 1e-15 and brute - got <= 1e-6 * max(1.0, brute)


@pytest.mark.parametrize("preset", PRESETS)
def test_uplink_sinr_bound_dominates_the_model_in_boxes_of_positions_and_altitudes(preset):
    sc = uavopt.load_scenario(preset, n_mt=8)
    rng = np.random.default_rng(5)
    for _ in range(20):
        state = uavopt.reset(sc, rng)
        mt = state.mt_pos
        lo = rng.uniform(0, sc.area_side, 2)
        hi = np.minimum(lo + rng.uniform(0, 200, 2), sc.area_side)
        z_lo = rng.uniform(sc.z_min, sc.z_max)
        z_hi = rng.uniform(z_lo, sc.z_max)
        gap = np.maximum(np.maximum(lo - mt[:, :2], mt[:, :2] - hi), 0.0)
        reach = np.maximum(np.abs(mt[:, :2] - lo), np.abs(mt[:, :2] - hi))
        cover, sinr = uplink_sinr_bound(sc, np.hypot(*gap.T), np.hypot(*reach.T), z_lo, z_hi)
        for _ in range(30):
            pos = np.tile(np.r_[rng.uniform(lo, hi), rng.uniform(z_lo, z_hi)], (sc.n_uav, 1))
            ch = channel_state(sc, pos, mt)
            assert np.all(cover | ~ch.cover[0])
            assert np.all(sinr[ch.cover[0]] >= ch.sinr[0][ch.cover[0]] * (1 - 1e-12))


@pytest.mark.parametrize("preset", PRESETS)
def test_position_bound_at_fixed_positions_is_below_the_enumerated_optimum(preset):
    """Radius 0: the UAVs stay at their (x, y); the bound holds at any altitude, so
    also at theirs. Enumeration over every pattern, the shares exact."""
    sc = uavopt.load_scenario(preset, n_mt=5)
    rng = np.random.default_rng(11)
    for _ in range(6):
        state = uavopt.reset(sc, rng)
        fly = flight_energy_term(sc, uavopt.policies.hover(sc, state))
        for delta_th in (0.0, sc.delta_th):
            best, _dec, _count = enumerate_slot(replace(sc, delta_th=delta_th), state)
            b = position_slot_bound(sc, state.mt_pos, state.task_bits, state.uav_pos[:, :2],
                                    0.0, delta_th, nodes=400)  # fmt: skip
            assert b.bound <= best - fly + 1e-12


@pytest.mark.parametrize("preset", PRESETS)
def test_position_bound_is_below_decisions_at_every_reachable_position(preset):
    sc = uavopt.load_scenario(preset, n_mt=8)
    rng = np.random.default_rng(2)
    for _ in range(3):
        state = uavopt.reset(sc, rng)
        centre, radius = state.uav_pos[:, :2], rng.uniform(50.0, 600.0)
        b = position_slot_bound(sc, state.mt_pos, state.task_bits, centre, radius,
                                nodes=2000)  # fmt: skip
        for _ in range(8):
            ang, r = rng.uniform(0, 2 * np.pi, sc.n_uav), radius * np.sqrt(rng.uniform(size=3))
            xy = np.clip(centre + r[:, None] * np.c_[np.cos(ang), np.sin(ang)], 0, sc.area_side)
            pos = np.c_[xy, rng.uniform(sc.z_min, sc.z_max, sc.n_uav)]
            st = replace(state, uav_pos=pos)
            fly = flight_energy_term(sc, uavopt.policies.hover(sc, st))
            cost = solve_slot(replace(sc, delta_th=0.0), st).cost - fly
            assert b.bound <= cost + 1e-12


def test_position_bound_is_tighter_than_the_box_bound_on_paper_v1():
    """paper-v1 at M = 14: interference from every covered MT, where the box bound
    grants each MT its best channel over the whole area."""
    sc = uavopt.load_scenario("paper-v1", n_mt=14)
    horizon = 6
    box = horizon_lower_bound(sc, 0, horizon)
    pos = horizon_lower_bound(sc, 0, horizon, position_nodes=1000)
    assert np.all(pos.slot_bounds >= box.slot_bounds)
    assert pos.bound > box.bound + 0.25 * abs(box.bound)
    assert pos.position_nodes == 1000


@pytest.mark.parametrize("preset,n_mt", [("calibrated-v1", 10), ("paper-v1", 14)])
def test_horizon_bound_with_positions_is_below_every_achieved_episode(preset, n_mt):
    sc = uavopt.load_scenario(preset, n_mt=n_mt)
    horizon = 5
    cfg = PlannerConfig(completion="greedy", max_iter=40, window=3, replan_every=2)
    for seed in (0, 1):
        cost = horizon_lower_bound(sc, seed, horizon, position_nodes=500)
        ret = horizon_lower_bound(sc, seed, horizon, objective="return", position_nodes=500)
        episodes = [run_episode(sc, pol, seed, horizon).summary
                    for pol in uavopt.policies.POLICIES.values()]  # fmt: skip
        episodes.append(mpc(sc, seed, horizon, cfg).summary)
        for ep in episodes:
            assert cost.bound <= ep["cost"]
            assert ep["return"] <= -ret.bound


def test_position_bound_validates_its_arguments():
    sc = uavopt.load_scenario("calibrated-v1", n_mt=4)
    state = uavopt.reset(sc, np.random.default_rng(0))
    with pytest.raises(ValueError, match="position_nodes"):
        horizon_lower_bound(sc, 0, 2, position_nodes=-1)
    with pytest.raises(ValueError, match="radius"):
        position_slot_bound(sc, state.mt_pos, state.task_bits, state.uav_pos[:, :2], -1.0)
    lifted = state.mt_pos.copy()
    lifted[0, 2] = 5.0
    with pytest.raises(ValueError, match="on the ground"):
        position_slot_bound(sc, lifted, state.task_bits, state.uav_pos[:, :2], 0.0)
