"""A replay buffer of torch tensors on the learner's device.

Transitions are dicts of tensors with a leading batch axis; fields and their
per-transition shapes are fixed at construction. Storage is allocated with
``torch.empty`` (on CPU the pages are only touched as the buffer fills), and
:meth:`ReplayBuffer.state_dict` holds only the filled part, so a checkpoint grows
with the data, not with the capacity.
"""

from typing import Any

import torch

__all__ = ["ReplayBuffer"]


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
