"""Learned policies as ``policy(sc, state) -> Decision`` callables, saved and loaded.

A :class:`LearnedPolicy` plugs into :func:`uavopt.rollout.run_episode` exactly like
the heuristics of :mod:`uavopt.policies`, so ``uavopt evaluate`` reports the same
columns as ``uavopt simulate``. It executes the deterministic (argmax) path.

Velocity: observations hold each UAV's displacement over the last slot / dt
(:mod:`uavopt.env.observe`), which a state alone does not carry. The policy keeps
the previous UAV positions it was called with and uses ``(q(t) - q(t-1)) / dt``,
and 0 at ``state.t == 0`` (an episode start), which is what the environment
computes as long as the calls follow one episode slot by slot (as ``run_episode``
does); create one policy per concurrent episode.
"""

import contextlib
import dataclasses
import hashlib
import json
from importlib import resources
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch

from uavopt import Decision, Scenario, State
from uavopt.channel import channel_state
from uavopt.env.actions import decode_actions, slice_actions
from uavopt.env.observe import observe, pad_obs
from uavopt.io import WriteError, atomic_path
from uavopt.rollout import run_episode

from .config import AlgoConfig
from .nets import Actor, Dims, layout_of, squash

__all__ = [
    "POLICY_FORMAT",
    "LearnedPolicy",
    "evaluate_policy",
    "load_policy",
    "policy_path",
    "save_policy",
    "set_shares",
    "shipped_policies",
    "solve_slots",
]

POLICY_FORMAT = "uavopt-rl-policy-v1"


def allocate_shares(sc: Scenario, state: State, d: Decision) -> Decision:
    """The hybrid's decision: ``d``'s flight, offloading and migration with the exact
    bandwidth and CPU shares of ``solvers.allocate(method="kkt")`` (numpy state)."""
    from solvers import allocate

    return allocate(sc, state, d.offload, d.migrate, "kkt", (d.speed, d.heading, d.pitch)).decision


def solve_slots(sc: Scenario, state: State, d: Decision, completion: str = "greedy") -> Decision:
    """The slot hybrid's decision (``allocation = "slot"``): ``d``'s flight with the
    offloading, migration and shares of ``solvers.solve_slot`` at that flight, one
    solve per batch entry (numpy state, any batch shape). ``completion``:
    ``"greedy"`` (``method="greedy"``: the rounded perspective relaxation, then the
    exact allocation; the battery and δ_th enter as in MPC's slot completion) or
    ``"exact"`` (branch and bound to a relative gap of 1e-4, MPC's exact completion)."""
    from solvers import solve_slot

    kw = {"method": "greedy"} if completion == "greedy" else {"method": "exact", "gap": 1e-4}
    out = []
    for i in np.ndindex(state.batch_shape):
        di = d.index(i)
        out.append(solve_slot(sc, state.index(i), flight=di.flight, **kw).decision)
    return Decision.stack(out, state.batch_shape)


def set_shares(
    allocation: str | None, sc: Scenario, state: State, d: Decision, completion: str = "greedy"
) -> Decision:
    """``d`` with the per-slot decisions of an ``EncodingConfig.allocation``: the exact
    KKT shares (``"kkt"``), equal shares (``"equal"``), the slot solver's
    offloading, migration and shares at ``d``'s flight (``"slot"``,
    :func:`solve_slots` with ``completion``), or ``d`` itself (``None``)."""
    if allocation == "kkt":
        return allocate_shares(sc, state, d)
    if allocation == "slot":
        return solve_slots(sc, state, d, completion)
    if allocation == "equal":
        from uavopt.policies import equal_shares

        bw, bw_mig, cpu = equal_shares(sc, d.offload, d.migrate)
        return Decision(d.offload, d.migrate, bw, bw_mig, cpu, d.speed, d.heading, d.pitch)
    return d


@contextlib.contextmanager
def one_cpu_thread(device: torch.device):
    """Run the block's torch CPU work on one intra-op thread, then restore the count.

    A float32 forward pass sums in an order that depends on the thread count, so the
    same policy on the same state gives actions that differ in the last bits between
    a 1-thread and a 2-thread process (measured: Σ C of one 200-slot episode of
    ``han-matd3-calibrated-v2`` moved by 8e-9, a slot hybrid's by 0.03 where a rounded
    offloading flipped). Acting on one thread makes a policy's episode the same in
    every process: ``uavopt compare`` (torch's default threads), the sweeps' workers
    (one thread each) and training's evaluations. On CUDA it does nothing. The thread
    count is the process's: two Python threads acting with policies at once would
    race on it (nothing in uavopt does).
    """
    n = torch.get_num_threads()
    if device.type != "cpu" or n == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


class LearnedPolicy:
    """A trained actor as a ``policy(sc, state) -> Decision`` (numpy states). It acts
    on one CPU thread (:func:`one_cpu_thread`), so that its episodes do not depend on
    the process's torch thread count.

    Args:
        actor: the :class:`rl.nets.Actor`.
        cfg, dims: its algorithm and sizes.
        device: where the actor runs.
        meta: free-form record of how it was trained.
    """

    def __init__(
        self,
        actor: Actor,
        cfg: AlgoConfig,
        dims: Dims,
        device: Any = "cpu",
        meta: dict[str, Any] | None = None,
    ) -> None:
        self.actor, self.cfg, self.dims = actor.eval(), cfg, dims
        self.device = torch.device(device)
        self.meta = dict(meta or {})
        self.layout = layout_of(dims.n_uav, dims.n_mt, cfg)
        self._prev: np.ndarray | None = None

    def check(self, sc: Scenario) -> None:
        """Raise ValueError when the scenario's N differs from the policy's, or its M
        does (lies outside the training range ``m_min..n_mt`` for a policy trained on
        randomised scenarios, :attr:`rl.nets.Dims.padded`)."""
        n, m = self.dims.n_uav, self.dims.n_mt
        if self.dims.padded:
            lo = m if self.dims.m_min is None else self.dims.m_min
            if sc.n_uav != n or not lo <= sc.n_mt <= m:
                raise ValueError(
                    f"the policy was trained for N={n} and M in {lo}..{m} (randomised "
                    f"scenarios); the scenario has N={sc.n_uav}, M={sc.n_mt}"
                )
        elif (sc.n_uav, sc.n_mt) != (n, m):
            raise ValueError(
                f"the policy was trained for N={n}, M={m}; "
                f"the scenario has N={sc.n_uav}, M={sc.n_mt}"
            )

    def fingerprint(self) -> str:
        """A digest (16 hex digits) of the actor's weights, its config and sizes: equal
        for the same policy, different for a retrained one (``uavopt sweep`` names
        its result files with it)."""
        h = hashlib.sha256(json.dumps([self.cfg.to_dict(), repr(self.dims)],
                                      sort_keys=True).encode())  # fmt: skip
        for k, v in self.actor.state_dict().items():
            h.update(k.encode())
            h.update(v.detach().cpu().contiguous().numpy().tobytes())
        return h.hexdigest()[:16]

    def reset(self) -> None:
        """Forget the previous positions (the next call starts with velocity 0)."""
        self._prev = None

    @torch.no_grad()
    def raw_actions(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic environment actions ``(..., N, env_dim)`` of observations
        ``(..., N, obs_dim)``."""
        x = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        with one_cpu_thread(self.device):
            a, _ = squash(self.cfg, self.dims, self.actor(x), "exec")
        return self.dims.to_env(a).double().cpu().numpy()

    def observation(self, sc: Scenario, state: State) -> tuple[np.ndarray, Any]:
        """The observation ``(..., N, obs_dim)`` the actor sees at ``state`` (the
        velocity from the previous call's positions, see the module doc) and the
        slot's channel; remembers the positions for the next call."""
        pos = np.asarray(state.uav_pos, dtype=float)
        start = np.asarray(state.t) == 0
        vel = np.zeros_like(pos)
        if self._prev is not None and self._prev.shape == pos.shape:
            vel = np.where(start[..., None, None], 0.0, (pos - self._prev) / sc.dt)
        self._prev = pos.copy()
        channel = channel_state(sc, state.uav_pos, state.mt_pos)
        obs = observe(sc, state, channel, vel, self.cfg.encoding.observe_all)
        if self.dims.padded:  # as the randomised training environments showed it
            obs = pad_obs(obs, sc.n_mt, self.dims.n_mt)
        return obs, channel

    def __call__(self, sc: Scenario, state: State) -> Decision:
        obs, channel = self.observation(sc, state)
        layout, raw = slice_actions(self.layout, self.raw_actions(obs), sc.n_mt)
        d = decode_actions(sc, state, raw, channel, layout)
        return set_shares(
            self.cfg.encoding.allocation, sc, state, d, self.cfg.encoding.slot_completion
        )


def atomic_torch_save(obj: Any, path: str | Path) -> None:
    """``torch.save`` through :func:`uavopt.io.atomic_path` (a temporary file, then
    an atomic rename, the umask's mode): a reader never sees a half-written file.

    Raises:
        uavopt.io.WriteError: the write failed (torch reports a full disk or a file
            size limit as a RuntimeError of its archive writer), naming ``path``.
    """
    with atomic_path(path) as tmp:
        try:
            torch.save(obj, tmp)
        except RuntimeError as exc:
            import shutil

            full = shutil.disk_usage(Path(tmp).parent).free < 2**20
            reason = "No space left on device" if full else f"torch.save failed ({exc})"
            raise WriteError(path, reason.splitlines()[0]) from None


def save_policy(path: str | Path, actor: Actor, cfg: AlgoConfig, dims: Dims, meta: dict) -> None:
    """The actor, its config and sizes and ``meta`` as one file (atomic write)."""
    path = Path(path)
    state = {k: v.detach().cpu() for k, v in actor.state_dict().items()}
    blob = {
        "format": POLICY_FORMAT,
        "config": cfg.to_dict(),
        "dims": {f: getattr(dims, f) for f in ("n_uav", "n_mt", "obs_dim", "state_dim", "allocate")}
        | ({"padded": True, "m_min": dims.m_min} if dims.padded else {}),  # (files
        # without them load as before)
        "actor": state,
        "meta": json.dumps(meta),
    }
    atomic_torch_save(blob, path)


def shipped_policies() -> list[str]:
    """Names of the policies inside the package (``rl/policies/*.pt``)."""
    root = resources.files("rl") / "policies"
    return sorted(p.name[:-3] for p in root.iterdir() if p.name.endswith(".pt"))


def policy_path(name_or_path: str | Path) -> Path:
    """A shipped policy's file (by name) or an existing path (a run folder means its
    ``policy.pt``).

    Raises:
        FileNotFoundError: neither, listing the shipped names.
    """
    if not str(name_or_path).strip():  # Path("") is the current folder: never meant
        raise FileNotFoundError(
            f"no policy {str(name_or_path)!r}: give a shipped name, a policy file or a run folder"
        )
    p = Path(name_or_path)
    if p.is_dir() and (p / "policy.pt").exists():
        return p / "policy.pt"
    if p.is_file():
        return p
    shipped = resources.files("rl") / "policies" / f"{name_or_path}.pt"
    if shipped.is_file():
        return Path(str(shipped))
    raise FileNotFoundError(
        f"no policy {str(name_or_path)!r}: not a file, not a run folder with policy.pt, "
        f"not a shipped name ({', '.join(shipped_policies()) or 'none shipped'})"
    )


def _check_finite(path: Path, weights: dict[str, Any]) -> None:
    """Raise ValueError naming the first tensor of ``weights`` that holds a NaN or an
    infinity (a diverged training): such an actor cannot act, and would fail at its
    first slot instead of at load time."""
    for name, tensor in weights.items():
        if torch.is_tensor(tensor) and tensor.is_floating_point():
            bad = ~torch.isfinite(tensor)
            if bool(bad.any()):
                raise ValueError(
                    f"{path}: tensor {name!r} holds {int(bad.sum())} NaN or infinite "
                    f"value(s) of {tensor.numel()} (a diverged training?); this policy "
                    "cannot act"
                )


def load_policy(name_or_path: str | Path, device: Any = "cpu") -> LearnedPolicy:
    """Load a policy saved by :func:`save_policy` (a path or a shipped name).

    Raises:
        FileNotFoundError: no such shipped name or path.
        ValueError: the file is not a readable uavopt policy (truncated, another
            format, or saved by an incompatible version) or a weight is NaN or
            infinite (naming the tensor), in one line.
    """
    path = policy_path(name_or_path)
    try:
        blob = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:  # torch raises many kinds (EOFError, RuntimeError, pickle)
        raise ValueError(
            f"{path} is not a readable {POLICY_FORMAT} file (truncated or another format; "
            f"torch.load raised {type(exc).__name__})"
        ) from None
    if not isinstance(blob, dict) or blob.get("format") != POLICY_FORMAT:
        raise ValueError(f"{path} is not a {POLICY_FORMAT} file")
    try:
        cfg = AlgoConfig.from_dict(blob["config"])
        dims = Dims(**blob["dims"])
        meta = json.loads(blob["meta"])
        if dims.padded and dims.m_min is None:  # saved before m_min: the recorded range
            span = ((meta.get("train") or {}).get("randomize") or {}).get("n_mt")
            dims = dataclasses.replace(dims, m_min=int(span[0]) if span else dims.n_mt)
        actor = Actor(cfg, dims)
        actor.load_state_dict(blob["actor"])
    except Exception as exc:  # a field missing or of another version's shape
        raise ValueError(
            f"{path}: a {POLICY_FORMAT} file this version cannot load ({type(exc).__name__})"
        ) from None
    _check_finite(path, blob["actor"])
    return LearnedPolicy(actor.to(device), cfg, dims, device, meta)


#: the shipped policies ``uavopt compare`` plays when ``--methods`` is not given: the
#: best pure HAN-MATD3 (uavopt-v6), the previous presets' (v5, v3), the randomised one,
#: the slot hybrid (v5) and the solver-taught slot hybrid (v6); the other shipped ones
#: stay choosable with ``--methods``
COMPARED = ("han-matd3-calibrated-v2", "han-matd3-calibrated-v1", "han-matd3-randomized-v2",
            "han-matd3-uavopt-v3", "slot-han-matd3-calibrated-v1",
            "taught-slot-han-matd3-calibrated-v1")  # fmt: skip


def compared_policies() -> list[str]:
    """The shipped names of :data:`COMPARED` (in its order)."""
    shipped = set(shipped_policies())
    return [n for n in COMPARED if n in shipped]


#: The learned-policy source ``uavopt`` finds through the entry point
#: :data:`uavopt.policies.POLICY_SOURCES` (``pyproject.toml``).
SOURCE = SimpleNamespace(
    names=shipped_policies, load=load_policy, path=policy_path, compared=compared_policies
)


def evaluate_policy(
    sc: Scenario,
    policy: Any,
    seeds: list[int],
    horizon: int | None = None,
    progress: Any = None,
) -> list[dict[str, float]]:
    """Per-episode summaries (:data:`uavopt.rollout.EPISODE_COLUMNS`) of ``policy`` on
    ``seeds``, one :func:`uavopt.rollout.run_episode` each, with a ``seed`` key."""
    rows = []
    for seed in seeds:
        ep = run_episode(sc, policy, seed, horizon, progress=progress)  # resets it first
        rows.append({"seed": seed, **ep.summary})
    return rows
