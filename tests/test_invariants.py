"""Invariants of the model, and constraint reporting one constraint at a time."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import uavopt
from tests.helpers import random_decision, random_state
from uavopt import Decision, State, policies


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), preset=st.sampled_from(["calibrated-v1", "paper-v1"]))
def test_similarity_in_range_and_energies_nonnegative(seed, preset):
    sc = uavopt.load_scenario(preset)
    rng = np.random.default_rng(seed)
    state = random_state(sc, rng, (8,))
    m = uavopt.evaluate_slot(sc, state, random_decision(sc, state, rng))
    assert np.all((m.task_similarity >= 0) & (m.task_similarity <= sc.abg_g1))
    assert np.all((m.similarity >= 0) & (m.similarity <= sc.abg_g1))
    for name in ["mt_energy", "uav_energy", "fly_energy", "comp_energy", "energy_total"]:
        assert np.all(getattr(m, name) >= 0), name
    assert np.all(m.latency > 0)


@pytest.mark.parametrize("preset", ["calibrated-v1", "paper-v1"])
@pytest.mark.parametrize("name", sorted(policies.POLICIES))
def test_policies_meet_every_decision_constraint(preset, name):
    sc = uavopt.load_scenario(preset)
    state = random_state(sc, np.random.default_rng(3), (64,))
    state = state.replace(battery=np.full_like(state.battery, sc.e_batt))
    dec = policies.POLICIES[name](sc, state)
    uavopt.check_decision(sc, state, dec)  # raises on any broken constraint
    m = uavopt.evaluate_slot(sc, state, dec)
    for k in ["boundary", "battery"]:
        assert m.violations[k].sum() == 0, k


# --- one constraint at a time --------------------------------------------------------
# Three UAVs at 60 m: 0 at (300, 500), 1 at (500, 500), 2 at (40, 900). UAV 0 and 1 are
# linked (200 m <= R_U2U = 300 m), UAV 2 is linked to neither. Each UAV covers the MTs
# placed within 30 m of it (R_U2M = 150 m). MT 0 is migrated 0 -> 1; MT 9 is local.
SC = uavopt.load_scenario("calibrated-v1", r_u2m=150.0, r_u2u=300.0, delta_th=0.5)
UAV = np.array([[300.0, 500.0, 60.0], [500.0, 500.0, 60.0], [40.0, 900.0, 60.0]])
HOME = np.array([0, 0, 0, 1, 1, 1, 2, 2, 2, 0])


def _base() -> tuple[State, Decision]:
    rng = np.random.default_rng(0)
    mt = UAV[HOME] + np.c_[rng.uniform(-20, 20, (10, 2)), np.zeros(10)]
    mt[:, 2] = 0.0
    state = State(
        uav_pos=UAV.copy(),
        mt_pos=mt,
        mt_vel=np.full(10, 2.0),
        mt_heading=np.zeros(10),
        mt_heading_mean=np.zeros(10),
        task_bits=rng.uniform(2e6, 6e6, 10),
        battery=np.full(3, SC.e_batt),
        t=np.array(0),
    )
    offload = HOME.copy()
    offload[9] = -1
    migrate = np.full(10, -1)
    migrate[0] = 1
    bw, bw_mig, cpu = policies.equal_shares(SC, offload, migrate)
    zeros = np.zeros(3)
    dec = Decision(offload, migrate, bw, bw_mig, cpu, zeros, zeros.copy(), zeros.copy())
    return state, dec


def test_base_decision_is_feasible():
    state, dec = _base()
    m = uavopt.evaluate_slot(SC, state, dec)
    assert m.feasible, {k: int(v) for k, v in m.violations.items() if v}


def _set(dec: Decision, field: str, index, value) -> Decision:
    arr = getattr(dec, field).copy()
    arr[index] = value
    return dec.replace(**{field: arr})


def _reshare(dec: Decision) -> Decision:
    bw, bw_mig, cpu = policies.equal_shares(SC, dec.offload, dec.migrate)
    return dec.replace(bw=bw, bw_mig=bw_mig, cpu=cpu)


def _breaks():
    """(name, expected count, function (state, dec) -> (state, dec))."""
    return [
        ("offload_coverage", 1, lambda s, d: (s, _reshare(_set(d, "offload", 3, 2)))),
        ("migrate_local", 1, lambda s, d: (s, _set(d, "migrate", 9, 1))),
        ("migrate_link", 1, lambda s, d: (s, _reshare(_set(d, "migrate", 0, 2)))),
        ("bw_positive", 1, lambda s, d: (s, _set(d, "bw", 4, 0.0))),
        ("bw_mig_positive", 1, lambda s, d: (s, _set(d, "bw_mig", 0, 0.0))),
        ("cpu_positive", 1, lambda s, d: (s, _set(d, "cpu", 5, 0.0))),
        ("bw_budget", 1, lambda s, d: (s, _set(d, "bw", 1, SC.bw_uav))),
        ("bw_mig_budget", 1, lambda s, d: (s, _set(d, "bw_mig", 0, 1.5 * SC.bw_a2a))),
        ("cpu_budget", 1, lambda s, d: (s, _set(d, "cpu", 6, SC.f_uav))),
        ("speed", 1, lambda s, d: (s, _set(d, "speed", 1, 1.01 * SC.v_max))),
        ("heading", 1, lambda s, d: (s, _set(d, "heading", 1, np.pi))),
        ("pitch", 1, lambda s, d: (s, _set(d, "pitch", 1, np.pi / 2 + 0.01))),
        # UAV 2 at x = 40 m flies 45 m towards -x: the commanded move leaves the box.
        ("boundary", 1, lambda s, d: (s, _set(_set(d, "speed", 2, 45.0), "heading", 2, -np.pi))),
        # UAV 1, 35 m from UAV 0, flies 30 m towards it: 5 m < d_min, two ordered pairs.
        (
            "collision",
            2,
            lambda s, d: (
                _near(s),
                _set(_set(d, "speed", 1, 30.0), "heading", 1, -np.pi),
            ),
        ),
        (
            "battery",
            1,
            lambda s, d: (s.replace(battery=np.array([SC.e_batt, 100.0, SC.e_batt])), d),
        ),
        ("semantic", 1, lambda s, d: (s, _local_all_but_one(d))),
    ]


def _near(state: State) -> State:
    """UAV 1 and its MTs moved 165 m towards UAV 0: 35 m apart, MTs still covered."""
    uav, mt = state.uav_pos.copy(), state.mt_pos.copy()
    uav[1, 0] -= 165.0
    mt[HOME == 1, 0] -= 165.0
    return state.replace(uav_pos=uav, mt_pos=mt)


def _local_all_but_one(dec):
    offload = dec.offload.copy()
    offload[1:] = -1
    return _reshare(dec.replace(offload=offload, migrate=np.full(10, -1)))


@pytest.mark.parametrize("name,count,breaker", _breaks(), ids=[b[0] for b in _breaks()])
def test_breaking_one_constraint_reports_exactly_that_one(name, count, breaker):
    state, dec = _breaks_apply(breaker)
    m = uavopt.evaluate_slot(SC, state, dec)
    broken = {k: int(v) for k, v in m.violations.items() if v}
    assert broken == {name: count}


def _breaks_apply(breaker):
    state, dec = _base()
    return breaker(state, dec)


def test_check_decision_names_the_constraint():
    state, dec = _base()
    with pytest.raises(uavopt.DecisionError, match="bw_budget"):
        uavopt.check_decision(SC, state, _set(dec, "bw", 1, SC.bw_uav))


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("offload", np.full(10, 3), r"offload must lie in \[-1, 2\]"),
        ("offload", np.zeros(10), "must hold integers"),
        ("bw", np.full(10, np.nan), "non-finite"),
        ("speed", np.zeros(4), r"shape \(4,\), expected \(3,\)"),
    ],
)
def test_malformed_decision_raises_clear_error(field, value, match):
    state, dec = _base()
    with pytest.raises(uavopt.DecisionError, match=match):
        uavopt.evaluate_slot(SC, state, dec.replace(**{field: value}))
