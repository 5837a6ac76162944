"""A batched multi-agent environment: B scenarios stepped in lock-step.

Every physical quantity comes from :func:`uavopt.step`; this module only encodes
actions (:mod:`uavopt.env.actions`), builds observations and the graph
(:mod:`uavopt.env.observe`) and keeps the episode clock. The environment's whole
state is one frozen :class:`EnvState`: ``init(seed) -> state``, ``observe(state)``
and ``transition(state, actions) -> (state, ...)`` leave the environment object
alone (as Jumanji's ``reset``/``step`` do); ``reset``/``step`` are the stateful
(Gymnasium-style) API around them.
"""

import copy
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

__all__ = ["BatchedEnv", "EnvOutput", "EnvState"]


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


@dataclass(frozen=True)
class EnvState:
    """The whole state of a :class:`BatchedEnv`, as one value (the env object holds
    only its configuration besides it): what the next outputs depend on.

    Attributes:
        sim: the model's :class:`uavopt.State` (positions, tasks, batteries, t).
        velocity: ``(*batch, N, 3)`` [m/s] the UAVs' velocity over the last slot
            (observed by the agents; 0 after a reset).
        rng: the ``bit_generator.state`` of the environment's generator (MT motion,
            tasks and resets draw from it).
    """

    sim: State
    velocity: Any
    rng: dict[str, Any]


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
        self._es: EnvState | None = None  # the current state (stateful API)
        self._channel_of: tuple[Any, Any] = (None, None)  # (State, its channel)

    def fresh(self) -> "BatchedEnv":
        """A new environment of the same configuration, with an unseeded generator."""
        return BatchedEnv(self.scenario, layout=self.layout, **self._config)

    @property
    def n_agents(self) -> int:
        return self.scenario.n_uav

    # -- the functional API: EnvState in, EnvState out (nothing in self changes) -------

    def init(self, seed: int | None = None) -> EnvState:
        """The state of new episodes from a fresh generator seeded with ``seed``."""
        return self._start(np.random.default_rng(seed))

    def _start(self, rng: np.random.Generator) -> EnvState:
        sim = reset(self.scenario, rng, self.batch, device=self.device)
        velocity = bk.asfloat(np.zeros((*self.batch, self.n_agents, 3)), sim.uav_pos)
        return EnvState(sim, velocity, rng.bit_generator.state)

    def observe(self, es: EnvState) -> EnvOutput:
        """The :class:`EnvOutput` (observations, global state, graph) of ``es``."""
        sc, st = self.scenario, es.sim
        ch = self.channel_of(st)
        return EnvOutput(
            obs=observe(sc, st, ch, es.velocity),
            state=global_state(sc, st, ch, es.velocity),
            graph=build_graph(sc, st, ch, es.velocity, self.m_max),
            t=st.t,
        )

    def channel_of(self, st: State) -> Any:
        """The :class:`uavopt.Channel` at a state's positions (the last one cached)."""
        if self._channel_of[0] is not st:
            self._channel_of = (st, channel_state(self.scenario, st.uav_pos, st.mt_pos))
        return self._channel_of[1]

    def transition(
        self, es: EnvState, actions: Any
    ) -> tuple[EnvState, EnvOutput, Any, Any, Any, dict[str, Any]]:
        """One slot from ``es``: ``(next state, output, reward, terminated, truncated,
        info)`` as :meth:`step` describes them; at the horizon the next state is the
        next episode's start (the finished episode's last output and state are in
        ``info``)."""
        decision = self.decode(actions, es)
        rng = _generator(es.rng)
        nxt, metrics = step(self.scenario, es.sim, decision, rng)
        velocity = (nxt.uav_pos - es.sim.uav_pos) / self.scenario.dt
        es_next = EnvState(nxt, velocity, rng.bit_generator.state)
        out = self.observe(es_next)
        xp = bk.namespace(nxt.uav_pos)
        done = nxt.t >= self.horizon
        reward = xp.broadcast_to(metrics.reward[..., None], (*self.batch, self.n_agents))
        info: dict[str, Any] = {"decision": decision, "metrics": metrics}
        if bool(done.all()):
            info["final"] = out
            info["final_state"] = nxt
            es_next = self._start(rng)
            out = self.observe(es_next)
        return es_next, out, reward, xp.zeros_like(done), done, info

    # -- the stateful API around it ----------------------------------------------------

    @property
    def env_state(self) -> EnvState:
        """The current :class:`EnvState` (after :meth:`reset`)."""
        if self._es is None:
            raise RuntimeError("call reset() before using the environment")
        return self._es

    @property
    def state(self) -> State:
        """The current :class:`uavopt.State` (after :meth:`reset`)."""
        return self.env_state.sim

    def reset(self, seed: int | None = None) -> EnvOutput:
        """Start new episodes (re-seeding the generator when ``seed`` is given)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._es = self._start(self.rng)
        return self.observe(self._es)

    @property
    def channel(self) -> Any:
        """The current slot's :class:`uavopt.Channel` (after :meth:`reset`)."""
        return self.channel_of(self.state)

    def output(self) -> EnvOutput:
        """The current slot's :class:`EnvOutput` (observations, global state, graph),
        as :meth:`reset` and :meth:`step` returned it; nothing advances."""
        return self.observe(self.env_state)

    def state_dict(self) -> dict[str, Any]:
        """The current :class:`EnvState` as numpy copies (the model
        :class:`~uavopt.State`, the last slot's UAV velocity and the generator's
        state). :meth:`load_state_dict` of it continues exactly as this one would."""
        es = self.env_state
        return {
            "state": {
                f.name: np.asarray(bk.to_numpy(getattr(es.sim, f.name))).copy()
                for f in dataclasses.fields(es.sim)
            },
            "velocity": np.asarray(bk.to_numpy(es.velocity)).copy(),
            "rng": copy.deepcopy(es.rng),
        }

    def load_state_dict(self, s: dict[str, Any]) -> EnvOutput:
        """Continue from a :meth:`state_dict`; returns the current output."""
        state = State(**{k: np.array(v) for k, v in s["state"].items()})
        sim = state if self.device is None else state.to(self.device)
        self.rng.bit_generator.state = s["rng"]
        rng = self.rng.bit_generator.state  # a copy: the caller's dict stays theirs
        self._es = EnvState(sim, bk.asfloat(np.array(s["velocity"]), sim.uav_pos), rng)
        return self.observe(self._es)

    def decode(self, actions: Any, es: EnvState | None = None) -> Decision:
        """The executed decision of raw actions ``(*batch, N, action_dim)`` in ``es``
        (default the current state)."""
        st = self.state if es is None else es.sim
        return decode_actions(self.scenario, st, actions, self.channel_of(st), self.layout)

    def encode(self, decision: Decision, target: Any = None) -> Any:
        """Raw actions ``(*batch, N, action_dim)`` that decode to ``decision`` in the
        current slot (:func:`~uavopt.env.actions.encode_decision`, with its flight
        ``target``; numpy): a heuristic's or a solver's decision as a demonstration."""
        return encode_decision(
            self.scenario, self.state, decision, self.channel, self.layout, target
        )

    def step(self, actions: Any) -> tuple[EnvOutput, Any, Any, Any, dict[str, Any]]:
        """Advance every entry by one slot (:meth:`transition` of the current state).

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
        es, out, reward, terminated, truncated, info = self.transition(self.env_state, actions)
        self._es = es
        self.rng.bit_generator.state = es.rng  # the generator continues from the state
        return out, reward, terminated, truncated, info


def _generator(state: dict[str, Any]) -> np.random.Generator:
    """A generator continuing from a ``bit_generator.state``."""
    bits = getattr(np.random, state["bit_generator"])()
    bits.state = state
    return np.random.Generator(bits)
