"""One status vocabulary and one result protocol for the solvers of :mod:`solvers`.

Every single-solve result (:class:`solvers.SlotSolution`, :class:`solvers.nsga2.
NSGA2Result`, :class:`solvers.planner.PlanResult`, :class:`solvers.scip.ScipResult`)
has ``status`` (a :class:`Status`), ``cost`` (the achieved C(t), or Σ_t C(t) for an
episode, of an exactly evaluated decision), ``bound`` (a certified lower bound on
the optimum, ``-inf`` where the method gives none), ``gap`` (``(cost - bound) /
|cost|``, nan without a bound) and ``time`` [s]: :class:`SolverResult`. The batched
:class:`solvers.Allocation` (exact shares of fixed patterns) uses the same names per
batch entry (``cost``, ``bound``, ``gap``). :class:`solvers.gap.SlotGap` lists a
:class:`Status` per slot. ``Status`` is a ``StrEnum``: its members equal their
strings (``Status.OPTIMAL == "optimal"``) and print and serialise as them.
"""

from enum import StrEnum
from typing import Protocol, runtime_checkable

__all__ = ["Reference", "SolverResult", "Status"]


class Status(StrEnum):
    """What a solver's answer proves."""

    #: the certified gap reached the request
    OPTIMAL = "optimal"
    #: a decision meeting δ_th and the batteries (and, for episodes, every step
    #: executed), optimality not certified to the request: a limit, a looser
    #: certificate, or a method without certificates (NSGA-II, the planner, MPC)
    FEASIBLE = "feasible"
    #: a limit (time, nodes, iterations) hit before such a decision was found, and
    #: nothing proven impossible; for the planner's and MPC's episodes, an IPOPT
    #: solve stopped at its iteration cap (the episode is still executed and
    #: evaluated: :attr:`solvers.planner.PlanResult.status`)
    LIMIT = "limit"
    #: proven: no decision reaches δ_th within the batteries
    INFEASIBLE = "infeasible"
    #: a bound alone, no decision (``solve_slot(method="relaxed")``)
    BOUND = "bound"
    #: the solver stopped without an answer it stands by (e.g. IPOPT's restoration
    #: failure, :func:`solvers.window_nlp.ipopt_outcome`): reported, never cached as
    #: a finished result
    FAILED = "failed"
    #: stopped by Ctrl-C (SIGINT) before it ended: never cached; the command exits 130
    INTERRUPTED = "interrupted"


@runtime_checkable
class SolverResult(Protocol):
    """The fields every single-solve result of :mod:`solvers` has (module docstring)."""

    @property
    def status(self) -> Status: ...

    @property
    def cost(self) -> float: ...

    @property
    def bound(self) -> float: ...

    @property
    def gap(self) -> float: ...

    @property
    def time(self) -> float: ...


class Reference:
    """Mixin of the results that certify nothing (NSGA-II, the planner, MPC): an
    achieved cost, a reference, never a bound."""

    @property
    def bound(self) -> float:
        """No bound: ``-inf`` (:func:`solvers.horizon_lower_bound` gives one over an
        episode, :func:`solvers.solve_slot` per slot)."""
        return -float("inf")

    @property
    def gap(self) -> float:
        """nan: no bound to measure it against."""
        return float("nan")
