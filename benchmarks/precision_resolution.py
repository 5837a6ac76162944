"""What a bfloat16 update costs in resolution: a scale run's critic and actor in
float32 and under bfloat16 autocast (``ScaleConfig.precision``), at its replay states.

    python benchmarks/precision_resolution.py --run RUN [--batch 2048] [--seed 0] [--markdown]

For a checkpointed ``uavopt train-scale`` run (TD3, DDPG or SAC), on a batch of its
replay buffer, each quantity twice, once per precision (the networks' hidden layers
in bfloat16, their output layers in float32, as the update runs them):

- ``ΔQ = Q(s, a_buffer) - Q(s, π(s))``, the critic's (first twin's) difference between
  the stored action and the actor's: its mean size in float32, the mean and 90th
  percentile of the bfloat16 error in it, the share of samples whose sign agrees;
- ``∂Q/∂a`` at the actor's action (the direction the actor ascends): the cosine
  between the two precisions' gradients per sample (mean and 10th percentile);
- the actor's pre-activations: the mean absolute bfloat16 error against their mean size.

bfloat16 is emulated where the CPU or the kernel pinning (:mod:`uavopt.kernels`) has
no native bfloat16: the numbers are the same, only slower. The differences between
policies that matter are about 0.003-0.01 of reward per slot (RESULTS.md §7).
"""

import argparse
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uavopt.clitools import fail  # noqa: E402
from uavopt.io import format_table  # noqa: E402


def resolution(run: Path, batch: int, seed: int) -> tuple[list[dict[str, Any]], int, str]:
    """The rows of the table, the batch's size and the run's algorithm."""
    import torch

    from benchmarks._runs import replay_batch
    from rl.nets import squash
    from rl.scale import actor_forward, critic_embed

    why = "an on-policy run's critic is a state value"
    cfg, tr, b = replay_batch(run, batch, seed, ("td3", "ddpg", "sac"), why)
    lr = tr.learner
    n = b["obs"].shape[0]

    def forward(bf16: bool) -> dict[str, torch.Tensor]:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            with torch.no_grad():
                pre = actor_forward(lr.actor, b["obs"]).float()
                gen = torch.Generator().manual_seed(seed)  # the same relaxation in both
                a_pi, _ = squash(cfg, lr.dims, pre, "target", gen)
                x = critic_embed(lr.critic, lr.critic.prepare(lr.critic_in(b))).detach()
            a = a_pi.detach().requires_grad_(True)
            q_pi = lr.critic.value(x, a, members=1)[..., 0].float()
            (grad,) = torch.autograd.grad(q_pi.sum(), a)
            with torch.no_grad():
                q_buf = lr.critic.value(x, b["action"], members=1)[..., 0].float()
        return {"pre": pre, "dq": (q_buf - q_pi).detach(), "grad": grad.flatten(1)}

    f32, b16 = forward(False), forward(True)
    err = (b16["dq"] - f32["dq"]).abs()
    cos = torch.nn.functional.cosine_similarity(b16["grad"], f32["grad"], dim=1)
    rows = [
        {
            "quantity": "ΔQ = Q(s, a_buffer) - Q(s, π(s))",
            "float32 mean abs": float(f32["dq"].abs().mean()),
            "bfloat16 error, mean": float(err.mean()),
            "bfloat16 error, p90": float(err.quantile(0.9)),
            "agreement": float((b16["dq"].sign() == f32["dq"].sign()).float().mean()),
        },
        {
            "quantity": "∂Q/∂a at π(s): cosine, mean",
            "float32 mean abs": float(f32["grad"].abs().mean()),
            "bfloat16 error, mean": float((b16["grad"] - f32["grad"]).abs().mean()),
            "bfloat16 error, p90": float("nan"),
            "agreement": float(cos.mean()),
        },
        {
            "quantity": "∂Q/∂a: cosine, 10th percentile",
            "float32 mean abs": float("nan"),
            "bfloat16 error, mean": float("nan"),
            "bfloat16 error, p90": float("nan"),
            "agreement": float(cos.quantile(0.1)),
        },
        {
            "quantity": "actor pre-activations",
            "float32 mean abs": float(f32["pre"].abs().mean()),
            "bfloat16 error, mean": float((b16["pre"] - f32["pre"]).abs().mean()),
            "bfloat16 error, p90": float((b16["pre"] - f32["pre"]).abs().quantile(0.9)),
            "agreement": float("nan"),
        },
    ]
    return rows, n, cfg.name


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="a uavopt train-scale run folder")
    p.add_argument("--batch", type=int, default=2048, help="replay samples (default 2048)")
    p.add_argument("--seed", type=int, default=0, help="the batch's seed (default 0)")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table")
    a = p.parse_args(argv)
    if a.batch < 1:
        fail(f"--batch: must be >= 1, got {a.batch}")
    import torch

    torch.set_num_threads(1)
    rows, n, name = resolution(Path(a.run), a.batch, a.seed)
    print(f"{Path(a.run).name}: {n} replay samples, {name}, float32 against bfloat16 autocast")
    print(format_table(rows, floatfmt=".4g", markdown=a.markdown))


if __name__ == "__main__":
    main()
