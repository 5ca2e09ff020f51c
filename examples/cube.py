"""`warpmpm run cube` as a script: `python examples/cube.py [options]` (see --help)."""

import sys

from warpmpm.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["run", "cube", *sys.argv[1:]]))
