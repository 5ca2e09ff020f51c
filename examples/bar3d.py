"""`warpmpm run bar` as a script: `python examples/bar3d.py [options]` (see --help)."""

import sys

from warpmpm.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["run", "bar", *sys.argv[1:]]))
