"""``python -m warpmpm``: the ``warpmpm`` command line (:mod:`warpmpm.cli`).

With no arguments it runs the default example (the cantilever's first bending mode against
Timoshenko beam theory) and leaves its picture at ``warpmpm-out/cantilever/cantilever.png``.
"""

from .cli import main

if __name__ == "__main__":
    raise SystemExit(main())
