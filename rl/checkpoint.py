"""Exact-resume checkpoints of a training run (:class:`rl.train.Trainer`).

A checkpoint is one ``torch.save`` file, written atomically, holding the run's
identity (algorithm, scenario, seed and training settings other than ``steps``,
``device``, ``threads``, ``tensorboard``) and its whole state: networks, optimisers,
replay buffer, the environments' state, every RNG state, counters and logs. A run
resumed from it continues to exactly the numbers of an uninterrupted one
(``tests/test_rl_train.py``).
"""

import dataclasses
import json
from pathlib import Path
from typing import Any

import torch

from uavopt import Scenario
from uavopt.io import note_saved

from .config import AlgoConfig, TrainConfig
from .policy import atomic_torch_save

__all__ = [
    "CHECKPOINT_FORMAT",
    "load_checkpoint",
    "run_identity",
    "save_checkpoint",
    "with_added_fields",
]

CHECKPOINT_FORMAT = "uavopt-rl-checkpoint-v1"
#: TrainConfig fields a resumed run may change (they do not change its numbers)
FREE_FIELDS = ("steps", "device", "threads", "tensorboard")


def run_identity(cfg: AlgoConfig, sc: Scenario, seed: int, tcfg: TrainConfig) -> dict[str, Any]:
    """What a checkpoint must match to be resumed (JSON-plain: lists, not tuples)."""
    identity = {
        "algo": cfg.to_dict(),
        "scenario": sc.to_dict(),
        "seed": int(seed),
        "train": {k: v for k, v in dataclasses.asdict(tcfg).items() if k not in FREE_FIELDS},
    }
    if tcfg.randomize is None:  # as before the field existed: older checkpoints resume
        del identity["train"]["randomize"]
    if cfg.demos.demo is None:
        # the demonstrator's altitude acts only with demonstrations: a v6 run started
        # before uavopt-v6 set it (to 1) resumes, and a run without demo does not
        # depend on it
        del identity["algo"]["demo_altitude"]
    return json.loads(json.dumps(identity))


def save_checkpoint(
    path: Path, identity: dict[str, Any], state: dict[str, Any], transitions: int
) -> None:
    """Write ``state`` (the run's, see :class:`rl.train.Trainer`) under ``identity``,
    atomically, and say so on the console (``transitions``: the run's so far)."""
    atomic_torch_save({"format": CHECKPOINT_FORMAT, "identity": identity, **state}, path)
    note_saved("checkpoint", path, f"a checkpoint at {transitions} transitions")


def with_added_fields(
    stored: dict[str, Any], current: dict[str, Any], parts: dict[str, type]
) -> dict[str, Any]:
    """``stored`` (a checkpoint's identity) with the config fields it predates filled
    in from ``current`` where the current run leaves them at their dataclass default:
    a field added later, at a default that keeps the old behaviour, leaves older runs
    resumable; and without the fields since removed, where they are at their off
    value (``AlgoConfig.REMOVED_FIELDS``). ``parts`` maps an identity entry
    (``"algo"``) to its dataclass."""
    out = dict(stored)
    for part, cls in parts.items():
        have, now = stored.get(part), current.get(part)
        if not isinstance(have, dict) or not isinstance(now, dict):
            continue
        if hasattr(cls, "without_removed"):  # fields since removed, at their off value
            have = cls.without_removed(have)
        if hasattr(cls, "field_defaults"):  # a config of parts: its flat fields
            defaults = cls.field_defaults()
        else:
            defaults = {
                f.name: f.default
                for f in dataclasses.fields(cls)
                if f.default is not dataclasses.MISSING
            }
        added = {
            k: v
            for k, v in now.items()
            if k not in have
            and k in defaults
            and (v == defaults[k] or v == json.loads(json.dumps(defaults[k])))
        }
        out[part] = {**added, **have}
    return out


def load_checkpoint(path: Path, identity: dict[str, Any], device: Any) -> dict[str, Any]:
    """The checkpoint at ``path``, checked against ``identity``.

    A checkpoint written before an :class:`rl.config.AlgoConfig` field existed
    resumes when the run uses that field's default. Raises ValueError (naming the
    file and what to do) when it cannot be read, is not a checkpoint, or belongs to
    another run."""
    try:
        s = torch.load(path, map_location=device, weights_only=False)
    except Exception as exc:  # truncated or overwritten: torch raises many kinds
        raise ValueError(
            f"{path} cannot be read ({type(exc).__name__}); rerun with --fresh (or "
            "delete it) to start this run again, or use another --out"
        ) from None
    if not isinstance(s, dict) or s.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a {CHECKPOINT_FORMAT} file")
    if with_added_fields(s["identity"], identity, {"algo": AlgoConfig}) != identity:
        raise ValueError(
            f"{path} belongs to another run (algorithm, scenario, seed or training "
            "settings differ); use another --out or delete it"
        )
    return s
