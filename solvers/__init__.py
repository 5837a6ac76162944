"""Model-based solvers on top of :mod:`uavopt`.

- :func:`allocate`: optimal bandwidth and CPU shares of a fixed offloading/migration
  pattern (exact KKT, vectorised; or a cvxpy DPP problem solved by Clarabel).
- :func:`solve_slot`: the exact slot solver (branch and bound on perspective
  relaxations, certified gap), or its bound / rounding alone.
- :func:`nsga2_slot`, :func:`nsga2_policy`: the paper's per-slot NSGA-II baseline (pymoo).
- :func:`plan`: the clairvoyant CasADi/IPOPT trajectory planner, completed slot by
  slot; :func:`mpc`: its causal receding-horizon counterpart.
- :func:`horizon_lower_bound`: a certified lower bound on an episode's Σ_t C(t) (or
  on minus its return) over every policy (docs/bounds.md).

Heavy imports (CasADi, pymoo) happen on first use of the last four.
"""

from typing import Any

from .allocation import Allocation, allocate, allocation_coefficients
from .result import SolverResult, Status
from .slot import SlotSolution, solve_slot

__all__ = [
    "Allocation",
    "SlotSolution",
    "SolverResult",
    "Status",
    "allocate",
    "allocation_coefficients",
    "horizon_lower_bound",
    "mpc",
    "nsga2_policy",
    "nsga2_slot",
    "plan",
    "solve_slot",
]

_LAZY = {
    "nsga2_slot": "nsga2",
    "nsga2_policy": "nsga2",
    "plan": "planner",
    "mpc": "planner",
    "horizon_lower_bound": "horizon_bound",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'solvers' has no attribute {name!r}")
