"""The paper's evaluation figures, regenerated: ``uavopt reproduce``.

One call writes, under one folder:

- ``convergence.png``: the evaluation return of every registered algorithm and
  ablation against transitions, mean and min-max band over training seeds, from
  the committed training outputs of ``benchmarks/rl_curves.py run`` (the paper's
  Fig. of reward convergence). Training is not part of this call: the runs take
  about 30 min each here; ``benchmarks/rl_curves.py run`` trains the missing ones
  (resumable) and the figure is redrawn from whatever has finished.
- ``n_mt.png``, ``bw_uav.png``, ``f_uav.png``: latency, similarity, energy and
  Σ C(t) against the number of MTs, the UAV bandwidth and the UAV CPU (the paper's
  sweeps), every method of the profile on the same seeds, mean ± 95 % CI, with the
  certified horizon lower bound (:func:`solvers.horizon_lower_bound`) drawn in the
  Σ C(t) panel. The sweeps run through :func:`solvers.sweep.run_sweep` (one file per
  episode: a killed run resumes); the bounds are cached the same way.
- ``attention.png``: the shipped HAN-MATD3 policy's UAV-to-UAV attention, averaged
  over the slots of its own episode with a link (the paper's attention figure), and
  its meta-path weights β.
- ``reproduce.csv`` (every point's summary) and ``reproduce.md`` (the numbers of each
  figure, as a table).

Profiles: ``quick`` (minutes: 30 slots, 2 seeds, three points per parameter, the
heuristics and the learned policies) and ``full`` (hours: the scenario's horizon, 5
seeds, five points per parameter, MPC and NSGA-II as well). The learned policies are
``han-matd3-calibrated-v2`` (``uavopt-v6``), trained for M = 10 (skipped at other M,
the skip reported), and ``han-matd3-randomized-v2`` (``uavopt-v6``), trained on randomised
scenarios covering every point (``uavopt train --randomize``).
"""

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import uavopt
from solvers.sweep import SweepSpec, plot_sweep, run_sweep, summarize_sweep
from uavopt.clitools import run_name
from uavopt.io import atomic_write_text, read_json, write_csv

__all__ = ["PROFILES", "Profile", "attention_figure", "convergence_figure", "reproduce"]

#: The shipped learned policy the attention figure uses (trained for M = 10).
POLICY = "han-matd3-calibrated-v2"
#: The shipped policy trained on randomised scenarios (M 6-14, the UAV bandwidth and
#: CPU, δ_th drawn per episode): the learned curve at every point of the sweeps.
RANDOMIZED = "han-matd3-randomized-v2"


@dataclass(frozen=True)
class Profile:
    """What ``uavopt reproduce`` runs.

    Attributes:
        horizon: slots per episode (``None``: the scenario's T).
        seeds: episode seeds of every point.
        methods: heuristics, solvers and learned policies of every sweep.
        sweeps: ``{parameter: values}``, each swept on its own around the scenario.
    """

    horizon: int | None
    seeds: tuple[int, ...]
    methods: tuple[str, ...]
    sweeps: dict[str, tuple[Any, ...]]


PROFILES = {
    "quick": Profile(
        horizon=30,
        seeds=(0, 1),
        methods=("all-local", "greedy", "kmeans", "kmeans-high", POLICY, RANDOMIZED),
        sweeps={"n_mt": (6, 10, 14), "bw_uav": (1e7, 2e7, 4e7), "f_uav": (2.5e9, 5e9, 1e10)},
    ),
    "full": Profile(
        horizon=None,
        seeds=(0, 1, 2, 3, 4),
        methods=(
            "all-local",
            "greedy",
            "kmeans",
            "kmeans-high",
            "nsga2",
            "mpc",
            POLICY,
            RANDOMIZED,
        ),
        sweeps={
            "n_mt": (6, 8, 10, 12, 14),
            "bw_uav": (5e6, 1e7, 2e7, 3e7, 4e7),
            "f_uav": (2.5e9, 3.75e9, 5e9, 7.5e9, 1e10),
        },
    ),
}

PANELS = ("latency", "similarity", "energy", "cost")


def _bounds(
    spec: SweepSpec, folder: Path, progress: Callable[[str], None] | None
) -> dict[tuple[str, Any], float]:
    """Mean over seeds of the certified horizon lower bound on Σ C(t) per point,
    each (point, seed) cached in its own file (atomic; reused when present, and
    copied from another point's file of the same scenario, e.g. the base one)."""
    from solvers.horizon_bound import horizon_lower_bound

    out = {}
    for param, values in spec.params.items():
        for value in values:
            sc = spec.point(param, value)
            horizon = sc.horizon if spec.horizon is None else spec.horizon
            got = []
            for seed in spec.seeds:
                key = run_name(f"seed{seed}", sc.to_dict(), "horizon-bound", seed, horizon)
                path = folder / "bounds" / f"{param}={value}" / f"{key}.json"
                if path.exists():
                    got.append(read_json(path)["bound"])
                    continue
                # the same scenario at another parameter's point (the base scenario)
                twin = next(iter(sorted((folder / "bounds").glob(f"*/{key}.json"))), None)
                if twin is not None:
                    b = float(read_json(twin)["bound"])
                else:
                    b = float(horizon_lower_bound(sc, seed, horizon).bound)
                    if progress is not None:
                        progress(f"  {param}={value} horizon lower bound, seed {seed}: {b:.4g}")
                path.parent.mkdir(parents=True, exist_ok=True)
                atomic_write_text(path, json.dumps({"bound": b, "seed": seed}))
                got.append(b)
            out[param, value] = float(np.mean(got))
    return out


def convergence_figure(path: Path, rl_outputs: Path, preset: str) -> dict[str, int]:
    """``path``: the learning curves of every registered algorithm under ``preset``
    in the committed outputs ``rl_outputs`` (see the module doc). Returns the number
    of finished training seeds per algorithm (0: none finished, left out)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .config import ALGORITHMS
    from .curves import plot_curves, run_curves

    curves = {a: run_curves(rl_outputs, a, preset) for a in ALGORITHMS}
    counts = {a: len(c) for a, c in curves.items()}
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    plot_curves(ax, {a: c for a, c in curves.items() if c})
    ax.set_title(f"calibrated-v1, preset {preset}: evaluation seeds 1000-1002", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return counts


def attention_figure(
    path: Path, policy: str = POLICY, seed: int = 0, horizon: int | None = None
) -> dict:
    """``path``: the policy's UAV-to-UAV node-level attention (the paper's attention
    figure): row i is what agent i gives each other UAV, averaged over the slots of
    its own episode ``seed`` where it has at least one UAV-UAV link, the self-loop
    left out and the rest renormalised (mean over heads); beside it the meta-path
    weights β (UAV-UAV, MT-UAV) averaged over every slot. Returns both matrices and
    the number of slots each row averages."""
    import matplotlib
    import torch

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uavopt.rollout import run_episode

    from .han import local_neighbourhood
    from .policy import load_policy

    pol = load_policy(policy)
    sc = uavopt.load_scenario("calibrated-v1")
    pol.check(sc)
    n = sc.n_uav
    states: list[uavopt.State] = []
    run_episode(sc, pol, seed, horizon, on_slot=lambda _t, st, *_: states.append(st))
    uu, counts, betas = np.zeros((n, n)), np.zeros(n), []
    pol.reset()  # the episode's observations again, in order, as the policy saw them
    for st in states:
        obs = torch.as_tensor(pol.observation(sc, st)[0], dtype=torch.float32)
        with torch.no_grad():
            nb = local_neighbourhood(obs, n, pol.dims.n_mt)  # M_max for a padded policy
            _, att = pol.actor.enc(nb, return_attention=True)
        w = att["node"]["uu"][:, 0, :-1, :].mean(-1).numpy()  # (N agents, N-1 others)
        betas.append(att["semantic"].reshape(n, -1).numpy())
        for i in range(n):
            if w[i].sum() > 1e-9:  # some link: the weights over the linked UAVs
                others = [j for j in range(n) if j != i]
                uu[i, others] += w[i] / w[i].sum()
                counts[i] += 1
    uu = np.where(counts[:, None] > 0, uu / np.maximum(counts, 1)[:, None], np.nan)
    np.fill_diagonal(uu, np.nan)
    beta = np.mean(betas, axis=0)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(7.5, 2.8))
    im = ax.imshow(uu, cmap="viridis", vmin=0, vmax=1)
    for (i, j), v in np.ndenumerate(uu):
        if np.isfinite(v):
            ax.text(j, i, f"{v:.2f}", ha="center", va="center", color="w", fontsize=8)
    ax.set(xlabel="neighbour UAV", ylabel="agent (UAV)", xticks=range(n), yticks=range(n))
    ax.set_title(f"{policy}: UAV-UAV attention, episode {seed}\n(slots with a link: "
                 f"{', '.join(str(int(c)) for c in counts)})", fontsize=8)  # fmt: skip
    fig.colorbar(im, ax=ax)
    bx.imshow(beta, cmap="magma", vmin=0, vmax=1, aspect="auto")
    bx.set(xticks=(0, 1), xticklabels=("UAV-UAV", "MT-UAV"), yticks=range(n))
    for (i, j), v in np.ndenumerate(beta):
        bx.text(j, i, f"{v:.2f}", ha="center", va="center", color="w", fontsize=8)
    bx.set_title("meta-path weights β (mean over slots)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"uu": np.round(uu, 4).tolist(), "beta": np.round(beta, 4).tolist(),
            "slots": counts.astype(int).tolist()}  # fmt: skip


def reproduce(
    profile: Profile,
    out: Path,
    rl_outputs: Path,
    preset: str = "uavopt-v6",
    backend: str = "local",
    workers: int = 2,
    address: str | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[Path]:
    """Every figure of the module doc under ``out``; returns the files written."""
    from solvers.config import NSGA2Config, PlannerConfig

    out.mkdir(parents=True, exist_ok=True)
    base = uavopt.load_scenario("calibrated-v1")
    options = {"nsga2": NSGA2Config(), "planner": PlannerConfig()}
    spec = SweepSpec(base, profile.sweeps, profile.methods, profile.seeds, profile.horizon,
                     options)  # fmt: skip
    folder = out / "episodes"

    def row_done(job: Any, row: dict[str, Any]) -> None:
        if progress is not None:
            progress(f"  {job.param}={job.value} {job.method} seed {job.seed}: "
                     f"return {row['return']:.4g} ({row['time']:.1f} s)")  # fmt: skip

    rows, notes = run_sweep(spec, folder, backend, workers, address, row_done)
    for note in notes:
        if progress is not None:
            progress(f"note: {note}")
    bounds = _bounds(spec, folder, progress)
    summary = summarize_sweep(rows)
    for e in summary:
        e["horizon_bound"] = bounds[e["param"], e["value"]]
    written = [out / "reproduce.csv"]
    write_csv(written[0], summary)
    horizon = profile.horizon or base.horizon
    for param in profile.sweeps:
        png = out / f"{param}.png"
        title = (f"calibrated-v1: {param} swept, {horizon} slots, seeds "
                 f"{list(profile.seeds)}, mean ± 95 % CI")  # fmt: skip
        mine = {v: b for (p, v), b in bounds.items() if p == param}
        plot_sweep(png, param, summary, title, PANELS, mine)
        written.append(png)
    counts = convergence_figure(out / "convergence.png", rl_outputs, preset)
    written.append(out / "convergence.png")
    beta = attention_figure(out / "attention.png", horizon=profile.horizon)
    written.append(out / "attention.png")
    written.append(out / "reproduce.md")
    atomic_write_text(written[-1], _markdown(summary, counts, preset, beta, notes))
    return written


def _markdown(summary, counts, preset, beta, notes) -> str:
    lines = ["# uavopt reproduce", "", f"Learning curves (preset {preset}): finished "
             "training seeds per algorithm: " + ", ".join(f"{a} {n}" for a, n in counts.items()),
             "", "| param | value | method | seeds | latency | similarity | energy | Σ C | "
             "horizon lower bound |", "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for e in summary:
        cells = [f"{e[c]:.4g} ± {e[c + '_ci95']:.2g}" for c in PANELS]
        lines.append(f"| {e['param']} | {e['value']:g} | {e['method']} | {e['seeds']} | "
                     + " | ".join(cells) + f" | {e['horizon_bound']:.4g} |")  # fmt: skip
    lines += ["", f"UAV-UAV attention of {POLICY} (row: agent, column: neighbour; slots "
              f"with a link per row {beta['slots']}): {beta['uu']}",
              f"Meta-path weights β per agent (UAV-UAV, MT-UAV): {beta['beta']}"]  # fmt: skip
    lines += [f"- {n}" for n in dict.fromkeys(notes)]
    return "\n".join(lines) + "\n"
