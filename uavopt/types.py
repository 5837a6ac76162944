"""State, Decision and SlotMetrics: the arrays every part of uavopt exchanges.

Shapes use ``...`` for any leading batch shape (``()`` for one scenario), ``N`` for
UAVs and ``M`` for MTs. Units are SI (SPEC section 1).
"""

import dataclasses
from dataclasses import dataclass
from typing import Any, NamedTuple, Self

import numpy as np

from .backend import asarray, is_torch, namespace, to_backend

__all__ = ["VIOLATION_NAMES", "Decision", "Flight", "SlotMetrics", "State"]


class _Arrays:
    """Helpers shared by the array containers (all fields are numpy arrays)."""

    def replace(self, **changes: Any) -> Self:
        """A copy with some fields replaced."""
        return dataclasses.replace(self, **changes)

    def index(self, idx: Any) -> Self:
        """The entries ``idx`` of the leading batch shape (numpy indexing)."""
        return type(self)(**{k: _index(v, idx) for k, v in self._items()})

    def to(self, device: Any = None) -> Self:
        """Every array on a backend: ``None`` numpy, else a torch device such as
        ``"cpu"`` or ``"cuda"`` (floats as float64, integers kept)."""
        return type(self)(**{k: _map(v, lambda x: to_backend(x, device)) for k, v in self._items()})

    def tile(self, batch: tuple[int, ...]) -> Self:
        """The same (numpy) entries repeated over a new leading batch shape."""
        batch = tuple(batch)

        def rep(x: Any) -> np.ndarray:
            x = np.asarray(x)
            return np.broadcast_to(x, (*batch, *x.shape)).copy()

        return type(self)(**{k: _map(v, rep) for k, v in self._items()})

    @classmethod
    def stack(cls, items: "list[Self]", batch: tuple[int, ...] | None = None) -> Self:
        """Unbatched (numpy) ``items`` stacked over a new leading batch shape:
        ``batch`` (its size the number of items; default ``(len(items),)``)."""
        batch = (len(items),) if batch is None else tuple(batch)
        fields = [f.name for f in dataclasses.fields(cls)]
        stacked = {k: np.stack([np.asarray(getattr(o, k)) for o in items]) for k in fields}
        return cls(**{k: v.reshape(batch + v.shape[1:]) for k, v in stacked.items()})

    def where(self, mask: np.ndarray, other: Self) -> Self:
        """Entries of ``other`` where ``mask`` (shape ``batch_shape``) is true."""
        out = {}
        for (k, a), (_, b) in zip(self._items(), other._items(), strict=True):
            if isinstance(a, dict):
                out[k] = {n: _where(mask, b[n], a[n]) for n in a}
            else:
                out[k] = _where(mask, b, a)
        return type(self)(**out)

    def _items(self) -> list[tuple[str, Any]]:
        return [(f.name, getattr(self, f.name)) for f in dataclasses.fields(self)]


def _map(v: Any, fn: Any) -> Any:
    if isinstance(v, dict):
        return {k: fn(x) for k, x in v.items()}
    return fn(v)


def _index(v: Any, idx: Any) -> Any:
    return _map(v, lambda x: x[idx] if is_torch(x) else np.asarray(x)[idx])


def _where(mask: Any, a: Any, b: Any) -> Any:
    mask = asarray(mask, a)
    m = mask.reshape(tuple(mask.shape) + (1,) * (a.ndim - mask.ndim))
    return namespace(a).where(m, a, b)


@dataclass(frozen=True)
class State(_Arrays):
    """The system at the start of slot ``t`` (SPEC sections 1-2).

    Attributes:
        uav_pos: ``(..., N, 3)`` [m] UAV positions (x, y, z).
        mt_pos: ``(..., M, 3)`` [m] MT positions, z = 0.
        mt_vel: ``(..., M)`` [m/s] MT speeds (Gauss-Markov state).
        mt_heading: ``(..., M)`` [rad] MT headings (Gauss-Markov state).
        mt_heading_mean: ``(..., M)`` [rad] each MT's mean heading θ̄_m.
        task_bits: ``(..., M)`` [bit] task size u_m(t) of this slot.
        battery: ``(..., N)`` [J] battery remaining at the start of the slot.
        t: ``(...)`` int, slot index.
    """

    uav_pos: np.ndarray
    mt_pos: np.ndarray
    mt_vel: np.ndarray
    mt_heading: np.ndarray
    mt_heading_mean: np.ndarray
    task_bits: np.ndarray
    battery: np.ndarray
    t: np.ndarray

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(self.uav_pos.shape[:-2])


class Flight(NamedTuple):
    """The flight part of a slot's decision (SPEC section 2), ``(..., N)`` each: speed
    [m/s] in [0, v_max], heading θH [rad] in [-π, π), pitch θV [rad] in [-π/2, π/2].
    A tuple, so ``speed, heading, pitch = flight`` works."""

    speed: Any
    heading: Any
    pitch: Any


@dataclass(frozen=True)
class Decision(_Arrays):
    """The decisions of one slot (SPEC section 6).

    Attributes:
        offload: ``(..., M)`` int, -1 local, else the serving UAV ``n`` (I_{n,m} = 1).
        migrate: ``(..., M)`` int, -1 none, else the executing UAV ``n'``
            (J_{n,n',m} = 1); must be -1 for a local task.
        bw: ``(..., M)`` [Hz] uplink bandwidth W_{n,m} from the serving UAV's pool.
        bw_mig: ``(..., M)`` [Hz] A2A bandwidth W^A_{n,m} from the serving
            (source) UAV's pool.
        cpu: ``(..., M)`` [cycles/s] CPU share f_{e,m} at the executing UAV.
        speed: ``(..., N)`` [m/s] UAV speeds v_n in [0, v_max].
        heading: ``(..., N)`` [rad] horizontal angles θH in [-π, π).
        pitch: ``(..., N)`` [rad] vertical angles θV in [-π/2, π/2].

    Entries a task does not use are ignored: ``bw`` and ``cpu`` of a local task,
    ``bw_mig`` of a task that is not migrated.
    """

    offload: np.ndarray
    migrate: np.ndarray
    bw: np.ndarray
    bw_mig: np.ndarray
    cpu: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    pitch: np.ndarray

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(np.shape(self.speed) if not is_torch(self.speed) else self.speed.shape)[:-1]

    @property
    def flight(self) -> Flight:
        """(speed, heading, pitch)."""
        return Flight(self.speed, self.heading, self.pitch)


#: The constraints of SPEC sections 2, 6 and 9 that ``evaluate_slot`` counts, with
#: what each count means (per slot, shape ``(...)``).
VIOLATION_NAMES: dict[str, str] = {
    "offload_coverage": "MTs offloaded to a UAV that does not cover them (§6)",
    "migrate_local": "local tasks with a migration target (J ≤ I, §6)",
    "migrate_link": "tasks migrated to a UAV outside N_n of the serving UAV (§6)",
    "bw_positive": "offloaded tasks with uplink bandwidth ≤ 0 (§6)",
    "bw_mig_positive": "migrated tasks with A2A bandwidth ≤ 0 (§6)",
    "cpu_positive": "offloaded tasks with CPU share ≤ 0 at the executing UAV (§6)",
    "bw_budget": "UAVs whose uplink shares exceed W_n (§6)",
    "bw_mig_budget": "UAVs whose A2A shares exceed W^A_n (§6)",
    "cpu_budget": "UAVs whose CPU shares exceed f_n (§6)",
    "speed": "UAVs with speed outside [0, v_max] (§2)",
    "heading": "UAVs with heading outside [-π, π) (§2)",
    "pitch": "UAVs with pitch outside [-π/2, π/2] (§2)",
    "boundary": "UAVs whose commanded move leaves the box (§2, §9: ϑ2)",
    "collision": "ordered UAV pairs closer than d_min after the move (§2, §9: ϑ1)",
    "battery": "UAVs with negative battery after the slot (§9: ϑ3)",
    "semantic": "1 when δ(t) < δ_th (§9: ϑ4)",
}


@dataclass(frozen=True)
class SlotMetrics(_Arrays):
    """Everything one slot produces (SPEC sections 5, 7-9).

    Attributes:
        latency: ``(..., M)`` [s] per-task latency L_m.
        mt_energy: ``(..., M)`` [J] MT energy E_m (local computing or encoding).
        uav_energy: ``(..., N)`` [J] UAV energy E_fly_n + E_com_n.
        fly_energy: ``(..., N)`` [J] flight energy dt · P(v_n).
        comp_energy: ``(..., N)`` [J] computing energy E_com_n at the executing UAV.
        task_similarity: ``(..., M)`` δ of each task's A2G hop (0 for a local task).
        similarity: ``(...)`` δ(t), the mean over all M tasks.
        latency_total: ``(...)`` [s] L_total = Σ_m L_m.
        energy_total: ``(...)`` [J] E_total.
        cost: ``(...)`` C(t).
        penalty: ``(...)`` P_coll + P_batt + P_sem.
        reward: ``(...)`` r(t) = -C(t) - penalty.
        uav_pos_next: ``(..., N, 3)`` [m] positions q(t+1) after the move and clipping.
        battery_next: ``(..., N)`` [J] battery remaining after the slot.
        violations: name -> ``(...)`` int count, one entry per name of
            :data:`VIOLATION_NAMES`.
    """

    latency: np.ndarray
    mt_energy: np.ndarray
    uav_energy: np.ndarray
    fly_energy: np.ndarray
    comp_energy: np.ndarray
    task_similarity: np.ndarray
    similarity: np.ndarray
    latency_total: np.ndarray
    energy_total: np.ndarray
    cost: np.ndarray
    penalty: np.ndarray
    reward: np.ndarray
    uav_pos_next: np.ndarray
    battery_next: np.ndarray
    violations: dict[str, np.ndarray]

    @property
    def feasible(self) -> np.ndarray:
        """``(...)`` bool: no constraint of :data:`VIOLATION_NAMES` is broken."""
        return sum(self.violations.values()) == 0
