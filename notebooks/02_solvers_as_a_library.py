# ---
# jupyter:
#   jupytext:
#     cell_metadata_filter: -all
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
# ---

# %% [markdown]
# # 02 · The solvers as a library
#
# Per-slot solvers called from Python: the exact shares of a given offloading
# (`solvers.allocate`, closed-form KKT or cvxpy/Clarabel), the exact slot optimum
# with its certified lower bound (`solvers.solve_slot`), a SCIP cross-check when
# PySCIPOpt is installed (`pip install -e ".[scip]"`), and the certified lower bound
# on a whole episode (`solvers.horizon_lower_bound`). `UAVOPT_QUICK=1` runs it on a
# tiny budget (the test suite does).

# %%
import os

import uavopt
from solvers import allocate, horizon_lower_bound, solve_slot
from uavopt import policies
from uavopt.io import format_table
from uavopt.rollout import run_episode, state_after

QUICK = os.environ.get("UAVOPT_QUICK") == "1"
sc = uavopt.load_scenario("calibrated-v1")
state = state_after(sc, policies.kmeans_hover, seed=0, slots=10)  # one slot's state

# %% [markdown]
# ## 1. Exact shares of a fixed offloading
#
# For a fixed offloading and migration pattern the slot problem is convex in the
# shares (docs/model.md §10). The KKT solution is closed form and batched; the cvxpy
# statement solved by Clarabel is its cross-check.

# %%
greedy = policies.greedy(sc, state)
kkt = allocate(sc, state, greedy.offload, greedy.migrate)  # method="kkt"
cvx = allocate(sc, state, greedy.offload, greedy.migrate, method="clarabel")
equal = uavopt.evaluate_slot(sc, state, greedy)
print(format_table([
    {"shares": "equal (the heuristic's)", "cost": float(equal.cost)},
    {"shares": "exact, KKT", "cost": float(kkt.cost)},
    {"shares": "exact, cvxpy + Clarabel", "cost": float(cvx.cost)},
], floatfmt=".6f"))  # fmt: skip

# %% [markdown]
# ## 2. The exact slot optimum and its certificate
#
# Branch and bound over offloading and migration on perspective relaxations; the
# bound is certified (weak duality from a repaired dual point, docs/bounds.md), so
# `bound <= optimum <= cost` holds on every instance.

# %%
rows = []
for method in ("relaxed", "greedy", "exact"):
    sol = solve_slot(sc, state, method=method, gap=1e-6)
    rows.append({"method": method, "status": sol.status, "cost": sol.cost,
                 "bound": sol.bound, "gap": sol.gap, "nodes": sol.nodes,
                 "time [s]": sol.time})  # fmt: skip
print(format_table(rows, floatfmt=".6g"))
best = solve_slot(sc, state)
print("greedy offloading with equal shares costs", round(float(equal.cost), 6), "- the optimum",
      round(best.cost, 6), "(bound", round(best.bound, 6), ")")  # fmt: skip

# %%
try:
    from solvers.scip import solve_slot_scip
except ImportError:
    solve_slot_scip = None
if solve_slot_scip is not None:
    try:
        ref = solve_slot_scip(sc, state, time_limit=10 if QUICK else 60)
        print("SCIP:", ref.status, "cost", ref.cost)
    except ImportError:
        print("SCIP cross-check skipped: pip install -e '.[scip]'")

# %% [markdown]
# ## 3. A certified lower bound on a whole episode
#
# No policy, causal or clairvoyant, has a smaller Σ C(t) on the episode than
# `horizon_lower_bound` (docs/bounds.md §6): here beside k-means' achieved cost.

# %%
horizon = 5 if QUICK else 50
lb = horizon_lower_bound(sc, seed=0, horizon=horizon)
km = run_episode(sc, policies.kmeans_hover, 0, horizon).summary["cost"]
print(
    f"{horizon} slots: k-means Σ C = {km:.4f}, certified lower bound {lb.bound:.4f} "
    f"(k-means is within {100 * (km - lb.bound) / abs(km):.1f} % of it)"
)
assert lb.bound <= km
