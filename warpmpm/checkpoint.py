"""Checkpoints: a Simulation's full state in one ``.npz`` file, and its restoration.

A checkpoint holds what :meth:`warpmpm.Simulation.state_dict` returns: both particle
position buffers and which one is current, velocities, volumes, stresses, internal
variables, the step count, the energy ledger's per-step history and its device-side
running sums. Restoring it into a Simulation freshly built from the same scene and
:class:`~warpmpm.SolverConfig` and continuing gives bit-for-bit the results of never
stopping, on the same device (the CPU's kernels are deterministic; on CUDA the float
atomics of the particle-to-grid scatter are not ordered, unless Warp's deterministic mode
is on, so there results agree to round-off only).

Example::

    sim.run(500)
    save_checkpoint(sim, "run.npz")
    ...
    sim2 = Simulation(grid, bodies, config)     # the same scene
    load_checkpoint(sim2, "run.npz").run(500)   # as if sim had run 1000 steps
"""

from __future__ import annotations

import os

import numpy as np

__all__ = ["save_checkpoint", "load_checkpoint", "FORMAT_VERSION"]

#: version of the checkpoint layout, stored in every file
FORMAT_VERSION = 1


def save_checkpoint(sim, path) -> str:
    """Write ``sim``'s state to ``path`` (``.npz``; the suffix is added when missing).

    Returns the path written."""
    path = os.fspath(path)
    if not path.endswith(".npz"):
        path += ".npz"
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    state = sim.state_dict()
    state["format_version"] = np.int64(FORMAT_VERSION)
    state["n_bodies"] = np.int64(len(sim.bodies))
    tmp = path + ".tmp.npz"
    np.savez(tmp, **state)
    os.replace(tmp, path)  # never leave a half-written checkpoint under the real name
    return path


def load_checkpoint(sim, path):
    """Restore the checkpoint at ``path`` into ``sim`` (built from the same scene); returns ``sim``.

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` when the file is not a
    warpmpm checkpoint or does not fit the scene of ``sim``."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no checkpoint at {path!r}")
    with np.load(path, allow_pickle=False) as f:
        state = {k: f[k] for k in f.files}
    version = int(state.pop("format_version", -1))
    if version != FORMAT_VERSION:
        raise ValueError(f"{path!r} is not a warpmpm checkpoint of format {FORMAT_VERSION} (found {version})")
    n_bodies = int(state.pop("n_bodies"))
    if n_bodies != len(sim.bodies):
        raise ValueError(f"checkpoint {path!r} holds {n_bodies} bodies, the scene has {len(sim.bodies)}")
    return sim.load_state_dict(state)
