"""A batched multi-agent environment: B scenarios stepped in lock-step.

Every physical quantity comes from :func:`uavopt.step`; this module only encodes
actions (:mod:`uavopt.env.actions`), builds observations and the graph
(:mod:`uavopt.env.observe`) and keeps the episode clock. The environment's whole
state is one frozen :class:`EnvState`: ``init(seed) -> state``, ``observe(state)``
and ``transition(state, actions) -> (state, ...)`` leave the environment object
alone (as Jumanji's ``reset``/``step`` do); ``reset``/``step`` are the stateful
(Gymnasium-style) API around them.

With ``ranges`` (:class:`uavopt.randomize.ScenarioRanges`) every episode draws its
own scenario (one for all B entries, from the environment's generator), which the
:class:`EnvState` carries; every output is padded to the ranges' largest M
(:func:`~uavopt.env.observe.pad_obs`, :func:`~uavopt.env.observe.pad_state`, the
graph's masks), and actions come in at that padded width
(:func:`~uavopt.env.actions.slice_actions`).
"""

import copy
import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import backend as bk
from ..channel import channel_state
from ..randomize import ScenarioRanges
from ..scenario import Scenario, load_scenario
from ..slot import reset, step
from ..types import Decision, State
from .actions import ActionLayout, decode_actions, encode_decision, pad_actions, slice_actions
from .observe import HeteroGraph, build_graph, global_state, observe, pad_obs, pad_state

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
        scenario: the episode's drawn scenario (``ranges``); ``None``: the
            environment's own.
    """

    sim: State
    velocity: Any
    rng: dict[str, Any]
    scenario: Scenario | None = None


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
        m_max: pad the graph's MT axis to this many MTs (default M; with
            ``ranges`` the ranges' largest M, and the observations and the state
            are padded too).
        horizon: slots per episode (default the scenario's T).
        layout: the action decoding (default :class:`ActionLayout` of N and M, or
            M_max with ``ranges``).
        ranges: draw each episode's scenario (``scenario`` is then ignored in
            favour of ``ranges.base``).
        all_mts: observations carry every MT's block, also beyond R_U2M
            (:func:`uavopt.env.observe.observe`); default False.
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
        ranges: ScenarioRanges | None = None,
        all_mts: bool = False,
    ) -> None:
        self.ranges = ranges
        self.all_mts = bool(all_mts)
        if ranges is not None:
            scenario = ranges.base
            if m_max is not None and m_max != ranges.m_max:
                raise ValueError(f"m_max={m_max} differs from the ranges' largest n_mt "
                                 f"{ranges.m_max}")  # fmt: skip
            m_max = ranges.m_max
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
        self.layout = layout or ActionLayout(sc.n_uav, sc.n_mt if ranges is None else m_max)
        if ranges is not None and self.layout.n_mt != m_max:
            raise ValueError(f"layout.n_mt={self.layout.n_mt} must be the ranges' largest "
                             f"n_mt {m_max}")  # fmt: skip
        self.rng = np.random.default_rng(seed)
        self._config = dict(num_envs=num_envs, device=device, m_max=m_max, horizon=horizon,
                            ranges=ranges, all_mts=all_mts)  # fmt: skip
        self._es: EnvState | None = None  # the current state (stateful API)
        self._channel_of: tuple[Any, Any, Any] = (None, None, None)  # (State, channel, sc)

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
        drawn = None if self.ranges is None else self.ranges.draw(rng)
        sim = reset(drawn or self.scenario, rng, self.batch, device=self.device)
        velocity = bk.asfloat(np.zeros((*self.batch, self.n_agents, 3)), sim.uav_pos)
        return EnvState(sim, velocity, rng.bit_generator.state, drawn)

    def scenario_of(self, es: EnvState | None = None) -> Scenario:
        """The scenario of ``es``'s episode (default the current one): its drawn
        scenario with ``ranges``, else the environment's."""
        es = self.env_state if es is None else es
        return self.scenario if es.scenario is None else es.scenario

    def observe(self, es: EnvState) -> EnvOutput:
        """The :class:`EnvOutput` (observations, global state, graph) of ``es``."""
        sc, st = self.scenario_of(es), es.sim
        ch = self.channel_of(st, sc)
        obs = observe(sc, st, ch, es.velocity, self.all_mts)
        state = global_state(sc, st, ch, es.velocity)
        if self.ranges is not None:
            obs = pad_obs(obs, sc.n_mt, self.m_max)
            state = pad_state(state, sc.n_uav, sc.n_mt, self.m_max)
        graph = build_graph(sc, st, ch, es.velocity, self.m_max)
        return EnvOutput(obs=obs, state=state, graph=graph, t=st.t)

    def channel_of(self, st: State, sc: Scenario | None = None) -> Any:
        """The :class:`uavopt.Channel` at a state's positions under ``sc`` (default
        the environment's scenario; the last one cached)."""
        sc = self.scenario if sc is None else sc
        if self._channel_of[0] is not st or self._channel_of[2] is not sc:
            self._channel_of = (st, channel_state(sc, st.uav_pos, st.mt_pos), sc)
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
        sc = self.scenario_of(es)
        nxt, metrics = step(sc, es.sim, decision, rng)
        velocity = (nxt.uav_pos - es.sim.uav_pos) / sc.dt
        es_next = EnvState(nxt, velocity, rng.bit_generator.state, es.scenario)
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
        return self.channel_of(self.state, self.scenario_of())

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
            "scenario": None if es.scenario is None else es.scenario.to_dict(),
        }

    def load_state_dict(self, s: dict[str, Any]) -> EnvOutput:
        """Continue from a :meth:`state_dict`; returns the current output."""
        state = State(**{k: np.array(v) for k, v in s["state"].items()})
        sim = state if self.device is None else state.to(self.device)
        self.rng.bit_generator.state = s["rng"]
        rng = self.rng.bit_generator.state  # a copy: the caller's dict stays theirs
        drawn = s.get("scenario")
        drawn = None if drawn is None else Scenario(**drawn)
        if (drawn is None) != (self.ranges is None):
            raise ValueError("the state_dict's drawn scenario and this environment's "
                             "ranges disagree (one has them, the other not)")  # fmt: skip
        velocity = bk.asfloat(np.array(s["velocity"]), sim.uav_pos)
        self._es = EnvState(sim, velocity, rng, drawn)
        return self.observe(self._es)

    def decode(self, actions: Any, es: EnvState | None = None) -> Decision:
        """The executed decision of raw actions ``(*batch, N, action_dim)`` in ``es``
        (default the current state)."""
        es = self.env_state if es is None else es
        sc = self.scenario_of(es)
        layout, actions = slice_actions(self.layout, actions, sc.n_mt)
        return decode_actions(sc, es.sim, actions, self.channel_of(es.sim, sc), layout)

    def encode(self, decision: Decision, target: Any = None) -> Any:
        """Raw actions ``(*batch, N, action_dim)`` that decode to ``decision`` in the
        current slot (:func:`~uavopt.env.actions.encode_decision`, with its flight
        ``target``; numpy): a heuristic's or a solver's decision as a demonstration
        (padded to M_max with zeros under ``ranges``)."""
        sc = self.scenario_of()
        small, _ = slice_actions(self.layout, None, sc.n_mt)
        raw = encode_decision(sc, self.state, decision, self.channel, small, target)
        return pad_actions(small, raw, self.layout.n_mt)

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
