"""``uavopt train`` and ``uavopt evaluate`` (plugin of the ``uavopt`` command).

Registered through the ``uavopt.commands`` entry point group, so :mod:`uavopt` never
imports :mod:`rl`::

    uavopt train --algo han-matd3 --scenario calibrated-v1 --seed 0 --steps 200000 --out runs/
    uavopt evaluate --policy han-matd3-calibrated-v1 --seeds 0-4 --out results/

``evaluate`` writes the per-episode columns of ``uavopt simulate`` (same CSV layout,
same screen table), so learned and heuristic policies compare directly; it also takes
the heuristic names.
"""

import argparse
import math
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

__all__ = ["register"]


def _git_commit() -> str:
    try:
        root = Path(__file__).resolve().parent.parent
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _device(flag: str) -> str:
    from uavopt.clitools import fail

    if flag not in ("cpu", "cuda") and not flag.startswith("cuda:"):
        fail(f"--device must be cpu, cuda or cuda:N, got {flag!r}")
    if flag.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            fail(f"--device {flag}: no CUDA device is available here (use --device cpu)")
    return flag


def config_item(item: str) -> tuple[str, Any]:
    """``KEY=VALUE`` of ``--algo-set`` parsed with the type of the AlgoConfig field."""

    from uavopt.clitools import fail

    from .config import AlgoConfig

    fields = AlgoConfig.field_defaults()
    key, sep, raw = item.partition("=")
    if not sep or key not in fields:
        fail(f"--algo-set takes KEY=VALUE with KEY one of {sorted(fields)}, got {item!r}")
    default = fields[key]
    try:
        if isinstance(default, bool):
            if raw.lower() not in ("true", "false", "1", "0"):
                raise ValueError(raw)
            return key, raw.lower() in ("true", "1")
        if isinstance(default, int):
            return key, int(raw)
        if isinstance(default, float):
            value = float(raw)
            if not math.isfinite(value):  # nan passes every range check of the config
                raise ValueError(raw)
            return key, value
    except ValueError:
        kind = "finite float" if isinstance(default, float) else type(default).__name__
        fail(f"--algo-set {key}: expected a {kind}, got {raw!r}")
    return key, (None if raw.lower() == "none" else raw)


def _cmd_train(args: argparse.Namespace) -> None:
    from uavopt.clitools import fail, output_dir, scenario_from_args
    from uavopt.io import parse_seeds

    from .config import ConfigError, get_config, train_overrides
    from .train import TrainConfig, train

    sc = scenario_from_args(args)
    device = _device(args.device)
    try:
        preset_train = train_overrides(args.preset)
    except ConfigError as exc:
        fail(str(exc))
    for flag in ("num_envs", "updates_per_iter", "warmup"):
        if getattr(args, flag) is None:
            setattr(args, flag, preset_train[flag])
    for flag in ("steps", "num_envs", "eval_every", "checkpoint_every", "updates_per_iter"):
        if getattr(args, flag) < 1:
            fail(f"--{flag.replace('_', '-')} must be >= 1, got {getattr(args, flag)}")
    if args.warmup is not None and args.warmup < 0:
        fail(f"--warmup must be >= 0, got {args.warmup}")
    if args.seed < 0:
        fail(f"--seed must be >= 0, got {args.seed}")
    overrides: dict[str, Any] = {}
    if args.batch_size is not None:
        overrides["batch_size"] = args.batch_size
    if args.hidden is not None:
        overrides["hidden"] = args.hidden
    if args.share_params:
        overrides["share_params"] = True
    for item in args.algo_set or []:
        key, value = config_item(item)
        overrides[key] = value
    try:
        cfg = get_config(args.algo, args.preset, **overrides)
    except ConfigError as exc:
        fail(str(exc))
    try:
        eval_seeds = tuple(parse_seeds(args.eval_seeds))
    except ValueError as exc:
        fail(f"--eval-seeds: {exc}")
    randomize = None
    if args.randomize is not None:
        from uavopt.randomize import ScenarioRanges, parse_ranges
        from uavopt.scenario import ScenarioError

        try:  # the names and both ends checked against the scenario before training
            randomize = ScenarioRanges(sc, parse_ranges(args.randomize)).to_dict()
        except ScenarioError as exc:
            fail(f"--{exc}")  # "randomize: ..." names the flag itself
    tcfg = TrainConfig(
        steps=args.steps,
        num_envs=args.num_envs,
        warmup=args.warmup,
        updates_per_iter=args.updates_per_iter,
        eval_every=args.eval_every,
        eval_seeds=eval_seeds,
        eval_horizon=args.eval_horizon,
        checkpoint_every=args.checkpoint_every,
        device=device,
        threads=args.threads,
        tensorboard=args.tensorboard,
        randomize=randomize,
    )
    # a run with overridden fields gets its own folder (named by them), never the
    # preset's
    tag = args.preset + "".join(f"+{k}={v}" for k, v in sorted(overrides.items()))
    if randomize is not None:
        tag += "+randomized-" + "-".join(f"{k}={v[0]:g}:{v[1]:g}" for k, v in randomize.items())
    scen = sc.name
    if args.set:  # each --set in the folder's name (its value as read): one run folder
        # per sweep point, named as uavopt sweep's {value} templates name it
        from uavopt.clitools import parse_value

        items = (s.partition("=") for s in args.set)
        pairs = sorted((k.strip(), parse_value(v)) for k, _, v in items)
        scen = sc.name.removesuffix("+custom") + "".join(f"+{k}={v}" for k, v in pairs)
    output_dir(args.out)  # the parent first: an empty --out is refused, not the cwd
    run = output_dir(Path(args.out) / f"{cfg.name}_{tag}_{scen}_seed{args.seed}")
    command = (
        "uavopt " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        if args.argv is None
        else args.argv
    )
    meta = {"command": command, "git_commit": _git_commit()}
    try:
        res = train(
            cfg, sc, args.seed, tcfg, run, resume=not args.fresh, progress=not args.quiet, meta=meta
        )
    except ValueError as exc:
        fail(str(exc))
    print(
        f"{cfg.name} on {sc.name}, seed {args.seed}: {res.env_steps} transitions, "
        f"{res.updates} updates, {res.wall_s:.1f} s"
    )
    if res.final_eval:
        fin = res.final_eval
        print(
            f"last evaluation (seeds {','.join(map(str, eval_seeds))}): "
            f"return {fin['return']:.4g}, "
            f"latency {fin['latency']:.4g} s, energy {fin['energy']:.4g} J, "
            f"similarity {fin['similarity']:.4g}, violations {fin['violations']:.4g}"
        )
    print(f"wrote {res.policy}")


def _cmd_evaluate(args: argparse.Namespace) -> None:
    import dataclasses

    import torch

    from uavopt import methods
    from uavopt.cache import result_key
    from uavopt.clitools import (
        SCREEN_COLUMNS,
        cached_episodes,
        episodes_dir,
        episodes_from_args,
        fail,
        output_dir,
        run_name,
        scenario_from_args,
    )
    from uavopt.io import format_table, write_csv
    from uavopt.rollout import EPISODE_COLUMNS

    from .policy import evaluate_policy, load_policy

    sc = scenario_from_args(args)
    device = _device(args.device)
    if args.threads < 1:
        fail(f"--threads must be >= 1, got {args.threads}")
    # small per-slot forward passes: extra threads only add synchronisation
    torch.set_num_threads(args.threads)
    seeds, horizon = episodes_from_args(args, sc)
    out = output_dir(args.out)  # before the work: a bad path must not cost the episodes
    from uavopt.policies import is_object_ref, policy_tag, resolve_policy

    if methods.is_registered(args.policy) or is_object_ref(args.policy):
        try:
            policy: Any = resolve_policy(args.policy, sc)
        except (FileNotFoundError, ValueError) as exc:
            fail(f"--policy: {exc}")
        tag = args.policy
        if args.slot_completion is not None:
            fail(f"--slot-completion: {args.policy} is not a slot hybrid")
    else:
        try:
            policy = load_policy(args.policy, device)
            policy.check(sc)
        except (FileNotFoundError, ValueError) as exc:
            fail(f"--policy: {exc} (or a registered policy: "
                 f"{methods.describe(policies_only=True)})")  # fmt: skip
        tag = policy_tag(args.policy)
        if args.slot_completion is not None:
            if policy.cfg.encoding.allocation != "slot":
                fail(f"--slot-completion: {tag} is not a slot hybrid "
                     f"(allocation={policy.cfg.encoding.allocation!r}, not 'slot')")  # fmt: skip
            policy.cfg = dataclasses.replace(policy.cfg, slot_completion=args.slot_completion)
            tag += f"+{args.slot_completion}"
    # finished episodes are kept and reused (uavopt.cache): the key covers the
    # scenario, the policy (a learned one's file bytes), the horizon, what changes its
    # numbers here (slot completion, device, threads) and the code
    learned = None if methods.is_registered(args.policy) else args.policy
    settings = {"slot_completion": args.slot_completion, "device": device,
                "threads": args.threads}  # fmt: skip
    key = result_key(sc, args.policy, horizon, settings, policy=learned)
    ep_dir = episodes_dir(out, f"{sc.name}_evaluate_{tag}_{key}")

    def one(seed: int, progress: Any) -> dict[str, Any]:
        (r,) = evaluate_policy(sc, policy, [seed], horizon, progress=progress)
        return {"seed": seed, "scenario": sc.name, "policy": tag,
                **{k: v for k, v in r.items() if k != "seed"},
                "status": "feasible"}  # ran to its end  # fmt: skip

    rows = cached_episodes(ep_dir, seeds, horizon, one, desc=f"evaluate {tag}",
                           quiet=args.quiet, numbers=EPISODE_COLUMNS)  # fmt: skip
    csv_path = (
        out / f"{run_name(f'{sc.name}_{tag}', sc.to_dict(), args.policy, horizon, seeds)}.csv"
    )
    write_csv(csv_path, rows)
    if not args.quiet:
        print(f"scenario {sc.name}, policy {tag}, {horizon} slots per episode")
        print(format_table([{c: r[c] for c in SCREEN_COLUMNS} for r in rows]))
    print(f"wrote {csv_path}")


def register(sub: Any) -> None:
    """Add ``train`` and ``evaluate`` to the ``uavopt`` command's subparsers."""
    from uavopt.io import format_seeds

    from .config import (
        ALGORITHMS,
        DEFAULT_PRESET,
        PRESETS,
        SLOT_COMPLETIONS,
        TrainConfig,
        train_overrides,
    )

    tc = TrainConfig()  # the defaults below are the config's own

    def scenario_flags(q: argparse.ArgumentParser) -> None:
        from uavopt.clitools import scenario_flags

        scenario_flags(q)
        q.add_argument("--device", default="cpu", help="cpu (default), cuda or cuda:N")

    t = sub.add_parser("train", help="train a learner (HAN-MATD3 and baselines)")
    scenario_flags(t)
    t.add_argument("--algo", choices=sorted(ALGORITHMS), default="han-matd3")
    t.add_argument("--seed", type=int, default=0, help="seed of everything random (default 0)")
    t.add_argument("--steps", type=int, default=tc.steps,
                   help=f"environment transitions (default {tc.steps})")  # fmt: skip
    t.add_argument("--out", default="runs", help="parent folder of the run folder (default runs/)")
    t.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default=DEFAULT_PRESET,
        help=f"hyper-parameter preset of every algorithm alike (default {DEFAULT_PRESET}; "
        "'paper' is the paper's)",
    )
    preset_train = {k: train_overrides(k) for k in sorted(PRESETS)}

    def by_preset(key: str) -> str:
        """``16 (uavopt-v1, ...), 8 (paper)``: a train field's value in each preset."""
        groups: dict[Any, list[str]] = {}
        for name, fields in preset_train.items():
            groups.setdefault(fields.get(key), []).append(name)
        return "; ".join(f"{v} in {', '.join(names)}" for v, names in groups.items())

    t.add_argument("--num-envs", type=int, help="environments stepped together (default "
                   f"the preset's: {by_preset('num_envs')})")  # fmt: skip
    t.add_argument("--warmup", type=int, help="random-action transitions first (default "
                   f"the preset's: {by_preset('warmup')})")  # fmt: skip
    t.add_argument("--updates-per-iter", type=int, help="updates per env step (default the "
                   f"preset's: {by_preset('updates_per_iter')})")  # fmt: skip
    t.add_argument(
        "--randomize",
        metavar="NAME=LO:HI,...",
        help="draw these scenario parameters per training episode, e.g. "
        "n_mt=6:14,bw_uav=5e6:4e7,f_uav=2.5e9:1e10 (one policy for a sweep's grid; "
        "n_mt pads the networks to its largest M; evaluations stay on --scenario)",
    )
    t.add_argument("--batch-size", type=int, help="override the config's batch size")
    t.add_argument("--hidden", type=int, help="override the config's hidden width")
    t.add_argument("--share-params", action="store_true", help="one actor head for all agents")
    t.add_argument(
        "--algo-set",
        action="append",
        metavar="KEY=VALUE",
        help="override any AlgoConfig field (e.g. gamma=0.99); the preset is then 'custom'",
    )
    t.add_argument("--eval-every", type=int, default=tc.eval_every,
                   help=f"transitions between evals (default {tc.eval_every})")  # fmt: skip
    eval_seeds = format_seeds(tc.eval_seeds)
    t.add_argument("--eval-seeds", default=eval_seeds,
                   help=f"evaluation episode seeds (default {eval_seeds})")  # fmt: skip
    from uavopt.clitools import nonnegative_int, positive_int

    t.add_argument("--eval-horizon", type=positive_int,
                   help="slots per evaluation episode (default T)")  # fmt: skip
    t.add_argument("--checkpoint-every", type=int, default=tc.checkpoint_every,
                   help=f"transitions per checkpoint (default {tc.checkpoint_every})")  # fmt: skip
    t.add_argument("--threads", type=nonnegative_int, default=tc.threads,
                   help=f"torch CPU threads, 0: torch's own (default {tc.threads})")  # fmt: skip
    t.add_argument("--tensorboard", action="store_true", help="also TensorBoard events in RUN/tb/")
    t.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=_cmd_train, argv=None)

    e = sub.add_parser("evaluate", help="roll a learned (or heuristic) policy out over episodes")
    scenario_flags(e)
    e.add_argument(
        "--policy",
        required=True,
        help="shipped name, policy.pt, run folder, heuristic or package.module:attribute",
    )
    e.add_argument("--seeds", default="0-4", help="N, A-B or a comma list (default 0-4)")
    e.add_argument("--horizon", type=int, help="slots per episode (default: the scenario's T)")
    e.add_argument("--out", default="results", help="output folder (default results/)")
    e.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    e.add_argument(
        "--slot-completion",
        choices=SLOT_COMPLETIONS,
        help="a slot hybrid's per-slot completion for this evaluation (default: the "
        "policy's own, greedy unless trained otherwise); exact is MPC's",
    )
    e.add_argument("--quiet", action="store_true", help="no table, no progress bar")
    e.set_defaults(func=_cmd_evaluate)

    from .scale_cli import register as register_scale

    register_scale(sub)  # uavopt train-scale (rl.scale)
