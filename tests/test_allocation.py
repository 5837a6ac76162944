"""Per-slot resource allocation: KKT (exact, vectorised) against Clarabel (cvxpy DPP)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import uavopt
from solvers import allocate, allocation_coefficients
from solvers.allocation import _clarabel_problem, allocation_objective
from uavopt import policies

PRESETS = ["calibrated-v1", "paper-v1"]


def random_pattern(sc, state, rng, p_local=0.2, p_mig=0.4):
    """A valid random pattern: each MT to a random covering UAV (or local), and a
    random share of the served tasks migrated along existing links."""
    ch = uavopt.channel_state(sc, state.uav_pos, state.mt_pos)
    score = np.where(ch.cover, rng.random(ch.cover.shape), -1.0)
    best = score.argmax(axis=-2)
    has = ch.cover.any(axis=-2) & (rng.random(best.shape) > p_local)
    offload = np.where(has, best, -1)
    serv = np.where(offload >= 0, offload, 0)
    links = np.take_along_axis(ch.links, serv[..., :, None], axis=-2)  # (..., M, N)
    pick = np.where(links, rng.random(links.shape), -1.0)
    target = pick.argmax(axis=-1)
    ok = (offload >= 0) & links.any(axis=-1) & (rng.random(target.shape) < p_mig)
    return offload.astype(np.int64), np.where(ok, target, -1).astype(np.int64)


def _instance(preset, seed, batch=(), **over):
    sc = uavopt.load_scenario(preset, **over)
    rng = np.random.default_rng(seed)
    state = uavopt.reset(sc, rng, batch)
    offload, migrate = random_pattern(sc, state, rng)
    return sc, state, offload, migrate


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), preset=st.sampled_from(PRESETS))
def test_kkt_equals_clarabel(seed, preset):
    sc, state, offload, migrate = _instance(preset, seed, (3,), n_mt=8)
    kkt = allocate(sc, state, offload, migrate, "kkt")
    cla = allocate(sc, state, offload, migrate, "clarabel")
    coef = allocation_coefficients(sc, state, offload, migrate)
    f_k = allocation_objective(coef, kkt.bw, kkt.bw_mig, kkt.cpu)
    f_c = allocation_objective(coef, cla.bw, cla.bw_mig, cla.cpu)
    np.testing.assert_allclose(f_k, f_c, rtol=1e-6)
    assert np.all(f_k <= f_c * (1 + 1e-9))  # the exact optimum is never worse
    np.testing.assert_allclose(kkt.cost, cla.cost, rtol=1e-6, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), preset=st.sampled_from(PRESETS))
def test_budgets_hold_and_equal_shares_never_win(seed, preset):
    sc, state, offload, migrate = _instance(preset, seed, (16,))
    res = allocate(sc, state, offload, migrate)
    m = uavopt.evaluate_slot(sc, state, res.decision)
    for k in ["bw_budget", "bw_mig_budget", "cpu_budget", "bw_positive",
              "bw_mig_positive", "cpu_positive", "offload_coverage", "migrate_link"]:  # fmt: skip
        assert m.violations[k].sum() == 0, k
    eq = policies.equal_shares(sc, offload, migrate)
    m_eq = uavopt.evaluate_slot(sc, state, res.decision.replace(bw=eq[0], bw_mig=eq[1], cpu=eq[2]))
    assert np.all(res.cost <= m_eq.cost + 1e-15)
    np.testing.assert_array_equal(res.cost, m.cost)  # the cost is the model's C(t)


def test_kkt_conditions_hold():
    sc, state, offload, migrate = _instance("calibrated-v1", 3, (32,))
    res = allocate(sc, state, offload, migrate)
    coef = allocation_coefficients(sc, state, offload, migrate)
    for key, owner, x, pool in [
        ("a", "serv", res.bw, sc.bw_uav),
        ("b", "src", res.bw_mig, sc.bw_a2a),
    ]:
        own = coef[owner]
        for b in range(32):
            for n in range(sc.n_uav):
                sel = own[b] == n
                if sel.any():
                    lam = coef[key][b, sel] / x[b, sel] ** 2  # equal marginal gain
                    np.testing.assert_allclose(lam, lam[0], rtol=1e-10)
                    np.testing.assert_allclose(x[b, sel].sum(), pool, rtol=1e-12)
    f = res.cpu
    for b in range(32):
        for n in range(sc.n_uav):
            sel = coef["exe"][b] == n
            if not sel.any():
                continue
            grad = coef["c"][b, sel] / f[b, sel] ** 2 - 2 * coef["e"][b, sel] * f[b, sel]
            total = f[b, sel].sum()
            if total < sc.f_uav * (1 - 1e-12):  # slack budget: stationary point, μ = 0
                np.testing.assert_allclose(grad, 0.0, atol=1e-12 * np.abs(coef["c"][b, sel]).max())
            else:  # binding budget: one multiplier μ ≥ 0 for every task of the pool
                assert np.all(grad > 0)
                np.testing.assert_allclose(grad, grad[0], rtol=1e-9)


def test_slack_cpu_budget_gives_the_unconstrained_optimum():
    """With a huge CPU pool the budget is slack: f = (c / 2e)^(1/3) exactly."""
    sc, state, offload, migrate = _instance("calibrated-v1", 5, (4,), f_uav=1e13)
    res = allocate(sc, state, offload, migrate)
    coef = allocation_coefficients(sc, state, offload, migrate)
    used = coef["exe"] >= 0
    free = np.cbrt(coef["c"][used] / (2 * coef["e"][used]))
    np.testing.assert_allclose(res.cpu[used], free, rtol=1e-12)
    assert np.all(res.multiplier == 0)


@pytest.mark.parametrize("batch", [(), (2,), (3, 2)])
def test_batch_shapes(batch):
    sc, state, offload, migrate = _instance("paper-v1", 7, batch)
    res = allocate(sc, state, offload, migrate)
    assert res.bw.shape == (*batch, sc.n_mt) and res.cost.shape == batch
    if batch:
        one = allocate(sc, state.index((0,) * len(batch)), offload[(0,) * len(batch)],
                       migrate[(0,) * len(batch)])  # fmt: skip
        np.testing.assert_allclose(res.cost[(0,) * len(batch)], one.cost, rtol=1e-14)


def test_the_dpp_problem_is_built_once():
    sc, state, offload, migrate = _instance("calibrated-v1", 1, (2,))
    allocate(sc, state, offload, migrate, "clarabel")
    before = _clarabel_problem.cache_info()
    allocate(sc, state, offload, migrate, "clarabel")
    after = _clarabel_problem.cache_info()
    assert after.misses == before.misses and after.hits > before.hits


def test_bad_patterns_are_refused():
    sc, state, offload, migrate = _instance("calibrated-v1", 2, (), r_u2m=200.0)
    far = uavopt.channel_state(sc, state.uav_pos, state.mt_pos).cover
    m = int(np.argmin(far.any(axis=0)))  # an MT covered by nobody, if any
    if not far[:, m].any():
        bad = offload.copy()
        bad[m] = 0
        with pytest.raises(uavopt.DecisionError, match="offload_coverage"):
            allocate(sc, state, bad, np.full_like(migrate, -1))
    local_mig = np.full_like(migrate, -1)
    local_mig[offload < 0] = 0
    if (offload < 0).any():
        with pytest.raises(uavopt.DecisionError, match="migrate_local"):
            allocate(sc, state, offload, local_mig)
    with pytest.raises(uavopt.DecisionError, match="must hold integers"):
        allocate(sc, state, offload.astype(float), migrate)
    with pytest.raises(ValueError, match="method must be"):
        allocate(sc, state, offload, migrate, method="scip")


def test_colocated_uavs_and_zero_coefficients_get_positive_shares_and_finite_cost():
    """Two UAVs at one point: the A2A gain is that of d_ref (SPEC §4), finite, and the
    migration alone in its pool gets the pool, C(t) finite. A coefficient b = 0 (no
    model state gives one any more; the KKT rule still covers it) gets a positive
    share, ZERO_COEF_SHARE of its pool beside others, who lose a relative 1e-9."""
    from solvers.allocation import ZERO_COEF_SHARE, inverse_share_kkt

    sc = uavopt.load_scenario(n_uav=2, n_mt=2)
    state = uavopt.State(
        uav_pos=np.array([[0.0, 0, 60], [0, 0, 60]]),
        mt_pos=np.array([[10.0, 10, 0], [20, 5, 0]]),
        mt_vel=np.zeros(2),
        mt_heading=np.zeros(2),
        mt_heading_mean=np.zeros(2),
        task_bits=np.full(2, 4e6),
        battery=np.full(2, sc.e_batt),
        t=np.array(0),
    )
    res = allocate(sc, state, np.array([0, 0]), np.array([1, -1]))
    b = allocation_coefficients(sc, state, np.array([0, 0]), np.array([1, -1]))["b"]
    assert 0.0 < b[0] < np.inf  # the migration takes a (short) time
    assert res.bw_mig[0] == sc.bw_a2a  # alone in UAV 0's A2A pool
    assert np.isfinite(res.cost) and res.metrics.violations["bw_mig_positive"] == 0
    x = inverse_share_kkt(np.array([0.0, 1.0, 4.0]), np.array([0, 0, 0]), 1, 1.0)
    eps = ZERO_COEF_SHARE
    np.testing.assert_allclose(x, [eps, (1 - eps) / 3, 2 * (1 - eps) / 3], rtol=1e-12)
    alone = inverse_share_kkt(np.array([0.0, 0.0, 2.0]), np.array([0, 0, 1]), 2, 1.0)
    np.testing.assert_allclose(alone, [0.5, 0.5, 1.0])


# --- the battery as a constraint ----------------------------------------------------


def _low_battery(sc, state, offload, migrate, frac, rng):
    """The state with each UAV's battery at its hover energy + ``frac`` (random per
    UAV, in (0, 1) x frac) of the computing energy the unconstrained shares spend."""
    free = allocate(sc, state, offload, migrate)
    fly = sc.dt * uavopt.cost.propulsion_power(sc, np.zeros(state.battery.shape))
    comp = state.battery - free.metrics.battery_next - fly
    scale = frac * rng.uniform(0.2, 1.0, state.battery.shape)
    comp = np.maximum(comp, 0.0)  # UAVs computing nothing: rounding, not energy
    return state.replace(battery=fly + scale * comp + 1e-6), comp


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), preset=st.sampled_from(PRESETS))
def test_binding_battery_kkt_equals_clarabel_and_holds(seed, preset):
    sc, state, offload, migrate = _instance(preset, seed, (3,), n_mt=8)
    rng = np.random.default_rng(seed)
    low, comp = _low_battery(sc, state, offload, migrate, 0.9, rng)
    kkt = allocate(sc, low, offload, migrate, "kkt")
    cla = allocate(sc, low, offload, migrate, "clarabel")
    for res in (kkt, cla):
        assert res.metrics.violations["battery"].sum() == 0
        assert res.metrics.violations["cpu_budget"].sum() == 0
    coef = allocation_coefficients(sc, low, offload, migrate)
    f_k = allocation_objective(coef, kkt.bw, kkt.bw_mig, kkt.cpu)
    f_c = allocation_objective(coef, cla.bw, cla.bw_mig, cla.cpu)
    np.testing.assert_allclose(f_k, f_c, rtol=1e-6)
    assert np.all(f_k <= f_c * (1 + 1e-8))
    # where a battery bound, the constrained optimum costs more than the free one
    free = allocate(sc, state, offload, migrate)
    bound = (comp > 1e-6).any(-1)
    assert np.all(kkt.cost[bound] >= free.cost[bound] - 1e-15)


def test_a_binding_battery_is_met_with_lower_shares():
    """calibrated-v1 after 30 slots of k-means hover, UAV 0's battery at its flight
    energy + half its computing energy: lowering that UAV's CPU shares meets it."""
    from uavopt.rollout import state_after

    sc = uavopt.load_scenario("calibrated-v1")
    state = state_after(sc, policies.kmeans_hover, 0, 30)
    d = policies.kmeans_hover(sc, state)
    free = allocate(sc, state, d.offload, d.migrate)
    fly = sc.dt * uavopt.cost.propulsion_power(sc, np.zeros(sc.n_uav))
    comp = state.battery - free.metrics.battery_next - fly
    assert comp[0] > 0
    battery = state.battery.copy()
    battery[0] = fly[0] + 0.5 * comp[0]
    low = state.replace(battery=battery)
    res = allocate(sc, low, d.offload, d.migrate)
    assert res.metrics.violations["battery"].sum() == 0
    assert res.cost > free.cost
    cla = allocate(sc, low, d.offload, d.migrate, "clarabel")
    np.testing.assert_allclose(res.cost, cla.cost, rtol=1e-7)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), preset=st.sampled_from(PRESETS), low=st.booleans())
def test_pattern_lower_bound_is_below_every_feasible_allocation(seed, preset, low):
    """Allocation.lower (weak duality at the KKT multipliers) lies below the cost of the
    KKT shares, of Clarabel's, and of equal shares wherever those meet the battery;
    and within 1e-8 of the KKT cost (tight)."""
    sc, state, offload, migrate = _instance(preset, seed, (4,), n_mt=8)
    if low:
        state, _comp = _low_battery(sc, state, offload, migrate, 0.7, np.random.default_rng(seed))
    kkt = allocate(sc, state, offload, migrate)
    cla = allocate(sc, state, offload, migrate, "clarabel")
    assert np.all(kkt.lower <= kkt.cost) and np.all(kkt.lower <= cla.cost)
    np.testing.assert_allclose(kkt.lower, kkt.cost, rtol=1e-8)
    eq = policies.equal_shares(sc, offload, migrate)
    m_eq = uavopt.evaluate_slot(sc, state, kkt.decision.replace(bw=eq[0], bw_mig=eq[1], cpu=eq[2]))
    ok = m_eq.violations["battery"] == 0
    assert np.all(kkt.lower[ok] <= m_eq.cost[ok])
