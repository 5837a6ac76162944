"""``uavopt train-scale``: the scale recipe (:mod:`rl.scale`) from the command line.

    uavopt train-scale --algo han-matd3 --scenario calibrated-v1 --seed 0 \\
        --steps 1000000 --out runs/

writes ``runs/han-matd3_scale-scratch-v1_calibrated-v1_seed0/`` and resumes from
its checkpoint when the same command runs again (Ctrl-C checkpoints first, exit
130). ``--algo mappo``, ``ippo``, ``han-mappo``, ``han-ippo`` train on-policy
(:mod:`rl.ppo`) with the PPO flags. Kept apart from :mod:`rl.scale` so that the
``uavopt`` command starts without importing torch.
"""

import argparse
import dataclasses
import shlex
import sys
from pathlib import Path
from typing import Any

__all__ = ["register"]

#: the algorithms the scale trainer runs (end to end, no solver in the loop)
SCALE_ALGOS = ("han-matd3", "matd3", "maddpg", "masac", "han-matd3-no-het", "han-matd3-no-fusion")
#: the on-policy learners (rl.ppo; rl.config.ON_POLICY)
PPO_ALGOS = ("mappo", "ippo", "han-mappo", "han-ippo")
#: PPOConfig's flags (its field names with dashes)
PPO_FLAGS = (
    "rollout_len",
    "epochs",
    "clip",
    "vf_clip",
    "gae_lambda",
    "ent_coef",
    "max_grad_norm",
    "anneal_lr",
    "log_std_init",
)


def _cmd(args: argparse.Namespace) -> None:
    from uavopt.clitools import fail, output_dir, parse_value, scenario_from_args
    from uavopt.io import parse_seeds

    from .cli import _device, _git_commit, config_item
    from .config import ConfigError, get_config
    from .scale_config import OFF_POLICY_FIELDS, PPOConfig, ScaleConfig

    on_policy = args.algo in PPO_ALGOS
    # flags of the other family: one line, not a silent no-op
    other = PPO_FLAGS if not on_policy else OFF_POLICY_FIELDS
    given_other = [k for k in other if getattr(args, k) is not None]
    if given_other:
        flag = "--" + given_other[0].replace("_", "-")
        if not on_policy:
            fail(f"{flag} applies to --algo {', '.join(PPO_ALGOS)} only, not --algo {args.algo}")
        fail(
            f"{flag} does not apply to --algo {args.algo} (PPO samples its own Gaussian "
            "policy from the first slot and updates once per rollout)"
        )
    sc = scenario_from_args(args)
    device = _device(args.device)
    overrides: dict[str, Any] = {}
    if args.batch_size is not None:
        overrides["batch_size"] = args.batch_size
    for item in args.algo_set or []:
        key, value = config_item(item)
        overrides[key] = value
    try:
        cfg = get_config(args.algo, args.preset, **overrides)
    except ConfigError as exc:
        fail(str(exc))
    if args.seed < 0:
        fail(f"--seed must be >= 0, got {args.seed}")
    try:
        eval_seeds = tuple(parse_seeds(args.eval_seeds))
    except ValueError as exc:
        fail(f"--eval-seeds: {exc}")
    given = {
        "steps": args.steps,
        "num_envs": args.num_envs,
        "updates_per_iter": args.updates_per_iter,
        "warmup": args.warmup,
        "noise_min": args.noise_min,
        "noise_max": args.noise_max,
        "noise_correlation": args.noise_correlation,
        "reward_scale": args.reward_scale,
        "curriculum": args.curriculum,
        "curriculum_start": args.curriculum_start,
        "curriculum_steps": args.curriculum_steps,
        "eval_every": args.eval_every,
        "eval_seeds": eval_seeds,
        "reference": args.reference,
        "eval_horizon": args.eval_horizon,
        "horizon": args.horizon,
        "checkpoint_every": args.checkpoint_every,
        "device": device,
        "threads": args.threads,
        "precision": args.precision,
    }
    given = {k: v for k, v in given.items() if v is not None}
    try:
        scfg = ScaleConfig(**given)
    except ConfigError as exc:
        key = str(exc).split(" ", 1)[0]  # "num_envs must be ..." names its flag
        fail(f"--{key.replace('_', '-')}{str(exc)[len(key) :]}")
    pcfg = None
    if on_policy:
        ppo_given = {k: getattr(args, k) for k in PPO_FLAGS if getattr(args, k) is not None}
        try:
            pcfg = PPOConfig(**ppo_given)
        except ConfigError as exc:
            key = str(exc).split(" ", 1)[0]
            fail(f"--{key.replace('_', '-')}{str(exc)[len(key) :]}")
    # the run's folder: the algorithm, preset, overrides and the collection and
    # learning settings that differ from the defaults (not steps, device, threads,
    # checkpoints or evaluation: they leave the training numbers as they are)
    default = ScaleConfig()
    named = (
        "num_envs",
        "updates_per_iter",
        "warmup",
        "noise_min",
        "noise_max",
        "noise_correlation",
        "reward_scale",
        "curriculum",
        "curriculum_start",
        "curriculum_steps",
        "horizon",
        "precision",
    )
    changed = {k: getattr(scfg, k) for k in named if getattr(scfg, k) != getattr(default, k)}
    if scfg.curriculum == "none":
        changed = {k: v for k, v in changed.items() if not k.startswith("curriculum_")}
    tag = f"scale-{args.preset}" + "".join(f"+{k}={v}" for k, v in sorted(overrides.items()))
    if pcfg is not None:
        ppo_default = dataclasses.asdict(PPOConfig())
        changed.update({k: v for k, v in dataclasses.asdict(pcfg).items() if v != ppo_default[k]})
    tag += "".join(f"+{k}={v}" for k, v in sorted(changed.items()))
    scen = sc.name
    if args.set:
        pairs = sorted(
            (k.strip(), parse_value(v)) for k, _, v in (s.partition("=") for s in args.set)
        )
        scen = sc.name.removesuffix("+custom") + "".join(f"+{k}={v}" for k, v in pairs)
    name = f"{cfg.name}_{tag}_{scen}_seed{args.seed}"
    if args.print_run:  # the run folder these flags name, nothing trained or written
        print(Path(args.out) / name)
        return
    run = output_dir(Path(args.out) / name)
    command = "uavopt " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    meta = {"command": command, "git_commit": _git_commit()}
    from .scale import train_scale

    try:
        if pcfg is not None:
            from .ppo import train_ppo

            res = train_ppo(
                cfg, sc, args.seed, scfg, pcfg, run, not args.fresh, not args.quiet, meta
            )
        else:
            res = train_scale(cfg, sc, args.seed, scfg, run, not args.fresh, not args.quiet, meta)
    except (ConfigError, ValueError) as exc:
        fail(str(exc))
    print(
        f"{cfg.name} on {sc.name}, seed {args.seed}: {res.env_steps} transitions, "
        f"{res.updates} updates, {res.samples} learner samples, {res.wall_s:.1f} s"
    )
    for name, row in (("last", res.last), ("best", res.best)):
        if row:
            print(
                f"{name} (at {row['env_steps']} transitions, seeds "
                f"{','.join(map(str, scfg.eval_seeds))}): return {row['return']:.4g}, "
                f"Σ C {row['cost']:.4g}; against {scfg.reference}: Δ return "
                f"{row['d_return']:+.4g} ± {row['d_return_ci95']:.2g}, Δ Σ C "
                f"{row['d_cost']:+.4g}, {row['wins']} wins / {row['losses']} losses "
                f"(sign test p {row['p_sign']:.2g})"
            )
    print(f"wrote {res.policy} and {run / 'best.pt'}")


def register(sub: Any) -> None:
    """Add ``train-scale`` to the ``uavopt`` command's subparsers."""
    from uavopt.io import format_seeds

    from .config import PRESETS
    from .scale_config import CURRICULA, PRECISIONS, PPOConfig, ScaleConfig

    d = dataclasses.asdict(ScaleConfig())
    dp = dataclasses.asdict(PPOConfig())

    def flag(q: argparse.ArgumentParser, name: str, typ: Any, text: str) -> None:
        key = name.removeprefix("--").replace("-", "_")
        q.add_argument(name, type=typ, help=f"{text} (default {d[key]})")

    t = sub.add_parser(
        "train-scale",
        help="train a learner from many parallel scenarios (FastTD3-style: large "
        "batches, updates per step set apart from the scenarios)",
    )
    from uavopt.clitools import scenario_flags

    scenario_flags(t)
    t.add_argument(
        "--algo",
        choices=SCALE_ALGOS + PPO_ALGOS,
        default="han-matd3",
        help="learner (default han-matd3); mappo, ippo, han-mappo, han-ippo: on-policy (PPO)",
    )
    t.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default="scratch-v1",
        help="hyper-parameter preset (default scratch-v1: no heuristic prior)",
    )
    t.add_argument("--seed", type=int, default=0, help="seed of everything random (default 0)")
    flag(t, "--steps", int, "environment transitions")
    flag(t, "--num-envs", int, "scenarios stepped together (B)")
    t.add_argument(
        "--batch-size",
        type=int,
        help="transitions per update, PPO's minibatch (default the preset's: 2048 in scratch-v1)",
    )
    off = " (off-policy learners)"
    flag(t, "--updates-per-iter", int, "gradient updates per step of the B scenarios" + off)
    flag(t, "--warmup", int, "random-action transitions first" + off)
    flag(t, "--noise-min", float, "least exploration noise std (per scenario and episode)" + off)
    flag(t, "--noise-max", float, "largest exploration noise std" + off)
    flag(t, "--noise-correlation", float, "the noise's slot-to-slot correlation ρ" + off)
    flag(t, "--reward-scale", float, "the learner's reward scale")
    t.add_argument(
        "--curriculum",
        choices=CURRICULA,
        help=f"curriculum over δ_th or the penalty weight (default {d['curriculum']})",
    )
    flag(t, "--curriculum-start", float, "first δ_th, or first penalty weight")
    flag(t, "--curriculum-steps", int, "transitions to reach the scenario's own values")
    flag(t, "--eval-every", int, "transitions between evaluations")
    t.add_argument(
        "--eval-seeds",
        default=format_seeds(d["eval_seeds"]),
        help=f"evaluation seeds (default {format_seeds(d['eval_seeds'])})",
    )
    t.add_argument(
        "--reference",
        help=f"heuristic every evaluation is paired against (default {d['reference']})",
    )
    t.add_argument("--eval-horizon", type=int, help="slots per evaluation episode (default T)")
    t.add_argument("--horizon", type=int, help="slots per training episode (default T)")
    flag(t, "--checkpoint-every", int, "transitions between checkpoints")
    t.add_argument(
        "--device",
        default="cpu",
        help="cpu (default), cuda or cuda:N: environments, replay and learner",
    )
    flag(t, "--threads", int, "torch CPU threads")
    t.add_argument(
        "--precision",
        choices=PRECISIONS,
        help="the off-policy update's arithmetic: float32 (default) or bfloat16 (mixed "
        "precision; on a CPU it needs UAVOPT_NATIVE_KERNELS=1 and AVX512-BF16 or AMX)",
    )
    t.add_argument(
        "--algo-set",
        action="append",
        metavar="KEY=VALUE",
        help="override any AlgoConfig field (e.g. gamma=0.99)",
    )
    g = t.add_argument_group("PPO (--algo mappo, ippo, han-mappo, han-ippo; rl.ppo)")

    def ppo_flag(name: str, typ: Any, text: str) -> None:
        key = name.removeprefix("--").replace("-", "_")
        g.add_argument(name, type=typ, help=f"{text} (default {dp[key]})")

    ppo_flag("--rollout-len", int, "slots per rollout of the B scenarios")
    ppo_flag("--epochs", int, "passes over each rollout")
    ppo_flag("--clip", float, "clip range ε of the surrogate")
    ppo_flag("--vf-clip", float, "value clipping around its rollout value, 0 off")
    ppo_flag("--gae-lambda", float, "λ of GAE(λ)")
    ppo_flag("--ent-coef", float, "entropy bonus weight")
    ppo_flag("--max-grad-norm", float, "gradient norm clip of each network")
    ppo_flag("--log-std-init", float, "the policy's initial log std")
    g.add_argument(
        "--anneal-lr",
        action=argparse.BooleanOptionalAction,
        default=None,
        help=f"learning rates fall linearly to 0 over the run (default {dp['anneal_lr']})",
    )
    t.add_argument("--out", default="runs", help="parent folder of the run folder (default runs/)")
    t.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.add_argument(
        "--print-run",
        action="store_true",
        help="print the run folder these flags name and exit (nothing is trained)",
    )
    t.set_defaults(func=_cmd)
