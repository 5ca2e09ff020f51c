"""`warpmpm run cantilever-damped` as a script: `python examples/cantilever_damped.py [options]` (see --help)."""

import sys

from warpmpm.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["run", "cantilever-damped", *sys.argv[1:]]))
