"""The per-slot NSGA-II baseline: seeded reproducibility, feasibility of the encoding
and of the returned decision, the choice of the front's lowest C(t), and episodes."""

import dataclasses

import numpy as np
import pytest

import uavopt
from solvers.nsga2 import NSGA2Config, SlotProblem, nsga2_policy, nsga2_slot, slot_seed
from tests.helpers import random_state
from uavopt import policies
from uavopt.rollout import run_episode, state_after

PRESETS = ["calibrated-v1", "paper-v1"]
TINY = NSGA2Config(pop_size=12, n_gen=4)


def _fields(decision):
    return {f.name: getattr(decision, f.name) for f in dataclasses.fields(decision)}


def _assert_same(a, b):
    for name, x in _fields(a).items():
        np.testing.assert_array_equal(x, getattr(b, name), err_msg=name)


def _kmeans_state(sc, seed, slots=3):
    """A slot after a few k-means slots: UAVs near the MTs, δ_th usually reachable."""
    return state_after(sc, policies.kmeans_hover, seed, slots)


def test_reproducible_under_a_seed():
    sc = uavopt.load_scenario("calibrated-v1")
    state = _kmeans_state(sc, 0)
    a = nsga2_slot(sc, state, TINY, seed=3)
    b = nsga2_slot(sc, state, TINY, seed=3)
    _assert_same(a.decision, b.decision)
    _assert_same(a.front, b.front)
    assert a.cost == b.cost and a.evaluations == b.evaluations
    c = nsga2_slot(sc, state, TINY, seed=4)
    differs = [not np.array_equal(x, getattr(c.front, k)) for k, x in _fields(a.front).items()]
    assert len(c.front_cost) != len(a.front_cost) or any(differs)


def test_numpy_global_rng_untouched():
    sc = uavopt.load_scenario("calibrated-v1")
    state = _kmeans_state(sc, 1)
    # the legacy global RNG is what a library must not reseed: read it on purpose
    before = np.random.get_state()  # noqa: NPY002
    nsga2_slot(sc, state, TINY, seed=0)
    after = np.random.get_state()  # noqa: NPY002
    assert before[0] == after[0] and before[2:] == after[2:]
    np.testing.assert_array_equal(before[1], after[1])


def test_no_unseeded_generator_is_drawn(monkeypatch):
    """pymoo's operators draw a fresh ``default_rng()`` (OS entropy) when they are not
    handed the run's generator; no NSGA-II slot makes one, reachable or not,
    feasible or not, with or without duplicate elimination."""
    real = np.random.default_rng

    def seeded_only(seed=None, *args, **kwargs):
        assert seed is not None, "an unseeded generator was drawn"
        return real(seed, *args, **kwargs)

    monkeypatch.setattr(np.random, "default_rng", seeded_only)
    sc = uavopt.load_scenario("calibrated-v1")
    hard = uavopt.load_scenario("calibrated-v1", delta_th=0.95)  # above g1 = 0.92
    for scenario in (sc, hard):
        state = _kmeans_state(sc, 2)
        for config in (TINY, dataclasses.replace(TINY, unreachable="most_similar"),
                       dataclasses.replace(TINY, eliminate_duplicates=False)):  # fmt: skip
            nsga2_slot(scenario, state, config, seed=5)
    run_episode(sc, nsga2_policy(TINY, 3), 3, 4)


@pytest.mark.parametrize("preset", PRESETS)
def test_decoding_is_feasible_by_construction(preset):
    """Any genes, the bounds 0 and 1 included, on states with UAVs on the walls: no
    decision constraint of SPEC §2/§6 is broken and no UAV leaves the box."""
    sc = uavopt.load_scenario(preset)
    rng = np.random.default_rng(7)
    for _ in range(4):
        state = random_state(sc, rng)
        problem = SlotProblem(sc, state, TINY)
        x = rng.random((64, problem.n_var))
        x[:8] = rng.integers(0, 2, (8, problem.n_var))  # the corners of the gene box
        dec, met = problem.metrics(x)
        kept = ("collision", "battery", "semantic")  # outcomes the encoding cannot fix
        broken = {k: int(v.sum()) for k, v in met.violations.items() if k not in kept}
        assert not any(broken.values()), broken
        assert np.all(np.isfinite(met.latency_total))
        # every offload/migration option is reachable: the genes cover all of them
        assert (dec.offload >= 0).any() and (dec.offload < 0).any()


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("seed", [0, 1])
def test_returned_decision_breaks_no_constraint(preset, seed):
    sc = uavopt.load_scenario(preset)
    for state in (uavopt.reset(sc, np.random.default_rng(seed)), _kmeans_state(sc, seed)):
        res = nsga2_slot(sc, state, TINY, seed=seed)
        uavopt.check_decision(sc, state, res.decision)  # raises on a broken constraint
        met = uavopt.evaluate_slot(sc, state, res.decision)
        assert met.violations["boundary"] == 0 and met.violations["collision"] == 0
        assert met.violations["battery"] == 0
        assert res.feasible == bool(met.similarity >= sc.delta_th or not res.reachable)
        np.testing.assert_allclose(res.cost, met.cost, rtol=1e-12)


def test_feasible_when_reachable_and_flagged_when_not():
    sc = uavopt.load_scenario("calibrated-v1")
    state = _kmeans_state(sc, 0)
    ok = nsga2_slot(sc, state, TINY, seed=0)
    assert ok.feasible and ok.metrics.similarity >= sc.delta_th
    assert ok.reachable
    hard = uavopt.load_scenario("calibrated-v1", delta_th=0.95)  # above g1 = 0.92
    keep = dataclasses.replace(TINY, unreachable="most_similar")
    res = nsga2_slot(hard, state, keep, seed=0)
    assert not res.feasible and not res.reachable and res.front_size == 1
    uavopt.check_decision(hard, state, res.decision)
    assert res.metrics.violations["collision"] == 0
    # the least violation is the largest δ(t): the seeded greedy hover member
    greedy = uavopt.policies.greedy(hard, state)
    np.testing.assert_array_equal(res.decision.offload, greedy.offload)
    # by default δ_th is dropped where out of reach (the penalty is a
    # step) and the search returns a cheaper decision that flies safely
    cheap = nsga2_slot(hard, state, NSGA2Config(), seed=0)
    assert cheap.feasible and not cheap.reachable and cheap.front_size > 1
    assert cheap.cost < uavopt.evaluate_slot(hard, state, greedy).cost
    assert cheap.metrics.violations["collision"] == 0
    with pytest.raises(ValueError, match="unreachable"):
        dataclasses.replace(TINY, unreachable="closest")


@pytest.mark.parametrize("preset", PRESETS)
def test_returned_member_has_the_lowest_cost_of_the_front(preset):
    sc = uavopt.load_scenario(preset)
    if preset == "paper-v1":  # δ ≥ 0.8 is rarely reachable under the printed equations
        sc = uavopt.load_scenario(preset, delta_th=0.1)
    state = _kmeans_state(sc, 0)  # greedy hover reaches δ_th here on both
    res = nsga2_slot(sc, state, NSGA2Config(pop_size=16, n_gen=6), seed=1)
    assert res.feasible and res.front_size == len(res.front_cost) > 1
    k = res.front_size
    met = uavopt.evaluate_slot(sc, state.tile((k,)), res.front)
    ok = met.similarity >= sc.delta_th
    assert ok.all()
    best = int(np.argmin(met.cost))
    np.testing.assert_allclose(res.cost, met.cost.min(), rtol=1e-12)
    _assert_same(res.decision, res.front.index(best))
    # the front is mutually non-dominated in (L_total, E_total, -δ)
    f = np.stack([met.latency_total, met.energy_total, -met.similarity], axis=-1)
    dominated = np.all(f[:, None] <= f[None], axis=-1) & np.any(f[:, None] < f[None], axis=-1)
    assert not dominated.any()
    # and the hover greedy seed, when feasible, is not better than the chosen member
    greedy = uavopt.evaluate_slot(sc, state, policies.greedy(sc, state))
    if greedy.similarity >= sc.delta_th:
        assert res.cost <= greedy.cost + 1e-12


def test_policy_runs_an_episode_reproducibly():
    sc = uavopt.load_scenario("calibrated-v1")
    policy = nsga2_policy(TINY, seed=5)
    a = run_episode(sc, policy, seed=0, horizon=5)
    b = run_episode(sc, nsga2_policy(TINY, seed=5), seed=0, horizon=5)
    assert a.summary == b.summary
    for name in ("v_boundary", "v_collision", "v_offload_coverage", "v_migrate_link",
                 "v_bw_budget", "v_cpu_budget", "v_bw_positive", "v_cpu_positive"):  # fmt: skip
        assert a.summary[name] == 0, name
    assert slot_seed(5, 0) != slot_seed(5, 1) and slot_seed(5, 1) == slot_seed(5, 1)


def test_config_validation():
    for bad in (dict(pop_size=1), dict(n_gen=0), dict(share_floor=0.0), dict(sbx_prob=2.0)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            NSGA2Config(**bad)
    sc = uavopt.load_scenario("calibrated-v1")
    batch = uavopt.reset(sc, np.random.default_rng(0), (2,))
    with pytest.raises(ValueError, match="one slot"):
        nsga2_slot(sc, batch, TINY)


def test_close_uavs_do_not_collide():
    """UAVs just over d_min apart: most flights collide; the chosen one does not."""
    sc = uavopt.load_scenario("calibrated-v1", d_min=100.0, delta_th=0.05)
    for seed in range(4):
        state = _kmeans_state(sc, seed, slots=1)
        base = np.array([300.0, 300.0, sc.z_min + 20.0])
        pos = base + np.array([[0.0, 0.0, 0.0], [sc.d_min + 0.5, 0, 0], [0, sc.d_min + 0.5, 0]])
        state = state.replace(uav_pos=pos)
        problem = SlotProblem(sc, state, TINY)
        _dec, met = problem.metrics(np.random.default_rng(seed).random((32, problem.n_var)))
        assert (met.violations["collision"] > 0).mean() > 0.5  # the instance is a real test
        res = nsga2_slot(sc, state, TINY, seed=seed)
        assert res.feasible and res.front_size > 1
        assert res.metrics.violations["collision"] == 0
        assert res.metrics.violations["boundary"] == 0
