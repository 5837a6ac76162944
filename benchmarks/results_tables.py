"""Rebuild the tables of README.md and RESULTS.md from the committed outputs.

    python benchmarks/results_tables.py           # rewrite every table in place
    python benchmarks/results_tables.py --check   # exit 1, naming each stale table

Every generated table in the two files sits between a marker line
``<!-- table: NAME -->`` and ``<!-- /table -->``; this script replaces what lies
between with the table built from the files below (nothing is run, nothing is typed by
hand). Rerun a section's command (written above it in RESULTS.md) into its folder, then
this script, and the section is regenerated.

The tables and their sources (under ``benchmarks/results/``):

- ``compare``: ``compare/<scenario>_compare_<id>_summary.csv`` and its per-episode CSV
  (``uavopt compare``);
- ``policies``: the records ``rl/policies/*.json`` of the shipped learned policies;
- ``learners``: ``learners/``, each run's ``test.csv`` / ``test_exact.csv``, and
  ``learners/references/`` (``benchmarks/rl_table.sh``, ``uavopt simulate``/``solve``);
- ``fresh-seeds``: ``fresh_seeds/<scenario>_compare_<id>.csv`` (``uavopt compare`` of
  two policies on fresh seeds);
- ``reproduce-<param>``: ``reproduce_full/reproduce.csv`` (``uavopt reproduce --full``);
- ``grid``, ``grid-paired``: ``sweep_grid/<scenario>_sweep_<id>.csv`` (``uavopt sweep``);
- ``scale-curve``: ``scale/<run>/eval.csv`` (``uavopt train-scale``, its paired
  evaluations during training);
- ``scale-test``: ``scale/test/*.csv`` (``uavopt evaluate`` / ``uavopt simulate`` of each
  policy on seeds no training or selection saw), paired per seed against ``kmeans-high``.
"""

import argparse
import csv
import json
import math
import re
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from solvers.result import relative_gap  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
DOCS = (ROOT / "README.md", ROOT / "RESULTS.md")
MARK = re.compile(r"(<!-- table: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /table -->)", re.S)

#: the learners' comparison: its preset and scenario (benchmarks/rl_table.sh)
PRESET, SCENARIO = "uavopt-v6", "calibrated-v1"
#: the grid's policy and what it is paired against (RESULTS.md, one policy for the grid)
GRID_POLICY = "han-matd3-randomized-v2"
GRID_AGAINST = ("kmeans", "kmeans-high", "han-matd3-randomized-v1")

LABELS = {
    "all-local": "all-local",
    "greedy": "greedy",
    "kmeans": "`kmeans` (k-means hover at 60 m)",
    "kmeans-high": "`kmeans-high` (k-means hover at 120 m)",
    "nsga2": "NSGA-II (per slot)",
    "mpc": "MPC (reference)",
    "planner": "planner (clairvoyant reference)",
}
ALGO_LABELS = {
    "han-matd3": "HAN-MATD3",
    "matd3": "MATD3",
    "maddpg": "MADDPG",
    "masac": "MASAC",
    "han-matd3-no-het": "HAN-MATD3, no heterogeneous graph",
    "han-matd3-no-fusion": "HAN-MATD3, no semantic fusion",
    "hybrid-han-matd3": "KKT hybrid (not pure RL)",
    "slot-han-matd3": "slot hybrid (not pure RL)",
    "taught-han-matd3": "solver-taught hybrid (not pure RL)",
    "taught-slot-han-matd3": "solver-taught slot hybrid (not pure RL)",
}


def _num(v: str | None) -> float:
    try:
        return float(v) if v not in (None, "") else math.nan
    except ValueError:
        return math.nan


def _pm(mean: float, half: float, fmt: str = ".2f") -> str:
    """``mean ± half`` (just the mean where the half-width is undefined)."""
    if math.isnan(mean):
        return "-"
    if math.isnan(half):
        return f"{mean:{fmt}}"
    return f"{mean:{fmt}} ± {half:{fmt.lstrip('+')}}"


def _read(path: Path) -> list[dict[str, str]]:
    with open(path) as f:
        return list(csv.DictReader(f))


def _ci95(x: list[float]) -> float:
    from uavopt.rollout import ci95

    return ci95(x)


def _one(folder: Path, pattern: str) -> Path:
    found = sorted(folder.glob(pattern))
    if len(found) != 1:
        names = ", ".join(p.name for p in found) or "none"
        sys.exit(f"results_tables: expected one {folder}/{pattern}, found {names}")
    return found[0]


def _policy_records() -> dict[str, dict]:
    return {
        p.stem: json.loads(p.read_text()) for p in sorted((ROOT / "rl" / "policies").glob("*.json"))
    }


def _policy_label(name: str, records: dict[str, dict]) -> str:
    rec = records.get(name, {})
    algo = rec.get("algo") or name.split("-calibrated")[0].split("-uavopt")[0]
    what = ALGO_LABELS.get(algo, algo)
    preset = rec.get("preset", "?")
    rand = " trained on randomised scenarios" if _randomize(rec) else ""
    return f"`{name}` ({what}, `{preset}`{rand})"


def _randomize(rec: dict) -> dict | None:
    trained = rec.get("trained")
    if isinstance(trained, dict):
        return (trained.get("train") or {}).get("randomize")
    return None


# -- the tables ----------------------------------------------------------------------


def compare_table() -> str:
    """Every method of ``uavopt compare`` on the same seeds, and the certified bound."""
    folder = RESULTS / "compare"
    summary = _one(folder, "*_compare_*_summary.csv")
    episodes = _read(summary.with_name(summary.name.replace("_summary.csv", ".csv")))
    records = _policy_records()
    seeds = sorted({int(r["seed"]) for r in episodes})
    head = [
        "policy",
        "return",
        "Σ C(t)",
        "gap to the bound",
        "sem_ok",
        "violations",
        "wall per episode [s]",
    ]
    lines = [
        f"{summary.name.split('_compare_')[0]}, seeds {', '.join(map(str, seeds))}: "
        "mean ± 95 % half-width over the seeds (Student t); gap: (Σ C - LB) / |Σ C|.",
        "",
        "| " + " | ".join(head) + " |",
        "|---" * len(head) + "|",
    ]
    notes = []
    for r in _read(summary):
        m = r["method"]
        label = LABELS.get(m) or _policy_label(m, records)
        if r.get("gap_note"):  # no gap where an episode broke a constraint the bound keeps
            notes.append(f"- {label}: {r['gap_note']}.")
        ended = set(filter(None, (r.get("status") or "").split(";"))) - {"optimal", "feasible"}
        if ended:
            notes.append(f"- {label}: episodes ended {', '.join(sorted(ended))}.")
        gap = _num(r.get("gap_to_bound"))
        t = _num(r.get("time"))
        cells = [
            label,
            _pm(_num(r["return"]), _num(r["return_ci95"])),
            _pm(_num(r["cost"]), _num(r["cost_ci95"])),
            "-" if math.isnan(gap) else f"{100 * gap:.1f} %",
            f"{_num(r['sem_ok']):.3f}",
            f"{_num(r['violations']):.1f}",
            "-" if math.isnan(t) else f"{t:.2f}" if t < 10 else f"{t:.1f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    bounds = {int(r["seed"]): _num(r.get("horizon_bound")) for r in episodes}
    lb = [b for b in bounds.values() if not math.isnan(b)]
    if lb:
        cells = [
            "horizon lower bound (certified)",
            "-",
            _pm(np.mean(lb), _ci95(lb)),
            "0",
            "-",
            "-",
            "-",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    if notes:
        lines += ["", *notes]
    return "\n".join(lines)


def paper_bound_table() -> str:
    """paper-v1 per seed: the box bound, the position bound and every method's Σ C
    (two ``uavopt compare`` runs on the same episodes, without and with
    ``--bound-positions``), the best achieved episode's gap to the tighter bound."""
    folder = RESULTS / "paper-bound"
    runs = {}
    for summary in sorted(folder.glob("*_compare_*_summary.csv")):
        rows = _read(summary.with_name(summary.name.replace("_summary.csv", ".csv")))
        runs[int(float(rows[0].get("bound_positions") or 0))] = rows
    if len(runs) != 2 or 0 not in runs:
        sys.exit(f"results_tables: {folder} needs one compare run without and one with "
                 f"--bound-positions, found {sorted(runs)}")  # fmt: skip
    nodes = max(runs)
    rows = runs[nodes]
    methods = list(dict.fromkeys(r["method"] for r in rows))
    seeds = sorted({int(r["seed"]) for r in rows})
    cost = {(r["method"], int(r["seed"])): _num(r["cost"]) for r in rows}
    box = {int(r["seed"]): _num(r["horizon_bound"]) for r in runs[0]}
    pos = {int(r["seed"]): _num(r["horizon_bound"]) for r in rows}
    head = ["seed", "box bound", f"position bound ({nodes} boxes)", *methods,
            "best achieved: gap to the position bound (to the box bound)"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]

    def gap(c: float, b: float) -> str:
        return f"{100 * relative_gap(c, b, check=False):.0f} %"

    for s in [*seeds, None]:
        pick = seeds if s is None else [s]
        mean = {m: float(np.mean([cost[(m, k)] for k in pick])) for m in methods}
        b0, b1 = (float(np.mean([d[k] for k in pick])) for d in (box, pos))
        best = min(mean.values())
        cells = ["mean" if s is None else str(s), f"{b0:.3f}", f"{b1:.3f}"]
        cells += [f"{mean[m]:.3f}" for m in methods]
        cells.append(f"{gap(best, b1)} ({gap(best, b0)})")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def policies_table() -> str:
    """The shipped learned policies, from their records; the ones ``uavopt compare``
    runs by default first."""
    from rl.policy import COMPARED as LEARNED

    records = _policy_records()
    order = [n for n in LEARNED if n in records] + [n for n in records if n not in LEARNED]
    head = [
        "name",
        "learner",
        "preset",
        "trained on",
        "heuristic prior",
        "test seeds 0-4: return / Σ C",
        "in `uavopt compare`",
    ]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for name in order:
        rec = records[name]
        algo = rec.get("algo") or "han-matd3"
        mean = (rec.get("test") or {}).get("mean") or {}
        if not mean:  # the oldest record keeps its evaluation under another key
            mean = (rec.get("evaluation_seeds_0_4_after_speedups") or {}).get("mean", {})
        ret, cost = _num(str(mean.get("return", ""))), _num(str(mean.get("cost", "")))
        rand = _randomize(rec)
        trained = (
            "calibrated-v1, randomised: "
            + ", ".join(f"{k} {v[0]:g}-{v[1]:g}" for k, v in rand.items())
            if rand
            else "calibrated-v1 (M = 10)"
        )
        score = ("-" if math.isnan(ret) else f"{ret:+.2f}") + " / "
        score += "-" if math.isnan(cost) else f"{cost:.2f}"
        cells = [
            f"`{name}`",
            ALGO_LABELS.get(algo, algo),
            f"`{rec.get('preset', '?')}`",
            trained,
            {True: "yes", False: "no"}.get(rec.get("heuristic_prior"), "?"),
            score,
            "yes" if name in LEARNED else "`--methods`",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def learners_table() -> str:
    """The learners' comparison: each algorithm's selected policies on the test seeds,
    over its training seeds, beside the heuristics and MPC on the same seeds."""
    from scipy import stats

    from benchmarks.rl_curves import references, tested_runs
    from rl.config import ALGORITHMS
    from rl.curves import finished_runs

    folder = RESULTS / "learners"
    cols = ("return", "cost", "violations")
    per: dict[str, dict[str, np.ndarray]] = {}
    seeds: set[int] = set()
    for algo in ALGORITHMS:
        for name, runs in tested_runs(finished_runs(folder, algo, PRESET, SCENARIO), algo).items():
            seeds |= {int(r["seed"]) for run in runs for r in run}
            per[name] = {c: np.array([np.mean([r[c] for r in run]) for run in runs]) for c in cols}
    refs = references(str(folder / "references"), sorted(seeds))
    mpc = next((v["cost"] for k, v in refs.items() if k.startswith("mpc")), math.nan)

    def from_mpc(cost: float) -> str:
        return "-" if math.isnan(mpc) else f"{100 * (cost - mpc) / abs(mpc):.2f} %"

    head = [
        "policy",
        "training seeds",
        "return",
        "Σ C",
        "violations",
        "p vs HAN-MATD3",
        "from MPC's Σ C",
    ]
    lines = [
        f"preset `{PRESET}`, {SCENARIO}, test seeds {', '.join(map(str, sorted(seeds)))}: per "
        "training seed the mean over the test seeds, then mean ± 95 % half-width over "
        "training seeds; p: Welch's t-test of the return against HAN-MATD3's.",
        "",
        "| " + " | ".join(head) + " |",
        "|---" * len(head) + "|",
    ]
    ref = per.get("han-matd3")
    for name, v in per.items():
        algo, _, extra = name.partition(", ")
        label = ALGO_LABELS.get(algo, algo) + (f", {extra}" if extra else "")
        p = "-"
        if ref is not None and name != "han-matd3" and len(v["return"]) > 1:
            p = f"{stats.ttest_ind(v['return'], ref['return'], equal_var=False).pvalue:.2g}"
        cells = [
            label,
            str(len(v["return"])),
            _pm(v["return"].mean(), _ci95(v["return"])),
            _pm(v["cost"].mean(), _ci95(v["cost"])),
            f"{v['violations'].mean():.2f}",
            p,
            from_mpc(float(v["cost"].mean())),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    names = {"kmeans": "`kmeans` (heuristic)", "kmeans-high": "`kmeans-high` (heuristic)"}
    for k, v in refs.items():
        method, _, completion = k.partition(", ")
        if method in names:
            label = names[method]
        elif method == "mpc":
            label = f"MPC, {completion} (reference)"
        else:  # <heuristic>-completed: the heuristic's flight, completed by solve_slot
            label = f"`{method.removesuffix('-completed')}`'s flight, {completion}"
        cells = [
            label,
            "-",
            f"{v['return']:.2f}",
            f"{v['cost']:.2f}",
            f"{v['violations']:.2f}",
            "-",
            "-" if method == "mpc" else from_mpc(v["cost"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def fresh_seeds_table() -> str:
    """The default learned policy against the best heuristic on fresh seeds: each
    one's mean, and the paired differences over the seeds with their t-test p."""
    from scipy import stats

    path = _one(RESULTS / "fresh_seeds", "*_compare_*[0-9a-f].csv")
    rows = _read(path)
    methods = list(dict.fromkeys(r["method"] for r in rows))
    ep = {(r["method"], int(r["seed"])): r for r in rows}
    seeds = sorted({int(r["seed"]) for r in rows})
    lines = [
        f"seeds {seeds[0]}-{seeds[-1]} ({len(seeds)} episodes each); mean ± 95 % half-width:",
        "",
        "| policy | return | Σ C | sem_ok | violations |",
        "|---|---|---|---|---|",
    ]
    for m in methods:
        got = [ep[m, s] for s in seeds if (m, s) in ep]
        v = {c: [_num(r[c]) for r in got] for c in ("return", "cost", "sem_ok", "violations")}
        lines.append(
            f"| `{m}` | {_pm(np.mean(v['return']), _ci95(v['return']))} | "
            f"{_pm(np.mean(v['cost']), _ci95(v['cost']))} | {np.mean(v['sem_ok']):.3f} | "
            f"{np.mean(v['violations']):.2f} |"
        )
    if len(methods) == 2:
        a, b = methods[1], methods[0]
        lines += [
            "",
            f"`{a}` minus `{b}`, paired over the seeds:",
            "",
            "| | mean difference | seeds ahead | p (paired t-test) |",
            "|---|---|---|---|",
        ]
        for col, better in (("return", 1), ("cost", -1)):
            d = np.array(
                [
                    _num(ep[a, s][col]) - _num(ep[b, s][col])
                    for s in seeds
                    if (a, s) in ep and (b, s) in ep
                ]
            )
            name = "return" if col == "return" else "Σ C (lower is better)"
            lines.append(
                f"| {name} | {d.mean():+.3f} | {int((better * d > 1e-9).sum())} of "
                f"{len(d)} | {stats.ttest_1samp(d, 0).pvalue:.2g} |"
            )
    return "\n".join(lines)


def reproduce_table(param: str) -> Callable[[], str]:
    """One sweep parameter of ``uavopt reproduce --full``: per value and method, Σ C
    with its gap to the certified bound, and latency / similarity / energy."""

    def build() -> str:
        rows = [
            r for r in _read(RESULTS / "reproduce_full" / "reproduce.csv") if r["param"] == param
        ]
        methods = list(dict.fromkeys(r["method"] for r in rows))
        values = sorted({r["value"] for r in rows}, key=float)
        cell = {(r["value"], r["method"]): r for r in rows}
        head = ["value", "bound", *(f"`{m}`" for m in methods)]
        lines = [
            "Σ C (gap to the bound in %), mean over the seeds:",
            "",
            "| " + " | ".join(head) + " |",
            "|---" * len(head) + "|",
        ]
        for v in values:
            first = next(r for (val, _), r in cell.items() if val == v)
            out = [f"{float(v):g}", f"{_num(first['horizon_bound']):.2f}"]
            for m in methods:
                r = cell.get((v, m))
                out.append("-" if r is None else f"{_num(r['cost']):.2f} ({_num(r['gap']):.1f})")
            lines.append("| " + " | ".join(out) + " |")
        lines += [
            "",
            "latency [s] / similarity δ / energy [J per slot]:",
            "",
            "| " + " | ".join(["value", *head[2:]]) + " |",
            "|---" * (len(head) - 1) + "|",
        ]
        for v in values:
            out = [f"{float(v):g}"]
            for m in methods:
                r = cell.get((v, m))
                out.append(
                    "-"
                    if r is None
                    else f"{_num(r['latency']):.2f} / {_num(r['similarity']):.3f} / "
                    f"{_num(r['energy']):.0f}"
                )
            lines.append("| " + " | ".join(out) + " |")
        return "\n".join(lines)

    return build


def _grid_rows() -> list[dict[str, str]]:
    folder = RESULTS / "sweep_grid"
    return _read(_one(folder, "*_sweep_*[0-9a-f].csv"))


def grid_table() -> str:
    """Mean return / Σ C of each method at each point of the grid sweep."""
    from benchmarks.grid_table import point_table

    return "mean return / Σ C over the seeds:\n\n" + point_table(
        _grid_rows(), [*GRID_AGAINST, GRID_POLICY]
    )


def grid_paired_table() -> str:
    """The grid's policy minus each other method over the (point, seed) pairs."""
    from benchmarks.grid_table import paired_table

    return f"`{GRID_POLICY}` minus each method over the (point, seed) pairs:\n\n" + paired_table(
        _grid_rows(), GRID_POLICY, list(GRID_AGAINST)
    )


def scale_curve_table() -> str:
    """Each scale run's evaluations during training (its ``eval.csv``, every second
    one and the last): transitions,
    learner samples, wall time, and the return and Σ C beside ``kmeans-high`` on the
    same selection seeds."""
    lines = [
        "| run | transitions | learner samples | wall [min] | return | Σ C | Δ return vs "
        "`kmeans-high` ± 95 % | wins / losses |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for path in sorted((RESULTS / "scale").glob("*/eval.csv")):
        evals = _read(path)
        # every second evaluation (100 000 transitions apart by default) and the last
        for r in [r for i, r in enumerate(evals) if i % 2 == 1 or i == len(evals) - 1]:
            lines.append(
                f"| `{path.parent.name}` | {int(_num(r['env_steps'])):,} | "
                f"{int(_num(r['samples'])):,} | {_num(r['wall_s']) / 60:.1f} | "
                f"{_num(r['return']):+.2f} | {_num(r['cost']):.2f} | "
                f"{_pm(_num(r['d_return']), _num(r['d_return_ci95']))} | "
                f"{int(_num(r['wins']))} / {int(_num(r['losses']))} |"
            )
    return "\n".join(lines)


#: what the scale test table pairs every policy against
SCALE_REFERENCE = "kmeans-high"


def scale_test_table() -> str:
    """Every policy of ``scale/test/`` on the same unseen seeds, paired per seed
    against :data:`SCALE_REFERENCE`: means, the paired Σ C difference with its 95 %
    half-width, seeds ahead and behind, the sign test's and the paired t-test's p."""
    from scipy import stats

    ep: dict[tuple[str, int], dict[str, str]] = {}
    for path in sorted((RESULTS / "scale" / "test").glob("*.csv")):
        for r in _read(path):
            ep[r["policy"], int(r["seed"])] = r
    policies = list(dict.fromkeys(p for p, _ in ep))
    seeds = sorted({s for _, s in ep})
    ref = SCALE_REFERENCE
    lines = [
        f"seeds {seeds[0]}-{seeds[-1]} ({len(seeds)} episodes); Δ: the policy minus "
        f"`{ref}` on the same seed (Σ C: lower is better); p: sign test / paired t-test.",
        "",
        "| policy | return | Σ C | δ misses | Δ Σ C ± 95 % | ahead / behind | p |",
        "|---|---|---|---|---|---|---|",
    ]
    for pol in policies:
        got = [s for s in seeds if (pol, s) in ep]
        v = {c: np.array([_num(ep[pol, s][c]) for s in got]) for c in ("return", "cost")}
        miss = np.array([_num(ep[pol, s]["v_semantic"]) for s in got])
        # a run's selected policy is named <run>_best, its last one <run>
        if pol.endswith("_best"):
            label = f"`{pol.removesuffix('_best')}` (selected)"
        else:
            label = f"`{pol}` (last)" if "_seed" in pol else f"`{pol}`"
        row = (
            f"| {label} | {v['return'].mean():+.2f} | {v['cost'].mean():.2f} | {miss.mean():.1f} |"
        )
        both = [s for s in got if (ref, s) in ep]
        if pol == ref or len(both) < 2:
            lines.append(row + " - | - | - |")
            continue
        d = np.array([_num(ep[pol, s]["cost"]) - _num(ep[ref, s]["cost"]) for s in both])
        ahead, behind = int((d < -1e-9).sum()), int((d > 1e-9).sum())
        p_sign = stats.binomtest(ahead, ahead + behind).pvalue if ahead + behind else 1.0
        p_t = stats.ttest_1samp(d, 0).pvalue
        lines.append(
            row + f" {_pm(d.mean(), _ci95(list(d)), '+.3f')} | {ahead} / {behind} | "
            f"{p_sign:.2g} / {p_t:.2g} |"
        )
    return "\n".join(lines)


def scale_table() -> str:
    """benchmarks/scale_table.py's table of benchmarks/results/scale-table."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from scale_table import summarize

    from uavopt.io import format_table

    rows = summarize(ROOT / "benchmarks" / "results" / "scale-table")
    common = {"actor_lr=0.001", "known_cost=True", "policy_delay=1", "horizon=50"}
    out = []
    for r in rows:  # the folder name's settings, the recipe's common part said above
        name = r.pop("learner")
        algo, _, rest = name.partition("_scale-scratch-v1")
        tokens = [t for t in rest.removesuffix("_calibrated-v1").split("+") if t]
        levers = [t for t in tokens if t not in common]
        if r["policy"] == "-":
            recipe = "-"
        elif "known_cost=True" not in tokens:  # the listed settings, without known_cost
            rest = [t for t in tokens if t not in ("horizon=50",)]
            recipe = ", ".join(rest) if rest else "defaults"
        else:
            recipe = "known_cost" + "".join(f", {t}" for t in levers)
        if r["policy"] != "-" and "horizon=50" not in tokens:
            recipe += " (200-slot episodes)"
        for t in tokens:  # a model-based allocation: not pure RL
            if t.startswith("allocation="):
                algo += f" ({t.split('=')[1]} hybrid, not pure RL)"
        out.append({"learner": algo, "recipe": recipe, **r})
    out.sort(key=lambda r: (r["learner"] == "kmeans-high", r["learner"], r["recipe"]))
    return format_table(out, floatfmt=".3g", markdown=True)


TABLES: dict[str, Callable[[], str]] = {
    "compare": compare_table,
    "paper-bound": paper_bound_table,
    "policies": policies_table,
    "learners": learners_table,
    "fresh-seeds": fresh_seeds_table,
    "reproduce-n_mt": reproduce_table("n_mt"),
    "reproduce-bw_uav": reproduce_table("bw_uav"),
    "reproduce-f_uav": reproduce_table("f_uav"),
    "grid": grid_table,
    "grid-paired": grid_paired_table,
    "scale-curve": scale_curve_table,
    "scale-test": scale_test_table,
    "scale-table": scale_table,
}


def rebuild(text: str, built: dict[str, str], where: str) -> str:
    """``text`` with every marked table replaced by its entry of ``built`` (built on
    first use); an unknown table name is an error naming the file."""

    def one(m: re.Match) -> str:
        name = m["name"]
        if name not in TABLES:
            sys.exit(f"results_tables: {where}: unknown table {name!r}; known: {', '.join(TABLES)}")
        if name not in built:
            built[name] = TABLES[name]()
        return m.group(1) + built[name] + "\n" + m.group(4)

    return MARK.sub(one, text)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--check",
        action="store_true",
        help="write nothing; exit 1 if a table differs from its source files",
    )
    p.add_argument(
        "files",
        nargs="*",
        type=Path,
        default=list(DOCS),
        help="markdown files to rebuild (default README.md and RESULTS.md)",
    )
    args = p.parse_args(argv)
    from uavopt.io import atomic_write_text

    built: dict[str, str] = {}
    stale = []
    for path in args.files:
        text = path.read_text()
        new = rebuild(text, built, str(path))
        if new != text:
            if args.check:
                old = {m["name"]: m["body"] for m in MARK.finditer(text)}
                now = {m["name"]: m["body"] for m in MARK.finditer(new)}
                stale += [f"{path.name}: {n}" for n in now if old.get(n) != now[n]]
            else:
                atomic_write_text(path, new)
                print(f"rebuilt {path}")
    found = sum(len(MARK.findall(p.read_text())) for p in args.files)
    if args.check:
        if stale:
            print("stale tables (run python benchmarks/results_tables.py): " + ", ".join(stale))
            return 1
        print(f"{found} tables match their source files")
    return 0


if __name__ == "__main__":
    sys.exit(main())
