"""ParaView output of a decomposed run without gathering: each rank writes its own particles as
one piece (``.vtp``), rank 0 writes the ``.pvtp`` that makes the pieces of a step one dataset,
and a ``.pvd`` lists the steps in time (ParaView opens the ``.pvd`` as one time series).

Files, under ``directory``: ``name/name_<step>_<rank>.vtp`` (a piece), ``name/name_<step>.pvtp``,
``name.pvd`` and ``name.series.json`` (each entry's step and run, for a resumed run to continue
the series without reading it). Point data (float64): ``velocity`` (length/time), ``stress`` (the Cauchy
stress, 9 components, stress units), ``mass``, ``volume``; ``id`` (int64) the particle's global
index, ``body`` (int32) its body and ``rank`` (int32) the rank that wrote it; with ``fields``,
the named output fields of :mod:`warpmpm.fields` too (``von_mises``, ``displacement``, ...),
each rank computing them on its own particles. In one process the same files come out with one
piece a step. :func:`warpmpm.io.read_pvd` reads the ``.pvd`` back, a step as one dataset.
"""

from __future__ import annotations

import os
from xml.sax.saxutils import quoteattr

import numpy as np

from .collective import gathered

__all__ = ["PieceWriter"]

_VTK_TYPES = {np.dtype(np.float64): "Float64", np.dtype(np.int64): "Int64", np.dtype(np.int32): "Int32"}


class PieceWriter:
    """Writes a :class:`~warpmpm.simulation.Simulation`'s particles, one piece a rank a step.

    ``write()`` is a collective in a decomposed run (every rank calls it at the same step);
    it returns the step's ``.pvtp`` path (on every rank). ``paths`` (time, pvtp path) so far.

    ``fields``: names of output fields (:data:`warpmpm.fields.FIELDS`, ``internal:NAME``) to add
    to every piece, in the scene's ``units`` (labels only). Fields that refer to the start
    (``displacement``, ``volume_ratio``) use the bodies' initial particles: a rank re-samples
    those of its particles (one pass over the scene's slabs when particles it has not written
    before arrive) and keeps them, three positions and a volume each. The names must be the same
    on every rank, so that the pieces of a step carry the same arrays.

    With ``resume`` (a run resumed from a checkpoint into the folder of the run that wrote it),
    the entries an existing ``name.pvd`` lists that the run continues stay in the series (those
    of its ``lineage`` before the simulation's current step, see :func:`warpmpm.io.write_pvd`;
    ``.vtp`` frames of a run in one process among them), and the others (at or after the current
    step, from a run that went further before it was resumed, or of another run) are dropped from
    it and their files removed; the new steps' files take their place. Without it the series
    starts anew: the files of the entries an existing ``name.pvd`` lists are removed. Either way
    ``name.series.json`` beside the ``.pvd`` records each entry's step and run. Both are written
    whole at the first ``write()`` and then grow by one entry a step (its cost does not grow with
    the series), each a valid file after every step: a run stopped between two steps leaves a
    ``.pvd`` that lists every step written so far.
    """

    def __init__(self, sim, directory, name: str = "particles", fields=None, units=None, resume: bool = False,
                 lineage=None):
        from .io import _lineage, _pvd_file, _series_index_file

        self.sim, self.name = sim, name
        self.directory = os.fspath(directory)
        self.folder = os.path.join(self.directory, name)
        self.fields = list(fields or ())
        self.units = units
        self.lineage = _lineage(lineage)
        self._initial = None
        def make_folder():
            if sim.rank == 0:
                os.makedirs(self.folder, exist_ok=True)

        # the folder exists before any rank writes into it, and a rank 0 that cannot make it
        # stops every rank with its error (none waits in a collective the others never reach)
        self._on_every_rank(make_folder)
        self._entries = self._earlier_steps(resume)  # (rank 0) what the series index records
        self._pvd, self._index = _pvd_file(self.directory, name), _series_index_file(self.directory, name)
        self.paths: list[tuple[float, str]] = [(e.time, os.path.join(self.directory, e.rel)) for e in self._entries]

    def _earlier_steps(self, resume: bool) -> list:
        """The entries of an existing series to keep: with ``resume`` those the run continues,
        else none. Read on rank 0 and known on every rank; the files of the entries not kept are
        removed (a step written again gets all of its pieces anew, and one never written again
        would otherwise lie in the folder, unlisted)."""
        from .io import _continue_series, _remove_entries

        sim = self.sim

        def read():
            if sim.rank != 0:
                return None
            kept, dropped = _continue_series(self.directory, self.name, resume, sim.steps, sim.time, self.lineage)
            _remove_entries(self.directory, self.name, dropped, keep={e.rel for e in kept})
            return kept

        if sim.comm is None:
            return read()
        return gathered(sim.comm, read)[0]

    def _local(self) -> dict[str, np.ndarray]:
        sim = self.sim
        px = sim._particles_x
        if px is not None:
            f = px.local_fields()
            ids = px.gid
            ranges = sim.state.particles.ranges  # this rank's particles, body by body
        else:
            p = sim.particles()
            f = {k: p[k] for k in ("x", "v", "stress", "mass", "volume")}
            ids = np.arange(len(p["x"]), dtype=np.int64)
            ranges = sim.body_ranges
        n = len(ids)
        body = np.concatenate([np.full(c, b, dtype=np.int32) for b, (_, c) in enumerate(ranges)] or
                              [np.zeros(0, dtype=np.int32)])[:n]
        out = {"points": f["x"].astype(np.float64).reshape(n, 3),
               "velocity": f["v"].astype(np.float64).reshape(n, 3),
               "stress": f["stress"].astype(np.float64).reshape(n, 9),
               "mass": f["mass"].astype(np.float64), "volume": f["volume"].astype(np.float64),
               "id": ids.astype(np.int64), "body": body, "rank": np.full(n, sim.rank, dtype=np.int32)}
        if self.fields:
            frame = self._frame(f, ids, body, ranges)
            for key in self.fields:
                out[key] = frame.field(key)
        return out

    def _initial_of(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The initial positions (k, 3) (length) and volumes (k,) (length³) of the particles
        ``ids`` (global indices). Those of the particles this rank has written before are kept
        (sorted by index); newcomers are fetched in one pass over the scene's slabs, evaluating
        the bodies' fields on them only, so that a rank never holds the whole scene's."""
        model = self.sim.model
        if model.own is None:  # one process: the model holds every body's particles, in order
            if self._initial is None:
                self._initial = (np.arange(model.n_particles, dtype=np.int64),
                                 np.concatenate([s["x"] for s in model.samples]),
                                 np.concatenate([s["volume"] for s in model.samples]))
            return self._initial[1][ids], self._initial[2][ids]
        known, x0, vol0 = self._initial or (np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0))
        new = np.setdiff1d(np.asarray(ids, dtype=np.int64), known)
        if len(new):
            got_ids, got_x, got_vol = [known], [x0], [vol0]
            start = 0
            for b, (body, count) in enumerate(zip(model.bodies, model.counts)):
                mine = new[(new >= start) & (new < start + count)] - start
                index = model.slab_index[b] if model.slab_index is not None else None
                if len(mine) and index is not None:  # a lattice body: only the slabs holding them
                    lattice, firsts = index
                    for j in np.unique(np.searchsorted(firsts, mine, side="right") - 1):
                        grid, inside = lattice.mask(*lattice.planes_of(int(j)))
                        x = grid[inside]
                        rows = mine[(mine >= firsts[j]) & (mine < firsts[j] + len(x))] - firsts[j]
                        smp = body.sample_at(x[rows], np.full(len(rows), lattice.volume), int(firsts[j]))
                        got_ids.append(rows + firsts[j] + start)
                        got_x.append(smp["x"])
                        got_vol.append(smp["volume"])
                elif len(mine):
                    for first, x, vol in body.slabs(model.grid.cell_size, model.grid.origin):
                        rows = mine[(mine >= first) & (mine < first + len(x))] - first
                        if len(rows):
                            smp = body.sample_at(x[rows], vol[rows], first)
                            got_ids.append(rows + first + start)
                            got_x.append(smp["x"])
                            got_vol.append(smp["volume"])
                start += count
            known, x0, vol0 = (np.concatenate(a) for a in (got_ids, got_x, got_vol))
            order = np.argsort(known, kind="stable")
            known, x0, vol0 = known[order], x0[order], vol0[order]
            self._initial = (known, x0, vol0)
        at = np.searchsorted(known, ids)
        return x0[at], vol0[at]

    def _frame(self, f: dict, ids: np.ndarray, body: np.ndarray, ranges):
        """A :class:`~warpmpm.io.Frame` of this rank's particles, for the output fields."""
        from .fields import SI
        from .io import BodyInfo, Frame, _Shared

        sim = self.sim
        px = sim._particles_x
        x0, vol0 = self._initial_of(ids)
        n = len(ids)
        bodies = [BodyInfo(b.name, b.material, b.density, slice(start, start + count),
                           tuple(getattr(b.material, "internal_names", ()) or ()))
                  for b, (start, count) in zip(sim.bodies, ranges)]
        shared = _Shared(mass=f["mass"].astype(np.float64), body=body, x_initial=x0, volume_initial=vol0,
                         bodies=bodies, bounds=(np.asarray(sim.grid.lower, float), np.asarray(sim.grid.upper, float)),
                         units=self.units or SI,
                         faces={k: (bc if isinstance(bc, str) else bc.kind) for k, bc in sim.grid.boundaries.items()})
        internal = [px.local_internal(b) if px is not None else sim.internal(b) for b in range(len(sim.bodies))]
        error = None
        if sim.config.particle_error:
            error = (f["energy_0"].astype(np.float64) + f["energy_1"].astype(np.float64) if px is not None
                     else sim.particle_energy_error())
        contact = None
        if "contact" in self.fields:  # (every rank writes the same fields: the node flags' collective)
            contact = sim._local_contact_flags() if px is not None else sim.contact_flags()
        return Frame(step=sim.steps, time=sim.time, x=f["x"].reshape(n, 3), v=f["v"].reshape(n, 3),
                     volume=f["volume"], stress=f["stress"].reshape(n, 3, 3), internal=internal, shared=shared,
                     energy_error=error, contact=contact)

    def write(self) -> str:
        """Write this step's pieces and (rank 0) its ``.pvtp`` and the ``.pvd`` so far."""
        sim = self.sim
        data = self._local()
        stem = f"{self.name}_{sim.steps:07d}"
        time = sim.time
        # every piece is on disk before the index names it; a write that fails on one rank
        # (a full disk, a permission) is raised on every rank
        self._on_every_rank(lambda: _write_vtp(os.path.join(self.folder, f"{stem}_{sim.rank}.vtp"), data))
        path = os.path.join(self.folder, stem + ".pvtp")

        def write_index():
            if sim.rank == 0:
                from .io import _Entry, _stat

                _write_pvtp(path, data, [f"{stem}_{r}.vtp" for r in range(sim.size)])
                self._add_entry(_Entry(float(time), os.path.relpath(path, self.directory), int(sim.steps),
                                       self.lineage[-1][0], _stat(path)))

        self._on_every_rank(write_index)
        self.paths.append((time, path))
        return path

    def _add_entry(self, entry) -> None:
        """List ``entry`` in the ``.pvd`` and the series index (rank 0). Each file is written whole
        at the first entry (it drops those of the series not kept) and then grows by one entry a
        step, whatever the number before."""
        from .io import _pvd_line, _series_index_item

        self._entries.append(entry)
        self._pvd.add(_pvd_line(entry), lambda: [_pvd_line(e) for e in self._entries])
        self._index.add(_series_index_item(entry), lambda: [_series_index_item(e) for e in self._entries])

    def _on_every_rank(self, work) -> None:
        if self.sim.comm is None:
            work()
        else:
            gathered(self.sim.comm, work)


def _write_vtp(path: str, data: dict) -> None:
    """One piece: the points as vertices and their point arrays (an empty piece keeps every
    array, with no values, so that the index's arrays are in every piece)."""
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray

    n = len(data["points"])
    poly = vtk.vtkPolyData()
    points = vtk.vtkPoints()
    points.SetData(numpy_to_vtk(np.ascontiguousarray(data["points"]), deep=True))
    poly.SetPoints(points)
    verts = vtk.vtkCellArray()  # one vertex a point: offsets 0..n, connectivity 0..n-1
    verts.SetData(numpy_to_vtkIdTypeArray(np.arange(n + 1, dtype=np.int64), deep=True),
                  numpy_to_vtkIdTypeArray(np.arange(n, dtype=np.int64), deep=True))
    poly.SetVerts(verts)
    for key, value in data.items():
        if key == "points":
            continue
        arr = numpy_to_vtk(np.ascontiguousarray(value), deep=True)
        arr.SetName(key)
        if value.ndim == 2:
            arr.SetNumberOfComponents(value.shape[1])
        poly.GetPointData().AddArray(arr)
    writer = vtk.vtkXMLPolyDataWriter()
    writer.SetFileName(path)
    writer.SetInputData(poly)
    writer.SetDataModeToBinary()
    if not writer.Write():
        raise OSError(f"could not write {path!r}")


def _write_pvtp(path: str, data: dict, pieces: list[str]) -> None:
    """The index of one step's pieces: their point arrays' names, types and components."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="PPolyData" version="0.1" byte_order="LittleEndian">',
             '  <PPolyData GhostLevel="0">', "    <PPointData>"]
    for key, value in data.items():
        if key == "points":
            continue
        comps = 1 if value.ndim == 1 else value.shape[1]
        lines.append(f'      <PDataArray type="{_VTK_TYPES[value.dtype]}" Name="{key}" NumberOfComponents="{comps}"/>')
    lines += ["    </PPointData>", "    <PPoints>", '      <PDataArray type="Float64" NumberOfComponents="3"/>',
              "    </PPoints>"]
    lines += [f"    <Piece Source={quoteattr(p)}/>" for p in pieces]
    lines += ["  </PPolyData>", "</VTKFile>", ""]
    with open(path, "w") as fh:
        fh.write("\n".join(lines))
