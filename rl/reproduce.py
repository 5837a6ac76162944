"""The paper's evaluation figures, regenerated: ``uavopt reproduce``.

One call writes, under one folder:

- ``convergence.png``: the evaluation return of every registered algorithm and
  ablation against transitions, mean and min-max band over training seeds, from
  the committed training outputs of ``benchmarks/rl_curves.py run`` (the paper's
  Fig. of reward convergence). Training is not part of this call: the runs take
  about 30 min each here; ``benchmarks/rl_curves.py run`` trains the missing ones
  (resumable) and the figure is redrawn from whatever has finished. The profile's
  references (k-means at both altitudes; MPC in ``full``) are run on the learners'
  evaluation seeds and drawn as lines, with the certified upper bound on the return
  (:func:`solvers.horizon_lower_bound`, ``objective="return"``).
- ``n_mt.png``, ``bw_uav.png``, ``f_uav.png``: latency, similarity, energy and
  Σ C(t) against the number of MTs, the UAV bandwidth and the UAV CPU (the paper's
  sweeps), every method of the profile on the same seeds, mean ± 95 % CI, with the
  certified horizon lower bound (:func:`solvers.horizon_lower_bound`) drawn in the
  Σ C(t) panel, and a panel of each method's gap to that bound in % (per seed,
  against the seed's own bound, :func:`solvers.horizon_bound.episode_gap`; log
  axis). The sweeps run through
  :func:`solvers.sweep.run_sweep` (one file per episode: a killed run resumes); the
  bounds are cached the same way.
- ``attention.png``: the shipped HAN-MATD3 policy's UAV-to-UAV attention on its own
  episodes of the profile's seeds (the paper's attention figure): per pair, averaged
  over the slots where the agent has two or more UAV neighbours, and over every slot
  with the link; and its meta-path weights β.
- ``reproduce.csv`` (every point's summary) and ``reproduce.md`` (the numbers of each
  figure, as a table).

Profiles: ``quick`` (minutes: 30 slots, 2 seeds, three points per parameter, the
heuristics and the learned policies) and ``full`` (hours: the scenario's horizon, 5
seeds, five points per parameter, MPC and NSGA-II as well). The learned policies are
``han-matd3-calibrated-v2`` (``uavopt-v6``), trained for M = 10 (skipped at other M,
the skip reported), and ``han-matd3-randomized-v2`` (``uavopt-v6``), trained on randomised
scenarios covering every point (``uavopt train --randomize``).
"""

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import uavopt
from solvers.horizon_bound import episode_gap
from solvers.sweep import SweepSpec, plot_sweep, run_sweep, summarize_sweep
from uavopt.cache import check_row, load_record, result_key, store_record
from uavopt.io import atomic_write_text, save_figure, write_csv

__all__ = [
    "PROFILES",
    "Profile",
    "attention_figure",
    "convergence_figure",
    "curve_references",
    "reproduce",
]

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
        curve_references: methods whose return on the learners' evaluation seeds
            (whole episodes, as the learners are evaluated) is drawn into the
            convergence figure, beside the certified upper bound on the return.
    """

    horizon: int | None
    seeds: tuple[int, ...]
    methods: tuple[str, ...]
    sweeps: dict[str, tuple[Any, ...]]
    curve_references: tuple[str, ...] = ("kmeans", "kmeans-high")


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
        curve_references=("kmeans", "kmeans-high", "mpc"),
    ),
}

PANELS = ("latency", "similarity", "energy", "cost", "gap")


def _solver_options() -> dict[str, Any]:
    """NSGA-II's and the planner's (MPC's) default configs, as every episode here runs."""
    from solvers.config import NSGA2Config, PlannerConfig

    return {"nsga2": NSGA2Config(), "planner": PlannerConfig()}


def _bounds(
    spec: SweepSpec,
    folder: Path,
    progress: Callable[[str], None] | None,
    objective: str = "cost",
) -> dict[tuple[str, Any, int], float]:
    """The certified horizon lower bound on Σ C(t) (``objective="cost"``; on -Σ r(t)
    for ``"return"``) per (param, value, seed), each cached in its own file (atomic;
    reused when present, and copied from another point's file of the same scenario,
    e.g. the base one)."""
    from solvers.horizon_bound import horizon_lower_bound

    out = {}
    for param, values in spec.params.items():
        for value in values:
            sc = spec.point(param, value)
            horizon = sc.horizon if spec.horizon is None else spec.horizon
            for seed in spec.seeds:
                name = "horizon-bound" if objective == "cost" else f"horizon-bound-{objective}"
                # the cache key of every command (uavopt.cache.result_key)
                key = f"seed{seed}_{result_key(sc, name, horizon, seed=seed)}"
                path = folder / "bounds" / f"{param}={value}" / f"{key}.json"

                def check(rec: Any, seed: int = seed) -> None:
                    check_row(rec, ("bound",), seed=seed, status=False)

                stored = load_record(path, check)  # an unreadable one: named, moved aside
                if stored is not None:
                    out[param, value, seed] = float(stored["bound"])
                    continue
                # the same scenario at another parameter's point (the base scenario)
                twins = sorted((folder / "bounds").glob(f"*/{key}.json"))
                found = next((r for t in twins if (r := load_record(t, check)) is not None), None)
                if found is not None:
                    b = float(found["bound"])
                else:
                    b = float(horizon_lower_bound(sc, seed, horizon, objective).bound)
                    if progress is not None:
                        progress(f"  {param}={value} horizon lower bound ({objective}), "
                                 f"seed {seed}: {b:.4g}")  # fmt: skip
                store_record(path, {"bound": b, "seed": seed})
                out[param, value, seed] = b
    return out


def curve_references(
    methods: tuple[str, ...],
    folder: Path,
    backend: str = "local",
    workers: int = 2,
    address: str | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[dict[str, float], float, tuple[int, ...]]:
    """The references of the convergence figure: the mean return of each of
    ``methods`` over the learners' evaluation seeds (:class:`rl.config.TrainConfig`'s
    ``eval_seeds``, whole episodes of calibrated-v1, as training evaluates), and the
    certified upper bound on that mean return (minus the mean of
    :func:`solvers.horizon_lower_bound` with ``objective="return"``: no policy's return
    exceeds it on any seed). Episodes and bounds are cached under ``folder`` the way
    the sweeps are. Returns ``({method: return}, upper bound, seeds)``."""
    from .config import TrainConfig

    seeds = TrainConfig().eval_seeds
    base = uavopt.load_scenario("calibrated-v1")
    spec = SweepSpec(base, {"n_mt": (base.n_mt,)}, methods, seeds, None, _solver_options())
    rows, _ = run_sweep(spec, folder, backend, workers, address)
    refs = {m: float(np.mean([r["return"] for r in rows if r["method"] == m])) for m in methods}
    bounds = _bounds(spec, folder, progress, objective="return")
    return refs, -float(np.mean(list(bounds.values()))), seeds


def convergence_figure(
    path: Path,
    rl_outputs: Path,
    preset: str,
    references: dict[str, float] | None = None,
    upper: float | None = None,
    seeds: tuple[int, ...] = (1000, 1001, 1002),
) -> dict[str, int]:
    """``path``: the learning curves of every registered algorithm under ``preset``
    in the committed outputs ``rl_outputs`` (see the module doc), with the
    ``references`` (method -> mean return on the same evaluation ``seeds``) as
    horizontal lines and ``upper``, the certified upper bound on the return, as a
    dashed one: on the left at full scale, on the right zoomed to the curves and
    references. Returns the number of finished training seeds per algorithm (0: none
    finished, left out)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .config import ALGORITHMS
    from .curves import plot_curves, run_curves

    curves = {a: run_curves(rl_outputs, a, preset) for a in ALGORITHMS}
    counts = {a: len(c) for a, c in curves.items()}
    references = references or {}
    fig, axes = plt.subplots(1, 2 if upper is not None else 1, figsize=(12, 4.6),
                             squeeze=False)  # fmt: skip
    styles = (":", "-.", (0, (5, 2)), (0, (1, 3)))
    for k, ax in enumerate(axes[0]):
        plot_curves(ax, {a: c for a, c in curves.items() if c})
        x_right = ax.get_xlim()[1]
        for j, (m, v) in enumerate(references.items()):
            ax.axhline(v, color="k", ls=styles[j % len(styles)], lw=1.1,
                       label=f"{m}: {v:.2f} (reference)")  # fmt: skip
            ax.text(x_right, v, f"{m} ", ha="right", va="bottom", fontsize=7)
        if k == 0 and upper is not None:
            ax.axhline(upper, color="k", ls="-", lw=1.8,
                       label=f"certified upper bound: {upper:.2f}")  # fmt: skip
            ax.text(x_right, upper, "certified upper bound ", ha="right", va="bottom",
                    fontsize=7)  # fmt: skip
    span = ", ".join(map(str, seeds))
    axes[0, 0].set_title(f"calibrated-v1, preset {preset}: evaluation seeds {span}", fontsize=9)
    if upper is not None:
        lo, hi = axes[0, 1].get_ylim()
        axes[0, 1].set_ylim(lo, max([hi, *references.values()]) + 0.1)
        axes[0, 1].set_title("the same, zoomed (the bound is above the axis)", fontsize=9)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.tight_layout()
    try:
        save_figure(fig, path, dpi=110, bbox_inches="tight")
    finally:
        plt.close(fig)
    return counts


def _attend(pol: Any, sc: uavopt.Scenario, st: uavopt.State, sums: np.ndarray,
            counts: np.ndarray, betas: list) -> None:  # fmt: skip
    """Add one slot's UAV-UAV attention to ``sums``/``counts`` (``(2, N, N)``: [any
    link, two or more links]) and its meta-path weights to ``betas``."""
    import torch

    from .han import local_neighbourhood

    n = sc.n_uav
    obs = torch.as_tensor(pol.observation(sc, st)[0], dtype=torch.float32)
    with torch.no_grad():
        nb = local_neighbourhood(obs, n, pol.dims.n_mt)  # M_max for a padded policy
        _, att = pol.actor.enc(nb, return_attention=True)
    w = att["node"]["uu"][:, 0, :-1, :].mean(-1).numpy()  # (N agents, N-1 others)
    linked = nb.uav_mask[:, 0, :].numpy()  # (N, N-1): the agent's own link mask
    betas.append(att["semantic"].reshape(n, -1).numpy())
    for i in range(n):
        if not linked[i].any():
            continue
        others = np.array([j for j in range(n) if j != i])[linked[i]]
        share = w[i][linked[i]] / w[i][linked[i]].sum()
        for k in (0, 1) if linked[i].sum() >= 2 else (0,):
            sums[k, i, others] += share
            counts[k, i, others] += 1


def attention_figure(
    path: Path,
    policy: str = POLICY,
    seeds: tuple[int, ...] = (0,),
    horizon: int | None = None,
) -> dict:
    """``path``: the policy's UAV-to-UAV node-level attention (the paper's attention
    figure): entry (i, j) is what agent i gives UAV j, averaged over the slots of the
    policy's own episodes ``seeds`` where i sees a link to j and at least one other
    UAV, so that the weight is a choice between neighbours (mean over heads, the
    self-loop left out and the rest renormalised); beside it the same average over
    every slot where i sees j at all (with one neighbour its weight is 1 by
    construction), and the meta-path weights β (UAV-UAV, MT-UAV) averaged over every
    slot. Pairs that never link are blank. Returns the matrices and the per-pair slot
    counts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uavopt.rollout import run_episode

    from .policy import load_policy

    pol = load_policy(policy)
    sc = uavopt.load_scenario("calibrated-v1")
    pol.check(sc)
    n = sc.n_uav
    # [any link, two or more links]: summed weights and slot counts per pair
    sums, counts, betas = np.zeros((2, n, n)), np.zeros((2, n, n)), []
    for seed in seeds:
        states: list[uavopt.State] = []
        run_episode(sc, pol, seed, horizon, on_slot=lambda _t, st, *_, s=states: s.append(st))
        pol.reset()  # the episode's observations again, in order, as the policy saw them
        for st in states:
            _attend(pol, sc, st, sums, counts, betas)
    mean = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    beta = np.mean(betas, axis=0)
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.0))
    titles = (
        "UAV-UAV attention, slots with\n2+ neighbours (slots per pair)",
        "UAV-UAV attention, every slot with\nthe link (1 with one neighbour)",
    )
    for k, ax in enumerate(axes[:2]):
        im = ax.imshow(mean[1 - k], cmap="viridis", vmin=0, vmax=1)
        for (i, j), v in np.ndenumerate(mean[1 - k]):
            if np.isfinite(v):
                ax.text(
                    j,
                    i,
                    f"{v:.2f}\n({int(counts[1 - k, i, j])})",
                    ha="center",
                    va="center",
                    color="k" if v > 0.6 else "w",
                    fontsize=8,
                )
        ax.set(xlabel="neighbour UAV", ylabel="agent (UAV)", xticks=range(n),
               yticks=range(n))  # fmt: skip
        ax.set_title(titles[k], fontsize=8)
    fig.colorbar(im, ax=axes[1])
    bx = axes[2]
    bx.imshow(beta, cmap="magma", vmin=0, vmax=1, aspect="auto")
    bx.set(xticks=(0, 1), xticklabels=("UAV-UAV", "MT-UAV"), yticks=range(n))
    for (i, j), v in np.ndenumerate(beta):
        bx.text(j, i, f"{v:.2f}", ha="center", va="center", color="k" if v > 0.6 else "w",
                fontsize=8)  # fmt: skip
    bx.set_title("meta-path weights β (mean over slots)", fontsize=8)
    fig.suptitle(f"{policy}, calibrated-v1, episodes {list(seeds)} ({len(betas)} slots); "
                 "blank: never linked", fontsize=9)  # fmt: skip
    fig.tight_layout()
    try:
        save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)
    return {"uu": np.round(mean[1], 4).tolist(), "uu_any": np.round(mean[0], 4).tolist(),
            "slots": counts[1].astype(int).tolist(), "slots_any": counts[0].astype(int).tolist(),
            "beta": np.round(beta, 4).tolist()}  # fmt: skip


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
    out.mkdir(parents=True, exist_ok=True)
    base = uavopt.load_scenario("calibrated-v1")
    spec = SweepSpec(base, profile.sweeps, profile.methods, profile.seeds, profile.horizon,
                     _solver_options())  # fmt: skip
    folder = out / "episodes"

    def row_done(job: Any, row: dict[str, Any]) -> None:
        if progress is not None:
            progress(f"  {job.param}={job.value} {job.method} seed {job.seed}: "
                     f"return {row['return']:.4g} ({row['time']:.1f} s)")  # fmt: skip

    rows, notes = run_sweep(spec, folder, backend, workers, address, row_done)
    for note in notes:
        if progress is not None:
            progress(f"note: {note}")
    seed_bounds = _bounds(spec, folder, progress)
    for r in rows:  # each episode's gap to its own seed's bound (none where it does not hold)
        bound = seed_bounds[r["param"], r["value"], r["seed"]]
        gap, r["gap_note"] = episode_gap(r["cost"], bound, r)
        r["gap"] = 100 * gap
    per_point: dict[tuple[str, Any], list[float]] = {}
    for (param, value, _), b in seed_bounds.items():
        per_point.setdefault((param, value), []).append(b)
    bounds = {point: float(np.mean(bs)) for point, bs in per_point.items()}
    summary = summarize_sweep(rows, extra=("gap",))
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
    refs, upper, eval_seeds = curve_references(profile.curve_references, out / "curve_references",
                                               backend, workers, address, progress)  # fmt: skip
    counts = convergence_figure(out / "convergence.png", rl_outputs, preset, refs, upper,
                                eval_seeds)  # fmt: skip
    written.append(out / "convergence.png")
    beta = attention_figure(out / "attention.png", seeds=profile.seeds, horizon=profile.horizon)
    written.append(out / "attention.png")
    written.append(out / "reproduce.md")
    atomic_write_text(written[-1], _markdown(summary, counts, preset, beta, notes,
                                             (refs, upper, eval_seeds)))  # fmt: skip
    return written


def _markdown(summary, counts, preset, beta, notes, curve_refs) -> str:
    refs, upper, eval_seeds = curve_refs
    lines = ["# uavopt reproduce", "", f"Learning curves (preset {preset}): finished "
             "training seeds per algorithm: " + ", ".join(f"{a} {n}" for a, n in counts.items()),
             "", f"References on the evaluation seeds {list(eval_seeds)} (mean return): "
             + ", ".join(f"{m} {v:.4g}" for m, v in refs.items())
             + f"; certified upper bound on the return {upper:.4g}.",
             "", "Each cell: mean ± 95 % half-width over the seeds; gap: (Σ C - LB) / |Σ C| "
             "per seed against that seed's certified horizon lower bound LB, in % (as "
             "`uavopt compare` and `uavopt gap` report it; nan where an episode broke a "
             "constraint the bound keeps, docs/bounds.md).", "",
             "| param | value | method | seeds | latency | similarity | energy | Σ C | "
             "gap to the bound [%] | horizon lower bound |",
             "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for e in summary:
        cells = [f"{e[c]:.4g} ± {e[c + '_ci95']:.2g}" for c in PANELS]
        lines.append(f"| {e['param']} | {e['value']:g} | {e['method']} | {e['seeds']} | "
                     + " | ".join(cells) + f" | {e['horizon_bound']:.4g} |")  # fmt: skip
    lines += ["", f"UAV-UAV attention of {POLICY} (row: agent, column: neighbour; NaN: "
              "never linked), averaged over the slots where the agent sees the neighbour "
              f"and another UAV (slots per pair {beta['slots']}): {beta['uu']}; over every "
              f"slot with the link (slots per pair {beta['slots_any']}): {beta['uu_any']}",
              f"Meta-path weights β per agent (UAV-UAV, MT-UAV): {beta['beta']}"]  # fmt: skip
    lines += [f"- {n}" for n in dict.fromkeys(notes)]
    return "\n".join(lines) + "\n"
