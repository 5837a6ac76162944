"""``python -m rl ARGS`` = ``uavopt ARGS`` with this checkout's ``rl`` on the path."""

import sys

from uavopt.cli import main

main(sys.argv[1:])
