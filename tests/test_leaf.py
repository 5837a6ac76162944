"""The serving-fixed leaves of the slot search, solved by their pools
(:mod:`solvers.leaf`), against listing every pattern (:func:`enumerate_best`)."""

import numpy as np
import pytest

import uavopt
from solvers import leaf as L
from solvers.enumeration import enumerate_best
from solvers.slot_problem import all_options, best_similarity, slot_options
from tests.test_slot_solver import _with_low_battery


def _crowded(seed: int, n_mt: int, spread: float = 150.0):
    """calibrated-v1 with the UAVs within ±``spread`` m of one point and the MTs
    around it: every UAV pair linked, so every served task has several executors."""
    sc = uavopt.load_scenario("calibrated-v1", n_mt=n_mt)
    rng = np.random.default_rng(seed)
    state = uavopt.reset(sc, rng)
    centre = rng.uniform(400.0, sc.area_side - 400.0, 2)
    uav = state.uav_pos.copy()
    uav[:, :2] = centre + rng.uniform(-spread, spread, (sc.n_uav, 2))
    mt = state.mt_pos.copy()
    mt[:, :2] = centre + rng.uniform(-250.0, 250.0, (n_mt, 2))
    return sc, state.replace(uav_pos=uav, mt_pos=mt)


def _serving_regions(sc, state, rng, count: int):
    """``count`` random serving-fixed regions: each MT served by its best-δ UAV
    (mostly, so that δ_th is often reached), another covering UAV, or local; every
    execution allowed there."""
    opts = slot_options(sc, state)
    full = all_options(opts)
    n = sc.n_uav
    best, _delta = best_similarity(opts)
    serv_of_col = np.concatenate([[-1], np.repeat(np.arange(n), n)])
    regions = []
    for _ in range(count):
        region = np.zeros_like(full)
        for m in range(sc.n_mt):
            cover = np.unique(serv_of_col[1:][full[m, 1:]])
            u = rng.uniform()
            if cover.size and u < 0.95:
                s = best[m] if u < 0.75 else rng.choice(cover)
                region[m] = full[m] & (serv_of_col == s)
            else:
                region[m, 0] = True
        regions.append(region)
    return opts, regions


def _check_leaf(sc, state, opts, region, tables):
    flight = uavopt.policies.hover(sc, state)
    want = enumerate_best(sc, state, flight, opts=opts, allowed=region)
    got = L.leaf_best(sc, state, flight, opts, region, tables)
    assert got[2] == want[2]  # the same patterns
    if not np.isfinite(want[0]):
        assert not np.isfinite(got[0]) and got[1] is None
        return False
    np.testing.assert_allclose(got[0], want[0], rtol=1e-12)
    m = uavopt.evaluate_slot(sc, state, got[1])
    assert m.cost == pytest.approx(got[0], rel=1e-15)
    assert m.similarity >= sc.delta_th and m.violations["battery"].sum() == 0
    # certified: never above the listing's bound (each pattern's weak duality), by at
    # most the rounding margin below it
    assert got[3] <= want[3] and got[3] >= want[3] - 1e-9 * abs(want[3])
    assert got[3] <= got[0]
    return True


@pytest.mark.parametrize("block", [1 << 16, 5])
@pytest.mark.parametrize("full_table", [True, False])
@pytest.mark.parametrize("seed", range(3))
def test_leaf_by_pools_equals_listing_every_pattern(seed, full_table, block, monkeypatch):
    monkeypatch.setattr(L, "GRID_BLOCK", block)  # 5: the grid in blocks of one row
    if not full_table:  # the per-leaf tables of larger slots
        monkeypatch.setattr(L, "FULL_TABLE_MTS", 0)
    sc, state = _crowded(seed, 7)
    rng = np.random.default_rng(100 + seed)
    opts, regions = _serving_regions(sc, state, rng, 6)
    tables = L.LeafTables(sc, state, uavopt.policies.hover(sc, state))
    reached = sum(_check_leaf(sc, state, opts, r, tables) for r in regions)
    assert reached >= 1


@pytest.mark.parametrize("frac", [0.3, 0.7])
def test_leaf_by_pools_with_a_binding_battery(frac):
    sc, state = _crowded(5, 6)
    low, comp = _with_low_battery(sc, state, frac, 0)
    assert comp > 0
    rng = np.random.default_rng(7)
    opts, regions = _serving_regions(sc, low, rng, 5)
    tables = L.LeafTables(sc, low, uavopt.policies.hover(sc, low))
    assert sum(_check_leaf(sc, low, opts, r, tables) for r in regions) >= 1


def test_a_region_that_leaves_the_serving_open_is_listed():
    sc, state = _crowded(1, 5)
    opts = slot_options(sc, state)
    region = all_options(opts)
    assert L.serving_of(region, sc.n_uav) is None
    flight = uavopt.policies.hover(sc, state)
    got = L.leaf_best(sc, state, flight, opts, region)
    want = enumerate_best(sc, state, flight, opts=opts, allowed=region)
    assert got[0] == want[0] and got[2] == want[2] and got[3] == want[3]


def _search(sc, state):
    from solvers.search import Search, SlotProblem

    opts = slot_options(sc, state)
    flight = uavopt.policies.hover(sc, state)
    p = SlotProblem(sc, state, opts, flight, L.compute_budget(sc, state, flight), 0.0, False)
    return Search(p, 0.0, "serving", 5_000_000, None, None), opts


def test_a_leaf_beyond_the_whole_tables_is_listed_only_while_its_tables_are_small(
    monkeypatch,
):
    """Beyond FULL_TABLE_MTS a serving-fixed region is listed only where its per-leaf
    CPU tables (Σ_k 2^(tasks that may execute on k) · M entries) stay within
    LEAF_TABLE_CELLS, whatever its pattern count."""
    import solvers.search as S

    m = L.FULL_TABLE_MTS + 6
    sc, state = _crowded(3, m)
    search, _opts = _search(sc, state)
    n = sc.n_uav
    col = np.zeros((m, 1 + n * n), bool)

    def served_at_home(of):  # MT i served and executed by UAV of(i): one pattern
        region = col.copy()
        for i in range(m):
            region[i, 1 + of(i) * n + of(i)] = True
        return region

    spread = served_at_home(lambda i: i % n)
    cells_spread = sum(2 ** int(np.sum(np.arange(m) % n == k)) for k in range(n)) * m
    assert cells_spread <= S.LEAF_TABLE_CELLS and search.listable(spread)
    heap = served_at_home(lambda i: 0)  # one pattern, but 2^M · M entries on UAV 0
    cells_heap = (2**m + (n - 1)) * m
    assert cells_heap > S.LEAF_TABLE_CELLS and not search.listable(heap)
    monkeypatch.setattr(S, "LEAF_TABLE_CELLS", cells_heap)  # the limit itself: listed
    assert search.listable(heap)
    monkeypatch.setattr(S, "LEAF_TABLE_CELLS", cells_spread - 1)
    assert not search.listable(spread)
    # the pattern count still applies: every MT free between two executors
    wide = spread.copy()
    for i in range(m):
        s = i % n
        wide[i, 1 + s * n + (s + 1) % n] = True
    monkeypatch.setattr(S, "LEAF_TABLE_CELLS", 2**40)
    assert 2**m > search.leaf_patterns or search.listable(wide)
    search.leaf_patterns = 2**m - 1
    assert not search.listable(wide)
