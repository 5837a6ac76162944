"""The horizon lower bound (docs/bounds.md): its optimistic channel dominates the model's
at random positions in the boxes, the flight term is below every propulsion power,
and the bound lies below every achieved episode (heuristics, MPC, the planner)."""

import numpy as np
import pytest

import uavopt
from solvers.horizon_bound import horizon_lower_bound, min_propulsion_power, optimistic_channel
from solvers.planner import PlannerConfig, mpc, plan
from uavopt.channel import channel_state
from uavopt.cost import propulsion_power
from uavopt.rollout import run_episode

PRESETS = ["paper-v1", "calibrated-v1"]


@pytest.mark.parametrize("preset", PRESETS)
def test_min_propulsion_power_is_below_every_speed(preset):
    sc = uavopt.load_scenario(preset)
    v = np.linspace(0.0, sc.v_max, 200_001)
    p = propulsion_power(sc, v)
    low = min_propulsion_power(sc)
    assert low <= p.min() and p.min() - low < 0.1  # [W]


@pytest.mark.parametrize("preset", PRESETS)
def test_optimistic_channel_dominates_the_model_inside_the_boxes(preset):
    """At random UAV positions inside random boxes (any altitude in the range):
    coverage, links and both SINRs never exceed the optimistic channel's."""
    sc = uavopt.load_scenario(preset, n_mt=8)
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(30):
        state = uavopt.reset(sc, rng)
        lo = rng.uniform(0, sc.area_side, (sc.n_uav, 2))
        hi = np.minimum(lo + rng.uniform(0, 300, (sc.n_uav, 2)), sc.area_side)
        opt = optimistic_channel(sc, lo, hi, state.mt_pos)
        for _ in range(20):
            xy = rng.uniform(lo, hi)
            z = rng.uniform(sc.z_min, sc.z_max, (sc.n_uav, 1))
            ch = channel_state(sc, np.concatenate([xy, z], axis=1), state.mt_pos)
            assert np.all(opt.cover | ~ch.cover)
            assert np.all(opt.links | ~ch.links)
            covered = ch.cover
            assert np.all(opt.sinr[covered] >= ch.sinr[covered] * (1 - 1e-12))
            linked = ch.links
            assert np.all(opt.sinr_a2a[linked] >= ch.sinr_a2a[linked] * (1 - 1e-12))
            checked += 1
    assert checked == 600


@pytest.mark.parametrize("preset,n_mt", [("calibrated-v1", 10), ("paper-v1", 14)])
def test_horizon_bound_is_below_every_achieved_episode(preset, n_mt):
    sc = uavopt.load_scenario(preset, n_mt=n_mt)
    horizon = 6
    cfg = PlannerConfig(completion="greedy", max_iter=60, window=4, replan_every=2)
    for seed in (0, 1):
        cost = horizon_lower_bound(sc, seed, horizon)
        ret = horizon_lower_bound(sc, seed, horizon, objective="return", nodes=3)
        assert cost.slot_bounds.shape == (horizon,)
        assert np.all(cost.slot_bounds <= cost.slot_incumbents + 1e-12)
        episodes = [run_episode(sc, pol, seed, horizon).summary
                    for pol in uavopt.policies.POLICIES.values()]  # fmt: skip
        episodes += [plan(sc, seed, horizon, cfg).summary, mpc(sc, seed, horizon, cfg).summary]
        for ep in episodes:
            assert cost.bound <= ep["cost"]
            assert ep["return"] <= -ret.bound
        best = min(ep["cost"] for ep in episodes)
        assert cost.bound > best - 0.25 * abs(best) - 1.0  # not vacuous


def test_horizon_bound_validates_its_arguments():
    sc = uavopt.load_scenario("calibrated-v1")
    with pytest.raises(ValueError, match="objective"):
        horizon_lower_bound(sc, 0, 2, objective="reward")
    with pytest.raises(ValueError, match="nodes"):
        horizon_lower_bound(sc, 0, 2, nodes=0)
