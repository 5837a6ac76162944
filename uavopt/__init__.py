"""uavopt: the system model of semantic-communication multi-UAV edge computing.

One implementation of the system model of ``docs/model.md`` (HAN-MATD3 system) that
the model-based solvers (``solvers``) and the learners (``rl``) both call.

Quick start::

    import numpy as np
    import uavopt

    sc = uavopt.load_scenario("calibrated-v1")
    rng = np.random.default_rng(0)
    state = uavopt.reset(sc, rng)
    decision = uavopt.policies.greedy(sc, state)
    state, metrics = uavopt.step(sc, state, decision, rng)
"""

# first, before numpy loads: the same CPU kernels on every machine (uavopt.kernels)
from . import kernels  # noqa: F401

# isort: split
from . import channel, cost, mobility, policies, semantic
from .channel import Channel, channel_state
from .scenario import (
    DEFAULT_SCENARIO,
    PRESETS,
    Scenario,
    ScenarioError,
    dump_scenario,
    load_scenario,
)
from .semantic import abg_similarity
from .slot import DecisionError, check_decision, evaluate_slot, reset, step
from .types import VIOLATION_NAMES, Decision, Flight, SlotMetrics, State

__version__ = "0.1.0"

__all__ = [
    "DEFAULT_SCENARIO",
    "PRESETS",
    "VIOLATION_NAMES",
    "Channel",
    "Decision",
    "DecisionError",
    "Flight",
    "Scenario",
    "ScenarioError",
    "SlotMetrics",
    "State",
    "abg_similarity",
    "channel",
    "channel_state",
    "check_decision",
    "cost",
    "dump_scenario",
    "evaluate_slot",
    "load_scenario",
    "mobility",
    "policies",
    "reset",
    "semantic",
    "step",
]
