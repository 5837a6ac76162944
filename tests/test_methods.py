"""The method registry (uavopt.methods): one entry adds a heuristic or a solver to
every command (its method list, help text, validation and runs), entries say what
they read and how they run, and bad entries are refused by name."""

import csv
import re

import pytest

import uavopt
from solvers.episodes import episode_summary, options_used, solve_episode
from uavopt import methods
from uavopt.cli import build_parser, main
from uavopt.methods import Method
from uavopt.policies import resolve_policy

SC = uavopt.load_scenario("calibrated-v1")


def _help(capsys, *argv: str) -> str:
    with pytest.raises(SystemExit):
        build_parser().parse_args([*argv, "--help"])
    out = re.sub(r"-\n\s*", "-", capsys.readouterr().out)  # argparse wraps at hyphens
    return " ".join(out.split())


def _solved(sc, seed, horizon, options, progress=None):
    """An episode runner: kmeans-high's episode, marked as this solver's row."""
    row, slots, uav, mt, planned = solve_episode(sc, "kmeans-high", seed, horizon, options)
    return {**row, "solved_by": "test-solver"}, slots, uav, mt, planned


@pytest.fixture
def added():
    """A heuristic (greedy by another name) and a solver, registered for one test."""
    methods.register(Method("test-heuristic", "heuristic", "greedy, renamed",
                            policy=lambda options, seed: uavopt.policies.greedy))  # fmt: skip
    methods.register(Method("test-solver", "solver", "a solver that plans", episode=_solved,
                            options=("planner",)))  # fmt: skip
    yield
    methods.unregister("test-heuristic")
    methods.unregister("test-solver")


def test_a_registered_heuristic_and_solver_are_in_every_commands_help(added, capsys):
    for argv in (("solve",), ("compare",), ("sweep",)):
        text = _help(capsys, *argv)
        assert "test-heuristic" in text and "test-solver" in text, argv
    for argv in (("simulate",), ("gap",)):  # policies alone: a solver plans episodes
        text = _help(capsys, *argv)
        assert "test-heuristic" in text and "test-solver" not in text, argv
    assert "test-solver" not in _help(capsys)  # (the top-level help lists commands only)


def test_a_registered_method_runs_in_solve_compare_and_simulate(added, tmp_path, capsys):
    row, *_ = solve_episode(SC, "test-solver", 0, 3, {})
    ref, *_ = solve_episode(SC, "kmeans-high", 0, 3, {})
    assert row["solved_by"] == "test-solver" and row["cost"] == ref["cost"]
    assert row["method"] == "test-solver"
    assert set(options_used("test-solver", {})) == {"planner"}
    mine = episode_summary(SC, "test-heuristic", 0, 3, {})
    greedy = episode_summary(SC, "greedy", 0, 3, {})
    assert mine["cost"] == greedy["cost"]
    main(["compare", "--methods", "greedy,test-heuristic,test-solver", "--seeds", "0",
          "--horizon", "3", "--out", str(tmp_path / "c"), "--quiet"])  # fmt: skip
    (rows_csv,) = [p for p in (tmp_path / "c").glob("*_compare_*.csv") if "summary" not in p.name]
    rows = {r["method"]: r for r in csv.DictReader(open(rows_csv))}
    assert rows["test-heuristic"]["cost"] == rows["greedy"]["cost"]
    assert set(rows) == {"greedy", "test-heuristic", "test-solver"}
    main(["simulate", "--policy", "test-heuristic", "--seeds", "0", "--horizon", "3",
          "--out", str(tmp_path / "s"), "--quiet"])  # fmt: skip
    assert list((tmp_path / "s").glob("*test-heuristic*"))
    with pytest.raises(ValueError, match="plans whole episodes"):
        resolve_policy("test-solver", SC)
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--policy", "test-solver", "--seeds", "0", "--horizon", "2"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "test-solver" in err[0] and "--policy" in err[0]


def test_the_built_in_entries_say_what_they_are():
    assert methods.names(("heuristic",)) == list(uavopt.policies.POLICIES)
    for name in uavopt.policies.POLICIES:  # the registry's heuristics are the policies
        assert resolve_policy(name) is uavopt.policies.POLICIES[name]
    assert methods.get("planner").kind == "reference"  # clairvoyant: not a causal solver
    assert {methods.get(n).options for n in ("mpc", "planner", "kmeans-completed")} == {
        ("planner",)
    }
    assert methods.get("nsga2").seeded and not methods.get("nsga2").is_policy
    certified = [n for n in methods.names(methods.KINDS) if methods.get(n).certifies_bound]
    assert certified == ["slot-exact", "slot-relaxed"]  # no episode method is a bound
    from solvers.slot import METHODS as SLOT_METHODS

    assert [n.removeprefix("slot-") for n in methods.names(("slot",))] == list(SLOT_METHODS)


@pytest.mark.parametrize(
    "kw, fragment",
    [
        ({"kind": "oracle"}, "kind must be one of"),
        ({"policy": None}, "exactly one of policy= and episode="),
        ({"episode": _solved}, "exactly one of policy= and episode="),
        ({"options": ("ipopt",)}, "unknown option groups"),
        ({"name": "a,b"}, "without ','"),
    ],
)
def test_a_bad_entry_is_refused_by_name(kw, fragment):
    base = {"name": "x", "kind": "heuristic", "summary": "s", "policy": lambda o, s: None}
    with pytest.raises(ValueError, match=fragment):
        Method(**{**base, **kw})


def test_a_name_is_registered_once():
    with pytest.raises(ValueError, match="registered already"):
        methods.register(Method("greedy", "heuristic", "again", policy=lambda o, s: None))
    with pytest.raises(ValueError, match="unknown method 'nothing'"):
        methods.get("nothing")
