"""Checkpoints: a Simulation's full state in one ``.npz`` file, and its restoration.

A checkpoint holds what :meth:`warpmpm.Simulation.state_dict` returns: both particle
position buffers and which one is current, velocities, volumes, stresses, internal
variables, the step count, the energy ledger's per-step history and its device-side
running sums, with contact the contact force on each field every step (so that a
resumed run's ``contact_forces()`` covers the whole run), and with contact or friction walls
the nodes the last step corrected (so that the particles' contact flags, and output written
right after a restore, are those of the step saved). Restoring it into a Simulation
freshly built from the same scene and :class:`~warpmpm.SolverConfig` and continuing gives
bit-for-bit the results of never stopping, on the same device (the CPU's kernels are deterministic; on CUDA the float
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

import hashlib
import json
import os
import tokenize
import zipfile
import zlib

import numpy as np

__all__ = ["save_checkpoint", "load_checkpoint", "read_checkpoint", "read_checkpoint_on", "checkpoint_file", "load_state",
           "FORMAT_VERSION"]

#: version of the checkpoint layout, stored in every file
FORMAT_VERSION = 1

# key of the optional run options (a JSON text) that a caller stores beside the state
_OPTIONS_KEY = "run_options"
# sha256 of every other entry: numpy reads an uncompressed member without checking the zip's
# CRC unless it reads to the member's end, so damaged bytes inside an array could load silently
_CHECKSUM_KEY = "checksum"


def _checksum(state: dict) -> str:
    digest = hashlib.sha256()
    for key in sorted(k for k in state if k != _CHECKSUM_KEY):
        value = np.asarray(state[key])
        digest.update(key.encode())
        digest.update(str(value.dtype).encode() + str(value.shape).encode())
        digest.update(np.ascontiguousarray(value).tobytes())
    return digest.hexdigest()


_FINITE_KEYS = ("x0", "x1", "v", "mass", "volume", "stress")  # a finished step leaves them finite


def save_checkpoint(sim, path, options: dict | None = None) -> str:
    """Write ``sim``'s state to ``path`` (``.npz``; the suffix is added when missing).

    ``options``: a JSON-serialisable dict stored with the state (the command line keeps the
    options that built the scene there, so that a resume with other options is refused);
    :func:`read_checkpoint` gives it back. Returns the path written."""
    path = os.fspath(path)
    if not path.endswith(".npz"):
        path += ".npz"
    state = sim.state_dict(root=0)  # a decomposed run: gathered on rank 0 only, which writes it
    # a state no restore would accept (a failed step's NaN) is refused before anything is
    # written, on every rank of a decomposed run alike, so none goes on alone
    problem = None
    if state is not None:
        for key in _FINITE_KEYS + (("contact_forces",) if "contact_forces" in state else ()):
            bad = int(np.count_nonzero(~np.isfinite(state[key])))
            if bad:
                problem = (f"its {key!r} holds {bad} NaN or Inf values (a failed step's); restore the last good "
                           f"state (RunConfig.last_good) or an earlier checkpoint and save that")
                break
    if getattr(sim, "comm", None) is not None:
        problem = sim.comm.bcast(problem, root=0)
    if problem is not None:
        raise ValueError(f"save_checkpoint: nothing written to {path!r}, the state cannot be restored: {problem}")
    failed = None
    if state is not None:
        try:  # the folder too is made by the rank that writes: another rank's failing would leave rank 0 waiting
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
            _write(path, state, len(sim.bodies), options)
        except Exception as e:
            failed = e
    if getattr(sim, "comm", None) is not None:
        # the other ranks return only once rank 0's file is in place (a load_checkpoint right
        # after reads it on every rank), and stop with rank 0's error if it could not be written
        outcome = None if failed is None else (isinstance(failed, OSError), f"{type(failed).__name__}: {failed}")
        outcome = sim.comm.bcast(outcome, root=0)
        if outcome is not None and failed is None:
            os_error, message = outcome
            failed = (OSError if os_error else RuntimeError)(f"save_checkpoint: rank 0 could not write {path!r}: "
                                                             f"{message}")
    if failed is not None:
        raise failed
    return path


def _write(path: str, state: dict, n_bodies: int, options: dict | None) -> None:
    state["format_version"] = np.int64(FORMAT_VERSION)
    state["n_bodies"] = np.int64(n_bodies)
    if options is not None:
        state[_OPTIONS_KEY] = np.str_(json.dumps(options, sort_keys=True, allow_nan=False))
    state[_CHECKSUM_KEY] = np.str_(_checksum(state))
    tmp = path + ".tmp.npz"
    np.savez(tmp, **state)
    os.replace(tmp, path)  # never leave a half-written checkpoint under the real name


def _bad(path: str, what: str) -> ValueError:
    return ValueError(f"{path!r} is not a readable warpmpm checkpoint: {what}")


def checkpoint_file(path) -> str:
    """The file a checkpoint ``path`` names: ``path`` itself, or ``path.npz`` where that is a
    file and ``path`` is none (a folder of that name, such as the command line's output folder,
    aside): :func:`save_checkpoint` adds the suffix, so the name it was given finds the file."""
    path = os.fspath(path)
    if not os.path.isfile(path) and not path.endswith(".npz") and os.path.isfile(path + ".npz"):
        path += ".npz"
    return path


def read_checkpoint(path) -> tuple[dict, dict | None]:
    """The state arrays and the stored options (None when the file has none) of the
    checkpoint at ``path``, checked without a Simulation; a ``path`` without the ``.npz`` that
    :func:`save_checkpoint` adds finds ``path.npz``.

    Nothing is ever unpickled. Raises ``FileNotFoundError`` for a missing file, ``TypeError``
    for a path that is not one, and ``ValueError`` naming the file and what is wrong for
    anything else: a folder, an empty, truncated or corrupted file, a file of another kind
    (a ``.npy`` array, a pickle, text), another format version, missing entries, object
    arrays, or values no run can have (a negative step count, a parity other than 0 or 1,
    non-finite positions or contact forces, negative masses or volumes)."""
    state, options, _ = _read_checkpoint(path)
    return state, options


def _read_checkpoint(path) -> tuple[dict, dict | None, str]:
    """:func:`read_checkpoint`, and the file's checksum."""
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"checkpoint path must be a file path, got {path!r} ({type(path).__name__})")
    path = checkpoint_file(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no checkpoint at {path!r}")
    if os.path.isdir(path):
        raise _bad(path, "it is a folder, not a file")
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError as e:
        raise _bad(path, f"it cannot be read ({e.strerror or e})") from None
    # np.load guesses a file's kind and takes anything unknown for a pickle: name the kind here
    if not head:
        raise _bad(path, "the file is empty")
    if head.startswith(b"\x93NUMPY"):
        raise _bad(path, "it holds a single numpy array (.npy), not the arrays of a checkpoint (.npz)")
    if head.startswith(b"\x80"):
        raise _bad(path, "it is a Python pickle, which is never loaded (a checkpoint is an .npz of numeric arrays)")
    if not head.startswith(b"PK"):
        raise _bad(path, f"it is not an .npz archive (a checkpoint is a zip of numpy arrays; the file starts "
                         f"with {head!r})")
    try:
        with np.load(path, allow_pickle=False) as f:
            state = {k: f[k] for k in f.files}
    except EOFError:
        raise _bad(path, "the file is empty or ends early (truncated)") from None
    except (zipfile.BadZipFile, zlib.error, NotImplementedError, RuntimeError) as e:
        # zipfile takes a damaged member header's flags, version or method for a feature it lacks
        # (NotImplementedError: encryption, patched data, another compression) or for an
        # encrypted member (RuntimeError)
        raise _bad(path, f"the file is damaged or not an .npz archive ({e})") from None
    except tokenize.TokenError:
        # numpy tokenizes each member's header before it parses it: a damaged header can end
        # the tokenizer early, which is neither a ValueError nor an OSError
        raise _bad(path, "the header of one of its arrays is damaged") from None
    except ValueError as e:
        if "pickle" in str(e) or "Object arrays" in str(e):
            raise _bad(path, "it holds pickled Python objects, which are never loaded (a checkpoint holds only "
                             "numeric arrays)") from None
        raise _bad(path, f"numpy cannot read it ({e})") from None
    except (OSError, KeyError) as e:
        raise _bad(path, f"it cannot be read ({e})") from None
    if "format_version" not in state:
        raise _bad(path, "it has no format_version entry (it was not written by save_checkpoint)")
    saved = dict(state)  # as written: what the checksum covers
    try:
        version = int(state.pop("format_version"))
    except (TypeError, ValueError):
        raise _bad(path, "its format_version is not an integer") from None
    if version != FORMAT_VERSION:
        raise ValueError(f"{path!r} is a warpmpm checkpoint of format {version}, this warpmpm reads format "
                         f"{FORMAT_VERSION}")
    options = None
    if _OPTIONS_KEY in state:
        try:
            options = json.loads(str(state.pop(_OPTIONS_KEY)))
        except ValueError as e:
            raise _bad(path, f"its {_OPTIONS_KEY} entry is not valid JSON ({e})") from None
        if not isinstance(options, dict):
            raise _bad(path, f"its {_OPTIONS_KEY} entry is not a JSON object")
    _check_values(path, state)
    # last, so that a value no run can have is named above; anything else damaged ends here
    if _CHECKSUM_KEY not in saved:
        raise _bad(path, f"it has no {_CHECKSUM_KEY} entry (it was not written by save_checkpoint)")
    if str(saved[_CHECKSUM_KEY]) != _checksum(saved):
        raise _bad(path, "its contents do not match their checksum (the file is damaged or was altered)")
    return state, options, str(state.pop(_CHECKSUM_KEY))


def _check_values(path: str, state: dict) -> None:
    for key in ("n_bodies", "steps", "parity", "x0", "x1", "v", "mass", "volume", "stress"):
        if key not in state:
            raise _bad(path, f"it lacks the entry {key!r}")
    for key, value in state.items():
        if value.dtype.kind not in "iufbU":
            raise _bad(path, f"its entry {key!r} has dtype {value.dtype}, not numbers")
    for key in ("n_bodies", "steps", "parity"):
        if state[key].shape != () or state[key].dtype.kind not in "iu":
            raise _bad(path, f"its entry {key!r} must be one integer, got shape {state[key].shape} "
                             f"and dtype {state[key].dtype}")
    if int(state["n_bodies"]) < 1:
        raise _bad(path, f"n_bodies is {int(state['n_bodies'])}, a scene has at least one body")
    if int(state["steps"]) < 0:
        raise _bad(path, f"its step count is {int(state['steps'])} (< 0)")
    if int(state["parity"]) not in (0, 1):
        raise _bad(path, f"its parity (the current position buffer) is {int(state['parity'])}, not 0 or 1")
    # the contact-force history is read back as it is (a resumed run's contact_forces() covers the
    # steps before the restore): a non-finite row there would pass into every later report
    finite = _FINITE_KEYS + (("contact_forces",) if "contact_forces" in state else ())
    for key in finite:
        value = state[key]
        if value.dtype.kind != "f":
            raise _bad(path, f"its entry {key!r} has dtype {value.dtype}, not floating point")
        bad = ~np.isfinite(value)
        if np.any(bad):
            raise _bad(path, f"its entry {key!r} holds {int(bad.sum())} NaN or Inf values (a finished step writes "
                             f"none: the state was saved after a failure, or the file was damaged or altered); resume "
                             f"from an earlier checkpoint or run the scene again")
    if "contact_flag" in state:
        flag = state["contact_flag"]
        if flag.dtype.kind not in "iu" or np.any((flag != 0) & (flag != 1)):
            raise _bad(path, "its entry 'contact_flag' (a node's contact flag) must hold integers 0 or 1 (the file "
                             "was damaged or altered); resume from an earlier checkpoint or run the scene again")
    for key in ("mass", "volume"):
        if np.any(state[key] < 0):
            raise _bad(path, f"its entry {key!r} holds negative values (the smallest is {state[key].min()!r})")


def load_checkpoint(sim, path):
    """Restore the checkpoint at ``path`` into ``sim`` (built from the same scene); returns ``sim``.

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` when the file is not a
    readable warpmpm checkpoint (see :func:`read_checkpoint`) or does not fit the scene of
    ``sim``."""
    state, _ = read_checkpoint_on(getattr(sim, "comm", None), path, "load_checkpoint")
    return load_state(sim, state, os.fspath(path))


def read_checkpoint_on(comm, path, what: str = "read_checkpoint") -> tuple[dict, dict | None]:
    """:func:`read_checkpoint` on every rank of ``comm`` (None: one process): one rank failing
    to read stops them all alike, and the ranks must have read the same file (a node-local copy
    of another run's is refused, naming each rank's step) before anything is restored."""
    if comm is None:
        return read_checkpoint(path)
    from .collective import on_every_rank

    def read():
        state, options, checksum = _read_checkpoint(path)
        return state, options, (int(state["steps"]), checksum)

    state, options, mine = on_every_rank(comm, read, f"{what}({os.fspath(path)!r})")
    every = comm.allgather(mine)
    if any(e != every[0] for e in every):
        steps = ", ".join(f"rank {r}: step {e[0]}" for r, e in enumerate(every))
        raise ValueError(f"{what}({os.fspath(path)!r}): the ranks read different files ({steps}): give every "
                         f"rank the same file (a shared file system, or a copy of the file on each node)")
    return state, options


def load_state(sim, state: dict, path: str = "the checkpoint"):
    """Restore the state of :func:`read_checkpoint` into ``sim``; returns ``sim``."""
    state = dict(state)
    n_bodies = int(state.pop("n_bodies"))
    if n_bodies != len(sim.bodies):
        raise ValueError(f"checkpoint {path!r} holds {n_bodies} bodies, the scene has {len(sim.bodies)}")
    return sim.load_state_dict(state)
