"""Replay buffers of torch tensors on the learner's device.

:class:`ReplayBuffer` holds transitions with their own next fields
(:mod:`rl.train`); :class:`StepBuffer` holds the rows of ``B`` synchronous
environments, each slot's output once (:mod:`rl.scale`).

Transitions are dicts of tensors with a leading batch axis; fields and their
per-transition shapes are fixed at construction. Storage is allocated with
``torch.empty`` (on CPU the pages are only touched as the buffer fills), and
:meth:`ReplayBuffer.state_dict` holds only the filled part, so a checkpoint grows
with the data, not with the capacity.
"""

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = ["ReplayBuffer", "StepBuffer"]


class ReplayBuffer:
    """Ring buffer of ``capacity`` transitions.

    Args:
        capacity: maximum number of transitions.
        fields: name -> (per-transition shape, dtype).
        device: torch device of the storage and of sampled batches.
    """

    def __init__(
        self,
        capacity: int,
        fields: dict[str, tuple[tuple[int, ...], torch.dtype]],
        device: Any = "cpu",
    ) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity, self.device = int(capacity), torch.device(device)
        self.fields = dict(fields)
        self.data = {
            k: torch.empty((self.capacity, *shape), dtype=dt, device=self.device)
            for k, (shape, dt) in self.fields.items()
        }
        self.ptr = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, batch: dict[str, torch.Tensor]) -> None:
        """Append ``B`` transitions (every field ``(B, *shape)``), overwriting the
        oldest when full."""
        if set(batch) != set(self.fields):
            raise KeyError(f"transition fields {sorted(batch)} != {sorted(self.fields)}")
        b = next(iter(batch.values())).shape[0]
        idx = (self.ptr + torch.arange(b, device=self.device)) % self.capacity
        for k, v in batch.items():
            self.data[k][idx] = v.to(self.device, self.data[k].dtype)
        self.ptr = (self.ptr + b) % self.capacity
        self.size = min(self.size + b, self.capacity)

    def sample(self, n: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
        """``n`` transitions drawn uniformly with replacement by ``gen``."""
        if self.size == 0:
            raise RuntimeError("sample from an empty buffer")
        idx = torch.randint(self.size, (n,), generator=gen, device=self.device)
        return {k: v[idx] for k, v in self.data.items()}

    def state_dict(self) -> dict[str, Any]:
        """The filled part (in storage order), the write pointer and the size."""
        return {
            "data": {k: v[: self.size].clone() for k, v in self.data.items()},
            "ptr": self.ptr,
            "size": self.size,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        size = int(state["size"])
        if size > self.capacity:
            raise ValueError(f"checkpoint holds {size} transitions, capacity {self.capacity}")
        for k, v in state["data"].items():
            self.data[k][:size] = v.to(self.device)
        self.ptr, self.size = int(state["ptr"]), size


class StepBuffer:
    """Replay of ``B`` synchronous environments, one row per step, each slot's
    output stored once.

    A row holds what the environments showed at a step (``fields``: observations,
    the critic's inputs) and what followed (``extras``: action, reward,
    termination). A transition's next fields are the next row's, except at an
    episode's end (all ``B`` environments end together), where they are the final
    output stored beside it. So the observation, the global state and the graph of
    a slot are computed once, at collection, and kept once (about half the memory
    of storing every transition's next fields too), and a batch holds the
    ``next_*`` fields the critic's target reads.

    Args:
        capacity: transitions kept (rounded down to whole rows of ``num_envs``, at
            least 2 rows); the oldest rows are overwritten.
        num_envs: ``B``, the transitions of one row.
        fields: name -> (per-transition shape, dtype) of a step's output.
        extras: name -> (per-transition shape, dtype) of what followed it.
        horizon: slots per episode (at most one final output per ``horizon`` rows).
        device: torch device of the storage and of sampled batches.

    Persistence (:meth:`save_log`, :meth:`load_log`): every row is appended once to
    a raw file per field in a folder (the run's ``replay/``), so a checkpoint
    writes only the rows added since the last one; a file's rows beyond the count
    a checkpoint records (a write that was cut off) are ignored and overwritten.
    """

    def __init__(
        self,
        capacity: int,
        num_envs: int,
        fields: dict[str, tuple[tuple[int, ...], torch.dtype]],
        extras: dict[str, tuple[tuple[int, ...], torch.dtype]],
        horizon: int,
        device: Any = "cpu",
    ) -> None:
        if num_envs < 1 or horizon < 1:
            raise ValueError(f"num_envs and horizon must be >= 1, got {num_envs}, {horizon}")
        self.b, self.device = int(num_envs), torch.device(device)
        self.rows = max(2, int(capacity) // self.b)
        self.n_finals = self.rows // int(horizon) + 2
        self.fields, self.extras = dict(fields), dict(extras)
        if set(self.fields) & set(self.extras):
            raise ValueError("fields and extras must have different names")

        def alloc(n: int, spec: dict[str, tuple[tuple[int, ...], torch.dtype]]) -> dict:
            return {
                k: torch.empty((n, self.b, *shape), dtype=dt, device=self.device)
                for k, (shape, dt) in spec.items()
            }

        self.data = alloc(self.rows, {**self.fields, **self.extras})
        self.final = alloc(self.n_finals, self.fields)
        # the number of each row's final output (-1: the next row holds its next
        # fields); final number f sits in slot f % n_finals
        self.final_num = torch.full((self.rows,), -1, dtype=torch.long, device=self.device)
        self.added = 0  # rows ever added
        self.finals_added = 0
        self.logged = (0, 0)  # (rows, finals) in the log files

    @property
    def capacity(self) -> int:
        """Transitions the ring holds."""
        return self.rows * self.b

    def __len__(self) -> int:
        """Transitions that can be sampled: every held row but the newest (whose
        next fields arrive with the next row unless it ended an episode)."""
        return max(0, min(self.added, self.rows) - 1) * self.b

    def add(
        self,
        out: dict[str, torch.Tensor],
        extra: dict[str, torch.Tensor],
        final: dict[str, torch.Tensor] | None = None,
    ) -> None:
        """Append one row: the step's output ``out`` (every field ``(B, *shape)``),
        what followed it, and at an episode's end the final output ``final``."""
        if set(out) != set(self.fields) or set(extra) != set(self.extras):
            raise KeyError(
                f"row fields {sorted(out)} + {sorted(extra)} != "
                f"{sorted(self.fields)} + {sorted(self.extras)}"
            )
        r = self.added % self.rows
        for k, v in (*out.items(), *extra.items()):
            self.data[k][r] = v
        if final is None:
            self.final_num[r] = -1
        else:
            if set(final) != set(self.fields):
                raise KeyError(f"final fields {sorted(final)} != {sorted(self.fields)}")
            for k, v in final.items():
                self.final[k][self.finals_added % self.n_finals] = v
            self.final_num[r] = self.finals_added
            self.finals_added += 1
        self.added += 1

    def sample(self, n: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
        """``n`` transitions drawn uniformly with replacement by ``gen``: every field,
        every extra and the ``next_*`` of every field, ``(n, *shape)`` each."""
        valid = min(self.added, self.rows) - 1
        if valid < 1:
            raise RuntimeError("sample from a buffer without a complete transition")
        oldest = (self.added - 1 - valid) % self.rows
        i = torch.randint(valid * self.b, (n,), generator=gen, device=self.device)
        row = (oldest + i.div(self.b, rounding_mode="floor")) % self.rows
        env = i % self.b
        flat = row * self.b + env
        nflat = ((row + 1) % self.rows) * self.b + env
        num = self.final_num[row]
        ends = (num >= 0).nonzero().squeeze(1)
        fflat = (num[ends] % self.n_finals) * self.b + env[ends]
        out: dict[str, torch.Tensor] = {}
        for k, v in self.data.items():
            out[k] = v.view(-1, *v.shape[2:])[flat]
        for k in self.fields:
            v = self.data[k].view(-1, *self.data[k].shape[2:])
            nxt = v[nflat]
            if ends.numel():
                nxt[ends] = self.final[k].view(-1, *v.shape[1:])[fflat]
            out[f"next_{k}"] = nxt
        return out

    # -- persistence -------------------------------------------------------------

    def _stores(self) -> dict[str, tuple[dict[str, torch.Tensor], int, int]]:
        """kind -> (tensors, ring length, items added)"""
        rows = {**self.data, "final_num": self.final_num}
        return {
            "row": (rows, self.rows, self.added),
            "final": (self.final, self.n_finals, self.finals_added),
        }

    def save_log(self, folder: str | Path) -> None:
        """Append the rows (and final outputs) added since the last call to the raw
        files in ``folder`` and flush them to disk; the caller's checkpoint then
        records :attr:`added` and :attr:`finals_added`. A row can be logged only
        while the ring still holds it: call at least every ``rows`` rows."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        done = dict(zip(("row", "final"), self.logged, strict=True))
        for kind, (store, ring, added) in self._stores().items():
            if added - done[kind] > ring:
                raise RuntimeError(
                    f"{added - done[kind]} {kind}s since the last log, the ring holds "
                    f"{ring}: log at least every {ring} rows"
                )
            idx = torch.arange(done[kind], added, device=self.device) % ring
            for k, v in store.items():
                per = v[0].numel() * v.element_size()  # bytes of one item
                path = folder / f"{kind}_{k}.bin"
                with open(path, "r+b" if path.exists() else "w+b") as fh:
                    fh.truncate(done[kind] * per)  # drops a cut-off write's rows
                    fh.seek(done[kind] * per)
                    fh.write(v[idx].cpu().contiguous().numpy().tobytes())
                    fh.flush()
                    os.fsync(fh.fileno())
        self.logged = (self.added, self.finals_added)

    def load_log(self, folder: str | Path, rows: int, finals: int) -> None:
        """Refill the ring from the log in ``folder`` as it was after ``rows`` rows
        and ``finals`` final outputs (a checkpoint's counts): the newest of them,
        each at the ring position it had.

        Raises:
            ValueError: a log file is missing or shorter than the counts.
        """
        folder = Path(folder)
        self.added, self.finals_added = int(rows), int(finals)
        for kind, (store, ring, added) in self._stores().items():
            keep = min(added, ring)
            pos = torch.arange(added - keep, added, device=self.device) % ring
            for k, v in store.items():
                v[pos] = self._read(folder / f"{kind}_{k}.bin", v, added - keep, keep)
        self.logged = (self.added, self.finals_added)

    def _read(self, path: Path, like: torch.Tensor, first: int, count: int) -> torch.Tensor:
        """Items ``first .. first + count`` of a log file, shaped like ``like``'s."""
        per = like[0].numel()
        dtype = torch.empty((), dtype=like.dtype).numpy().dtype
        try:
            flat = np.fromfile(path, dtype=dtype, count=count * per,
                               offset=first * per * dtype.itemsize)  # fmt: skip
        except (OSError, ValueError) as exc:
            raise ValueError(f"{path}: the replay log cannot be read ({exc})") from None
        if flat.size != count * per:
            raise ValueError(
                f"{path} holds fewer rows than the checkpoint records (rerun with --fresh)"
            )
        return torch.from_numpy(flat).view(count, *like.shape[1:]).to(self.device)
