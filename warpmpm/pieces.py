"""ParaView output of a decomposed run without gathering: each rank writes its own particles as
one piece (``.vtp``), rank 0 writes the ``.pvtp`` that makes the pieces of a step one dataset,
and a ``.pvd`` lists the steps in time (ParaView opens the ``.pvd`` as one time series).

Files, under ``directory``: ``name/name_<step>_<rank>.vtp`` (a piece), ``name/name_<step>.pvtp``
and ``name.pvd``. Point data (float64): ``velocity`` (length/time), ``stress`` (the Cauchy
stress, 9 components, stress units), ``mass``, ``volume``; ``id`` (int64) the particle's global
index and ``rank`` (int32) the rank that wrote it. In one process the same files come out with
one piece a step.
"""

from __future__ import annotations

import os
from xml.sax.saxutils import quoteattr

import numpy as np

__all__ = ["PieceWriter"]

_VTK_TYPES = {np.dtype(np.float64): "Float64", np.dtype(np.int64): "Int64", np.dtype(np.int32): "Int32"}


class PieceWriter:
    """Writes a :class:`~warpmpm.simulation.Simulation`'s particles, one piece a rank a step.

    ``write()`` is a collective in a decomposed run (every rank calls it at the same step);
    it returns the step's ``.pvtp`` path (on every rank). ``paths`` (time, pvtp path) so far.
    """

    def __init__(self, sim, directory, name: str = "particles"):
        self.sim, self.name = sim, name
        self.directory = os.fspath(directory)
        self.folder = os.path.join(self.directory, name)
        if sim.rank == 0:
            os.makedirs(self.folder, exist_ok=True)
        if sim.comm is not None:
            sim.comm.Barrier()  # the folder exists before any rank writes into it
        self.paths: list[tuple[float, str]] = []

    def _local(self) -> dict[str, np.ndarray]:
        sim = self.sim
        px = sim._particles_x
        if px is not None:
            f = px.local_fields()
            ids = px.gid
        else:
            p = sim.particles()
            f = {k: p[k] for k in ("x", "v", "stress", "mass", "volume")}
            ids = np.arange(len(p["x"]), dtype=np.int64)
        n = len(ids)
        return {"points": f["x"].astype(np.float64).reshape(n, 3),
                "velocity": f["v"].astype(np.float64).reshape(n, 3),
                "stress": f["stress"].astype(np.float64).reshape(n, 9),
                "mass": f["mass"].astype(np.float64), "volume": f["volume"].astype(np.float64),
                "id": ids.astype(np.int64), "rank": np.full(n, sim.rank, dtype=np.int32)}

    def write(self) -> str:
        """Write this step's pieces and (rank 0) its ``.pvtp`` and the ``.pvd`` so far."""
        sim = self.sim
        data = self._local()
        stem = f"{self.name}_{sim.steps:07d}"
        _write_vtp(os.path.join(self.folder, f"{stem}_{sim.rank}.vtp"), data)
        time = sim.time
        if sim.comm is not None:
            sim.comm.Barrier()  # every piece is on disk before the index names it
        path = os.path.join(self.folder, stem + ".pvtp")
        if sim.rank == 0:
            pieces = [f"{stem}_{r}.vtp" for r in range(sim.size)]
            _write_pvtp(path, data, pieces)
        self.paths.append((time, path))
        if sim.rank == 0:
            self._write_pvd()
        return path

    def _write_pvd(self):
        lines = ['<?xml version="1.0"?>',
                 '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">', "  <Collection>"]
        for t, p in self.paths:
            rel = os.path.relpath(p, self.directory)
            lines.append(f'    <DataSet timestep={quoteattr(repr(float(t)))} group="" part="0" file={quoteattr(rel)}/>')
        lines += ["  </Collection>", "</VTKFile>", ""]
        tmp = os.path.join(self.directory, self.name + ".pvd.tmp")
        with open(tmp, "w") as fh:
            fh.write("\n".join(lines))
        os.replace(tmp, os.path.join(self.directory, self.name + ".pvd"))


def _write_vtp(path: str, data: dict) -> None:
    """One piece: the points as vertices and their point arrays (an empty piece keeps every
    array, with no values, so that the index's arrays are in every piece)."""
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk

    n = len(data["points"])
    poly = vtk.vtkPolyData()
    points = vtk.vtkPoints()
    points.SetData(numpy_to_vtk(np.ascontiguousarray(data["points"]), deep=True))
    poly.SetPoints(points)
    verts = vtk.vtkCellArray()
    for i in range(n):
        verts.InsertNextCell(1)
        verts.InsertCellPoint(i)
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
