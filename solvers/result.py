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

The relative gap has one definition, :func:`relative_gap`, used for slots, episodes
and batches alike; :class:`CertificateError` is what a bound that does not hold
raises.
"""

from enum import StrEnum
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "CERTIFICATE_RTOL",
    "CertificateError",
    "Reference",
    "SolverResult",
    "Status",
    "checked_bound",
    "relative_gap",
]

#: A bound above the cost of a decision (or episode) it bounds by more than this,
#: relative to max(1, |cost|), is a broken certificate, not rounding
#: (:func:`relative_gap` with ``check=True``).
CERTIFICATE_RTOL = 1e-9


class CertificateError(RuntimeError):
    """A certified bound came out NaN, or above the cost of a decision it bounds: an
    error in the certificate, raised where it is found, never skipped (a NaN drops out
    of ``min``) or clamped away."""


def checked_bound(value: Any, what: str) -> Any:
    """``value`` (a bound, or an array of bounds) unchanged; :class:`CertificateError`
    naming ``what`` when any entry is NaN. ``±inf`` are valid bounds (``inf``: no
    decision is feasible; ``-inf``: no bound)."""
    if np.isnan(value).any():
        count = int(np.isnan(value).sum())
        raise CertificateError(f"{what}: {count} NaN value(s), not a bound")
    return value


def relative_gap(cost: Any, bound: Any, *, check: bool = True, what: str = "bound") -> Any:
    """The relative gap ``(cost - bound) / |cost|`` of an achieved cost (C(t) of a
    slot's decision, Σ C(t) of an episode) against a lower bound on the optimum, the
    convention of MIP solvers: signed and never clamped (a bound above the cost by
    rounding gives about -1e-16, shown as it is).

    Edge cases: cost = 0 (no relative scale) gives 0 where bound = 0 too, else ±inf
    (the sign of cost - bound); cost = inf gives inf; a NaN cost gives NaN.

    Args:
        cost, bound: floats, or arrays of one shape (then the gap is elementwise).
        check: the bound is certified for this cost (the decision meets every
            constraint the bound keeps): raise where it lies above the cost by more
            than rounding (:data:`CERTIFICATE_RTOL`). ``False`` for a bound that need
            not hold (an episode that broke a constraint): the gap may be negative.
        what: the bound's name in the error message.

    Returns:
        A float for scalar input, else a float array.

    Raises:
        CertificateError: ``bound`` is NaN, or (``check``) above ``cost`` by more
            than rounding.
    """
    scalar = np.ndim(cost) == 0 and np.ndim(bound) == 0
    c = np.asarray(cost, dtype=float)
    b = np.asarray(checked_bound(np.asarray(bound, dtype=float), what))
    c, b = np.broadcast_arrays(c, b)
    if check:
        with np.errstate(invalid="ignore"):
            broken = b - c > CERTIFICATE_RTOL * np.maximum(1.0, np.abs(c))
        if broken.any():
            i = np.flatnonzero(broken)[0]
            raise CertificateError(
                f"{what} {b.flat[i]!r} above the cost {c.flat[i]!r} of a decision it bounds"
            )
    with np.errstate(invalid="ignore", divide="ignore"):
        gap = (c - b) / np.abs(c)
        zero = np.where(b == 0.0, 0.0, np.copysign(np.inf, c - b))
        inf = np.where((c > 0) & (b < np.inf), np.inf, np.nan)
    out = np.where(c == 0.0, zero, np.where(np.isinf(c), inf, gap))
    return float(out) if scalar else out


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
