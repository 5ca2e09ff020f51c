"""The granular example's pile (examples/contact_granular.py: spheres dropped into a box with
friction walls, Coulomb μ = 0.3 between grains), smaller and shorter: the exchange's
work and friction and the ledger's balance. Run from the checkout's root with PYTHONPATH at it."""
import sys

sys.path.insert(0, "examples")
import contact_granular  # noqa: E402

grains, cells, duration = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
out, _ = contact_granular.pile(grains=grains, cells=cells, duration=duration, device="cpu", frames=1)
print({k: (round(v, 6) if isinstance(v, float) else v) for k, v in out.items()})
