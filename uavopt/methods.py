"""The method registry: every heuristic, solver and reference that the evaluation
commands run, by name, in one place.

Each :class:`Method` says what it is (its ``kind``), which solver options it reads,
whether its result certifies a lower bound, and how it runs: a ``policy`` factory
(``factory(options, seed) -> Policy``, played by :func:`uavopt.rollout.run_episode`)
or an ``episode`` runner (``runner(sc, seed, horizon, options, progress) -> (row,
slots, uav_path, mt_path, planned_path)``, for methods that plan whole paths).
Factories may be given as ``"package.module:attribute"`` strings, imported on first
use, so that this module (and the model) never imports a solver.

``uavopt solve``, ``compare``, ``sweep``, ``simulate``, ``gap`` and ``solve-slot``
take their method lists, help texts and validation from here; learned policies are
not entries: the installed policy sources supply them
(:data:`uavopt.policies.POLICY_SOURCES`), and every command also takes a run folder,
a ``policy.pt`` or a ``package.module:attribute`` object
(:func:`uavopt.policies.resolve_policy`). A new heuristic or solver is one
:func:`register` call::

    from uavopt.methods import Method, register
    register(Method("hover-centre", "heuristic", "hover over the area's centre",
                    policy=lambda options, seed: my_policy))
"""

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

__all__ = [
    "EPISODE_KINDS",
    "KINDS",
    "Method",
    "describe",
    "get",
    "is_registered",
    "names",
    "register",
    "unregister",
]

#: ``heuristic``: a fixed rule (a Policy, no solver); ``solver``: a causal optimiser
#: (it sees what a policy sees); ``reference``: an optimiser that knows more than a
#: policy can (the clairvoyant planner), an achieved cost, not a bound;
#: ``slot``: a per-slot solver of ``uavopt solve-slot`` (one slot, not an episode)
KINDS = ("heuristic", "solver", "reference", "slot")
#: the kinds that play whole episodes (``solve``, ``compare``, ``sweep``)
EPISODE_KINDS = ("heuristic", "solver", "reference")


def _resolve(factory: str | Callable[..., Any]) -> Callable[..., Any]:
    """A factory given as a callable, or the object its ``module:attribute`` names."""
    if callable(factory):
        return factory
    from uavopt.policies import _import_object

    return _import_object(factory)[1]


@dataclass(frozen=True)
class Method:
    """One registered method.

    Attributes:
        name: the name every command takes (``--method``, ``--methods``, ``--policy``).
        kind: one of :data:`KINDS`.
        summary: one line for help texts and docs.
        policy: ``factory(options, seed) -> Policy`` (a ``module:attr`` string or a
            callable): the method is a policy, played slot by slot; ``options`` as
            :func:`solvers.episodes.solve_episode` takes them.
        episode: ``runner(sc, seed, horizon, options, progress) -> (row, slots,
            uav_path, mt_path, planned_path)``: the method plans whole paths (exactly
            one of ``policy`` and ``episode`` for the episode kinds; neither for
            ``slot``).
        options: the solver option groups it reads (``"nsga2"``, ``"planner"``):
            what its cached results are keyed by, besides the scenario and seed.
        certifies_bound: its result carries a certified lower bound on the optimum
            (the per-slot exact and relaxed solvers); an episode method's Σ C is an
            achieved cost, never a bound.
        compare: played by ``uavopt compare`` when ``--methods`` is not given.
        quick: kept by ``uavopt compare --quick`` (a fast method).
        seeded: its policy depends on the episode's seed (a fresh ``factory(options,
            seed)`` per episode); a seed-free policy can be played by ``simulate``
            and ``gap`` as it is.
    """

    name: str
    kind: str
    summary: str
    policy: str | Callable[..., Any] | None = None
    episode: str | Callable[..., Any] | None = None
    options: tuple[str, ...] = ()
    certifies_bound: bool = False
    compare: bool = True
    quick: bool = True
    seeded: bool = False

    def __post_init__(self) -> None:
        if not self.name or "," in self.name or ":" in self.name:
            raise ValueError(f"a method's name is non-empty, without ',' or ':'; got {self.name!r}")
        if self.kind not in KINDS:
            raise ValueError(f"{self.name}: kind must be one of {KINDS}, got {self.kind!r}")
        runners = (self.policy is not None) + (self.episode is not None)
        if self.kind in EPISODE_KINDS and runners != 1:
            raise ValueError(f"{self.name}: give exactly one of policy= and episode=")
        if self.kind == "slot" and runners:
            raise ValueError(f"{self.name}: a slot solver has no policy or episode runner")
        bad = sorted(set(self.options) - {"nsga2", "planner"})
        if bad:
            raise ValueError(f"{self.name}: unknown option groups {bad}; allowed: nsga2, planner")

    def make_policy(self, options: dict[str, Any] | None = None, seed: int = 0) -> Any:
        """The policy of a ``policy`` method for an episode of ``seed``."""
        if self.policy is None:
            raise ValueError(f"{self.name!r} plans whole episodes; it is not a policy")
        return _resolve(self.policy)(options or {}, seed)

    def run(
        self, sc: Any, seed: int, horizon: int, options: dict[str, Any], progress: Any = None
    ) -> tuple[Any, ...]:
        """The ``episode`` runner's result (row, slots, uav, mt, planned)."""
        if self.episode is None:
            raise ValueError(f"{self.name!r} is a policy; play it with run_episode")
        return _resolve(self.episode)(sc, seed, horizon, options, progress)

    @property
    def is_policy(self) -> bool:
        """Whether the method is played as a seed-free policy (``simulate``, ``gap``)."""
        return self.policy is not None and not self.seeded


_REGISTRY: dict[str, Method] = {}


def register(method: Method, replace: bool = False) -> Method:
    """Add ``method`` (``replace``: overwrite an entry of the same name).

    Raises:
        ValueError: the name is taken (and ``replace`` is False).
    """
    if method.name in _REGISTRY and not replace:
        raise ValueError(f"a method named {method.name!r} is registered already")
    _REGISTRY[method.name] = method
    return method


def unregister(name: str) -> None:
    """Remove an entry (nothing when there is none)."""
    _REGISTRY.pop(name, None)


def is_registered(name: str) -> bool:
    return str(name) in _REGISTRY


def get(name: str) -> Method:
    """The entry of ``name``.

    Raises:
        ValueError: no such entry (the registered names in the message).
    """
    try:
        return _REGISTRY[str(name)]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; registered: {', '.join(_REGISTRY)}") from None


def names(kinds: Iterable[str] = EPISODE_KINDS, policies_only: bool = False) -> list[str]:
    """Registered names of ``kinds``, in registration order (``policies_only``: the
    seed-free policies alone, what ``simulate`` and ``gap`` play)."""
    kinds = tuple(kinds)
    return [
        m.name for m in _REGISTRY.values() if m.kind in kinds and (m.is_policy or not policies_only)
    ]


def describe(kinds: Iterable[str] = EPISODE_KINDS, policies_only: bool = False) -> str:
    """``"name (kind), ..."`` of :func:`names`, for help texts."""
    return ", ".join(f"{n} ({get(n).kind})" for n in names(kinds, policies_only))


def _heuristic(name: str) -> Callable[[dict[str, Any], int], Any]:
    def factory(options: dict[str, Any], seed: int) -> Any:
        from uavopt.policies import POLICIES

        return POLICIES[name]

    return factory


for _name, _summary in (
    ("all-local", "every MT computes its task itself, the UAVs hover"),
    ("greedy", "best-SINR offloading, equal shares, hover"),
    ("kmeans", "hover over k-means centroids of the MTs at z_min, greedy offloading"),
    ("kmeans-high", "kmeans at z_max"),
):
    register(Method(_name, "heuristic", _summary, policy=_heuristic(_name)))
register(
    Method(
        "nsga2",
        "solver",
        "per-slot NSGA-II (pymoo), the paper's baseline",
        policy="solvers.episodes:nsga2_factory",
        options=("nsga2",),
        seeded=True,
    )
)
register(
    Method(
        "mpc",
        "solver",
        "causal receding-horizon CasADi planner (MTs at constant velocity, mean tasks), "
        "completed slot by slot with solve_slot",
        episode="solvers.episodes:mpc_episode",
        options=("planner",),
    )
)
register(
    Method(
        "planner",
        "reference",
        "CasADi/IPOPT trajectory plan over the horizon, CLAIRVOYANT (knows the MT motion "
        "and tasks in advance), completed slot by slot with solve_slot",
        episode="solvers.episodes:planner_episode",
        options=("planner",),
        quick=False,
    )
)
register(
    Method(
        "kmeans-completed",
        "solver",
        "k-means hover's flight, completed slot by slot with solve_slot like mpc: the "
        "per-slot decisions without any planning",
        episode="solvers.episodes:kmeans_completed_episode",
        options=("planner",),
        compare=False,
    )
)
register(
    Method(
        "kmeans-high-completed",
        "solver",
        "kmeans-high's flight (k-means hover at z_max), completed slot by slot with "
        "solve_slot like kmeans-completed",
        episode="solvers.episodes:kmeans_high_completed_episode",
        options=("planner",),
        compare=False,
    )
)
for _name, _summary, _bound in (
    ("exact", "branch and bound over offloading and migration, exact shares", True),
    ("relaxed", "the convex relaxation alone", True),
    ("greedy", "the rounded root relaxation with exact shares", False),
):
    # slot solvers share no name with an episode method except "greedy": kept apart
    register(Method(f"slot-{_name}", "slot", _summary, certifies_bound=_bound))
