"""Errors raised on every rank alike.

In a decomposed run every rank makes the same collective calls in the same order. Work that
only some ranks can fail (a rank's own particles' fields, allocating its share of the arrays,
compiling, writing a file) must therefore end in a collective that tells every rank how it
went: a rank raising alone would leave the others waiting at their next collective for ever.
Both helpers below run a rank's part, then exchange one small message (the result, or the
error's type and text) and raise on every rank when any rank failed.
"""

from __future__ import annotations

import builtins
import pickle

__all__ = ["gathered", "on_every_rank"]


def _told(err):
    """What the other ranks learn of ``err`` (None: no error): the exception itself where it
    pickles, so that every rank raises the same type (code catching it takes the same branch
    everywhere), else its type's name and message."""
    if err is None:
        return None
    try:
        return ("object", pickle.dumps(err), type(err).__name__, str(err))
    except Exception:
        return ("text", None, type(err).__name__, str(err))


def _rebuilt(told, message=None):
    """The exception a rank raises for another rank's ``told`` error (its type where it is a
    builtin or unpickles, else RuntimeError), with ``message`` in place of its own where given."""
    how, data, name, text = told
    kind = None
    if how == "object":
        try:
            other = pickle.loads(data)
        except Exception:
            other = None
        if isinstance(other, BaseException):
            if message is None:
                return other
            kind = type(other)
    if kind is None:
        kind = getattr(builtins, name, None)
    if isinstance(kind, type) and issubclass(kind, Exception):
        try:
            return kind(text if message is None else message)
        except Exception:  # a constructor of other arguments
            pass
    return RuntimeError(f"{name}: {text if message is None else message}")


def gathered(comm, work):
    """Every rank's ``work()`` result, gathered in rank order (one ``allgather``); an error on
    any rank is raised on every rank: the lowest failing rank's, as it was raised there."""
    try:
        out, err = work(), None
    except Exception as e:  # re-raised below, on every rank
        out, err = None, e
    told = comm.allgather((out, _told(err)))
    failed = [t[1] for t in told if t[1] is not None]
    if failed:
        first = failed[0]
        if err is not None and (type(err).__name__, str(err)) == (first[2], first[3]):
            raised = err
        else:
            raised = _rebuilt(first)
        try:
            raised._raised_on_every_rank = True  # an enclosing on_every_rank passes it on as it is
        except AttributeError:
            pass
        raise raised
    return [t[0] for t in told]


def on_every_rank(comm, work, what: str):
    """``work()``'s result on this rank, once every rank of ``comm`` has done its part (one
    ``allgather`` of a flag or an error). When any rank failed, every rank raises the lowest
    failing rank's error, of its type, as ``"<what>: rank r of n: <its message>"`` (``"<what>:
    <its message>"`` where every rank failed alike), so that the ranks stop alike and say where
    it went wrong (the failing rank chains its original
    exception). ``what`` names the work, e.g. ``"Simulation: allocating the rank's state"``."""
    try:
        out, err = work(), None
    except Exception as e:  # re-raised below, on every rank
        out, err = None, e
    told = comm.allgather(_told(err))
    if err is not None and getattr(err, "_raised_on_every_rank", False) and None not in told:
        raise err  # every rank raised it already, naming where it went wrong
    alike = None not in told and len({(t[2], t[3]) for t in told}) == 1  # (then no rank is singled out)
    for rank, t in enumerate(told):
        if t is not None:
            message = f"{what}: {t[3]}" if alike else f"{what}: rank {rank} of {len(told)}: {t[3]}"
            raised = _rebuilt(t, message)
            if err is not None and rank == comm.Get_rank():
                raise raised from err
            raise raised
    return out
