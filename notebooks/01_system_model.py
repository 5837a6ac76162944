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
# # 01 · The system model
#
# The model of docs/model.md, written once in `uavopt` (numpy or torch, any batch
# shape): a scenario, a state, a decision, one slot evaluated and stepped. A paired
# notebook source (percent format): open it in Jupyter with jupytext (the `dev`
# extra), or run it as a script. `UAVOPT_QUICK=1` runs it on a tiny budget (the test
# suite does); figures go to `$UAVOPT_NOTEBOOK_OUT` (default: a `uavopt-nb`
# folder in the system's temporary folder), never into the repository.

# %%
# uavopt first: it pins numpy's and torch's CPU kernels before they load, so the
# numbers equal the `uavopt` command's on any x86-64 machine (uavopt.kernels)
import uavopt  # isort: skip

import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from uavopt import policies
from uavopt.io import format_table
from uavopt.rollout import run_episode

QUICK = os.environ.get("UAVOPT_QUICK") == "1"
# figures: $UAVOPT_NOTEBOOK_OUT, else a folder in the system's temporary folder
OUT = Path(os.environ.get("UAVOPT_NOTEBOOK_OUT") or Path(tempfile.gettempdir()) / "uavopt-nb")

# %% [markdown]
# ## 1. A scenario and its parameters
#
# Presets (`calibrated-v1`, `paper-v1`) or TOML files; every parameter has a unit, a
# range and the SPEC section it comes from (`uavopt scenario show` prints them all).

# %%
sc = uavopt.load_scenario("calibrated-v1")
keys = ("n_uav", "n_mt", "area_side", "horizon", "bw_uav", "f_uav", "delta_th", "w_latency")
print(format_table([{"parameter": k, "value": getattr(sc, k)} for k in keys]))

# %% [markdown]
# ## 2. One slot: state, decision, metrics
#
# `reset` draws the UAVs, MTs and tasks from an explicit generator; a heuristic turns
# the state into a `Decision`; `evaluate_slot` gives latency, energy, similarity,
# the cost C(t) and every constraint's violation count.

# %%
rng = np.random.default_rng(0)
state = uavopt.reset(sc, rng, batch=(4,))
decision = policies.kmeans_hover(sc, state)
m = uavopt.evaluate_slot(sc, state, decision)
print("cost C(t) per entry:", np.round(m.cost, 4))
print("similarity δ(t):", np.round(m.similarity, 3), "threshold", sc.delta_th)
print("violations:", {k: int(v.sum()) for k, v in m.violations.items() if v.sum()})

# %% [markdown]
# A decision that breaks a constraint is evaluated as given and counted, never
# clipped; `check_decision` names what is broken.

# %%
bad = decision.replace(bw=decision.bw * 3.0)  # over the uplink budget
try:
    uavopt.check_decision(sc, state, bad)
except uavopt.DecisionError as exc:
    print("DecisionError:", str(exc).splitlines()[0])

# %% [markdown]
# ## 3. Whole episodes of the heuristics

# %%
horizon = 20 if QUICK else sc.horizon
rows = []
for name in ("all-local", "greedy", "kmeans"):
    for seed in (0, 1):
        s = run_episode(sc, policies.POLICIES[name], seed, horizon).summary
        rows.append({"policy": name, "seed": seed, "cost": s["cost"], "return": s["return"],
                     "similarity": s["similarity"], "sem_ok": s["sem_ok"]})  # fmt: skip
print(format_table(rows, floatfmt=".4f"))

# %%
ep = run_episode(sc, policies.kmeans_hover, 0, horizon, record=True)
import matplotlib

if "ipykernel" not in sys.modules:  # a script: no display; Jupyter keeps inline plots
    matplotlib.use("Agg")
import matplotlib.pyplot as plt

fig, (ax, bx) = plt.subplots(1, 2, figsize=(9, 3.6))
for n in range(sc.n_uav):
    ax.plot(ep.uav_path[:, n, 0], ep.uav_path[:, n, 1], lw=1.5, label=f"UAV {n}")
for k in range(sc.n_mt):
    ax.plot(ep.mt_path[:, k, 0], ep.mt_path[:, k, 1], color="0.7", lw=0.6)
ax.set_xlim(0, sc.area_side)
ax.set_ylim(0, sc.area_side)
ax.set_aspect("equal")
ax.set_title("k-means hover: UAV paths over the MTs' (grey)", fontsize=9)
ax.legend(fontsize=7)
bx.plot([r["similarity"] for r in ep.slots], lw=1)
bx.axhline(sc.delta_th, color="C3", ls="--", lw=1, label="δ_th")
bx.set_xlabel("slot")
bx.set_ylabel("δ(t)")
bx.legend(fontsize=7)
fig.tight_layout()
OUT.mkdir(parents=True, exist_ok=True)
fig.savefig(OUT / "01_system_model.png", dpi=110)
print(f"wrote {OUT / '01_system_model.png'}")
