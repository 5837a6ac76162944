"""Edge cases give finite, documented results."""

import numpy as np
import pytest

import uavopt
from uavopt import State, policies


def _state(sc, uav, mt):
    uav, mt = np.asarray(uav, float), np.asarray(mt, float)
    return State(
        uav_pos=uav,
        mt_pos=mt,
        mt_vel=np.full(len(mt), 2.0),
        mt_heading=np.zeros(len(mt)),
        mt_heading_mean=np.zeros(len(mt)),
        task_bits=np.full(len(mt), 4e6),
        battery=np.full(len(uav), sc.e_batt),
        t=np.array(0),
    )


def test_mt_right_below_a_uav():
    """d = z: elevation 90°, P_LoS close to 1, finite gain, SINR, δ and latency."""
    sc = uavopt.load_scenario(n_uav=1, n_mt=1)
    state = _state(sc, [[500, 500, 60]], [[500, 500, 0]])
    ch = uavopt.channel_state(sc, state.uav_pos, state.mt_pos)
    assert ch.d_mt[0, 0] == 60.0
    np.testing.assert_allclose(uavopt.channel.elevation_deg(60.0, ch.d_mt[0, 0]), 90.0, rtol=1e-15)
    assert 0.99 < ch.plos[0, 0] < 1
    m = uavopt.evaluate_slot(sc, state, policies.greedy(sc, state))
    assert np.isfinite(m.latency).all() and np.isfinite(m.cost)
    assert 0 < m.similarity <= sc.abg_g1


def test_no_mt_covered():
    """Nobody in range: greedy keeps every task local, δ(t) = 0, semantic penalty."""
    sc = uavopt.load_scenario(n_uav=2, n_mt=3, r_u2m=50.0)
    state = _state(sc, [[100, 100, 60], [150, 100, 60]], [[900, 900, 0]] * 3)
    dec = policies.greedy(sc, state)
    assert (dec.offload == -1).all()
    m = uavopt.evaluate_slot(sc, state, dec)
    assert m.similarity == 0 and m.violations["semantic"] == 1
    assert np.isfinite(m.cost) and m.penalty == sc.pen_semantic


def test_all_tasks_local():
    """L = u C_com / f_m, E = κ f_m² u C_com, no computing energy on the UAVs."""
    sc = uavopt.load_scenario()
    state = uavopt.reset(sc, np.random.default_rng(0))
    m = uavopt.evaluate_slot(sc, state, policies.all_local(sc, state))
    np.testing.assert_allclose(m.latency, state.task_bits * 1000 / 1e9)
    np.testing.assert_allclose(m.mt_energy, 1e-28 * 1e18 * 1000 * state.task_bits)
    assert (m.comp_energy == 0).all()
    np.testing.assert_allclose(m.fly_energy, 79.86 + 88.63)


def test_uav_at_the_box_edge():
    """On the wall and hovering: no violation. Pushing outwards: clipped back onto the
    wall and counted once as a boundary violation (ϑ2 in the penalty)."""
    sc = uavopt.load_scenario(n_uav=2, n_mt=2)
    state = _state(sc, [[0, 1000, 120], [500, 500, 60]], [[10, 990, 0], [500, 520, 0]])
    dec = policies.greedy(sc, state)
    m = uavopt.evaluate_slot(sc, state, dec)
    assert m.violations["boundary"] == 0
    push = dec.replace(speed=np.array([10.0, 0.0]), heading=np.array([-np.pi, 0.0]))
    m = uavopt.evaluate_slot(sc, state, push)
    assert m.violations["boundary"] == 1
    np.testing.assert_array_equal(m.uav_pos_next[0], [0, 1000, 120])
    climb = dec.replace(speed=np.array([10.0, 0.0]), pitch=np.array([np.pi / 2, 0.0]))
    assert uavopt.evaluate_slot(sc, state, climb).violations["boundary"] == 1


def test_zero_share_gives_infinite_latency_not_negative():
    sc = uavopt.load_scenario(n_uav=1, n_mt=2)
    state = _state(sc, [[500, 500, 60]], [[500, 510, 0], [510, 500, 0]])
    dec = policies.greedy(sc, state)
    m = uavopt.evaluate_slot(sc, state, dec.replace(bw=np.array([0.0, 20e6])))
    assert m.latency[0] == np.inf and np.isfinite(m.latency[1])
    assert m.violations["bw_positive"] == 1


def test_mt_reflects_off_the_wall():
    """An MT heading straight into the x = 0 wall comes back in, heading mirrored."""
    sc = uavopt.load_scenario(n_uav=1, n_mt=1, mt_heading_std=0.0, mt_speed_std=0.0)
    pos, _vel, head, mean = uavopt.mobility.move_mts(
        sc,
        np.array([[1.0, 500.0, 0.0]]),
        np.array([3.0]),
        np.array([np.pi]),
        np.array([np.pi]),
        np.random.default_rng(0),
    )
    np.testing.assert_allclose(pos[0], [2.0, 500.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(head, [0.0], atol=1e-12)
    np.testing.assert_allclose(mean, [0.0], atol=1e-12)


def _mirror_one_at_a_time(x, side):
    """The loop reference: one mirror per crossed wall until inside; (positions,
    whether the direction flipped)."""
    want, want_flip = [], []
    for v in x:
        f = False
        while v < 0 or v > side:
            v = -v if v < 0 else 2 * side - v
            f = not f
        want.append(v)
        want_flip.append(f)
    return want, want_flip


def test_reflection_matches_the_reference_at_exact_wall_multiples():
    """Landing exactly on a wall after bounces: the same position and direction as the
    loop reference (one mirror per crossed wall)."""
    x = np.array([20.0, -10.0, 10.0, 0.0, 35.0, -25.0, 5.0])
    folded, flip = uavopt.mobility.reflect(x, 10.0)
    want, want_flip = _mirror_one_at_a_time(x, 10.0)
    np.testing.assert_array_equal(folded, want)
    np.testing.assert_array_equal(flip, want_flip)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_reflection_in_closed_form_equals_one_mirror_at_a_time(backend):
    """``--set dt=1e9`` hung in a loop of one reflection per pass; the
    fold is closed-form now, equal to that loop at any distance."""
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-s, s, 3000) for s in (15.0, 100.0, 1e4)])
    want, want_flip = _mirror_one_at_a_time(x, 10.0)
    arr = x if backend == "numpy" else __import__("torch").tensor(x)
    folded, flip = uavopt.mobility.reflect(arr, 10.0)
    np.testing.assert_array_equal(np.asarray(folded), want)
    np.testing.assert_array_equal(np.asarray(flip), want_flip)
    far = np.array([1e12 + 3.0, -1e15])  # the loop would take ~1e14 passes here
    folded, _flip = uavopt.mobility.reflect(far, 10.0)
    assert np.all((folded >= 0) & (folded <= 10.0))


def _colocated(sc):
    """Two UAVs at one point (both clipped into a corner), one MT served by UAV 0."""
    state = _state(sc, [[0, 0, 60], [0, 0, 60]], [[10, 10, 0]])
    ch = uavopt.channel_state(sc, state.uav_pos, state.mt_pos)
    # the free-space loss at d_ref (SPEC §4): a large, finite SINR between them
    at_ref = uavopt.channel.a2a_gain(sc, np.array([[0.0, sc.d_ref], [sc.d_ref, 0.0]]))
    assert ch.sinr_a2a[0, 1] == at_ref[0, 1] * sc.p_uav / uavopt.channel.noise_power(sc, "a2a")
    assert 1e6 < ch.sinr_a2a[0, 1] < np.inf
    return state


def test_migration_between_colocated_uavs_is_finite_or_starved_never_nan():
    """A2A link at the gain of d_ref: a positive share migrates in a finite time, a
    zero share is starved (inf s, flagged), not 0 · inf = NaN."""
    sc = uavopt.load_scenario(n_uav=2, n_mt=1)
    state = _colocated(sc)
    dec = policies.greedy(sc, state).replace(offload=np.array([0]), migrate=np.array([1]))
    dec = dec.replace(bw=np.array([sc.bw_uav]), cpu=np.array([sc.f_uav]))
    some = uavopt.evaluate_slot(sc, state, dec.replace(bw_mig=np.array([1e3])))
    none = uavopt.evaluate_slot(sc, state, dec.replace(bw_mig=np.array([0.0])))
    lat_no_mig = uavopt.evaluate_slot(sc, state, dec.replace(migrate=np.array([-1]))).latency
    ch = uavopt.channel_state(sc, state.uav_pos, state.mt_pos)
    l_mig = sc.rho_sem * 4e6 / (1e3 * np.log2(1 + ch.sinr_a2a[0, 1]))
    np.testing.assert_allclose(some.latency - lat_no_mig, l_mig, rtol=1e-9)
    assert np.isfinite(some.cost)
    assert none.latency[0] == np.inf and not np.isnan(none.cost)
    assert none.violations["bw_mig_positive"] == 1
    assert uavopt.cost.rate(0.0, np.inf) == 0.0
