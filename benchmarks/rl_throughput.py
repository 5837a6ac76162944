"""Learner throughput: today's recipe beside the scale recipe, in one process.

    python benchmarks/rl_throughput.py [--seconds 6] [--threads 1] [--device cpu]
    python benchmarks/rl_throughput.py --seconds 0.5            # a quick look
    python benchmarks/rl_throughput.py --algos han-matd3,matd3  # every learner, as before

calibrated-v1 (N = 3, M = 10). Two recipes of HAN-MATD3:

- ``uavopt-v6``: :class:`rl.train.Trainer` (16 numpy environments, 4 updates of
  :meth:`rl.learner.Learner.update` per step, the k-means flight encoding whose
  afterstate features run k-means on every sample);
- ``scale``: :class:`rl.scale.ScaleTrainer` under ``scratch-v1`` (``--num-envs``
  torch environments, a :class:`rl.buffer.StepBuffer`, :func:`rl.scale.td3_update`,
  waypoint flight);
- ``scale+known_cost`` (``--known-cost``): the scale recipe with
  ``ObjectiveConfig.known_cost`` (the exact cost of the target action and the relaxed
  cost of the actor's in every update);
- ``scale bfloat16`` (``--bf16``): the scale recipe with its update in mixed
  precision (``ScaleConfig.precision``); on a CPU it needs the CPU's own kernels
  (``UAVOPT_NATIVE_KERNELS=1``, which every row then runs) and AVX512-BF16 or AMX;
- ``scale-ppo`` (``--ppo``, default on): HAN-MAPPO, :class:`rl.ppo.PPOTrainer` under
  ``scratch-v1`` on the same environments (its defaults: rollouts of 16 slots, 5
  epochs); its ``update`` rows are one minibatch step of :func:`rl.ppo.ppo_update`,
  its training loop one rollout and its update phase (each of its windows lasts at
  least one of them).

Rows: ``ms/update`` and learner ``samples/s`` (batch × updates/s) of one update at
each of ``--batches`` (and the scale recipe's own batch), on batches sampled from a
buffer the recipe's environments filled; ``transitions/s`` of collection alone
(acting, stepping, storing) and of the training loop (collection and the recipe's
updates per step), with its learner samples per transition; ``ratio``: the scale
recipe's samples/s (or transitions/s) over today's at the same batch. Rates are per
CPU second of this process (the ``wall`` columns per second of wall clock): on a
machine shared with other jobs CPU time leaves out the time they held the cores.
The two recipes are timed in alternating windows (the best of 3 each), so that the
rest of the machine's load falls on both alike. torch runs on ``--threads`` CPU
threads (1).

``--algos`` adds the former per-algorithm table (ms/update at batch 256, acting and
training transitions/s of each registered learner at ``--loop-envs``).
"""

import argparse
import dataclasses
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import uavopt  # noqa: E402
from rl.buffer import ReplayBuffer  # noqa: E402
from rl.config import ALGORITHMS, get_config, train_overrides  # noqa: E402
from rl.learner import Learner  # noqa: E402
from rl.ppo import PPOConfig, PPOTrainer, ppo_update  # noqa: E402
from rl.scale import ScaleConfig, ScaleTrainer  # noqa: E402
from rl.train import (  # noqa: E402
    TrainConfig,
    Trainer,
    as_tensors,
    buffer_fields,
    dims_of,
    make_env,
)
from uavopt.io import format_table  # noqa: E402

SC = uavopt.load_scenario("calibrated-v1")


def alternate(
    fns: dict[str, Callable[[], float]], seconds: float
) -> tuple[dict[str, float], dict[str, float]]:
    """Per name, the best rate of 3 windows of ``seconds / 3`` (each call of ``fn``
    returns the units it did: updates, transitions, ...; at least one call per
    window), the names' windows taken in turn: ``(per CPU second of this process,
    per wall second)``. CPU time leaves out the time other processes held the
    cores, so the first is the steadier on a shared machine."""
    cpu, wall = dict.fromkeys(fns, 0.0), dict.fromkeys(fns, 0.0)
    for _ in range(3):
        for name, fn in fns.items():
            done, start, start_cpu = 0.0, time.perf_counter(), time.process_time()
            while True:
                done += fn()
                elapsed = time.perf_counter() - start
                if elapsed >= seconds / 3:
                    break
            used = max(time.process_time() - start_cpu, 1e-9)
            cpu[name] = max(cpu[name], done / used)
            wall[name] = max(wall[name], done / elapsed)
    return cpu, wall


def today(
    out: Path, device: str, fill: int
) -> tuple[Trainer, Callable[[], float], Callable[[], float]]:
    """The uavopt-v6 HAN-MATD3 trainer with a filled buffer: (trainer, one collection
    iteration, one training-loop iteration), each returning its transitions."""
    cfg = get_config("han-matd3", "uavopt-v6")
    t = train_overrides("uavopt-v6")
    tcfg = TrainConfig(
        steps=10**6,
        warmup=0,
        eval_every=10**9,
        checkpoint_every=10**9,
        device=device,
        **{k: v for k, v in t.items() if k != "warmup"},
    )
    tr = Trainer(cfg, SC, 0, tcfg, out)
    tr.start(resume=False)
    tr.cur = as_tensors(tr.env_out, cfg, tr.device)

    def collect() -> float:
        action, expert, labelled = tr.act()
        tr.step(action, expert, labelled)
        tr.it += 1
        return float(tr.b)

    def loop() -> float:
        collect()
        tr.learn(log=False)
        return float(tr.b)

    while len(tr.buffer) < fill:  # the batches sample from the recipe's own data
        collect()
    return tr, collect, loop


def scale(
    out: Path,
    num_envs: int,
    device: str,
    fill: int,
    batch: int,
    known_cost: bool = False,
    precision: str = "float32",
) -> tuple[ScaleTrainer, Callable[[], float], Callable[[], float]]:
    """The scale recipe's trainer (scratch-v1, its loop at ``batch``, with or without
    ``known_cost``, its update in ``precision``) with a filled buffer and its
    (collection, training loop) iterations."""
    cfg = get_config("han-matd3", "scratch-v1", batch_size=batch, known_cost=known_cost)
    scfg = ScaleConfig(
        num_envs=num_envs,
        warmup=0,
        eval_every=10**9,
        checkpoint_every=10**5,
        device=device,
        precision=precision,
    )
    tr = ScaleTrainer(cfg, SC, 0, scfg, out)
    tr.start(resume=False)

    def collect() -> float:
        tr.collect()
        return float(tr.b)

    def loop() -> float:
        tr.collect()
        tr.learn()
        return float(tr.b)

    while len(tr.buffer) < fill:
        collect()
    return tr, collect, loop


def ppo(
    out: Path, num_envs: int, device: str, batch: int
) -> tuple[PPOTrainer, dict[str, torch.Tensor], Callable[[], float], Callable[[], float]]:
    """HAN-MAPPO's trainer (scratch-v1, minibatch ``batch``) with one rollout
    collected: (trainer, that rollout as a batch, one collection step, one rollout
    and its update phase)."""
    cfg = get_config("han-mappo", "scratch-v1", batch_size=batch)
    scfg = ScaleConfig(num_envs=num_envs, eval_every=10**9, checkpoint_every=10**9, device=device)
    tr = PPOTrainer(cfg, SC, 0, scfg, PPOConfig(), out)
    tr.start(resume=False)
    ro = tr.rollout

    def collect() -> float:
        if ro.t == ro.t_len:
            ro.t = 0
        tr.collect()
        return float(tr.b)

    def loop() -> float:
        ro.t = 0
        for _ in range(ro.t_len):
            tr.collect()
        tr.learn()
        return float(tr.b * ro.t_len)

    for _ in range(ro.t_len):
        collect()
    with torch.no_grad():
        data = ro.batch(tr.learner.value_of(tr.cur), cfg.learning.gamma, tr.pcfg.gae_lambda)
    return tr, data, collect, loop


def recipes(args: argparse.Namespace) -> None:
    batches = sorted({int(b) for b in args.batches.split(",")})
    with tempfile.TemporaryDirectory() as tmp:
        own = get_config("han-matd3", "scratch-v1").learning.batch_size
        loop_batch = own if args.own_batch else max(batches)  # the loop's updates
        fill = 2 * max([*batches, loop_batch])
        old, old_collect, old_loop = today(Path(tmp) / "old", args.device, max(fill, 512))
        new, new_collect, new_loop = scale(
            Path(tmp) / "new", args.num_envs, args.device, fill, loop_batch
        )

        def updater(learner, buf, n: int) -> Callable[[], float]:
            def fn() -> float:
                learner.update(buf.sample(n, learner.gen))
                return 1.0

            return fn

        fns: dict[str, Callable[[], float]] = {}
        if args.known_cost:
            kc, kc_collect, kc_loop = scale(
                Path(tmp) / "kc", args.num_envs, args.device, fill, loop_batch, True
            )
        if args.bf16:
            bf, bf_collect, bf_loop = scale(
                Path(tmp) / "bf", args.num_envs, args.device, fill, loop_batch, False, "bfloat16"
            )
        for n in batches:
            fns[f"old {n}"] = updater(old.learner, old.buffer, n)
            fns[f"new {n}"] = updater(new.learner, new.buffer, n)
            if args.known_cost:
                fns[f"kc {n}"] = updater(kc.learner, kc.buffer, n)
            if args.bf16:
                fns[f"bf {n}"] = updater(bf.learner, bf.buffer, n)
        if args.own_batch and own not in batches:
            fns[f"new {own}"] = updater(new.learner, new.buffer, own)
        if args.ppo:
            pp, data, pp_collect, pp_loop = ppo(Path(tmp) / "ppo", args.num_envs, args.device, own)
            one = dataclasses.replace(pp.pcfg, epochs=1)
            rows_of = data["u"].shape[0]

            def ppo_step(n: int) -> Callable[[], float]:
                def fn() -> float:
                    idx = torch.randint(rows_of, (n,), generator=pp.learner.gen)
                    ppo_update(pp.learner, {k: v[idx] for k, v in data.items()}, one, minibatch=n)
                    return 1.0

                return fn

            for n in [*batches, *([own] if args.own_batch and own not in batches else [])]:
                fns[f"ppo {n}"] = ppo_step(n)
        fns.update(
            {
                "old collect": old_collect,
                "new collect": new_collect,
                "old loop": old_loop,
                "new loop": new_loop,
            }
        )
        if args.ppo:
            fns.update({"ppo collect": pp_collect, "ppo loop": pp_loop})
        if args.known_cost:
            fns.update({"kc collect": kc_collect, "kc loop": kc_loop})
        if args.bf16:
            fns.update({"bf collect": bf_collect, "bf loop": bf_loop})
        for fn in fns.values():  # one untimed call each (lazy allocations)
            fn()
        rate, wall = alternate(fns, args.seconds)
    rows = []
    names = {"old": "uavopt-v6", "new": "scale", "ppo": "scale-ppo", "kc": "scale+known_cost"}
    names["bf"] = "scale bfloat16"
    whos = ("old", "new", *(("ppo",) if args.ppo else ()), *(("kc",) if args.known_cost else ()))
    whos += ("bf",) if args.bf16 else ()
    for n in [*batches, *([] if own in batches or not args.own_batch else [own])]:
        for who in whos:
            key = f"{who} {n}"
            if key not in rate:
                continue
            ratio = rate[key] / rate[f"old {n}"] if f"old {n}" in rate else float("nan")
            rows.append(
                {
                    "recipe": names[who],
                    "what": "update",
                    "batch": n,
                    "ms/update": 1e3 / rate[key],
                    "samples/s": n * rate[key],
                    "transitions/s": float("nan"),
                    "samples/transition": float("nan"),
                    "ratio new/old": ratio if who != "old" else float("nan"),
                    "wall samples/s": n * wall[key],
                    "wall transitions/s": float("nan"),
                }
            )
    spt = {
        "old": old.tcfg.updates_per_iter * old.cfg.learning.batch_size / old.b,
        "new": new.scfg.updates_per_iter * loop_batch / new.b,
    }
    batch_of = {"old": old.cfg.learning.batch_size, "new": loop_batch}
    if args.ppo:
        spt["ppo"] = float(pp.pcfg.epochs)  # every transition in each epoch
        batch_of["ppo"] = min(pp.cfg.learning.batch_size, pp.b * pp.pcfg.rollout_len)
    if args.known_cost:
        spt["kc"], batch_of["kc"] = spt["new"], loop_batch
    if args.bf16:
        spt["bf"], batch_of["bf"] = spt["new"], loop_batch
    for what in ("collect", "loop"):
        for who in whos:
            r = rate[f"{who} {what}"]
            env = old.b if who == "old" else new.b
            rows.append(
                {
                    "recipe": names[who],
                    "what": f"{'collection' if what == 'collect' else 'training loop'} "
                    f"({env} envs)",
                    "batch": batch_of[who] if what == "loop" else float("nan"),
                    "ms/update": float("nan"),
                    "samples/s": r * spt[who] if what == "loop" else float("nan"),
                    "transitions/s": r,
                    "samples/transition": spt[who] if what == "loop" else float("nan"),
                    "ratio new/old": r / rate[f"old {what}"] if who != "old" else float("nan"),
                    "wall samples/s": wall[f"{who} {what}"] * spt[who]
                    if what == "loop"
                    else float("nan"),
                    "wall transitions/s": wall[f"{who} {what}"],
                }
            )
    cap = torch.backends.cpu.get_cpu_capability()
    print(
        f"calibrated-v1 (N=3, M=10), HAN-MATD3 (scale-ppo: HAN-MAPPO); device {args.device}, "
        f"{args.threads} torch thread(s), CPU kernels {cap}; best of 3 alternating windows of "
        f"{args.seconds / 3:.3g} s; rates per CPU second of this process (wall: per "
        "second of wall clock)"
    )
    print(format_table(rows, floatfmt=".4g"))


# -- the per-algorithm table ---------------------------------------------------------


def bench(name: str, seconds: float, num_envs: int, device: str) -> dict[str, object]:
    """ms/update (batch 256) and acting / training transitions/s of one registered
    algorithm under the default preset's fields of its registry entry."""
    cfg = ALGORITHMS[name]
    dims = dims_of(SC, cfg)
    learner = Learner(cfg, dims, device, seed=0)
    env = make_env(SC, cfg, num_envs, 0, None)
    buf = ReplayBuffer(50_000, buffer_fields(cfg, dims, SC), device)
    dev = torch.device(device)
    state = {"cur": as_tensors(env.reset(), cfg, dev)}

    def act_step() -> float:
        cur = state["cur"]
        a = learner.act(cur["obs"], "explore")
        out, r, term, _tr, info = env.step(dims.to_env(a).double().cpu().numpy())
        nxt = as_tensors(info.get("final", out), cfg, dev)
        tr = {**cur, **{f"next_{k}": v for k, v in nxt.items()}, "action": a}
        tr["reward"] = torch.tensor(np.array(r)[:, 0], dtype=torch.float32, device=dev)
        tr["terminated"] = torch.tensor(np.array(term), dtype=torch.float32, device=dev)
        if cfg.demos.demo is not None:  # the taught variants' fields, unlabelled here
            tr["demo"] = torch.zeros(num_envs, device=dev)
            tr["expert"] = torch.zeros_like(a)
        buf.add(tr)
        state["cur"] = as_tensors(out, cfg, dev) if "final" in info else nxt
        return float(num_envs)

    while len(buf) < 2 * cfg.learning.batch_size:
        act_step()

    def update() -> float:
        learner.update(buf.sample(cfg.learning.batch_size, learner.gen))
        return 1.0

    def train_iter() -> float:
        act_step()
        update()
        return float(num_envs)

    rate, _wall = alternate({"update": update, "env": act_step, "train": train_iter}, seconds)
    return {
        "algorithm": name,
        "ms/update": 1e3 / rate["update"],
        "updates/s": rate["update"],
        "env steps/s": rate["env"],
        "train steps/s": rate["train"],
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--seconds", type=float, default=6.0, help="timing per measurement, 3 windows (default 6)"
    )
    p.add_argument("--batches", default="256,2048", help="update batch sizes (default 256,2048)")
    p.add_argument(
        "--num-envs",
        type=int,
        default=ScaleConfig().num_envs,
        help=f"the scale recipe's environments (default {ScaleConfig().num_envs})",
    )
    p.add_argument(
        "--own-batch",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also the scale recipe's own batch (its preset's; default on)",
    )
    p.add_argument(
        "--ppo",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also the on-policy recipe (HAN-MAPPO, rl.ppo; default on)",
    )
    p.add_argument(
        "--known-cost",
        action="store_true",
        help="also the scale recipe with ObjectiveConfig.known_cost (the model's slot cost)",
    )
    p.add_argument(
        "--bf16",
        action="store_true",
        help="also the scale recipe's update in bfloat16 (ScaleConfig.precision; on a CPU "
        "run with UAVOPT_NATIVE_KERNELS=1, so that every row runs the CPU's own kernels)",
    )
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--algos", help="also the per-algorithm table of these (comma list)")
    p.add_argument("--loop-envs", type=int, default=8, help="environments of --algos (8)")
    args = p.parse_args()
    if args.seconds <= 0 or args.threads < 1 or args.num_envs < 1:
        raise SystemExit("--seconds must be > 0, --threads and --num-envs >= 1")
    if args.device != "cpu" and not torch.cuda.is_available():
        raise SystemExit(f"--device {args.device}: no CUDA device here (use cpu)")
    if args.bf16:
        from rl.config import ConfigError
        from rl.scale import check_precision

        try:
            check_precision("bfloat16", torch.device(args.device))
        except ConfigError as exc:
            raise SystemExit(f"--bf16: {exc}") from None
    torch.set_num_threads(args.threads)
    recipes(args)
    if args.algos:
        unknown = sorted(set(args.algos.split(",")) - set(ALGORITHMS))
        if unknown:
            raise SystemExit(f"--algos: unknown {unknown}; choose from {sorted(ALGORITHMS)}")
        rows = [bench(a, args.seconds, args.loop_envs, args.device) for a in args.algos.split(",")]
        print(f"\nevery learner: batch 256, {args.loop_envs} envs, registry configs")
        print(format_table(rows, floatfmt=".4g"))


if __name__ == "__main__":
    main()
