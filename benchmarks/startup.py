"""Start-up time of the command line: ``uavopt --help`` and each subcommand's
``--help``, and which heavy libraries each one imports (the aim: under 1 s, none
of torch, cvxpy, casadi, pymoo).

    python benchmarks/startup.py [--repeats 5]

Each command runs in a fresh interpreter (``python -m uavopt.cli``, the console
script's code); the median wall time of ``--repeats`` runs is printed beside the
heavy modules found in ``sys.modules`` at exit.
"""

import argparse
import statistics
import subprocess
import sys
import time

HEAVY = ("torch", "cvxpy", "casadi", "pymoo", "clarabel", "matplotlib")
COMMANDS = (
    [],
    ["simulate"],
    ["solve"],
    ["solve-slot"],
    ["gap"],
    ["compare"],
    ["train"],
    ["evaluate"],
    ["scenario"],
)
PROBE = (
    "import sys, runpy\n"
    "sys.argv = ['uavopt'] + sys.argv[1:] + ['--help']\n"
    "try:\n    runpy.run_module('uavopt.cli', run_name='__main__')\n"
    "except SystemExit:\n    pass\n"
    f"print('HEAVY', ' '.join(m for m in {HEAVY!r} if m in sys.modules))\n"
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    print(f"{'command':<24} {'median [s]':>10}  heavy modules imported")
    for cmd in COMMANDS:
        times, heavy = [], ""
        for _ in range(args.repeats):
            start = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", PROBE, *cmd], capture_output=True,
                                 text=True, check=True).stdout  # fmt: skip
            times.append(time.perf_counter() - start)
            heavy = out.rsplit("HEAVY", 1)[-1].strip()
        label = " ".join(["uavopt", *cmd, "--help"])
        print(f"{label:<24} {statistics.median(times):10.2f}  {heavy or '-'}")


if __name__ == "__main__":
    main()
