"""The helper the benchmark scripts that read a trained run share: its learner and a
batch of its own replay buffer."""

from pathlib import Path
from typing import Any

from uavopt.clitools import fail


def replay_batch(run: Path, batch: int, seed: int, updates: tuple[str, ...], why: str) -> tuple:
    """``(config, trainer, batch)`` of a checkpointed ``uavopt train-scale`` run: its
    trainer with the replay log loaded and ``batch`` of its transitions (at most the
    buffer's, drawn with ``seed``). Exits with one line where the run is missing or
    its update rule is not in ``updates`` (``why`` says what needs them)."""
    import torch

    from rl.scale import ScaleTrainer, read_run

    try:
        cfg, sc, scfg, seed0, _s = read_run(run)
    except FileNotFoundError as exc:
        fail(f"--run: {exc}")
    if cfg.update not in updates:
        fail(f"--run: {cfg.name} is a {cfg.update} run; {why}")
    tr: Any = ScaleTrainer(cfg, sc, seed0, scfg, run)
    tr._load()
    b = tr.buffer.sample(min(batch, len(tr.buffer)), torch.Generator().manual_seed(seed))
    return cfg, tr, b
