"""The documentation speaks of the product: no development-process words in any text
file of the repository, a README that is a front page, the README's two commands
as .ci/run runs them, tables that match the files they are built from, and paths
that exist."""

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# the words of a development diary, built from parts so that this file does not match
# itself, in either number, with or without a number after them, also inside
# identifiers such as test names
PROCESS_WORDS = re.compile(
    r"(?<![A-Za-z])(" + "sess" + r"ions?|" + "iss" + r"ues?)(?![A-Za-z])", re.IGNORECASE
)
#: legitimate uses, each a (path, the exact matched text) pair: a third-party API's
#: name, say. Keep it short; nothing needs one today.
ALLOWED: set[tuple[str, str]] = set()
README_LINES = 250
COMMANDS = [
    "pip install -e . && uavopt compare --scenario calibrated-v1 --seeds 0-2 --out results/",
    'pip install -e ".[dev]" && python -m pytest --cov=uavopt --cov=solvers --cov=rl '
    "--cov-report=term",
]


def repository_files() -> list[Path]:
    """Every file git tracks or would track (untracked files that are not ignored),
    that exists in the working tree."""
    out = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        check=True,
    ).stdout.decode()
    paths = sorted({ROOT / p for p in out.split("\0") if p})
    return [p for p in paths if p.is_file()]


def text_of(path: Path) -> str | None:
    """The file's text, or None for a binary file (a NUL byte in it)."""
    data = path.read_bytes()
    if b"\0" in data:
        return None
    return data.decode("utf-8", errors="replace")


@pytest.fixture(scope="module")
def files() -> list[Path]:
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    return repository_files()


def test_no_development_process_words_anywhere(files):
    found = []
    for path in files:
        text = text_of(path)
        if text is None:
            continue
        rel = path.relative_to(ROOT).as_posix()
        for n, line in enumerate(text.splitlines(), 1):
            for m in PROCESS_WORDS.finditer(line):
                if (rel, m.group(0)) not in ALLOWED:
                    found.append(f"{rel}:{n}: {line.strip()[:100]}")
    assert not found, "development-process words (speak of the product):\n" + "\n".join(found)


def test_the_check_catches_the_words_it_is_meant_to():
    bad = ["See sess" + "ion 12.", "iss" + "ue 31 §2", "def test_the_iss" + "ue_repro():"]
    good = ["a permission", "tissue", "missions", "issuer"]
    assert all(PROCESS_WORDS.search(s) for s in bad)
    assert not any(PROCESS_WORDS.search(s) for s in good)


def test_the_readme_is_a_front_page():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= README_LINES, f"README.md has {len(lines)} lines (at most {README_LINES})"
    first_block = []
    inside = False
    for line in lines:
        if line.startswith("```"):
            if inside:
                break
            inside = True
            continue
        if inside:
            first_block.append(line)
    assert first_block == COMMANDS, "the README must open with its two commands"
    ci = (ROOT / ".ci" / "run").read_text().replace("pip install -q ", "pip install ")
    assert COMMANDS[1] in ci, ".ci/run must run the second (pip's -q aside)"


def test_the_readme_names_every_subcommand():
    """The README's command table has one row per ``uavopt`` subcommand."""
    import shutil

    uavopt = shutil.which("uavopt") or pytest.skip("the uavopt command is not installed")
    usage = subprocess.run([uavopt, "--help"], capture_output=True, text=True, check=True).stdout
    names = re.search(r"\{([\w,-]+)\}", usage).group(1).split(",")
    readme = (ROOT / "README.md").read_text()
    assert len(names) >= 10
    assert [n for n in names if f"| `uavopt {n}` |" not in readme] == []


def test_every_table_matches_the_files_it_is_built_from(capsys):
    """README.md's and RESULTS.md's marked tables equal what
    ``benchmarks/results_tables.py`` builds from the committed outputs now."""
    from benchmarks.results_tables import main

    assert main(["--check"]) == 0, capsys.readouterr().out


PATH_IN_DOCS = re.compile(
    r"(?<![\w/.-])((?:benchmarks|docs|notebooks|tests|rl|solvers|uavopt)/[\w./*-]+)"
)


def test_every_repository_path_the_docs_name_exists():
    """A path such as ``benchmarks/rl_curves.py`` or ``benchmarks/results/compare/`` in
    a markdown file names something in the repository (a glob matches something)."""
    missing = []
    for md in [ROOT / "README.md", ROOT / "RESULTS.md", *sorted((ROOT / "docs").glob("*.md")),
               ROOT / "notebooks" / "README.md"]:  # fmt: skip
        for m in PATH_IN_DOCS.finditer(md.read_text()):
            path = m.group(1).rstrip(".,:;)")
            if re.search(r"-v\d+$", path):  # an environment id (uavopt/SemComMEC-v1)
                continue
            if not list(ROOT.glob(path.rstrip("/"))):
                missing.append(f"{md.relative_to(ROOT)}: {path}")
    assert not missing, "paths named in the docs that do not exist:\n" + "\n".join(missing)
