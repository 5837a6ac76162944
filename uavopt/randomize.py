"""Randomised scenarios: a base scenario with some parameters drawn per episode.

A learner trained on one scenario serves one point of a sweep. :class:`ScenarioRanges`
names the parameters to draw and their ranges, so that one training covers a sweep's
grid (``uavopt train --randomize "n_mt=6:14,bw_uav=5e6:4e7,f_uav=2.5e9:1e10"``, then the
policy at every point of ``uavopt sweep``). :class:`uavopt.env.BatchedEnv` draws one
scenario per episode for all its entries (``ranges=``) and pads every output to the
ranges' largest M.

Draws (the environment's own generator, so the same seed gives the same scenarios):

- ``n_mt``: an integer, uniform on ``lo..hi`` (both included);
- any other parameter: uniform on ``[lo, hi]``.

Only parameters that leave the learner's geometry alone may be drawn (:data:`DRAWABLE`):
the number of UAVs, the area, the altitude limits, the speed, the slot length and the
coverage radius fix the networks' sizes and the flight decoding, the horizon fixes the
episodes, and the task-size bounds normalise an observed feature. Every drawn scenario
is validated like a scenario file.
"""

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .scenario import FIELDS, Scenario, ScenarioError

__all__ = ["DRAWABLE", "ScenarioRanges", "parse_ranges"]

#: Parameters a :class:`ScenarioRanges` may draw (the number of MTs and the
#: resources and the semantic threshold; see the module doc).
DRAWABLE = (
    "n_mt",
    "bw_uav",
    "bw_a2a",
    "f_uav",
    "f_mt",
    "delta_th",
)


@dataclass(frozen=True)
class ScenarioRanges:
    """A base scenario with parameters drawn per episode.

    Attributes:
        base: every parameter not drawn keeps its value here.
        ranges: ``{parameter: (lo, hi)}`` with ``lo <= hi``; ``n_mt`` integers.

    Raises:
        ScenarioError: a parameter that is not drawable or not a number, a range
            with ``lo > hi``, a bound the scenario would reject (checked at both
            ends), or an ``n_mt`` range without the base's M.
    """

    base: Scenario
    ranges: Mapping[str, tuple[float, float]]

    def __post_init__(self) -> None:
        clean: dict[str, tuple[float, float]] = {}
        for name, rng in self.ranges.items():
            if name not in DRAWABLE:
                raise ScenarioError(
                    f"randomize: {name!r} cannot be drawn; drawable parameters are "
                    f"{', '.join(DRAWABLE)}"
                )
            try:
                lo, hi = (float(v) for v in rng)
            except (TypeError, ValueError):
                raise ScenarioError(
                    f"randomize: {name} needs a range (lo, hi) of two numbers, got {rng!r}"
                ) from None
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ScenarioError(
                    f"randomize: {name} range {lo:g}:{hi:g} needs two finite numbers"
                )
            if not lo <= hi:
                raise ScenarioError(f"randomize: {name} range {lo:g}:{hi:g} has lo > hi")
            if FIELDS[name].type is int:
                if lo != int(lo) or hi != int(hi):
                    raise ScenarioError(f"randomize: {name} takes integers, got {lo:g}:{hi:g}")
                lo, hi = int(lo), int(hi)
            clean[name] = (lo, hi)
        object.__setattr__(self, "ranges", clean)
        if "n_mt" in clean and not clean["n_mt"][0] <= self.base.n_mt <= clean["n_mt"][1]:
            lo, hi = clean["n_mt"]
            raise ScenarioError(
                f"randomize: the base scenario's n_mt={self.base.n_mt} lies outside the "
                f"range {lo}:{hi} (the padding is the range's largest M, and a run "
                "evaluates on the base scenario)"
            )
        for end in (0, 1):  # both ends are valid scenarios (the errors name the field)
            try:
                self.base.replace(**{k: v[end] for k, v in clean.items()})
            except ScenarioError as exc:
                side = "lower" if end == 0 else "upper"
                raise ScenarioError(f"randomize: the ranges' {side} ends: {exc}") from None

    @property
    def m_max(self) -> int:
        """The largest number of MTs a draw can have (the padding of outputs)."""
        return int(self.ranges.get("n_mt", (self.base.n_mt,) * 2)[1])

    def draw(self, rng: np.random.Generator) -> Scenario:
        """One scenario (``n_mt`` uniform on its integers, the rest uniform)."""
        values: dict[str, Any] = {}
        for name, (lo, hi) in self.ranges.items():
            if FIELDS[name].type is int:
                values[name] = int(rng.integers(lo, hi + 1))
            else:
                values[name] = float(rng.uniform(lo, hi))
        return self.base.replace(**values)

    def to_dict(self) -> dict[str, list[float]]:
        """``{parameter: [lo, hi]}`` (a record; :func:`parse_ranges` reads it back)."""
        return {k: [v[0], v[1]] for k, v in self.ranges.items()}


def parse_ranges(text: str | Mapping[str, Any]) -> dict[str, tuple[float, float]]:
    """``"n_mt=6:14,bw_uav=5e6:4e7"`` (or a ``{name: [lo, hi]}`` mapping) ->
    ``{name: (lo, hi)}``.

    Raises:
        ScenarioError: an entry that is not ``name=lo:hi`` with two numbers.
    """
    if isinstance(text, Mapping):
        try:
            return {str(k): (float(v[0]), float(v[1])) for k, v in text.items()}
        except (TypeError, ValueError, IndexError, KeyError):
            raise ScenarioError(
                f"randomize: {dict(text)!r} is not {{name: (lo, hi)}} with two numbers each"
            ) from None
    out: dict[str, tuple[float, float]] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        name, sep, span = item.partition("=")
        lo, colon, hi = span.partition(":")
        try:
            if not (sep and colon):
                raise ValueError
            ends = (float(lo), float(hi))
        except ValueError:
            raise ScenarioError(
                f"randomize: {item!r} is not name=lo:hi (e.g. n_mt=6:14,bw_uav=5e6:4e7)"
            ) from None
        if name.strip() in out:
            raise ScenarioError(f"randomize: {name.strip()} is given twice; one range each")
        out[name.strip()] = ends
    if not out:
        raise ScenarioError("randomize: no ranges given (e.g. n_mt=6:14,bw_uav=5e6:4e7)")
    return out
