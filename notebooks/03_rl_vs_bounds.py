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
# # 03 · RL against the bounds: how far is a learned policy from optimal?
#
# A paired notebook source (percent format: open it in Jupyter with jupytext, which
# the `dev` extra installs, or run it as a script: `python notebooks/03_rl_vs_bounds.py`).
# With `UAVOPT_QUICK=1` it runs on a tiny budget (the test suite runs it that way);
# without, at paper scale (calibrated-v1, 200 slots, seeds 0-2, several minutes on a
# laptop; the long cells show a progress bar). Its figures go to `$UAVOPT_NOTEBOOK_OUT`
# (default: a `uavopt-nb` folder in the system's temporary folder), never into
# the repository.
#
# Three measurements, all from `uavopt.step` only:
#
# 1. **Episode cost against achievable references and the certified bound** on the
#    same seeds: k-means hover at z_min and at z_max (`kmeans-high`), NSGA-II, causal
#    MPC and the clairvoyant planner (which knows the future: a reference, not a
#    competitor), each as its gap to the certified horizon lower bound
#    (`solvers.horizon_lower_bound`: no policy meeting the
#    constraints the bound keeps has its Σ C(t) below it on that seed).
# 2. **Certified per-slot gap** along the learned policy's own trajectory: at each
#    slot, the exact slot solver's optimum and lower bound at the policy's positions
#    and flight (`solvers.gap.slot_gaps`). The gap says how much of the policy's cost
#    is offloading and allocation that a solver would have done better.
# 3. **What the HAN attends to**: the learned policy's attention weights over the
#    MTs and the other UAVs, and its meta-path weights β, in one slot.

# %%
# uavopt first: it pins numpy's and torch's CPU kernels before they load, so the
# numbers equal the `uavopt` command's on any x86-64 machine (uavopt.kernels)
import uavopt  # isort: skip

import os
import sys
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rl.policy import load_policy
from solvers.episodes import solve_episode
from solvers.gap import slot_gaps
from solvers.horizon_bound import episode_gap, horizon_lower_bound
from solvers.nsga2 import NSGA2Config
from solvers.planner import PlannerConfig
from uavopt.io import format_table
from uavopt.rollout import run_episode

QUICK = os.environ.get("UAVOPT_QUICK") == "1"
# a shipped policy that meets δ_th in most slots (or a run folder / policy.pt): the
# best pure HAN-MATD3 (`uavopt-v6`, RESULTS.md §2); the han-matd3-paper (the `paper`
# preset) misses δ_th everywhere, which leaves section 2 empty
POLICY = "han-matd3-calibrated-v2"
# figures: $UAVOPT_NOTEBOOK_OUT, else a folder in the system's temporary folder
OUT = Path(os.environ.get("UAVOPT_NOTEBOOK_OUT") or Path(tempfile.gettempdir()) / "uavopt-nb")
sc = uavopt.load_scenario("calibrated-v1")
HORIZON = 6 if QUICK else sc.horizon
SEEDS = [0] if QUICK else [0, 1, 2]
NODES = 20 if QUICK else 200  # relaxations per slot of the exact slot solve (section 2)
OPTIONS = {
    "nsga2": NSGA2Config(pop_size=8, n_gen=3) if QUICK else NSGA2Config(),
    "planner": PlannerConfig(max_iter=40) if QUICK else PlannerConfig(),
}

# %% [markdown]
# ## 1. Episode cost Σ C(t) on the same seeds

# %%
rows, counted = [], []  # counted: each row's full summary (its violations by kind)
METHODS = ["kmeans", "kmeans-high", "nsga2", "mpc", "planner"]
bar = tqdm(total=(len(METHODS) + 1) * len(SEEDS) * HORIZON, desc="episodes", unit="slot")
for method in METHODS:
    for seed in SEEDS:
        bar.set_postfix_str(f"{method}, seed {seed}")
        row, *_ = solve_episode(sc, method, seed, HORIZON, OPTIONS)
        bar.update(HORIZON)
        keep = ("seed", "cost", "similarity", "violations")
        rows.append({"method": method, **{k: row[k] for k in keep}})
        counted.append(row)
for seed in SEEDS:
    bar.set_postfix_str(f"{POLICY}, seed {seed}")
    ep = run_episode(sc, load_policy(POLICY), seed, HORIZON)  # one policy per episode
    bar.update(HORIZON)
    keep = ("cost", "similarity", "violations")
    rows.append({"method": POLICY, "seed": seed, **{k: ep.summary[k] for k in keep}})
    counted.append(ep.summary)
bar.close()
print(format_table(rows, floatfmt=".4f"))
means = {
    m: float(np.mean([r["cost"] for r in rows if r["method"] == m]))
    for m in dict.fromkeys(r["method"] for r in rows)
}
print({m: round(c, 4) for m, c in means.items()})
bounds = {seed: horizon_lower_bound(sc, seed, HORIZON).bound for seed in SEEDS}
# the optimality gap (Σ C - LB) / |Σ C| against the seed's certified bound; none (nan)
# where an episode broke a constraint the bound keeps (docs/bounds.md)
for r, full in zip(rows, counted, strict=True):
    gap, r["gap_note"] = episode_gap(r["cost"], bounds[r["seed"]], full)
    r["gap_to_bound_%"] = 100 * gap
    if not r["gap_note"]:  # a bound: below every episode meeting its constraints
        assert r["cost"] >= bounds[r["seed"]] - 1e-9, r
print("certified horizon lower bound per seed:", {k: round(v, 4) for k, v in bounds.items()})
print(format_table([{"method": m, "gap_to_bound_%": np.mean([r["gap_to_bound_%"] for r in rows
                                                            if r["method"] == m])}
                    for m in means], floatfmt=".2f"))  # fmt: skip

# %% [markdown]
# ## 2. Certified per-slot gap of the learned policy

# %%
gaps, per_slot = [], {}
bar = tqdm(total=len(SEEDS) * HORIZON, desc="slot solves", unit="slot")
for seed in SEEDS:
    # a node limit, not a time limit: the same numbers on any machine, under any load
    g = slot_gaps(sc, load_policy(POLICY), seed, HORIZON, time_limit=None, node_limit=NODES,
                  progress=bar.update)  # fmt: skip
    gaps.append({"seed": seed, **g.summary()})
    per_slot[seed] = g
bar.close()
print(format_table(gaps, floatfmt=".4f"))

# %% [markdown]
# Left: each method's optimality gap to the certified horizon lower bound (bars: mean
# over the seeds, dots: the seeds; MPC and the planner are references, not bounds).
# Right: along the learned policy's own trajectory (first seed), its slot cost above
# the certified slot bound at its positions (the decision gap: better offloading and
# shares alone would gain at most this), with the slots where it missed δ_th marked.

# %%
import matplotlib
import matplotlib.ticker

if "ipykernel" not in sys.modules:  # a script: no display; Jupyter keeps inline plots
    matplotlib.use("Agg")
import matplotlib.pyplot as plt

fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 3.6))
for i, m in enumerate(means):
    mine = [r["gap_to_bound_%"] for r in rows if r["method"] == m]
    ax.bar(i, np.mean(mine), color="0.6")
    ax.plot([i] * len(mine), mine, "k.", ms=5)
labels = [m.replace("han-matd3-", "han-matd3\n") for m in means]
ax.set_xticks(range(len(means)), labels, fontsize=8)
ax.set_yscale("log")
ax.yaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
ax.yaxis.set_minor_formatter(matplotlib.ticker.ScalarFormatter())
ax.set_ylabel("(Σ C - bound) / |Σ C| [%]")
ax.set_title(f"{sc.name}, {HORIZON} slots, seeds {SEEDS}", fontsize=9)
ax.grid(axis="y", alpha=0.3)
g0 = per_slot[SEEDS[0]]
t = np.arange(len(g0.policy_cost))
ok = np.asarray(g0.policy_semantic_ok, bool) & np.asarray(g0.policy_feasible, bool)
bx.plot(t[ok], (g0.policy_cost - g0.bound)[ok], ".", ms=3, label="met δ_th: C(t) - slot bound")
bx.plot(t[~ok], np.zeros((~ok).sum()), "rx", ms=4, label="missed δ_th (no statistic)")
bx.set(xlabel="slot t", ylabel="decision gap C(t) - bound")
bx.set_title(f"{POLICY}, seed {SEEDS[0]}: certified per-slot decision gap", fontsize=9)
bx.legend(fontsize=7)
bx.grid(alpha=0.3)
fig.tight_layout()
OUT.mkdir(parents=True, exist_ok=True)
out = OUT / "03_rl_vs_bounds.png"
fig.savefig(out, dpi=120)
print(f"wrote {out}")


# %% [markdown]
# ## 3. The HAN's attention in one slot
#
# Each agent encodes its ego graph (its covered MTs and linked UAVs, from its own
# observation) with node-level attention per meta-path and semantic attention β over
# the two meta-paths (MT-UAV, UAV-UAV). The heatmap shows, per agent, the weight of
# each MT (mean over heads; 0 where not covered).

# %%
import torch

from rl.han import local_neighbourhood
from uavopt.env.observe import observe
from uavopt.rollout import state_after

pol = load_policy(POLICY)
st = state_after(sc, uavopt.policies.kmeans_hover, 0, 10)
ch = uavopt.channel_state(sc, st.uav_pos, st.mt_pos)
obs = torch.as_tensor(observe(sc, st, ch, np.zeros((sc.n_uav, 3))), dtype=torch.float32)
with torch.no_grad():
    _, att = pol.actor.enc(local_neighbourhood(obs, sc.n_uav, sc.n_mt), return_attention=True)
mt_att = att["node"]["mu"][:, 0, :-1, :].mean(-1).numpy()  # (N agents, M MTs)
beta = att["semantic"].reshape(sc.n_uav, -1).numpy()
print("meta-path weights β per agent (UAV-UAV, MT-UAV):")
print(np.round(beta, 3))
import matplotlib

if "ipykernel" not in sys.modules:
    matplotlib.use("Agg")
import matplotlib.pyplot as plt

fig, ax = plt.subplots(figsize=(6.4, 2.2))
im = ax.imshow(mt_att, cmap="viridis", aspect="auto")
ax.set_xlabel("MT")
ax.set_ylabel("agent (UAV)")
ax.set_yticks(range(sc.n_uav))
fig.colorbar(im, ax=ax, label="attention")
fig.tight_layout()
OUT.mkdir(parents=True, exist_ok=True)
fig.savefig(OUT / "03_attention.png", dpi=110)
print(f"wrote {OUT / '03_attention.png'}")
