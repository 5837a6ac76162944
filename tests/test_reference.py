"""The vectorised model equals the loop-per-entity reference of SPEC (rtol 1e-9)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import uavopt
from tests import reference as ref
from tests.helpers import random_decision, random_state

RTOL = 1e-9
PRESETS = ["calibrated-v1", "paper-v1"]

# Scenario variations that move the model onto other branches: few or many MTs,
# small coverage radii, the dB reading of η, no similarity clip.
VARIANTS = [
    {},
    {"n_uav": 2, "n_mt": 4, "r_u2m": 300.0, "r_u2u": 400.0},
    {"n_uav": 5, "n_mt": 14, "eta_unit": "db"},
    {"n_uav": 1, "n_mt": 3, "similarity_clip": False, "area_side": 300.0},
]


def _compare_slot(sc, state, dec, metrics):
    want = ref.evaluate(sc, state, dec)
    for key in [
        "latency",
        "mt_energy",
        "uav_energy",
        "fly_energy",
        "comp_energy",
        "task_similarity",
        "similarity",
        "latency_total",
        "energy_total",
        "cost",
        "penalty",
        "reward",
        "uav_pos_next",
        "battery_next",
    ]:
        np.testing.assert_allclose(
            getattr(metrics, key), np.asarray(want[key]), rtol=RTOL, atol=0, err_msg=key
        )
    for name, count in want["violations"].items():
        assert int(metrics.violations[name]) == count, name


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    preset=st.sampled_from(PRESETS),
    variant=st.sampled_from(VARIANTS),
)
def test_evaluate_slot_equals_reference(seed, preset, variant):
    sc = uavopt.load_scenario(preset, **variant)
    rng = np.random.default_rng(seed)
    state = random_state(sc, rng, (3,))
    dec = random_decision(sc, state, rng)
    metrics = uavopt.evaluate_slot(sc, state, dec)
    for b in range(3):
        _compare_slot(sc, state.index(b), dec.index(b), metrics.index(b))


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), preset=st.sampled_from(PRESETS))
def test_channel_equals_reference(seed, preset):
    sc = uavopt.load_scenario(preset, n_uav=4, n_mt=7, r_u2m=400.0, r_u2u=450.0)
    state = random_state(sc, np.random.default_rng(seed))
    ch = uavopt.channel_state(sc, state.uav_pos, state.mt_pos)
    want = ref.channel(sc, state.uav_pos.tolist(), state.mt_pos.tolist())
    for n in range(sc.n_uav):
        for m in range(sc.n_mt):
            assert ch.cover[n, m] == want["cover"][n, m]
            np.testing.assert_allclose(ch.gain[n, m], want["gain"][n, m], rtol=RTOL)
            np.testing.assert_allclose(ch.plos[n, m], want["plos"][n, m], rtol=RTOL)
            np.testing.assert_allclose(ch.sinr[n, m], want["sinr"][n, m], rtol=RTOL)
        for k in range(sc.n_uav):
            if k != n:
                assert ch.links[n, k] == want["links"][n, k]
                np.testing.assert_allclose(ch.sinr_a2a[n, k], want["sinr_a2a"][n, k], rtol=RTOL)


@pytest.mark.parametrize("preset", PRESETS)
def test_served_links_fast_path_equals_full_channel(preset):
    """The orthogonal fast path (used links only) equals gathering the full channel."""
    sc = uavopt.load_scenario(preset, interference="orthogonal")
    rng = np.random.default_rng(5)
    state = random_state(sc, rng, (6,))
    serv = rng.integers(0, sc.n_uav, (6, sc.n_mt))
    exe = np.where(rng.random(serv.shape) < 0.5, rng.integers(0, sc.n_uav, serv.shape), serv)
    got = uavopt.channel.served_links(sc, state.uav_pos, state.mt_pos, serv, exe)
    ch = uavopt.channel_state(sc, state.uav_pos, state.mt_pos)
    b = np.arange(6)[:, None]
    m = np.arange(sc.n_mt)
    np.testing.assert_array_equal(got[0], ch.cover[b, serv, m])
    np.testing.assert_allclose(got[1], ch.sinr[b, serv, m], rtol=1e-12)
    np.testing.assert_array_equal(got[2], ch.links[b, serv, exe])
    np.testing.assert_allclose(got[3], ch.sinr_a2a[b, serv, exe], rtol=1e-12)


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), preset=st.sampled_from(PRESETS))
def test_step_equals_reference(seed, preset):
    """step = evaluate at q(t) + UAV move + Gauss-Markov MTs + new tasks, with the
    random draws in the documented order (w_v, w_h, then the tasks)."""
    sc = uavopt.load_scenario(preset, area_side=200.0, mt_speed_mean=8.0)  # walls often
    rng = np.random.default_rng(seed)
    state = random_state(sc, rng)
    dec = random_decision(sc, state, rng)
    nxt, metrics = uavopt.step(sc, state, dec, np.random.default_rng(seed + 1))
    _compare_slot(sc, state, dec, metrics)
    draws = np.random.default_rng(seed + 1)
    w_v = draws.standard_normal(sc.n_mt)
    w_h = draws.standard_normal(sc.n_mt)
    tasks = draws.uniform(sc.task_bits_min, sc.task_bits_max, sc.n_mt)
    pos, vel, head, mean = ref.move_mts(sc, state, w_v, w_h)
    np.testing.assert_allclose(nxt.mt_pos, pos, rtol=RTOL, atol=1e-9)
    np.testing.assert_allclose(nxt.mt_vel, vel, rtol=RTOL, atol=1e-12)
    np.testing.assert_allclose(nxt.mt_heading, head, rtol=RTOL, atol=1e-12)
    np.testing.assert_allclose(nxt.mt_heading_mean, mean, rtol=RTOL, atol=1e-12)
    np.testing.assert_allclose(nxt.task_bits, tasks, rtol=0)
    np.testing.assert_allclose(nxt.uav_pos, metrics.uav_pos_next, rtol=0)
    assert int(nxt.t) == int(state.t) + 1
    assert np.all((nxt.mt_pos[:, :2] >= 0) & (nxt.mt_pos[:, :2] <= sc.area_side))


def test_batched_step_equals_one_by_one():
    """Batch entries are independent: a (2, 3) batch equals its entries one at a time."""
    sc = uavopt.load_scenario()
    rng = np.random.default_rng(11)
    state = random_state(sc, rng, (2, 3))
    dec = random_decision(sc, state, rng)
    metrics = uavopt.evaluate_slot(sc, state, dec)
    for i in range(2):
        for j in range(3):
            one = uavopt.evaluate_slot(sc, state.index((i, j)), dec.index((i, j)))
            np.testing.assert_allclose(metrics.index((i, j)).latency, one.latency, rtol=1e-13)
            np.testing.assert_allclose(metrics.index((i, j)).reward, one.reward, rtol=1e-13)
