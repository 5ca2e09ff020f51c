"""Pieces shared by the stability studies (not part of the package).

Every study is a script with a ``main(argv)`` that prints its measured results as a
markdown table last; ``--device`` picks the Warp device (default: CUDA when present).
"""

import sys
import time
from pathlib import Path

try:
    import warpmpm  # noqa: F401
except ImportError:  # running from a source checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from warpmpm.warp_setup import quiet_warp  # noqa: E402

# before anything initialises Warp: no banner, module-load lines or missing-driver warning
quiet_warp()

from warpmpm import SimulationError  # noqa: E402


def run_chunked(sim, steps: int, chunk: int = 100, each=None) -> tuple[str, float]:
    """Run ``steps`` steps of ``sim`` in chunks of ``chunk`` steps, so that a blow-up is
    caught within a chunk; ``each(sim)`` is called after every chunk.

    Returns (outcome, wall seconds): outcome is ``"ok"`` or the :class:`SimulationError`
    message that stopped the run (then ``sim.steps`` says when)."""
    t0 = time.perf_counter()
    try:
        while sim.steps < steps:
            sim.run(min(chunk, steps - sim.steps))
            if each is not None:
                each(sim)
    except SimulationError as e:
        return str(e), time.perf_counter() - t0
    return "ok", time.perf_counter() - t0


def short(outcome: str) -> str:
    """A table-sized account of a run's outcome."""
    if outcome == "ok":
        return "ran"
    if "non-finite" in outcome:
        return "stopped: non-finite"
    if "left the grid" in outcome:
        return "stopped: left grid"
    return "stopped: " + outcome[:30]


def markdown(head: list[str], rows: list[list]) -> str:
    """A markdown table."""
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def energy_every(sim, steps: int, every: int) -> tuple[list[float], str, int]:
    """Run ``sim`` (ledger on) ``steps`` steps, in chunks of ``every``: (E/E₀ after each chunk,
    the outcome of :func:`run_chunked`, the steps run)."""
    energies = []

    def record(sim):
        if sim.steps % every == 0:
            energies.append(sim.ledger.terms()["total"][-1] / sim.ledger.energy_initial)

    outcome, _ = run_chunked(sim, steps, chunk=every, each=record)
    return energies, outcome, sim.steps
