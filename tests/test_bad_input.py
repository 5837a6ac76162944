"""The bad-input table: every subcommand, fed a bad scenario file, flag, policy or
checkpoint file, output path, answers with exit status 2 and one line that names the
input and what is allowed, never a traceback, and leaves the files finished before
unchanged. A few inputs that look odd have a meaning instead; they are the second
table, each with its test below.

The tables are also the user documentation: ``docs/bad_input.md`` is rendered from
:data:`CASES` and :data:`MEANINGS` (``python tests/test_bad_input.py`` rewrites it; a
test checks that it is current).
"""

import shlex
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "bad_input.md"

#: (command line, with {tmp} for a prepared folder; a fragment the message contains).
#: The folder holds the files :func:`_prepare` writes (listed under the table).
CASES: list[tuple[str, str]] = [
    ("scenario show nope", "unknown scenario 'nope'"),
    ("simulate --scenario ''", "unknown scenario ''"),
    ("simulate --scenario {tmp}/bad_syntax.toml", "bad_syntax.toml"),
    ("simulate --scenario {tmp}/bad_key.toml", "n_mtt"),
    ("simulate --scenario {tmp}/bad_value.toml", "n_mt"),
    ("simulate --scenario {tmp}/base_list.toml", "'base' must be one of"),
    ("simulate --scenario {tmp}/binary.toml", "binary.toml' is not UTF-8 text"),
    ("simulate --scenario {tmp}/x.toml", "x.toml' is a folder, not a TOML file"),
    ("simulate --scenario {tmp}/huge.toml", "'area_side' must be a number in [10, 100000]"),
    ("simulate --scenario {tmp}/tiny_dt.toml", "'dt' must be a number in [0.001, 3600]"),
    ("simulate --set n_mt=0", "n_mt"),
    ("simulate --set dt=-1", "dt"),
    ("simulate --set dt=1e-300", "'dt' must be a number in [0.001, 3600]"),
    ("simulate --set dt=nan", "'dt' must be a number in [0.001, 3600], got nan"),
    ("simulate --set area_side=1e300", "'area_side' must be a number in [10, 100000]"),
    ("simulate --set foo=1", "foo"),
    ("simulate --set n_mt", "--set takes KEY=VALUE"),
    ("simulate --set n_mt=3 --set n_mt=4", "--set n_mt is given twice"),
    ("simulate --seeds 3-1", "--seeds"),
    ("simulate --seeds a", "--seeds"),
    ("simulate --seeds 1,1", "appears twice"),
    ("simulate --seeds 0-99999999", "at most 10000 seeds"),
    ("simulate --horizon 0", "--horizon must be >= 1"),
    ("simulate --policy nope", "--policy: no policy 'nope'"),
    ("simulate --policy nomodule:policy", "--policy: 'nomodule:policy': cannot import"),
    ("simulate --out ''", "--out is empty"),
    ("simulate --out {tmp}/afile", "is a file, not a folder"),
    ("simulate --out {tmp}/afile/sub", "is a file, not a folder"),
    ("solve --method nope", "invalid choice: 'nope'"),
    ("solve --method mpc --window 0", "--window"),
    ("solve --method mpc --window 4 --replan-every 5", "--replan-every"),
    ("solve --method mpc --max-iter 0", "argument --max-iter: must be an integer >= 1"),
    ("solve --method nsga2 --pop-size 1", "--pop-size"),
    ("solve --method nsga2 --generations -1", "argument --generations: must be an integer"),
    ("solve --method kmeans --out {tmp}/afile", "is a file, not a folder"),
    ("solve-slot --slot -1", "--slot must be >= 0"),
    ("solve-slot --slot 100000", "--slot must be below the horizon"),
    ("solve-slot --time-limit 0", "argument --time-limit: must be a finite number > 0"),
    ("solve-slot --time-limit nan", "argument --time-limit: must be a finite number > 0"),
    ("solve-slot --time-limit inf", "argument --time-limit: must be a finite number > 0"),
    ("solve-slot --gap -1", "argument --gap: must be a finite number >= 0"),
    ("solve-slot --gap nan", "argument --gap: must be a finite number >= 0"),
    ("solve-slot --method nope", "invalid choice: 'nope'"),
    ("solve-slot --json /proc/x.json", "cannot write in the folder"),
    ("solve-slot --json {tmp}/adir", "a folder, not a file"),
    ("solve-slot --json ''", "--json is empty"),
    ("train --steps 0", "--steps must be >= 1"),
    ("train --algo nope", "invalid choice: 'nope'"),
    ("train --preset nope", "invalid choice: 'nope'"),
    ("train --algo-set gamma=2", "gamma"),
    ("train --algo-set nokey=1", "nokey"),
    ("train --algo-set target_noise=nan", "--algo-set target_noise: expected a finite float"),
    ("train --eval-seeds x", "--eval-seeds"),
    ("train --eval-horizon 0", "argument --eval-horizon: must be an integer >= 1"),
    ("train --threads -1", "argument --threads: must be an integer >= 0"),
    ("train --randomize n_mt=6:nan", "n_mt range 6:nan needs two finite numbers"),
    ("train --randomize n_mt=6:10,n_mt=7:9", "n_mt is given twice"),
    ("train --out '' --steps 10", "--out is empty"),
    ("train --out {tmp}/afile --steps 10", "is a file, not a folder"),
    ("train --out {tmp}/runs --steps 10", "cannot be read"),
    ("evaluate --policy nope", "no policy 'nope'"),
    ("evaluate --policy ''", "no policy ''"),
    ("evaluate --policy {tmp}/trunc.pt", "not a readable"),
    ("evaluate --policy {tmp}/garbage.pt", "not a readable"),
    ("evaluate --policy /etc/passwd", "not a readable"),
    ("evaluate --policy {tmp}/nan.pt", "nan.pt: tensor 'enc.q' holds 64 NaN or infinite"),
    ("evaluate --policy kmeans --seeds 1,1", "appears twice"),
    ("evaluate --policy kmeans --out {tmp}/afile", "is a file, not a folder"),
    ("gap --references nope", "--references: nope unknown"),
    ("gap --references mpc,mpc", "--references: mpc appears twice"),
    ("gap --policy {tmp}/garbage.pt", "not a readable"),
    ("gap --policy {tmp}/nan.pt", "nan.pt: tensor 'enc.q' holds 64 NaN or infinite"),
    ("gap --time-limit 0", "argument --time-limit: must be a finite number > 0"),
    ("gap --time-limit nan", "argument --time-limit: must be a finite number > 0"),
    ("gap --node-limit 0", "--node-limit must be an integer >= 1"),
    ("gap --node-limit 5 --time-limit 2", "not both"),
    ("compare --methods nope", "--methods: 'nope': no policy 'nope'"),
    ("compare --methods mymod:policy", "--methods: 'mymod:policy': 'mymod:policy': cannot import"),
    ("compare --methods kmeans,kmeans", "--methods: kmeans appears twice"),
    ("compare --methods ,", "--methods names nothing"),
    ("compare --quick --horizon 0", "--horizon must be >= 1"),
    ("compare --seeds 2-1", "--seeds"),
    ("compare --out {tmp}/afile", "is a file, not a folder"),
    ("sweep --param n_mt=3,3", "--param n_mt: 3 appears twice"),
    ("sweep --param n_mt=3 --param n_mt=4", "--param: n_mt appears twice"),
    ("sweep --param dt=1e-300", "'dt' must be a number in [0.001, 3600]"),
    ("sweep --param n_mt=3 --methods kmeans,kmeans", "--methods: kmeans appears twice"),
    ("sweep --param n_mt=10 --methods {tmp}/nan.pt", "nan.pt: tensor 'enc.q' holds 64 NaN"),
    ("sweep --param n_mt=10 --methods {tmp}/garbage.pt", "garbage.pt is not a readable"),
    ("reproduce --quick --rl-outputs {tmp}/nope", "is not a folder of training outputs"),
    ("reproduce --quick --rl-outputs ''", "--rl-outputs is empty"),
]

#: (command line; what it does): inputs that look odd but have a meaning, each
#: checked by a test below.
MEANINGS: list[tuple[str, str]] = [
    (
        "compare --quick --horizon 2",
        "2 slots: a --horizon, --seeds or --methods given with --quick keeps its value, "
        "and the first line says so: `(--quick: seeds 0-1, no planner, a small NSGA-II; "
        "--horizon as given)`",
    ),
    (
        "reproduce --quick --out results/",
        "from any folder: the default --rl-outputs is the repository's "
        "`benchmarks/results/learners`, found beside the package; without it (an "
        "installation without the repository) one line asks for --rl-outputs",
    ),
]


def _prepare(tmp: Path) -> None:
    import torch

    (tmp / "afile").write_text("keep me\n")
    (tmp / "adir").mkdir()
    (tmp / "x.toml").mkdir()
    (tmp / "bad_syntax.toml").write_text("n_mt = = 3\n")
    (tmp / "bad_key.toml").write_text("n_mtt = 3\n")
    (tmp / "bad_value.toml").write_text("n_mt = -3\n")
    (tmp / "base_list.toml").write_text("base = [1]\n")
    (tmp / "binary.toml").write_bytes(b"\xff\xfe\x00\x01\x89PNG\r\n")
    (tmp / "huge.toml").write_text("area_side = 1e300\n")
    (tmp / "tiny_dt.toml").write_text("dt = 1e-300\n")
    shipped = ROOT / "rl" / "policies" / "han-matd3-calibrated-v1.pt"
    (tmp / "trunc.pt").write_bytes(shipped.read_bytes()[:1000])
    (tmp / "garbage.pt").write_text("garbage\n")
    blob = torch.load(shipped, weights_only=True)
    blob["actor"]["enc.q"] = torch.full_like(blob["actor"]["enc.q"], float("nan"))
    torch.save(blob, tmp / "nan.pt")
    run = tmp / "runs" / "han-matd3_uavopt-v1_calibrated-v1_seed0"
    run.mkdir(parents=True)
    torch.save({"not": "a checkpoint"}, run / "policy.pt")
    (run / "checkpoint.pt").write_bytes(b"\x00garbage")


def _snapshot(tmp: Path) -> dict[str, bytes]:
    return {str(p.relative_to(tmp)): p.read_bytes() for p in tmp.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad")
    _prepare(tmp)
    return tmp


@pytest.mark.parametrize("line,fragment", CASES, ids=[c[0] for c in CASES])
def test_bad_input_gets_one_line_and_exit_2(prepared, capsys, monkeypatch, line, fragment):
    from uavopt.cli import main

    monkeypatch.chdir(prepared)  # a command that went on would write here: caught below
    before = _snapshot(prepared)
    argv = shlex.split(line.format(tmp=prepared))
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2, err
    lines = err.strip().splitlines()
    assert lines and "Traceback" not in err, err
    assert len(lines) == 1 or all("%|" in x or x.startswith("\r") for x in lines[:-1]), err
    assert "error:" in lines[-1] and fragment in lines[-1], lines[-1]
    assert _snapshot(prepared) == before  # nothing finished was touched


def test_quick_with_an_explicit_horizon_says_what_it_runs(tmp_path, capsys):
    """``--quick --horizon 2``: 2 slots, and the first line does not claim quick's 30."""
    from uavopt.cli import main

    main(["compare", "--quick", "--horizon", "2", "--seeds", "0", "--methods", "all-local",
          "--out", str(tmp_path)])  # fmt: skip
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith("compare on calibrated-v1: 2 slots, seeds 0; all-local"), first
    assert "30 slots" not in first and "short horizon" not in first, first
    assert "--horizon, --seeds, --methods as given" in first, first


def test_quick_alone_says_everything_it_changes():
    import argparse

    from solvers.compare_cli import _quick_note

    given = {"--horizon": False, "--seeds": False, "--methods": False}
    note = _quick_note(argparse.Namespace(quick=True), given, ["kmeans", "nsga2"])
    assert note == " (--quick: 30 slots, seeds 0-1, no planner, a small NSGA-II)"
    given["--horizon"] = True
    note = _quick_note(argparse.Namespace(quick=True), given, ["kmeans"])
    assert note == " (--quick: seeds 0-1, no planner; --horizon as given)"


def test_reproduce_finds_its_training_outputs_from_any_folder(tmp_path, monkeypatch):
    from rl.reproduce_cli import RL_OUTPUTS, _rl_outputs

    monkeypatch.chdir(tmp_path)  # not the repository root
    found = _rl_outputs(None)
    assert found == ROOT / RL_OUTPUTS and found.is_dir() and any(found.iterdir())
    assert _rl_outputs(str(found)) == found  # an explicit folder is taken as given


def test_reproduce_without_its_training_outputs_asks_for_them(tmp_path, monkeypatch, capsys):
    import rl.reproduce_cli
    from uavopt.cli import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(rl.reproduce_cli, "RL_OUTPUTS", "no/such/folder")
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--quick"])
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and len(err.splitlines()) == 1, err
    assert "--rl-outputs: the committed training outputs (no/such/folder" in err, err
    assert "give --rl-outputs FOLDER" in err and not (tmp_path / "results").exists()


def render() -> str:
    """The Markdown of docs/bad_input.md, messages as :data:`CASES` expect."""
    head = [
        "# Bad input and what uavopt answers",
        "",
        "Every row is a case of `tests/test_bad_input.py`, which checks that the",
        "command exits with status 2 and one line on stderr containing the fragment,",
        "without a traceback and without touching files written before. Rendered from",
        "the test's own lists by `python tests/test_bad_input.py`.",
        "",
        "| command line | the message names |",
        "|---|---|",
    ]
    rows = [
        f"| `uavopt {line.replace('{tmp}', 'DIR')}` | `{fragment}` |" for line, fragment in CASES
    ]
    note = [
        "",
        "`DIR` holds a file `afile`, a folder `adir` and a folder `x.toml`, TOML files",
        "with a syntax error, an unknown key, a negative `n_mt`, `base = [1]`,",
        "`area_side = 1e300` (`huge.toml`) and `dt = 1e-300` (`tiny_dt.toml`), a binary",
        "`binary.toml`, a policy file cut short (`trunc.pt`), a text file (`garbage.pt`),",
        "a policy whose tensor `enc.q` is NaN (`nan.pt`) and a run folder whose",
        "`checkpoint.pt` is garbage.",
        "",
        "Numeric flags share their parsing (`uavopt.clitools`): a time limit",
        "(`--time-limit`) is a finite number > 0, a tolerance (`--gap`) a finite number",
        ">= 0, a count of iterations, generations, slots or nodes an integer >= 1;",
        "`nan`, `inf` and negative values are refused by every command alike. A",
        "comma list (`--methods`, `--references`, the values of `--param`) names each",
        "item once, and an empty `--out`, `--json`, `--scenario`, `--policy` or",
        "`--rl-outputs` is refused rather than read as the current folder.",
        "",
        "## Inputs with a meaning",
        "",
        "| command line | what it does |",
        "|---|---|",
    ]
    meanings = [f"| `uavopt {line}` | {what} |" for line, what in MEANINGS]
    elsewhere = [
        "",
        "## Cases that need a process, a signal or a broken file",
        "",
        "These run in their own test files, each named here.",
        "",
        "| input | what uavopt does | test |",
        "|---|---|---|",
    ] + [f"| {what} | {answer} | `{test}` |" for what, answer, test in ELSEWHERE]
    return "\n".join(head + rows + note + meanings + elsewhere) + "\n"


#: inputs whose tests need a subprocess, a signal, a full disk or a file written
#: badly beforehand: (the input, the answer, the test that checks it)
ELSEWHERE = [
    ("`--out` on a full disk (ENOSPC)", "one line naming the file, exit 2",
     "tests/test_io.py::test_a_full_disk_is_one_line_naming_the_file_and_exit_2"),
    ("a file size limit reached while writing", "one line naming the file, exit 2",
     "tests/test_io.py::test_a_file_size_limit_in_a_real_process_is_one_line_and_exit_2"),
    ("`uavopt sweep --backend ray --address 127.0.0.1:1`", "one line, exit 2, no retries",
     "tests/test_interrupts.py::test_a_ray_address_where_nothing_answers_is_one_line"),
    ("`uavopt sweep ... \\| head -1`", "stops printing, still writes its CSVs and figure",
     "tests/test_interrupts.py::test_a_closed_pipe_still_writes_the_sweeps_files"),
    ("an empty, truncated or mistyped `OUT/episodes/.../seed_0.json`",
     "named in one line, moved to `.corrupt`, recomputed",
     "tests/test_cache.py::test_a_corrupt_episode_file_is_named_moved_aside_and_recomputed"),
    ("a corrupt sweep `jobs/*.json`", "named in one line, moved to `.corrupt`, recomputed",
     "tests/test_cache.py::test_a_corrupt_sweep_job_is_named_moved_aside_and_recomputed"),
    ("Ctrl-C during an MPC episode of `uavopt compare`",
     "exit 130 within a second; only finished episodes stored",
     "tests/test_interrupts.py::test_sigint_during_an_mpc_episode_of_compare"),
    ("Ctrl-C during `uavopt solve --method mpc`", "exit 130 within a second",
     "tests/test_interrupts.py::test_sigint_during_uavopt_solve_mpc"),
    ("Ctrl-C during `uavopt sweep` (local workers)", "exit 130, the workers stopped",
     "tests/test_interrupts.py::test_sigint_during_a_local_sweep_stops_its_workers"),
    ("Ctrl-C during `uavopt sweep --backend ray`", "exit 130, tasks cancelled, Ray shut down",
     "tests/test_interrupts.py::test_sigint_during_a_ray_sweep_cancels_and_shuts_down"),
    ("Ctrl-C during `uavopt train`", "exit 130, a checkpoint that resumes",
     "tests/test_interrupts.py::test_sigint_during_train_keeps_a_valid_checkpoint_that_resumes"),
]  # fmt: skip


@pytest.mark.parametrize("test", [t for _, _, t in ELSEWHERE])
def test_every_case_tested_elsewhere_names_a_test_that_exists(test):
    import importlib

    path, name = test.split("::")
    module = importlib.import_module(path.removesuffix(".py").replace("/", "."))
    assert callable(getattr(module, name, None)), f"{test} does not exist"


def test_the_documented_table_is_current():
    assert len(CASES) >= 30
    assert DOC.read_text() == render(), "run: python tests/test_bad_input.py"


if __name__ == "__main__":
    DOC.write_text(render())
    print(f"wrote {DOC}", file=sys.stderr)
