"""Does a scale run's critic resolve the differences between actions that matter?

    python benchmarks/critic_resolution.py --run runs/scale/<run folder> \\
        [--states 16] [--slots 10,40,70,100] [--perturb 4] [--lookahead 100] \\
        [--seed 7000] [--out critic.csv] [--markdown]

The run's critic and actor (``checkpoint.pt``) are read back; its deterministic
policy flies ``--states`` fresh episodes (one :class:`uavopt.env.BatchedEnv` seeded
``--seed``, not an evaluation or test seed) to each slot of ``--slots``. At each
such state the executed action ``a0 = π(s)`` and ``--perturb`` perturbations of it
in each family are scored twice:

- by the critic: ``Q(s, a)`` (its first twin, the one the actor ascends; with
  ``known_cost`` ``G(s, a) - reward_scale · C(s, a)``, C the model's exact cost, and
  G reading the migration and share entries of ``a0``, as the actor's gradient sees
  them, :func:`rl.scale.action_value`);
- by Monte-Carlo: the learner's discounted reward of ``a`` at ``s`` and then of
  the policy for ``--lookahead`` slots (or to the episode's end), every action
  from the same state and generator state, so that each perturbation meets the same
  MT motion and tasks (common random numbers: the differences carry no noise of
  their own).

Families: ``shares`` (N(0, 0.5) on the share logits: the allocation alone, whose
effect is the slot's own cost), ``offload`` (N(0, 0.5) on the offloading scores),
``flight`` (N(0, 0.3) on the flight entries: its effect is in later slots). Per
family the script prints the spread of the true differences ``ΔMC = MC(a) -
MC(a0)`` and of the slot's own rewards ``Δr``, the critic's ``ΔQ`` against them
(correlation with each, least-squares slope on ΔMC, the share of pairs whose sign
it gets right, RMSE), and the critic's bias on the
executed action (``Q(s, a0) - MC(s, a0)``; the Monte-Carlo return is cut at
``--lookahead`` slots, γ^lookahead of the value).
"""

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uavopt.clitools import fail, output_file  # noqa: E402
from uavopt.io import format_table, write_csv  # noqa: E402

#: perturbation families: (action slice name, noise std)
FAMILIES = {"shares": ("shares", 0.5), "offload": ("offload", 0.5), "flight": ("flight", 0.3)}


def load_run(run: Path) -> tuple[Any, Any, Any, Any]:
    """``(learner, scenario, scale config, trainer fields)`` of a scale run folder."""
    from rl.scale import KnownCost, ScaleLearner, read_run, step_fields
    from rl.train import dims_of

    try:
        cfg, sc, scfg, seed, s = read_run(run)
    except FileNotFoundError as exc:
        fail(f"--run: {exc}")
    if cfg.update not in ("td3", "ddpg", "sac"):
        fail(f"--run: {run} is an on-policy run ({cfg.update}); its critic is a state value")
    dims = dims_of(sc, cfg)
    lr = ScaleLearner(cfg, dims, "cpu", seed)
    lr.load_state_dict(s["learner"])
    if cfg.objective.known_cost:
        lr.known = KnownCost.of(cfg, sc, scfg, dims)
    return lr, sc, scfg, step_fields(cfg, dims)


def measure(run: Path, states: int, slots: list[int], perturb: int, lookahead: int, seed: int):
    import torch

    from rl.nets import layout_of, squash
    from rl.scale import _fields_of, action_value, actor_forward
    from uavopt.env import BatchedEnv

    lr, sc, scfg, fields = load_run(run)
    cfg, dims = lr.cfg, lr.dims
    gamma, rs = cfg.learning.gamma, scfg.reward_scale
    layout = layout_of(sc.n_uav, sc.n_mt, cfg)
    # the episodes the policy is judged on (the evaluations'), not the training ones
    horizon = sc.horizon if scfg.eval_horizon is None else scfg.eval_horizon
    if max(slots) >= horizon:
        fail(f"--slots: every slot must be below the horizon {horizon}, got {max(slots)}")

    def env() -> BatchedEnv:
        return BatchedEnv(sc, states, seed=seed, device="cpu", horizon=horizon, layout=layout)

    def act(out: Any) -> torch.Tensor:
        with torch.no_grad():
            return squash(cfg, dims, actor_forward(lr.actor, out.obs.float()), "exec")[0]

    def q_of(f: dict, a: torch.Tensor, a0: torch.Tensor) -> np.ndarray:
        return action_value(lr, f, a, a0).double().numpy()

    def mc(sd: dict, a: torch.Tensor, t0: int) -> tuple[np.ndarray, np.ndarray]:
        """The discounted return from the state and the slot's own reward."""
        e = env()
        e.reset()
        out = e.load_state_dict(sd)
        total, first = np.zeros(states), np.zeros(states)
        for i in range(min(lookahead, horizon - t0)):
            step_a = a if i == 0 else act(out)
            out, _r, _d, _tr, info = e.step(dims.to_env(step_a))
            r = rs * info["metrics"].reward.double().numpy()
            first = r if i == 0 else first
            total += gamma**i * r
            if "final" in info:
                break
        return total, first

    gen = torch.Generator().manual_seed(seed)
    blocks = layout.slices  # the shares: the uplink, A2A and CPU blocks, in a row
    sl = {"flight": blocks["flight"], "offload": blocks["offload"],
          "shares": slice(blocks["bw"].start, blocks["cpu"].stop)}  # fmt: skip
    rows: list[dict[str, Any]] = []
    main = env()
    out = main.reset()
    for t in range(max(slots) + 1):
        a0 = act(out)
        if t in slots:
            sd = main.state_dict()
            f = _fields_of(out, fields, main.state)
            q0, (mc0, r0) = q_of(f, a0, a0), mc(sd, a0, t)
            for k in range(states):
                rows.append(_row(t, k, "executed", 0, q0[k], mc0[k], q0[k], mc0[k], 0.0))
            for fam, (part, std) in FAMILIES.items():
                for j in range(1, perturb + 1):
                    a = a0.clone()
                    noise = torch.randn(a[..., sl[part]].shape, generator=gen) * std
                    a[..., sl[part]] = (a[..., sl[part]] + noise).clamp(-1.0, 1.0)
                    q, (m, r) = q_of(f, a, a0), mc(sd, a, t)
                    for k in range(states):
                        rows.append(_row(t, k, fam, j, q[k], m[k], q0[k], mc0[k], r[k] - r0[k]))
        out, *_ = main.step(dims.to_env(a0))
    return rows, cfg


def _row(
    t: int, k: int, fam: str, j: int, q: float, m: float, q0: float, m0: float, dr: float
) -> dict:
    return {"slot": t, "state": k, "family": fam, "j": j, "q": q, "mc": m, "dq": q - q0,
            "dmc": m - m0, "dr": dr}  # fmt: skip


def _corr(x: np.ndarray, y: np.ndarray) -> float:
    return float(np.corrcoef(x, y)[0, 1]) if x.std() > 0 and y.std() > 0 else float("nan")


def _summary_row(fam, pairs, size, size_r, corr, corr_r, slope, sign, rmse, bias) -> dict:
    return {"family": fam, "pairs": pairs, "mean abs ΔMC": size, "mean abs Δr": size_r,
            "corr ΔQ, ΔMC": corr, "corr ΔQ, Δr": corr_r, "slope": slope, "sign ok %": sign,
            "RMSE": rmse, "bias Q-MC": bias}  # fmt: skip


def summarize(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per family: the true differences' size (the return's and the slot's own
    reward's), the critic's correlation with each, its least-squares slope on ΔMC,
    the share of signs it gets right, its RMSE; the executed action's bias."""
    nan = float("nan")
    ex = [r for r in rows if r["family"] == "executed"]
    q_ex, mc_ex = np.array([r["q"] for r in ex]), np.array([r["mc"] for r in ex])
    bias = q_ex - mc_ex
    out = [_summary_row("executed", len(ex), nan, nan, _corr(q_ex, mc_ex), nan, nan, nan,
                        float(np.sqrt((bias**2).mean())), float(bias.mean()))]  # fmt: skip
    for fam in FAMILIES:
        sel = [r for r in rows if r["family"] == fam]
        dq, dm, dr = (np.array([r[k] for r in sel]) for k in ("dq", "dmc", "dr"))
        slope = float((dq * dm).sum() / (dm * dm).sum()) if (dm * dm).sum() > 0 else nan
        sign = float(100 * (np.sign(dq) == np.sign(dm)).mean())
        rmse = float(np.sqrt(((dq - dm) ** 2).mean()))
        out.append(_summary_row(fam, len(sel), float(np.abs(dm).mean()), float(np.abs(dr).mean()),
                                _corr(dq, dm), _corr(dq, dr), slope, sign, rmse, nan))  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="a uavopt train-scale run folder")
    p.add_argument("--states", type=int, default=16, help="episodes (states per slot)")
    p.add_argument("--slots", default="10,40,70,100", help="slots at which to compare")
    p.add_argument("--perturb", type=int, default=4, help="perturbations per family")
    p.add_argument("--lookahead", type=int, default=100, help="Monte-Carlo slots")
    p.add_argument("--seed", type=int, default=7000, help="the episodes' seed")
    p.add_argument("--out", default=None, help="CSV of every (state, action) pair")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table")
    a = p.parse_args(argv)
    try:
        slots = sorted({int(s) for s in a.slots.split(",")})
    except ValueError:
        fail(f"--slots: comma-separated slot indices, got {a.slots!r}")
    for key in ("states", "perturb", "lookahead"):
        if getattr(a, key) < 1:
            fail(f"--{key}: must be >= 1, got {getattr(a, key)}")
    if min(slots) < 0:
        fail(f"--slots: slots must be >= 0, got {min(slots)}")
    rows, cfg = measure(Path(a.run), a.states, slots, a.perturb, a.lookahead, a.seed)
    summary = summarize(rows)
    print(f"{Path(a.run).name} (known_cost={cfg.objective.known_cost}, γ={cfg.learning.gamma})")
    print(format_table(summary, markdown=a.markdown))
    if a.out:
        path = output_file(a.out, "--out")
        write_csv(path, rows)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
