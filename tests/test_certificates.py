"""Certificates only where they hold: co-located UAVs, a battery at exactly the hover
energy, NaN in any bound, and no gap for decisions that break a constraint the bound
keeps (docs/bounds.md)."""

import dataclasses
import itertools
import math

import numpy as np
import pytest

import uavopt
from solvers import allocate, solve_slot
from solvers.allocation import CertificateError, compute_budget
from solvers.enumeration import _pattern_choices, enumerate_best, enumerate_slot
from solvers.gap import slot_gaps
from solvers.horizon_bound import (
    bound_note,
    episode_gap,
    horizon_lower_bound,
    optimality_gap,
)
from solvers.slot import relative_gap
from solvers.slot_problem import slot_options
from tests import reference as ref
from uavopt.rollout import run_episode

# --- two UAVs at one point on paper-v1 -----------------------------------------------


def _colocated(n_mt: int, seed: int = 0) -> tuple[uavopt.Scenario, uavopt.State]:
    """paper-v1 (coverage interference): UAVs 0 and 1 clipped into the same corner at
    z_min, UAV 2 within link range of both, the MTs of ``reset``."""
    sc = uavopt.load_scenario("paper-v1", n_mt=n_mt)
    state = uavopt.reset(sc, np.random.default_rng(seed))
    pos = np.array([[0.0, 0.0, sc.z_min], [0.0, 0.0, sc.z_min], [200.0, 150.0, 90.0]])
    return sc, state.replace(uav_pos=pos)


def test_colocated_uavs_have_finite_channels_at_d_ref():
    """The free-space loss is held at d_ref (SPEC §4): the A2A gain between the pair is
    that of d_ref, and the third UAV's links to them, jammed by the co-located
    interferer, keep a small positive SINR (not 0: an infinite gain of the pair
    would jam them completely)."""
    sc, state = _colocated(10)
    ch = uavopt.channel_state(sc, state.uav_pos, state.mt_pos)
    for arr in ch:
        assert np.isfinite(np.asarray(arr, float)).all()
    at_ref = uavopt.channel.free_space_loss(sc, sc.d_ref)
    assert ch.gain_a2a[0, 1] == ch.gain_a2a[1, 0] == 1.0 / at_ref
    assert ch.links[2, 0] and ch.links[2, 1]
    assert 0.0 < ch.sinr_a2a[2, 0] < 1e-3 and 0.0 < ch.sinr_a2a[2, 1] < 1e-3
    assert ch.sinr_a2a[0, 1] > 1e5  # the pair: limited by UAV 2 at ~250 m, not by noise
    # the loop reference computes the same channel
    r = ref.channel(sc, state.uav_pos.tolist(), state.mt_pos.tolist())
    for (n, k), v in r["sinr_a2a"].items():
        np.testing.assert_allclose(ch.sinr_a2a[n, k], v, rtol=1e-9)


def test_the_casadi_model_has_the_floor_wherever_the_planners_can_reach_it():
    """CasADi's A2A SINR equals the model's at UAVs 0.3 m apart when d_min < d_ref
    (the floor is written there); with d_min ≥ d_ref the planners never get closer
    than d_min, where the two agree without it."""
    ca = pytest.importorskip("casadi")
    from solvers import casadi_model as cm

    pos = np.array([[0.0, 0.0, 60.0], [0.0, 0.3, 60.0], [200.0, 150.0, 90.0]])
    mts = np.array([[10.0, 10, 0], [300, 300, 0], [500, 20, 0]])
    sc = uavopt.load_scenario("paper-v1", d_min=0.0, n_mt=3)
    ch = uavopt.channel_state(sc, pos, mts)
    np.testing.assert_allclose(np.array(cm.a2a_sinr(sc, ca.DM(pos))["sinr"]), ch.sinr_a2a,
                               rtol=1e-12)  # fmt: skip
    apart = pos.copy()
    apart[1, 1] = 12.0  # beyond d_min = 10 m of the preset
    sc = uavopt.load_scenario("paper-v1", n_mt=3)
    ch = uavopt.channel_state(sc, apart, mts)
    np.testing.assert_allclose(np.array(cm.a2a_sinr(sc, ca.DM(apart))["sinr"]), ch.sinr_a2a,
                               rtol=1e-12)  # fmt: skip


def test_a_zero_rate_broadcasts_to_an_infinite_latency():
    """``_over`` with an ``(M, 1, 1)`` numerator over a ``(1, N, N)`` rate that has a 0
    (an SINR so low that 1 + r rounds to 1): inf there, the broadcast shape."""
    sc = uavopt.load_scenario("paper-v1")
    bits = np.array([1e6, 2e6, 3e6])[:, None, None]
    sinr = np.array([[[0.0, 1e-17, 2.0], [1.0, 0.0, 3.0], [4.0, 5.0, 0.0]]])
    lat = uavopt.cost.migration_latency(sc, bits, 1.0, sinr)
    assert lat.shape == (3, 3, 3)
    starved = np.broadcast_to((sinr == 0) | (sinr < 1e-16), lat.shape)
    assert np.all(lat[starved] == np.inf) and np.all(np.isfinite(lat[~starved]))
    torch = pytest.importorskip("torch")
    one = torch.tensor(1.0, dtype=torch.float64)
    on_torch = uavopt.cost.migration_latency(sc, torch.tensor(bits), one, torch.tensor(sinr))
    np.testing.assert_array_equal(on_torch.numpy(), lat)


@pytest.mark.parametrize("n_mt", [10, 14])
def test_evaluate_and_solve_slot_with_colocated_uavs_on_paper_v1(n_mt):
    """evaluate_slot and every method of solve_slot with two UAVs at one point, the
    evaluation equal to the loop reference; the exact bound below the greedy cost."""
    sc, state = _colocated(n_mt)
    dec = uavopt.policies.kmeans_hover(sc, state)
    m = uavopt.evaluate_slot(sc, state, dec)
    assert np.isfinite(m.cost)
    want = ref.evaluate(sc, state, dec)
    np.testing.assert_allclose(m.cost, want["cost"], rtol=1e-9)
    for method in ("greedy", "relaxed"):
        sol = solve_slot(sc, state, method=method)
        assert not np.isnan(sol.bound)
    free = dataclasses.replace(sc, delta_th=0.0)  # what the horizon bound's incumbent solves
    greedy = solve_slot(free, state, method="greedy")
    exact = solve_slot(free, state, node_limit=5)
    assert np.isfinite(greedy.cost) and exact.bound <= greedy.cost
    assert exact.bound <= exact.cost


@pytest.mark.parametrize("n_mt", [10, 14])
def test_horizon_bound_on_paper_v1_through_colocated_boxes(n_mt, monkeypatch):
    """Slots 15-19 of seed 0 and slot 19 of seed 1 put two UAVs' clipped boxes, hence
    the incumbents' UAVs, at one point: the bound runs through them, is finite and
    lies below k-means' Σ C(t)."""
    import solvers.horizon_bound as H

    sc = uavopt.load_scenario("paper-v1", n_mt=n_mt)
    real, colocated = H._state, []

    def spy(sc_, slot, xy):  # the incumbents' positions
        d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
        if (d[~np.eye(len(xy), dtype=bool)] == 0.0).any():
            colocated.append(slot.t)
        return real(sc_, slot, xy)

    monkeypatch.setattr(H, "_state", spy)
    for seed in (0, 1):
        colocated.clear()
        hb = horizon_lower_bound(sc, seed, horizon=20)
        assert set(colocated) == ({15, 16, 17, 18, 19} if seed == 0 else {19})
        assert np.isfinite(hb.bound) and np.isfinite(hb.slot_bounds).all()
        ep = run_episode(sc, uavopt.policies.kmeans_hover, seed, 20)
        assert hb.bound <= ep.summary["cost"]
        gap, note = episode_gap(ep.summary["cost"], hb.bound, ep.summary)
        assert note == "" and gap >= 0.0  # k-means misses δ_th: the cost bound holds


# --- a battery at exactly the hover energy -------------------------------------------


def _zero_budget(preset: str, uav: int) -> tuple[uavopt.Scenario, uavopt.State]:
    over = dict(n_uav=3, n_mt=4, area_side=400.0, delta_th=0.3 if preset == "paper-v1" else 0.7)
    sc = uavopt.load_scenario(preset, **over)
    state = uavopt.reset(sc, np.random.default_rng(9206))
    battery = state.battery.copy()
    battery[uav] = sc.dt * uavopt.cost.propulsion_power(sc, 0.0)
    return sc, state.replace(battery=battery)


@pytest.mark.parametrize("preset", ["calibrated-v1", "paper-v1"])
def test_pattern_bounds_at_zero_computing_budget_are_inf_not_nan(preset):
    """0 J left for computing at UAV 0: every pattern executing a task there has no
    feasible shares, bound inf (not inf - 1e-12 · inf = NaN); the others finite."""
    sc, state = _zero_budget(preset, 0)
    hover = uavopt.policies.hover(sc, state)
    assert compute_budget(sc, state, hover)[0] == 0.0
    combos = np.array(list(itertools.product(*_pattern_choices(slot_options(sc, state)))))
    res = allocate(sc, state.tile((len(combos),)), combos[..., 0], combos[..., 1])
    exe = np.where(combos[..., 1] >= 0, combos[..., 1], combos[..., 0])
    busy = (exe == 0).any(axis=1)
    assert not np.isnan(res.lower).any()
    assert np.all(res.lower[busy] == np.inf) and np.isfinite(res.lower[~busy]).all()
    assert np.all(res.metrics.violations["battery"][busy] > 0)
    assert np.all(res.lower[~busy] <= res.cost[~busy])


@pytest.mark.parametrize("preset", ["calibrated-v1", "paper-v1"])
@pytest.mark.parametrize("uav", [0, 1, 2])
def test_slot_at_zero_computing_budget_has_a_real_bound(preset, uav):
    """The slot's bound is the least finite pattern bound, strictly below the cost
    (not the cost itself standing in for a skipped bound, with a gap of 0)."""
    sc, state = _zero_budget(preset, uav)
    opt, _dec, _count = enumerate_slot(sc, state)
    sol = solve_slot(sc, state)
    assert sol.status == "optimal" and np.isfinite(sol.bound)
    assert sol.bound < sol.cost and sol.bound <= opt
    assert sol.gap == relative_gap(sol.cost, sol.bound) and 0.0 < sol.gap <= 1e-6
    np.testing.assert_allclose(sol.cost, opt, rtol=1e-12)
    m = uavopt.evaluate_slot(sc, state, sol.decision)
    assert m.violations["battery"].sum() == 0


# --- NaN in a bound is an error ------------------------------------------------------


def test_a_nan_pattern_bound_raises(monkeypatch):
    import solvers.allocation as A

    sc, state = _zero_budget("calibrated-v1", 0)
    monkeypatch.setattr(A, "allocation_lower_bound", lambda *a, **k: np.array(np.nan))
    with pytest.raises(CertificateError, match="allocation pattern bound"):
        allocate(sc, state, np.array([0, -1, -1, -1]), np.array([-1, -1, -1, -1]))


def test_a_nan_in_the_enumeration_raises_not_skipped(monkeypatch):
    import solvers.enumeration as E

    sc, state = _zero_budget("calibrated-v1", 0)
    real = E.allocate

    def one_nan(*a, **k):
        res = real(*a, **k)
        lower = res.lower.copy()
        lower[-1] = np.nan
        return dataclasses.replace(res, lower=lower)

    monkeypatch.setattr(E, "allocate", one_nan)
    flight = uavopt.Flight(*(np.asarray(f, float) for f in uavopt.policies.hover(sc, state)))
    with pytest.raises(CertificateError, match="pattern bounds"):
        enumerate_best(sc, state, flight)


def test_a_nan_relaxation_raises_in_solve_slot_and_the_search(monkeypatch):
    import solvers.search as S_
    import solvers.slot as S
    from solvers.relaxation import Relaxed

    sc, state = _zero_budget("calibrated-v1", 1)
    real = S.solve_relaxation
    monkeypatch.setattr(S, "solve_relaxation", lambda *a, **k: Relaxed("optimal", np.nan,
                        real(*a, **k).y, None))  # fmt: skip
    with pytest.raises(CertificateError, match="root relaxation"):
        solve_slot(sc, state)
    monkeypatch.undo()
    monkeypatch.setattr(S_, "solve_relaxation", lambda *a, **k: Relaxed("optimal", np.nan,
                        real(*a, **k).y, None))  # fmt: skip
    with pytest.raises(CertificateError, match="node relaxation"):
        solve_slot(sc, state, enumerate_below=0, gap=0.0)


def test_a_nan_box_relaxation_raises_in_the_horizon_bound(monkeypatch):
    import solvers.horizon_bound as H
    from solvers.relaxation import Relaxed

    sc = uavopt.load_scenario("paper-v1")
    monkeypatch.setattr(H, "conic_relaxation", lambda *a, **k: Relaxed("optimal", np.nan,
                        None, None))  # fmt: skip
    with pytest.raises(CertificateError, match="box relaxation"):
        horizon_lower_bound(sc, 0, horizon=2)
    with pytest.raises(CertificateError, match="horizon bound"):
        optimality_gap(1.0, np.nan)


# --- gaps: signed, guarded at 0, and none where the bound does not hold ----------------


def test_relative_gaps_are_signed_and_guarded_at_zero_cost():
    assert optimality_gap(-2.0, -3.0) == 0.5
    assert optimality_gap(-3.0, -2.0) == pytest.approx(-1 / 3)  # not clamped to 0
    assert optimality_gap(0.0, 0.0) == 0.0
    assert optimality_gap(0.0, -1.0) == math.inf and optimality_gap(0.0, 1.0) == -math.inf
    assert optimality_gap(math.inf, 1.0) == math.inf
    assert relative_gap(0.0, 0.0) == 0.0 and relative_gap(0.0, -1e-3) == math.inf
    assert relative_gap(-2.0, -2.0 + 1e-12) < 0.0  # rounding: shown, not clamped
    with pytest.raises(CertificateError, match="above the cost"):
        relative_gap(-2.0, -1.9)


def test_one_relative_gap_for_slots_episodes_and_batches():
    from solvers import slot
    from solvers.allocation import Allocation
    from solvers.result import relative_gap as one

    assert slot.relative_gap is one  # the slot solver's gap is the shared one
    values = [0.0, 1.0, -1.0, 2.5, -3.0, math.inf, -math.inf, math.nan]
    cost = np.array([c for c in values for b in values if not math.isnan(b)])
    bound = np.array([b for c in values for b in values if not math.isnan(b)])
    batched = one(cost, bound, check=False)  # elementwise, as every scalar call
    scalar = np.array([optimality_gap(c, b) for c, b in zip(cost, bound, strict=True)])
    np.testing.assert_array_equal(batched, scalar)
    assert batched.shape == cost.shape and isinstance(one(-2.0, -3.0), float)
    with pytest.raises(CertificateError, match="above the cost"):
        one(np.array([-2.0, -2.0]), np.array([-3.0, -1.0]))  # one broken entry raises
    alloc = Allocation(*[None] * 3, cost=np.array([0.0, -2.0]), decision=None,
                       multiplier=None, metrics=None, lower=np.array([-1.0, -3.0]))  # fmt: skip
    np.testing.assert_array_equal(alloc.gap, [math.inf, 0.5])


def test_bound_note_counts_only_the_constraints_the_bound_keeps():
    clean = {f"v_{k}": 0 for k in uavopt.VIOLATION_NAMES}
    assert bound_note(clean) == ""
    dropped = {**clean, "v_semantic": 20, "v_battery": 3, "v_collision": 2, "v_boundary": 1}
    assert bound_note(dropped) == ""  # δ_th, batteries, separation, area: bound holds
    broken = {**clean, "v_bw_budget": 8, "v_cpu_budget": 4, "v_semantic": 5}
    assert bound_note(broken) == "constraints broken: 12 violations (bw_budget 8, cpu_budget 4)"
    assert bound_note({"violations": 3}) == "constraints broken: 3 violations"
    assert bound_note({"violations": 0}) == ""
    assert bound_note({}) == "constraints not recorded"
    with pytest.raises(CertificateError, match="above the cost"):
        episode_gap(-3.0, -2.0, clean)  # a bound above an episode it holds for
    assert np.isnan(episode_gap(-3.0, -2.0, broken)[0])


def _shares_x4(sc: uavopt.Scenario, state: uavopt.State) -> uavopt.Decision:
    d = uavopt.policies.kmeans_hover(sc, state)
    return d.replace(bw=4 * d.bw, bw_mig=4 * d.bw_mig, cpu=4 * d.cpu)


def test_oversubscribed_shares_get_no_gap_to_the_horizon_bound():
    """k-means with every share ×4 (budgets broken, only counted) costs less than the
    horizon bound: the bound does not hold for it, and no gap is given."""
    sc = uavopt.load_scenario("calibrated-v1")
    ep = run_episode(sc, _shares_x4, 0, 5)
    hb = horizon_lower_bound(sc, 0, 5)
    assert ep.summary["cost"] < hb.bound  # outside the relaxation
    gap, note = episode_gap(ep.summary["cost"], hb.bound, ep.summary)
    assert np.isnan(gap)
    assert note.startswith("constraints broken: 30 violations (bw_budget 15, cpu_budget 15")
    g = slot_gaps(sc, _shares_x4, 0, 3, time_limit=None, node_limit=5)
    assert g.summary()["slots"] == 0 and np.isnan(g.summary()["relative_gap"])
    assert all(np.isnan(r["gap"]) and r["gap_note"] for r in g.rows())
    assert g.violations["v_bw_budget"] == 9
    assert episode_gap(float(g.policy_cost.sum()), hb.bound, g.violations)[1]


def test_compare_and_gap_cli_run_on_paper_v1_with_a_gap_where_it_holds(tmp_path, capsys):
    """`uavopt compare` and `uavopt gap` on paper-v1, 20 slots, M = 10 (through the
    slots whose boxes put two UAVs at one point): k-means misses δ_th, which the cost
    bound drops, so its row has a gap and no note."""
    import csv

    from uavopt.cli import main

    out = tmp_path / "c"
    main(["compare", "--scenario", "paper-v1", "--methods", "kmeans", "--seeds", "0",
          "--horizon", "20", "--out", str(out), "--quiet"])  # fmt: skip
    (rows_csv,) = [p for p in out.glob("paper-v1_compare_*.csv") if "summary" not in p.name]
    (row,) = list(csv.DictReader(open(rows_csv)))
    assert float(row["gap_to_bound"]) >= 0.0 and row["gap_note"] == ""
    assert int(row["v_semantic"]) == 20  # δ_th missed in every slot, the gap still holds
    main(["gap", "--scenario", "paper-v1", "--policy", "kmeans", "--seeds", "0", "--horizon",
          "20", "--node-limit", "3", "--out", str(out), "--quiet"])  # fmt: skip
    (gap_csv,) = out.glob("paper-v1_kmeans_*_gap.csv")
    (row,) = list(csv.DictReader(open(gap_csv)))
    assert float(row["optimality_gap"]) >= 0.0 and row["gap_note"] == ""
    assert int(row["slots"]) == 0 and row["decision_gap"] == "nan"  # δ_th out of reach
    capsys.readouterr()
