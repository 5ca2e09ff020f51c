"""`warpmpm run cantilever` as a script: `python examples/cantilever.py [options]` (see --help)."""

import sys

from warpmpm.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["run", "cantilever", *sys.argv[1:]]))
