"""Ship a run's selected policy inside the package, with its record and curve.

    python benchmarks/ship_policy.py RUN_FOLDER NAME [--note "..."] [--as-preset P]

Copies ``RUN_FOLDER/best.pt`` (the actor of the run's best evaluation on its
evaluation seeds) to ``rl/policies/NAME.pt`` and writes beside it ``NAME.json``
(the training record: command, git commit, preset and config, seed, the selected
evaluation; the run's ``test.csv`` episodes on the unseen test seeds with their
mean, and the command that reproduces them), ``NAME.curve.csv`` (the run's
``eval.csv``) and ``NAME.curve.png``. ``uavopt evaluate --policy NAME`` then loads it.

``--into DIR`` ships into another folder than ``rl/policies`` (a check of the script).

``--as-preset P``: a run trained with ``--algo-set`` overrides records the preset
``"custom"``; when its configuration equals preset P's in every field (checked), the
shipped copy records P instead. Nothing else of the file changes.
"""

import argparse
import csv
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rl.policy import atomic_torch_save, load_policy  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run")
    p.add_argument("name")
    p.add_argument("--note", default="")
    p.add_argument("--as-preset", help="record this preset (the config must equal it)")
    p.add_argument("--into", type=Path, default=ROOT / "rl" / "policies",
                   help="the folder to ship into (default rl/policies, where the package "
                   "finds it by name)")  # fmt: skip
    args = p.parse_args()
    run, dest = Path(args.run), args.into
    if not dest.is_dir():
        sys.exit(f"ship_policy: --into {dest} is not a folder")
    for f in ("best.pt", "eval.csv", "test.csv"):
        if not (run / f).exists():
            sys.exit(f"ship_policy: {run / f} is missing (train and test the run first)")
    pol = load_policy(run / "best.pt")
    if args.as_preset:
        import dataclasses

        import torch

        from rl.config import get_config

        want = get_config(pol.cfg.name, preset=args.as_preset).to_dict()
        have = pol.cfg.to_dict()
        diff = sorted(k for k in want if k != "preset" and want[k] != have.get(k))
        if diff:
            sys.exit(f"ship_policy: the run's config differs from {args.as_preset} in {diff}")
        pol.cfg = dataclasses.replace(pol.cfg, preset=args.as_preset)
    with open(run / "test.csv") as f:
        episodes = list(csv.DictReader(f))
    from rl.scale_config import heuristic_prior

    keys = ("return", "cost", "latency", "energy", "similarity", "sem_ok", "violations")
    seeds = [int(e["seed"]) for e in episodes]
    record = {
        "policy": args.name,
        "file": f"{args.name}.pt",
        "algo": pol.cfg.name,
        "preset": pol.cfg.preset,
        "config": pol.cfg.to_dict(),
        "heuristic_prior": heuristic_prior(pol.cfg),
        "trained": pol.meta,
        "note": args.note,
        "learning_curve": f"{args.name}.curve.csv (the run's eval.csv), {args.name}.curve.png",
        "test": {
            "command": (
                f"uavopt evaluate --policy {args.name} --scenario calibrated-v1 "
                f"--seeds {min(seeds)}-{max(seeds)} --out results/"
            ),
            "episodes": [
                {"seed": int(e["seed"]), **{k: float(e[k]) for k in keys}} for e in episodes
            ],
            "mean": {k: sum(float(e[k]) for e in episodes) / len(episodes) for k in keys},
        },
    }
    if args.as_preset:
        blob = torch.load(run / "best.pt", weights_only=True)
        blob["config"] = pol.cfg.to_dict()
        atomic_torch_save(blob, dest / f"{args.name}.pt")
    else:
        shutil.copyfile(run / "best.pt", dest / f"{args.name}.pt")
    shutil.copyfile(run / "eval.csv", dest / f"{args.name}.curve.csv")
    if (run / "curve.png").exists():
        shutil.copyfile(run / "curve.png", dest / f"{args.name}.curve.png")
    (dest / f"{args.name}.json").write_text(json.dumps(record, indent=2) + "\n")
    print(f"shipped {run / 'best.pt'} as {dest / args.name}.pt; test mean {record['test']['mean']}")


if __name__ == "__main__":
    main()
