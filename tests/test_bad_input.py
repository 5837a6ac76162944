"""The bad-input table (issue 15 §6): every subcommand, fed a bad scenario file,
flag, policy or checkpoint file, output path, answers with exit status 2 and one
line that names the input and what is allowed, never a traceback, and leaves the
files finished before unchanged.

The table is also the user documentation: ``docs/bad_input.md`` is rendered from
:data:`CASES` (``python tests/test_bad_input.py`` rewrites it; a test checks that it
is current).
"""

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "bad_input.md"

#: (command line, with {tmp} for a prepared folder; a fragment the message contains).
#: The folder holds: ``afile`` (a file), ``bad_syntax.toml``, ``bad_key.toml``,
#: ``bad_value.toml``, ``trunc.pt`` (a policy cut short), ``garbage.pt``, ``adir/``
#: and a run folder whose ``checkpoint.pt`` is garbage.
CASES: list[tuple[str, str]] = [
    ("scenario show nope", "unknown scenario 'nope'"),
    ("simulate --scenario {tmp}/bad_syntax.toml", "bad_syntax.toml"),
    ("simulate --scenario {tmp}/bad_key.toml", "n_mtt"),
    ("simulate --scenario {tmp}/bad_value.toml", "n_mt"),
    ("simulate --set n_mt=0", "n_mt"),
    ("simulate --set dt=-1", "dt"),
    ("simulate --set foo=1", "foo"),
    ("simulate --set n_mt", "--set takes KEY=VALUE"),
    ("simulate --seeds 3-1", "--seeds"),
    ("simulate --seeds a", "--seeds"),
    ("simulate --seeds 1,1", "appears twice"),
    ("simulate --seeds 0-99999999", "at most 10000 seeds"),
    ("simulate --horizon 0", "--horizon must be >= 1"),
    ("simulate --policy nope", "invalid choice: 'nope'"),
    ("simulate --out {tmp}/afile", "is a file, not a folder"),
    ("simulate --out {tmp}/afile/sub", "is a file, not a folder"),
    ("solve --method nope", "invalid choice: 'nope'"),
    ("solve --method mpc --window 0", "--window"),
    ("solve --method mpc --window 4 --replan-every 5", "--replan-every"),
    ("solve --method nsga2 --pop-size 1", "--pop-size"),
    ("solve --method kmeans --out {tmp}/afile", "is a file, not a folder"),
    ("solve-slot --slot -1", "--slot must be >= 0"),
    ("solve-slot --slot 100000", "--slot must be below the horizon"),
    ("solve-slot --time-limit 0", "--time-limit must be > 0"),
    ("solve-slot --method nope", "invalid choice: 'nope'"),
    ("solve-slot --json /proc/x.json", "cannot write in the folder"),
    ("solve-slot --json {tmp}/adir", "a folder, not a file"),
    ("train --steps 0", "--steps must be >= 1"),
    ("train --algo nope", "invalid choice: 'nope'"),
    ("train --preset nope", "invalid choice: 'nope'"),
    ("train --algo-set gamma=2", "gamma"),
    ("train --algo-set nokey=1", "nokey"),
    ("train --eval-seeds x", "--eval-seeds"),
    ("train --out {tmp}/afile --steps 10", "is a file, not a folder"),
    ("train --out {tmp}/runs --steps 10", "cannot be read"),
    ("evaluate --policy nope", "no policy 'nope'"),
    ("evaluate --policy {tmp}/trunc.pt", "not a readable"),
    ("evaluate --policy {tmp}/garbage.pt", "not a readable"),
    ("evaluate --policy /etc/passwd", "not a readable"),
    ("evaluate --policy kmeans --seeds 1,1", "appears twice"),
    ("evaluate --policy kmeans --out {tmp}/afile", "is a file, not a folder"),
    ("gap --references nope", "--references: nope unknown"),
    ("gap --policy {tmp}/garbage.pt", "not a readable"),
    ("gap --time-limit 0", "--time-limit must be > 0"),
    ("gap --node-limit 0", "--node-limit must be an integer >= 1"),
    ("gap --node-limit 5 --time-limit 2", "not both"),
    ("compare --methods nope", "--methods: nope unknown"),
    ("compare --seeds 2-1", "--seeds"),
    ("compare --out {tmp}/afile", "is a file, not a folder"),
]


def _prepare(tmp: Path) -> None:
    import torch

    (tmp / "afile").write_text("keep me\n")
    (tmp / "adir").mkdir()
    (tmp / "bad_syntax.toml").write_text("n_mt = = 3\n")
    (tmp / "bad_key.toml").write_text("n_mtt = 3\n")
    (tmp / "bad_value.toml").write_text("n_mt = -3\n")
    shipped = ROOT / "rl" / "policies" / "han-matd3-calibrated-v1.pt"
    (tmp / "trunc.pt").write_bytes(shipped.read_bytes()[:1000])
    (tmp / "garbage.pt").write_text("garbage\n")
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
def test_bad_input_gets_one_line_and_exit_2(prepared, capsys, line, fragment):
    from uavopt.cli import main

    before = _snapshot(prepared)
    argv = line.format(tmp=prepared).split()
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2, err
    lines = err.strip().splitlines()
    assert lines and "Traceback" not in err, err
    assert len(lines) == 1 or all("%|" in x or x.startswith("\r") for x in lines[:-1]), err
    assert "error:" in lines[-1] and fragment in lines[-1], lines[-1]
    assert _snapshot(prepared) == before  # nothing finished was touched


def render() -> str:
    """The Markdown table of docs/bad_input.md, messages as :data:`CASES` expect."""
    head = [
        "# Bad input and what uavopt answers",
        "",
        "Every row is a case of `tests/test_bad_input.py`, which checks that the",
        "command exits with status 2 and one line on stderr containing the fragment,",
        "without a traceback and without touching files written before. Rendered from",
        "the test's own list by `python tests/test_bad_input.py`.",
        "",
        "| command line | the message names |",
        "|---|---|",
    ]
    rows = [
        f"| `uavopt {line.replace('{tmp}', 'DIR')}` | `{fragment}` |" for line, fragment in CASES
    ]
    note = [
        "",
        "`DIR` holds a file `afile`, a folder `adir`, TOML files with a syntax error, an",
        "unknown key and a negative `n_mt`, a policy file cut short (`trunc.pt`), a text",
        "file (`garbage.pt`) and a run folder whose `checkpoint.pt` is garbage.",
    ]
    return "\n".join(head + rows + note) + "\n"


def test_the_documented_table_is_current():
    assert len(CASES) >= 30
    assert DOC.read_text() == render(), "run: python tests/test_bad_input.py"


if __name__ == "__main__":
    DOC.write_text(render())
    print(f"wrote {DOC}", file=sys.stderr)
