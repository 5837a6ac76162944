"""Any policy, the same way in every command: the Policy protocol, the adapter from
the PettingZoo environment's observations and actions, and one resolver of
references (heuristic, shipped name, run folder, file, ``package.module:attribute``)
behind ``simulate``, ``evaluate``, ``compare``, ``gap`` and ``sweep``."""

import csv
import sys
import textwrap

import numpy as np
import pytest

import uavopt
from uavopt.cli import main
from uavopt.env import AgentPolicy, UavSemComEnv, action_dim, obs_dim
from uavopt.policies import policy_tag, resolve_policy
from uavopt.rollout import run_episode

SC = uavopt.load_scenario("calibrated-v1")


def _act_fn(sc):
    """A fixed linear map of each agent's observation to its action (tanh)."""
    w = np.random.default_rng(0).normal(0, 0.3, (action_dim(sc), obs_dim(sc)))
    return lambda obs: {a: np.tanh(w @ o.astype(float)) for a, o in obs.items()}


def test_an_agent_policy_plays_the_environments_episode():
    """The adapter shows the act function what the PettingZoo environment shows and
    decodes its actions as the environment does: the same seed, the same rewards."""
    act = _act_fn(SC)
    env = UavSemComEnv(SC, horizon=8)
    obs, _ = env.reset(seed=11)
    rewards = []
    while env.agents:
        obs, r, _t, _tr, _i = env.step(act(obs))
        rewards.append(r["uav_0"])
    ep = run_episode(SC, AgentPolicy(act), 11, 8, record=True)
    np.testing.assert_allclose([row["reward"] for row in ep.slots], rewards, rtol=1e-12)


MODULE = textwrap.dedent(
    """
    import numpy as np
    import uavopt
    from uavopt.env import AgentPolicy

    def make():
        return uavopt.policies.kmeans_high

    class Hover:
        def __call__(self, sc, state):
            return uavopt.policies.greedy(sc, state)

    DIM = uavopt.env.action_dim(uavopt.load_scenario("calibrated-v1"))

    def act(obs):
        return {a: np.zeros(DIM) for a in obs}

    policy = AgentPolicy(act)
    number = 3
    """
)


@pytest.fixture
def mymod(tmp_path, monkeypatch):
    (tmp_path / "mypolicies.py").write_text(MODULE)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "mypolicies"
    sys.modules.pop("mypolicies", None)


def test_the_resolver_reads_every_kind_of_reference(mymod):
    assert resolve_policy("kmeans") is uavopt.policies.kmeans_hover
    assert resolve_policy(f"{mymod}:make") is uavopt.policies.kmeans_high  # a factory
    assert callable(resolve_policy(f"{mymod}:Hover"))  # a class called with no arguments
    assert isinstance(resolve_policy(f"{mymod}:policy"), AgentPolicy)
    assert resolve_policy("han-matd3-uavopt-v3", SC) is not None  # a shipped name
    with pytest.raises(ValueError, match="int, not a policy"):
        resolve_policy(f"{mymod}:number")
    with pytest.raises(FileNotFoundError, match="has no attribute 'nothing'"):
        resolve_policy(f"{mymod}:nothing")
    with pytest.raises(FileNotFoundError, match="cannot import 'nomodule'"):
        resolve_policy("nomodule:policy")
    assert policy_tag("runs/x/best.pt") == "x_best"
    assert policy_tag(f"{mymod}:policy") == f"{mymod}:policy"


def test_compare_simulate_gap_and_sweep_take_an_object_and_a_policy_file(mymod, tmp_path, capsys):
    ref = f"{mymod}:make"  # kmeans-high by another name: the same numbers
    main(["compare", "--methods", f"kmeans-high,{ref},{mymod}:policy", "--seeds", "0",
          "--horizon", "3", "--out", str(tmp_path / "c"), "--quiet"])  # fmt: skip
    (rows_csv,) = [p for p in (tmp_path / "c").glob("*_compare_*.csv") if "summary" not in p.name]
    rows = {r["method"]: r for r in csv.DictReader(open(rows_csv))}
    assert rows[ref]["cost"] == rows["kmeans-high"]["cost"]
    assert float(rows[ref]["horizon_bound"]) <= float(rows[ref]["cost"])
    main(["simulate", "--policy", ref, "--seeds", "0", "--horizon", "3",
          "--out", str(tmp_path / "s"), "--quiet"])  # fmt: skip
    main(["gap", "--policy", ref, "--seeds", "0", "--horizon", "2", "--out",
          str(tmp_path / "g"), "--quiet"])  # fmt: skip
    main(["sweep", "--param", "n_mt=6", "--methods", f"kmeans,{ref}", "--seeds", "0",
          "--horizon", "2", "--out", str(tmp_path / "w"), "--quiet"])  # fmt: skip
    capsys.readouterr()


@pytest.mark.parametrize("command", ["compare --methods", "simulate --policy", "gap --policy"])
def test_a_bad_reference_is_one_line_naming_the_flag(command, mymod, capsys):
    cmd, flag = command.split()
    with pytest.raises(SystemExit) as exc:
        main([cmd, flag, f"{mymod}:nothing", "--seeds", "0", "--horizon", "2"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and flag in err[0] and "nothing" in err[0]
