"""Model-based solvers on top of :mod:`uavopt`.

- :func:`allocate`: optimal bandwidth and CPU shares of a fixed offloading/migration
  pattern (exact KKT, vectorised; or a cvxpy DPP problem solved by Clarabel).

The exact slot solver, NSGA-II, the CasADi planner and MPC land with their issues.
"""

from .allocation import Allocation, allocate, allocation_coefficients

__all__ = ["Allocation", "allocate", "allocation_coefficients"]
