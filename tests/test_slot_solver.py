"""The perspective-relaxation bound and the rounding solver against exhaustive
enumeration of every offloading/migration pattern on small instances."""

import dataclasses
import json

import numpy as np
import pytest

import uavopt
from solvers.slot import enumerate_slot, solve_slot
from uavopt import policies
from uavopt.rollout import state_after

PRESETS = ["calibrated-v1", "paper-v1"]


def enumerate_optimum(sc, state):
    """min C(t) over every pattern with δ(t) ≥ δ_th (exact shares by allocate)."""
    cost, _dec, count = enumerate_slot(sc, state)
    return cost, count


def _instance(preset, seed, **over):
    sc = uavopt.load_scenario(preset, **over)
    state = uavopt.reset(sc, np.random.default_rng(seed))
    return sc, state


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize(
    "seed,n_uav,n_mt", [(0, 2, 4), (1, 2, 5), (2, 3, 3), (3, 3, 4), (4, 2, 6), (5, 1, 6)]
)
def test_exact_equals_enumeration(preset, seed, n_uav, n_mt):
    """Equal to the best of every pattern (M <= 6, N <= 3); bound <= optimum <= every
    feasible heuristic."""
    delta_th = 0.3 if preset == "paper-v1" else 0.75
    sc, state = _instance(preset, seed, n_uav=n_uav, n_mt=n_mt, area_side=350.0,
                          delta_th=delta_th)  # fmt: skip
    opt, _patterns = enumerate_optimum(sc, state)
    # the default (enumeration at this size), the search with its serving leaves, the
    # search with no leaf small enough (serving-fixed nodes branched on options), and
    # the option branching alone
    for kw in ({}, {"enumerate_below": 0}, {"enumerate_below": 0, "leaf_patterns": 1},
               {"enumerate_below": 0, "branching": "option"}):  # fmt: skip
        sol = solve_slot(sc, state, method="exact", gap=1e-7, **kw)  # certificates ~1e-8
        _check_exact(sc, state, sol, opt)


def _check_exact(sc, state, sol, opt):
    if not np.isfinite(opt):
        assert sol.status == "infeasible"
        return
    assert sol.status == "optimal"
    np.testing.assert_allclose(sol.cost, opt, rtol=1e-6, atol=1e-9)
    assert sol.bound <= sol.cost and sol.gap <= 1e-7  # the certificate costs ~1e-8
    m = uavopt.evaluate_slot(sc, state, sol.decision)
    assert m.feasible and m.similarity >= sc.delta_th
    np.testing.assert_allclose(m.cost, sol.cost, rtol=1e-12)
    for name, pol in policies.POLICIES.items():
        d = pol(sc, state)
        d = d.replace(speed=np.zeros_like(d.speed))  # same (hover) flight as the solver
        mh = uavopt.evaluate_slot(sc, state, d)
        if mh.similarity >= sc.delta_th:
            assert sol.cost <= mh.cost + 1e-12, name


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("seed", range(4))
def test_bound_and_rounding_bracket_the_enumerated_optimum(preset, seed):
    # small areas put every MT within reach, so δ_th is often reachable
    over = dict(n_uav=2, n_mt=4, area_side=400.0, delta_th=0.3 if preset == "paper-v1" else 0.8)
    sc, state = _instance(preset, seed, **over)
    opt, _patterns = enumerate_optimum(sc, state)
    sol = solve_slot(sc, state, method="greedy")
    tol = 1e-7 * max(1.0, abs(opt)) if np.isfinite(opt) else 0.0
    assert sol.bound <= opt + tol, (sol.bound, opt)
    if np.isfinite(opt):
        assert sol.cost >= opt - tol
        if sol.status == "feasible":
            m = uavopt.evaluate_slot(sc, state, sol.decision)
            assert m.similarity >= sc.delta_th and m.feasible
        # the bound is below every feasible heuristic too
        for name, pol in policies.POLICIES.items():
            d = pol(sc, state)
            m = uavopt.evaluate_slot(sc, state, d)
            if m.similarity >= sc.delta_th:
                assert sol.bound <= m.cost + tol, name


def test_unreachable_threshold_reports_the_shortfall():
    sc, state = _instance("calibrated-v1", 0, n_mt=4, delta_th=0.95)  # above g1 = 0.92
    sol = solve_slot(sc, state)
    assert sol.status == "infeasible" and sol.shortfall >= 0.95 - 0.92 - 1e-12
    assert sol.decision is not None and np.isfinite(sol.cost)
    rel = solve_slot(sc, state, method="relaxed")
    assert rel.status == "infeasible" and rel.bound == np.inf


@pytest.mark.parametrize("enum", [0, None])
def test_unreachable_threshold_returns_the_cheapest_decision(enum):
    """δ_th out of reach: the semantic penalty is a step, so the slot's
    decision is the least C(t) with δ_th dropped (equal to the enumerated optimum of
    the δ_th = 0 scenario, no dearer than any heuristic); ``unreachable=
    "most_similar"`` keeps the decision of largest similarity."""
    import dataclasses

    sc, state = _instance("paper-v1", 4, n_uav=2, n_mt=5, area_side=350.0, delta_th=0.95)
    kw = {} if enum is None else {"enumerate_below": enum}
    sol = solve_slot(sc, state, **kw)
    assert sol.status == "infeasible" and sol.shortfall > 0
    free, _count = enumerate_optimum(dataclasses.replace(sc, delta_th=0.0), state)
    np.testing.assert_allclose(sol.cost, free, rtol=1e-7)
    for name, pol in policies.POLICIES.items():
        assert sol.cost <= uavopt.evaluate_slot(sc, state, pol(sc, state)).cost + 1e-12, name
    similar = solve_slot(sc, state, unreachable="most_similar", **kw)
    assert similar.status == "infeasible" and similar.cost > sol.cost
    metrics = uavopt.evaluate_slot(sc, state, similar.decision)
    assert metrics.similarity >= uavopt.evaluate_slot(sc, state, sol.decision).similarity
    with pytest.raises(ValueError, match="unreachable"):
        solve_slot(sc, state, unreachable="nearest")
    with pytest.raises(ValueError, match="branching"):
        solve_slot(sc, state, branching="depth")
    with pytest.raises(ValueError, match="leaf_patterns"):
        solve_slot(sc, state, leaf_patterns=0)


def test_time_limit_returns_the_best_so_far():
    sc, state = _instance("calibrated-v1", 3, n_uav=3, n_mt=6, area_side=350.0, delta_th=0.75)
    sol = solve_slot(sc, state, time_limit=0.0)
    assert sol.status in ("feasible", "optimal", "limit")  # reachable here: never proven out
    if sol.status == "feasible":
        assert sol.decision is not None and sol.bound <= sol.cost


def test_no_decision_found_is_a_limit_not_a_proof(monkeypatch):
    """Where no completed pattern meets δ_th (simulated: every completion fails) the
    status is "limit", never "infeasible", and the gap tools do not count the slot
    as out of reach; proven infeasibility stays "infeasible"."""
    import solvers.search as B
    import solvers.slot as S
    from solvers.gap import SlotGap

    sc, state = _instance("calibrated-v1", 3, n_uav=3, n_mt=5, area_side=350.0, delta_th=0.75)
    real = S.complete_pattern

    def failing(*a):
        cost, dec, _ok = real(*a)
        return cost, dec, False

    for module in (S, B):  # the slot's own completions and the search's
        monkeypatch.setattr(module, "complete_pattern", failing)
    monkeypatch.setattr(B, "local_search", lambda *a, **k: (np.inf, None))
    # the serving branching's leaves enumerate their patterns: none found, nothing proven
    monkeypatch.setattr(B, "leaf_best", lambda *a, **k: (np.inf, None, 0, -np.inf))
    for kw in ({"method": "greedy"}, {"node_limit": 1}, {"node_limit": 5}, {},
               {"branching": "option", "node_limit": 50}):  # fmt: skip
        sol = S.solve_slot(sc, state, enumerate_below=0, **kw)
        assert sol.status == "limit", kw
        assert sol.decision is not None and sol.bound < np.inf
    gaps = SlotGap(np.zeros(2), np.zeros(2), np.zeros(2), ["limit", "infeasible"],
                   np.ones(2, bool))  # fmt: skip
    summary = gaps.summary()
    assert summary["slots_infeasible"] == 1 and summary["slots_limit"] == 1
    assert summary["slots"] == 1  # the limit slot is counted with its bound
    monkeypatch.undo()
    out = solve_slot(*_instance("calibrated-v1", 0, n_mt=4, delta_th=0.95))
    assert out.status == "infeasible"


def test_method_names_are_checked():
    sc, state = _instance("calibrated-v1", 0, n_mt=3)
    with pytest.raises(ValueError, match="method must be one of"):
        solve_slot(sc, state, method="scip")
    with pytest.raises(ValueError, match="one slot"):
        solve_slot(sc, uavopt.reset(sc, np.random.default_rng(0), (2,)))


@pytest.mark.slow
@pytest.mark.parametrize("preset", PRESETS)
def test_exact_equals_scip_at_paper_scale(preset):
    """Equal objective to SCIP (PySCIPOpt, extra 'scip') on paper-scale instances
    (M = 10, N = 3) reached by k-means hover."""
    pytest.importorskip("pyscipopt")
    from solvers.scip import solve_slot_scip

    sc = uavopt.load_scenario(preset, delta_th=0.8 if preset == "calibrated-v1" else 0.3)
    checked = 0
    for seed in range(4):
        state = state_after(sc, policies.kmeans_hover, seed, 30)
        ours = solve_slot(sc, state)
        theirs = solve_slot_scip(sc, state, time_limit=300)
        if ours.status == "infeasible":
            assert np.isnan(theirs.cost) or theirs.status == "infeasible"
            continue
        assert theirs.status in ("optimal", "gaplimit")
        np.testing.assert_allclose(ours.cost, theirs.cost, rtol=1e-6)
        assert ours.bound <= theirs.cost + 1e-9 * abs(theirs.cost)
        checked += 1
    assert checked >= 2


def test_node_limit_is_deterministic():
    sc = uavopt.load_scenario("calibrated-v1")
    state = state_after(sc, uavopt.policies.kmeans_hover, 2, 30)
    one = solve_slot(sc, state, node_limit=1)
    assert one.nodes == 1 and one.status in ("optimal", "feasible", "limit")
    a, b = solve_slot(sc, state, node_limit=3), solve_slot(sc, state, node_limit=3)
    assert a.nodes <= 3 and a.cost == b.cost and a.bound == b.bound
    full = solve_slot(sc, state)
    assert full.cost <= a.cost + 1e-12 and a.bound <= full.cost + 1e-12
    with pytest.raises(ValueError, match="node_limit"):
        solve_slot(sc, state, node_limit=0)


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("n_uav,n_mt", [(2, 5), (3, 10)])
def test_direct_conic_relaxation_equals_the_cvxpy_statement(preset, n_uav, n_mt):
    """The relaxation built as a Clarabel cone program (forbidden options left out)
    has the optimum of the cvxpy DPP statement (forbidden options bounded at 0), at
    the root and at random branch-and-bound nodes, and its y is a valid relaxed
    pattern: zero where forbidden, summing to one per MT."""
    from solvers.relaxation import CONIC_LEVELS, conic_relaxation, solve_relaxation_cvxpy
    from solvers.slot_problem import all_options, best_similarity, slot_options

    sc = uavopt.load_scenario(preset, n_uav=n_uav, n_mt=n_mt)
    states = [state_after(sc, policies.kmeans_hover, seed, 20) for seed in range(4)]
    # δ_th at 80 % of the least reachable mean δ (paper-v1's own is out of reach)
    reach = min(best_similarity(slot_options(sc, st))[1].mean() for st in states)
    sc = uavopt.load_scenario(preset, n_uav=n_uav, n_mt=n_mt, delta_th=0.8 * reach)
    rng = np.random.default_rng(7)
    compared = 0
    for state in states:
        opts = slot_options(sc, state)
        root = all_options(opts)
        for trial in range(4):
            allowed = root & (rng.random(root.shape) < (1.0 if trial == 0 else 0.75))
            ref = solve_relaxation_cvxpy(sc, opts, allowed)
            got = conic_relaxation(opts, allowed, sc.delta_th, CONIC_LEVELS)
            assert got[0] is not None
            assert (got[0] == "infeasible") == (ref[0] == "infeasible"), trial
            if ref[0] == "infeasible":
                continue
            # the certified bound sits at most a little below the solver's optimum
            # (which itself may lie slightly above the true one)
            np.testing.assert_allclose(got[1], ref[1], rtol=1e-5, atol=1e-9)
            y = got[2]
            assert np.all(y[~allowed] == 0)
            np.testing.assert_allclose(y.sum(axis=1), 1.0, atol=1e-6)
            assert y.min() >= -1e-7
            compared += 1
    assert compared >= 8


def test_direct_conic_relaxation_with_an_mt_left_without_options():
    from solvers.relaxation import CONIC_LEVELS, conic_relaxation
    from solvers.slot import all_options, slot_options

    sc = uavopt.load_scenario("calibrated-v1")
    opts = slot_options(sc, state_after(sc, policies.kmeans_hover, 0, 5))
    allowed = all_options(opts)
    allowed[3] = False
    assert conic_relaxation(opts, allowed, sc.delta_th, CONIC_LEVELS)[0] == "infeasible"


# --- the certified bound -----------------------------------------------------------


def _bound_instances(count, seed0):
    """Random small instances (N 2-4, M 3-6, both presets, δ_th at 85 % of the
    reachable mean similarity) whose patterns enumerate in well under a second."""
    from solvers.slot_problem import best_similarity, slot_options

    rng = np.random.default_rng(seed0)
    made = 0
    while made < count:
        preset = PRESETS[made % 2]
        n_uav, n_mt = int(rng.integers(2, 5)), int(rng.integers(3, 7))
        side = float(rng.choice([300.0, 400.0, 600.0]))
        sc = uavopt.load_scenario(preset, n_uav=n_uav, n_mt=n_mt, area_side=side)
        state = uavopt.reset(sc, np.random.default_rng(int(rng.integers(2**31))))
        opts = slot_options(sc, state)
        if np.prod(1 + opts.allowed.reshape(n_mt, -1).sum(1)) > 20_000:
            continue
        reach = float(np.maximum(best_similarity(opts)[1], 0).mean())
        frac = float(rng.choice([0.5, 0.85, 0.97]))
        sc = uavopt.load_scenario(preset, n_uav=n_uav, n_mt=n_mt, area_side=side,
                                  delta_th=max(frac * reach, 0.01))  # fmt: skip
        made += 1
        yield sc, state


def test_reduced_costs_bound_every_fixed_option():
    """The certified reduced costs that reduced-cost fixing reads: with the option o
    of MT m forced (the MT's only option) the relaxation's optimum is at least
    value + max(r, 0); with o forbidden, at least value + max(-r, 0)."""
    from solvers.relaxation import CONIC_LEVELS, conic_relaxation
    from solvers.slot import all_options, slot_options

    checked = 0
    for sc, state in _bound_instances(6, 11):
        opts = slot_options(sc, state)
        root = all_options(opts)
        rel = conic_relaxation(opts, root, sc.delta_th, CONIC_LEVELS)
        if rel.status not in ("optimal", "optimal_inaccurate"):
            continue
        assert np.all(np.isnan(rel.reduced[~root]))
        for m, o in zip(*np.nonzero(root), strict=True):
            for keep in (True, False):
                allowed = root.copy()
                allowed[m] = False if keep else root[m]
                allowed[m, o] = keep
                sub = conic_relaxation(opts, allowed, sc.delta_th, CONIC_LEVELS)
                gain = max(rel.reduced[m, o], 0.0) if keep else max(-rel.reduced[m, o], 0.0)
                # the sub-problem's own certificate sits up to ~1e-7 below its optimum
                # (Clarabel's looser levels); the gains tested are far above that
                assert sub.value >= rel.value + gain - 1e-6 * (1 + abs(rel.value)), (m, o)
                checked += gain > 1e-4
    assert checked >= 20


def _check_bounds(instances):
    checked = 0
    for sc, state in instances:
        opt, _count = enumerate_optimum(sc, state)
        runs = [("relaxed", None, 0), ("greedy", None, 0), ("exact", None, None)]
        runs += [("exact", limit, 0) for limit in (1, 3, 10, None)]  # the search itself
        runs += [("exact", limit, "option") for limit in (3, None)]  # the other branching
        for method, limit, enum in runs:
            kw = {} if enum is None else {"enumerate_below": enum}
            if enum == "option":
                kw = {"enumerate_below": 0, "branching": "option"}
            sol = solve_slot(sc, state, method=method, node_limit=limit, **kw)
            # no tolerance: the certificate holds in exact arithmetic, and opt is the
            # exactly evaluated cost of a feasible decision
            assert sol.bound <= opt, (method, limit, sol.bound, opt)
            if np.isfinite(sol.gap):
                assert sol.gap >= 0.0, (method, limit, sol.gap)
            if sol.decision is not None and sol.status in ("optimal", "feasible"):
                assert sol.bound <= sol.cost
        checked += np.isfinite(opt)
    return checked


def test_bound_never_exceeds_the_enumerated_optimum():
    assert _check_bounds(_bound_instances(24, 0)) >= 12


@pytest.mark.slow
def test_bound_never_exceeds_the_enumerated_optimum_on_200_instances():
    assert _check_bounds(_bound_instances(200, 1)) >= 100


def test_a_bound_that_lay_above_the_optimum_now_lies_below_it():
    sc = uavopt.load_scenario("paper-v1", n_uav=4, n_mt=3, delta_th=0.3, area_side=400.0)
    state = uavopt.reset(sc, np.random.default_rng(8171))
    opt, _count = enumerate_optimum(sc, state)
    rel = solve_slot(sc, state, method="relaxed")
    assert rel.bound <= opt
    ex = solve_slot(sc, state, method="exact")
    assert ex.bound <= opt <= ex.cost and ex.gap >= 0.0


def test_certified_bound_holds_for_any_dual_point():
    """Weak duality after the repair: even a perturbed or random dual point gives a
    value at most the exact cost of a feasible decision (here the enumerated one)."""
    import solvers.relaxation as R
    from solvers.relaxation import CONIC_LEVELS
    from solvers.slot import all_options, slot_options

    sc, state = _instance("calibrated-v1", 3, n_uav=3, n_mt=4, area_side=350.0, delta_th=0.7)
    opt, _ = enumerate_optimum(sc, state)
    assert np.isfinite(opt)
    opts = slot_options(sc, state)
    seen = {}
    calls = []
    orig = R.certified_costs

    def spy(q, a, b, nz, nn, z, up):
        seen.update(q=q, a=a, b=b, nz=nz, nn=nn, z=np.array(z), up=up)
        out = orig(q, a, b, nz, nn, z, up)
        calls.append((-b @ np.asarray(z), out[0]))
        return out

    R.certified_costs = spy
    try:
        status, value, _y, _reduced = R.conic_relaxation(opts, all_options(opts), sc.delta_th,
                                                         CONIC_LEVELS)  # fmt: skip
    finally:
        R.certified_costs = orig
    flight = solve_slot(sc, state, method="relaxed").bound - value  # the constant term
    assert status in ("optimal", "optimal_inaccurate") and value + flight <= opt
    assert value == max(c for _d, c in calls)  # the best certificate over the levels
    # at Clarabel's own dual points the certificate costs little against -b'z
    assert all(d - c < 1e-5 * abs(d) for d, c in calls)
    rng = np.random.default_rng(0)
    z = seen["z"]
    for scale in (1e-6, 1e-3, 1e-1, 1.0):
        for _ in range(10):
            zz = z + scale * rng.standard_normal(z.shape) * (1 + np.abs(z))
            lb = R.certified_bound(seen["q"], seen["a"], seen["b"], seen["nz"], seen["nn"],
                                   zz, seen["up"])  # fmt: skip
            assert lb + flight <= opt
    zz = rng.standard_normal(z.shape) * 10
    lb = R.certified_bound(seen["q"], seen["a"], seen["b"], seen["nz"], seen["nn"], zz, seen["up"])
    assert lb + flight <= opt


# --- batteries that bind -------------------------------------------------------------


def _with_low_battery(sc, state, frac, uav):
    """``state`` with UAV ``uav``'s battery at its hover energy + ``frac`` of the
    computing energy it spends in the unconstrained slot optimum (at full battery)."""
    free = solve_slot(sc, state)
    fly = sc.dt * uavopt.cost.propulsion_power(sc, np.zeros(sc.n_uav))
    m = uavopt.evaluate_slot(sc, state, free.decision)
    comp = state.battery - m.battery_next - fly
    battery = state.battery.copy()
    battery[uav] = fly[uav] + frac * max(comp[uav], 0.0) + 1e-6
    return state.replace(battery=battery), comp[uav]


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("seed", range(3))
def test_binding_battery_solved_exactly_against_enumeration(preset, seed):
    over = dict(n_uav=3, n_mt=4, area_side=400.0, delta_th=0.3 if preset == "paper-v1" else 0.7)
    sc, state = _instance(preset, 100 + seed, **over)
    if not np.isfinite(enumerate_optimum(sc, state)[0]):
        pytest.skip("δ_th out of reach on this instance")
    checked = 0
    for uav, frac in ((seed % 3, 0.3), ((seed + 1) % 3, 0.7)):
        low, comp = _with_low_battery(sc, state, frac, uav)
        if comp <= 1e-3:  # that UAV computes nothing: no binding battery
            continue
        opt, _ = enumerate_optimum(sc, low)
        sol = solve_slot(sc, low, enumerate_below=0)  # the search, with the battery rows
        assert np.isfinite(opt) and sol.status == "optimal", (sol.status, opt)
        assert sol.bound <= opt <= sol.cost
        np.testing.assert_allclose(sol.cost, opt, rtol=1e-6)
        m = uavopt.evaluate_slot(sc, low, sol.decision)
        assert m.violations["battery"].sum() == 0 and m.similarity >= sc.delta_th
        for method, limit in (("relaxed", None), ("greedy", None), ("exact", 1), ("exact", 3)):
            assert solve_slot(sc, low, method=method, node_limit=limit,
                              enumerate_below=0).bound <= opt  # fmt: skip
        assert solve_slot(sc, low).bound <= opt  # the enumeration's bound
        checked += 1
    assert checked >= 1


def test_a_binding_battery_solves_fast_and_feasible():
    """calibrated-v1 after 30 slots of k-means hover, a UAV's battery at its flight
    energy + half its computing energy: was "infeasible" after 2 031 nodes in 30 s."""
    sc = uavopt.load_scenario("calibrated-v1")
    state = state_after(sc, policies.kmeans_hover, 0, 30)
    for uav in range(sc.n_uav):
        low, comp = _with_low_battery(sc, state, 0.5, uav)
        assert comp > 0
        sol = solve_slot(sc, low, node_limit=200)
        assert sol.status == "optimal" and sol.gap <= 1e-6
        m = uavopt.evaluate_slot(sc, low, sol.decision)
        assert m.violations["battery"].sum() == 0 and m.similarity >= sc.delta_th
        # never worse than k-means' pattern with battery-aware shares
        d = policies.kmeans_hover(sc, low)
        from solvers import allocate

        km = allocate(sc, low, d.offload, d.migrate)
        if km.metrics.similarity >= sc.delta_th:
            assert sol.cost <= km.cost + 1e-12


# --- clustered UAVs: enumeration where it is cheap ------------------------------------


def _clustered(seed, n_mt):
    """Clustered UAVs: calibrated-v1, 3 UAVs within a few metres of one point (their
    options are near-symmetric), tasks of 5e7-1e8 bits, δ_th 0.8, a 400 m area."""
    sc = uavopt.load_scenario("calibrated-v1", n_uav=3, n_mt=n_mt, delta_th=0.8,
                              area_side=400.0)  # fmt: skip
    rng = np.random.default_rng(seed)
    state = uavopt.reset(sc, rng)
    centre = rng.uniform(100.0, 300.0, 2)
    pos = state.uav_pos.copy()
    pos[:, :2] = centre + rng.uniform(-3.0, 3.0, (3, 2))
    return sc, state.replace(uav_pos=pos, task_bits=rng.uniform(5e7, 1e8, n_mt))


@pytest.mark.parametrize("seed,n_mt", [(0, 4), (1, 5), (2, 5), (3, 4)])
def test_clustered_uavs_are_solved_exactly(seed, n_mt):
    sc, state = _clustered(seed, n_mt)
    opt, _count = enumerate_optimum(sc, state)
    sol = solve_slot(sc, state, time_limit=20.0)
    if not np.isfinite(opt):
        assert sol.status == "infeasible"
        return
    assert sol.status == "optimal" and sol.gap <= 1e-6 and sol.bound <= opt
    np.testing.assert_allclose(sol.cost, opt, rtol=1e-9)


def test_an_open_search_falls_back_to_enumeration(monkeypatch):
    """A search that cannot close its gap (simulated: every node after the root fails)
    ends in the enumeration when the slot has few enough patterns."""
    import solvers.slot as S
    from solvers.relaxation import Relaxed

    sc, state = _clustered(1, 5)
    opt, count = enumerate_optimum(sc, state)
    assert np.isfinite(opt) and S.ENUM_PATTERNS < count <= S.ENUM_FALLBACK
    real, calls = S.solve_relaxation, []

    def weak(*a, **k):
        calls.append(1)
        return real(*a, **k) if len(calls) == 1 else Relaxed("failed", -np.inf, None, None)

    monkeypatch.setattr(S, "solve_relaxation", weak)
    sol = S.solve_slot(sc, state)
    assert sol.status == "optimal" and sol.bound <= opt
    np.testing.assert_allclose(sol.cost, opt, rtol=1e-9)
    limited = S.solve_slot(sc, state, node_limit=3)  # a node limit: no enumeration
    assert limited.status in ("feasible", "limit") and limited.nodes <= 3


def test_relaxation_matrix_builder_equals_scipy_and_rejects_duplicates():
    """solvers.relaxation._csc (the cone program's constraint matrix without scipy's
    COO path) holds the same matrix as scipy's conversion, in canonical CSC form."""
    from scipy import sparse

    from solvers.relaxation import _csc

    rng = np.random.default_rng(3)
    flat = rng.choice(40 * 25, size=120, replace=False)
    rows, cols = flat // 25, flat % 25
    vals = rng.normal(size=120)
    got = _csc(rows, cols, vals, (40, 25))
    want = sparse.csc_matrix((vals, (rows, cols)), shape=(40, 25))
    assert got.has_canonical_format
    np.testing.assert_array_equal(got.toarray(), want.toarray())
    with pytest.raises(ValueError, match="duplicate"):
        _csc(np.r_[rows, rows[:1]], np.r_[cols, cols[:1]], np.r_[vals, 1.0], (40, 25))


def test_serving_and_option_branching_agree_where_migration_balances_loads():
    """M = 10 after 30 slots of k-means hover, UAV-UAV links present: the root
    relaxation splits the migrated tasks' executions (seed 11: every MT fractional);
    both branching rules prove the same optimum, the serving rule in far fewer
    relaxations."""
    from uavopt.channel import channel_state
    from uavopt.rollout import state_after

    sc = uavopt.load_scenario("calibrated-v1", n_mt=10)
    state = state_after(sc, policies.kmeans_hover, 11, 30)
    assert channel_state(sc, state.uav_pos, state.mt_pos).links.any()
    serving = solve_slot(sc, state, enumerate_below=0)
    option = solve_slot(sc, state, enumerate_below=0, branching="option")
    assert serving.status == option.status == "optimal"
    assert serving.decision.migrate.max() >= 0  # a task migrates at the optimum
    np.testing.assert_allclose(serving.cost, option.cost, rtol=2e-6)
    assert max(serving.bound, option.bound) <= min(serving.cost, option.cost)
    assert serving.nodes < option.nodes


def test_every_solver_result_speaks_one_protocol():
    """SlotSolution, NSGA2Result, PlanResult and ScipResult have status (a Status that
    equals its string), cost, bound, gap and time; Allocation names its bound too."""
    from solvers import SolverResult, Status, allocate
    from solvers.nsga2 import NSGA2Config, nsga2_slot

    sc, state = _instance("calibrated-v1", 3, n_uav=3, n_mt=5, area_side=350.0, delta_th=0.75)
    sol = solve_slot(sc, state)
    assert isinstance(sol, SolverResult) and isinstance(sol.status, Status)
    assert sol.status == "optimal" and f"{sol.status}" == "optimal"
    assert json.dumps({"s": sol.status}) == '{"s": "optimal"}'
    with pytest.raises(ValueError, match="unknown"):
        dataclasses.replace(sol, status="unknown")
    nsga = nsga2_slot(sc, state, NSGA2Config(pop_size=8, n_gen=2), seed=0)
    assert isinstance(nsga, SolverResult) and nsga.bound == -np.inf and np.isnan(nsga.gap)
    assert nsga.status == ("feasible" if nsga.feasible else "limit")
    alloc = allocate(sc, state, sol.decision.offload, sol.decision.migrate)
    assert alloc.bound == alloc.lower and 0 <= alloc.gap < 1e-9


def test_reduced_cost_fixing_drops_an_option_of_infinite_reduced_cost():
    """The relaxation gives +inf to options asked for but infeasible there
    (solvers.relaxation): fixing must drop them, not read a NaN margin."""
    from solvers.search import Search

    s = object.__new__(Search)  # fixed() reads the incumbent's cost alone
    s.best_cost = 1.0
    allowed = np.ones((2, 3), bool)
    reduced = np.array([[0.1, 0.2, np.inf], [0.0, 0.3, 0.4]])
    left, cut = s.fixed(allowed, 0.0, reduced)
    assert left is not None and not left[0, 2] and left.sum() == 5 and cut == np.inf
