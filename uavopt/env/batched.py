"""A batched multi-agent environment: B scenarios stepped in lock-step.

Every physical quantity comes from :func:`uavopt.step`; this module only encodes
actions (:mod:`uavopt.env.actions`), builds observations and the graph
(:mod:`uavopt.env.observe`) and keeps the episode clock.
"""

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import backend as bk
from ..channel import channel_state
from ..scenario import Scenario, load_scenario
from ..slot import reset, step
from ..types import Decision, State
from .actions import ActionLayout, decode_actions, encode_decision
from .observe import HeteroGraph, build_graph, global_state, observe

__all__ = ["BatchedEnv", "EnvOutput"]


@dataclass(frozen=True)
class EnvOutput:
    """What the environment shows the agents at the start of a slot.

    Attributes:
        obs: ``(*batch, N, obs_dim)`` per-agent observations.
        state: ``(*batch, state_dim)`` global state (centralised critics).
        graph: the slot's :class:`~uavopt.env.observe.HeteroGraph`.
        t: ``(*batch,)`` slot index within the episode.
    """

    obs: Any
    state: Any
    graph: HeteroGraph
    t: Any


class BatchedEnv:
    """``num_envs`` independent scenarios stepped together through :func:`uavopt.step`.

    All entries start together, so they reach the horizon together: the step that
    ends slot T-1 returns ``truncated = True`` for every entry and the first output
    of the next episode (automatic reset); the last output of the finished episode
    is in ``info["final"]``.

    Args:
        scenario: a :class:`~uavopt.Scenario`, a preset name or a TOML path.
        num_envs: batch size B, or ``None`` for one unbatched scenario.
        seed: seed of the environment's ``numpy.random.Generator``; the same seed
            (and B) gives the same episodes on every backend.
        device: ``None`` for numpy outputs; a torch device (``"cpu"``, ``"cuda"``)
            runs the model on torch there and returns tensors on it.
        m_max: pad the graph's MT axis to this many MTs (default M).
        horizon: slots per episode (default the scenario's T).
    """

    def __init__(
        self,
        scenario: Scenario | str = "calibrated-v1",
        num_envs: int | None = 1,
        seed: int | None = None,
        device: Any = None,
        m_max: int | None = None,
        horizon: int | None = None,
        layout: ActionLayout | None = None,
    ) -> None:
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        if num_envs is not None and (not isinstance(num_envs, int) or num_envs < 1):
            raise ValueError(f"num_envs must be a positive integer or None, got {num_envs!r}")
        self.batch: tuple[int, ...] = () if num_envs is None else (num_envs,)
        self.device = device
        self.m_max = m_max
        self.horizon = self.scenario.horizon if horizon is None else int(horizon)
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        sc = self.scenario
        self.layout = layout or ActionLayout(sc.n_uav, sc.n_mt)
        self.rng = np.random.default_rng(seed)
        self._config = dict(num_envs=num_envs, device=device, m_max=m_max, horizon=horizon)
        self._state: State | None = None
        self._velocity: Any = None
        self._channel: Any = None

    def fresh(self) -> "BatchedEnv":
        """A new environment of the same configuration, with an unseeded generator."""
        return BatchedEnv(self.scenario, layout=self.layout, **self._config)

    @property
    def n_agents(self) -> int:
        return self.scenario.n_uav

    @property
    def state(self) -> State:
        """The current :class:`uavopt.State` (after :meth:`reset`)."""
        if self._state is None:
            raise RuntimeError("call reset() before using the environment")
        return self._state

    def reset(self, seed: int | None = None) -> EnvOutput:
        """Start new episodes (re-seeding the generator when ``seed`` is given)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._state = reset(self.scenario, self.rng, self.batch, device=self.device)
        self._velocity = bk.asfloat(np.zeros((*self.batch, self.n_agents, 3)), self._state.uav_pos)
        return self._output()

    @property
    def channel(self) -> Any:
        """The current slot's :class:`uavopt.Channel` (after :meth:`reset`)."""
        self.state  # noqa: B018 (raises before reset)
        return self._channel

    def output(self) -> EnvOutput:
        """The current slot's :class:`EnvOutput` (observations, global state, graph),
        as :meth:`reset` and :meth:`step` returned it; nothing advances."""
        self.state  # noqa: B018 (raises before reset)
        return self._output()

    def _output(self) -> EnvOutput:
        sc, st = self.scenario, self._state
        self._channel = channel_state(sc, st.uav_pos, st.mt_pos)
        return EnvOutput(
            obs=observe(sc, st, self._channel, self._velocity),
            state=global_state(sc, st, self._channel, self._velocity),
            graph=build_graph(sc, st, self._channel, self._velocity, self.m_max),
            t=st.t,
        )

    def state_dict(self) -> dict[str, Any]:
        """Everything that determines the next outputs (numpy copies): the model
        :class:`~uavopt.State`, the last slot's UAV velocity and the generator's
        state. :meth:`load_state_dict` of it continues exactly as this one would."""
        st = self.state
        return {
            "state": {
                f.name: np.asarray(bk.to_numpy(getattr(st, f.name))).copy()
                for f in dataclasses.fields(st)
            },
            "velocity": np.asarray(bk.to_numpy(self._velocity)).copy(),
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, s: dict[str, Any]) -> EnvOutput:
        """Continue from a :meth:`state_dict`; returns the current output."""
        state = State(**{k: np.array(v) for k, v in s["state"].items()})
        self._state = state if self.device is None else state.to(self.device)
        self._velocity = bk.asfloat(np.array(s["velocity"]), self._state.uav_pos)
        self.rng.bit_generator.state = s["rng"]
        return self._output()

    def decode(self, actions: Any) -> Decision:
        """The executed decision of raw actions ``(*batch, N, action_dim)``."""
        return decode_actions(self.scenario, self.state, actions, self._channel, self.layout)

    def encode(self, decision: Decision, target: Any = None) -> Any:
        """Raw actions ``(*batch, N, action_dim)`` that decode to ``decision`` in the
        current slot (:func:`~uavopt.env.actions.encode_decision`, with its flight
        ``target``; numpy): a heuristic's or a solver's decision as a demonstration."""
        return encode_decision(
            self.scenario, self.state, decision, self._channel, self.layout, target
        )

    def step(self, actions: Any) -> tuple[EnvOutput, Any, Any, Any, dict[str, Any]]:
        """Advance every entry by one slot.

        Args:
            actions: ``(*batch, N, action_dim)`` raw actions in [-1, 1].

        Returns:
            ``(output, reward, terminated, truncated, info)``: ``reward (*batch, N)``
            is the team reward r(t) of SPEC §9 given to every agent;
            ``terminated`` is always false (no terminal state in SPEC);
            ``truncated (*batch,)`` marks the horizon. ``info`` holds ``decision``,
            ``metrics`` (the :class:`uavopt.SlotMetrics` of the slot) and, at the
            horizon, ``final`` (the last :class:`EnvOutput` before the reset) and
            ``final_state`` (its :class:`uavopt.State`).
        """
        decision = self.decode(actions)
        prev = self.state.uav_pos
        nxt, metrics = step(self.scenario, self.state, decision, self.rng)
        self._velocity = (nxt.uav_pos - prev) / self.scenario.dt
        self._state = nxt
        out = self._output()
        xp = bk.namespace(nxt.uav_pos)
        done = nxt.t >= self.horizon
        reward = xp.broadcast_to(metrics.reward[..., None], (*self.batch, self.n_agents))
        info: dict[str, Any] = {"decision": decision, "metrics": metrics}
        if bool(done.all()):
            info["final"] = out
            info["final_state"] = nxt
            out = self.reset()
        return out, reward, xp.zeros_like(done), done, info
