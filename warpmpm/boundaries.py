"""Boundary objects: what each boundary of the grid contributes to a step.

A :class:`GridBoundary` adds launches at three points of the plan: after every scatter onto
the grid (``after_scatter``), after every node-velocity solve (``after_velocity``) and after
the gather has moved the particles (``after_gather``). The model keeps an open list of them
(:attr:`warpmpm.model.Model.boundaries`): the grid's faces give the built-ins below, and a new
kind (a friction wall, :class:`warpmpm.contact.FrictionWall`; a rigid surface) is one more class with its own kernels and its own
ledger column, not an edit of the core.

Built-ins:

* :class:`FaceConstraint` — a fixed or roller face, with its prescribed velocity: the components
  it constrains, and with a 3-node stencil the ghost layer outside the face folded onto the grid
  after each scatter and unfolded after each velocity solve (method of images,
  :mod:`warpmpm.shape`). A free face needs no object.
* :class:`PeriodicFaces` — opposite faces identified: the upper face's nodes folded onto the
  lower's and unfolded again, and positions wrapped back into the domain.

The components a boundary prescribes (:meth:`GridBoundary.constrain`) are applied by the grid
kernels themselves (:mod:`warpmpm.stages.grid`, from :attr:`~warpmpm.model.Model.constraints`),
with their reactions' work in the ledger's ``w_bc`` and ``bc_p2g`` columns: a separate pass over
the grid for them would read every node twice.
"""

from __future__ import annotations

import numpy as np

from . import stages as S
from .grid import FACES

__all__ = ["GridBoundary", "FaceConstraint", "PeriodicFaces", "boundaries_of", "node_constraints"]


class GridBoundary:
    """A boundary's part in a step. ``plan`` is the :class:`~warpmpm.plan.StepBuilder` being
    filled (``plan.launch(kernel, dim, inputs, equations)`` records a launch under the stage
    being built); grid arrays are the padded 3D ones. Every hook contributes nothing by default."""

    def constrain(self, mask: np.ndarray, velocity: np.ndarray) -> None:
        """Mark the node velocity components this boundary prescribes, on the grid's nodes
        without ghost layers: bit d of ``mask`` (int32, the grid's node counts) and component d
        of ``velocity`` (float64, node counts × 3). The grid kernels impose them after every
        velocity solve, fused into their pass over the nodes, and book the reactions' work in
        the ledger's ``w_bc`` and ``bc_p2g`` columns."""

    def after_scatter(self, plan, grid_m, grid_a, grid_b=None) -> None:
        """After a scatter: ``grid_m`` node masses (None when the scatter left them alone),
        ``grid_a`` and ``grid_b`` the scattered vector fields (momentum, force)."""

    def after_velocity(self, plan, grid_v) -> None:
        """After a node-velocity solve into ``grid_v`` (v⁰, v¹ or MUSL's ṽ)."""

    def after_gather(self, plan, x_new) -> None:
        """After the gather wrote the new positions ``x_new``."""

    def refresh_velocity(self, plan, grid_v) -> None:
        """After a later stage changed node velocities ``grid_v`` that :meth:`after_velocity`
        had already seen (the contact exchange): bring derived nodes (ghost layers, periodic
        images) up to date again. Boundaries that correct velocities themselves do nothing."""


class FaceConstraint(GridBoundary):
    """A fixed or roller face (:class:`~warpmpm.grid.BoundaryCondition`), with its prescribed
    velocity: it constrains the face's nodes and, for a 3-node stencil (``pad`` ghost layers),
    folds the ghost layer outside the face onto the grid after each scatter and unfolds it after
    each velocity solve (method of images, :mod:`warpmpm.shape`)."""

    def __init__(self, face: str, condition, pad: int, shape_name: str):
        self.face, self.condition = face, condition
        self.axis = "xyz".index(face[0])
        self.upper = face[1] == "+"
        self.components = 7 if condition.kind == "fixed" else 1 << self.axis
        self.pad = pad
        if pad and np.any(np.asarray(condition.velocity, dtype=float) != 0.0):
            raise ValueError(
                f"face {face!r} prescribes a non-zero velocity, which the shape function "
                f"{shape_name!r} cannot mirror across the face: use shape_function='linear' "
                f"for moving boundaries"
            )

    def constrain(self, mask, velocity):
        sl = [slice(None)] * 3
        sl[self.axis] = mask.shape[self.axis] - 1 if self.upper else 0
        sl = tuple(sl)
        mask[sl] |= self.components
        if self.condition.kind == "fixed":
            velocity[sl] = np.broadcast_to(np.asarray(self.condition.velocity, dtype=float), (3,))
        else:
            velocity[sl + (self.axis,)] = float(self.condition.velocity)

    @property
    def fold_masks(self) -> tuple[int, int]:
        """(lower, upper) masks of the fold kernels along :attr:`axis`: the constrained
        components on this face's side, −1 (ghosts left alone) on the other."""
        return (-1, self.components) if self.upper else (self.components, -1)

    def _masks_in(self, plan):
        """:attr:`fold_masks` for the node arrays of ``plan``'s state: a rank's box holds a
        face's ghost layer only where it reaches the grid's edge (its lower or upper end along
        the axis is the padded grid's); None when it holds neither."""
        a = self.axis
        lo, hi = plan.state.box[a]
        lo_mask, hi_mask = self.fold_masks
        lo_mask = lo_mask if lo == 0 else -1
        hi_mask = hi_mask if hi == plan.model.nodes[a] else -1
        return None if lo_mask < 0 and hi_mask < 0 else (lo_mask, hi_mask)

    def after_scatter(self, plan, grid_m, grid_a, grid_b=None):
        masks = self._masks_in(plan) if self.pad else None
        if masks is not None:
            P, nodes, a = plan.model.precision, plan.nodes, self.axis
            plane = tuple(1 if b == a else nodes[b] for b in range(3))  # a thread a line along the axis
            plan.launch(S.make_fold(P, with_mass=grid_m is not None, with_second=grid_b is not None), plane,
                        [a, nodes[a], *masks, S.fold_fields(P, grid_m, grid_a, grid_b)],
                        f"images of the ghost layer beyond {self.face} (shape.py)")

    def after_velocity(self, plan, grid_v):
        masks = self._masks_in(plan) if self.pad else None
        if masks is not None:
            P, nodes, a = plan.model.precision, plan.nodes, self.axis
            plan.launch(S.make_unfold(P), nodes, [a, nodes[a], *masks, grid_v],
                        f"ghost velocities beyond {self.face} from their images")

    refresh_velocity = after_velocity


class PeriodicFaces(GridBoundary):
    """Periodic axes (linear hat only): the upper face's nodes are images of the lower face's,
    and particles leaving through one face come back through the other."""

    def __init__(self, periodic):
        self.periodic = tuple(bool(p) for p in periodic)
        self.axes = [a for a in range(3) if self.periodic[a]]

    @staticmethod
    def _face(nodes, a):
        return tuple(1 if b == a else nodes[b] for b in range(3))

    # the node arrays' extent: a periodic axis is never split over ranks, so along it a rank's
    # box is the whole axis
    def after_scatter(self, plan, grid_m, grid_a, grid_b=None):
        P, nodes = plan.model.precision, plan.nodes
        for a in self.axes:
            plan.launch(S.make_periodic_fold(P, with_mass=grid_m is not None, with_second=grid_b is not None),
                        self._face(nodes, a), [a, nodes[a], S.fold_fields(P, grid_m, grid_a, grid_b)],
                        "periodic images onto their nodes")

    def after_velocity(self, plan, grid_v):
        P, nodes = plan.model.precision, plan.nodes
        for a in self.axes:
            plan.launch(S.make_periodic_unfold(P), self._face(nodes, a), [a, nodes[a], grid_v],
                        "periodic images' velocities")

    refresh_velocity = after_velocity

    def after_gather(self, plan, x_new):
        model = plan.model
        P, grid = model.precision, model.grid
        # the state's particles: in a decomposed run, this rank's (its arrays hold no more)
        plan.launch(S.make_wrap_positions(P, self.periodic), plan.state.particles.n,
                    [x_new, P.vec3(*grid.lower), P.vec3(*(grid.upper - grid.lower)), P.scalar(model.inv_dx),
                     P.vec3(*grid.cells)], "positions back through periodic faces")


def boundaries_of(grid, pad: int, shape_name: str) -> list[GridBoundary]:
    """The boundary objects a grid's faces make, in the order of :data:`~warpmpm.grid.FACES`,
    for a stencil with ``pad`` ghost layers. Free faces need none. Where faces meet, a component
    both prescribe must have one value (:func:`node_constraints` refuses two)."""
    out: list[GridBoundary] = [FaceConstraint(face, grid.boundaries[face], pad, shape_name) for face in FACES
                               if face in grid.boundaries and grid.boundaries[face].kind in ("fixed", "roller")]
    if any(grid.periodic):
        out.append(PeriodicFaces(grid.periodic))
    return out


def node_constraints(boundaries, nodes, pad: int, dtype=np.float64):
    """(mask, velocity) of the components the ``boundaries`` prescribe on the padded grid
    (``nodes`` without ghost layers, ``pad`` layers added; ghosts repeat the constraints of the
    face planes they lie in), or None when none prescribes any. Two boundaries may prescribe
    one component on a node alike: equal in ``dtype``, the precision the kernels impose it in."""
    mask = np.zeros(nodes, dtype=np.int32)
    vel = np.zeros(tuple(nodes) + (3,), dtype=np.float64)
    owner = np.full(tuple(nodes) + (3,), -1, dtype=np.int32)  # which boundary prescribed each component
    boundaries = list(boundaries)
    for i, bc in enumerate(boundaries):
        m = np.zeros_like(mask)
        v = np.zeros_like(vel)
        bc.constrain(m, v)
        for d in range(3):
            mine = (m & (1 << d)) != 0
            both = mine & ((mask & (1 << d)) != 0)
            clash = both & (vel[..., d].astype(dtype) != v[..., d].astype(dtype))
            if np.any(clash):
                _refuse_clash(boundaries, owner, vel, v, clash, d, i)
            owner[mine, d] = i
            vel[mine, d] = v[mine, d]
        mask |= m
    if not np.any(mask):
        return None
    if pad:
        mask = np.pad(mask, pad, mode="edge")
        vel = np.pad(vel, ((pad, pad), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    return mask, vel


def _boundary_name(bc) -> str:
    face = getattr(bc, "face", None)
    return f"face {face!r}" if isinstance(face, str) else f"boundary {type(bc).__name__}"


def _refuse_clash(boundaries, owner, vel, v, clash, d, later) -> None:
    """Two boundaries prescribe different values of component ``d`` on the nodes ``clash``: a
    ``ValueError`` naming both, the component and the values (the kernels would impose one of
    them, the later, and the other boundary's condition would silently not hold there)."""
    node = tuple(int(i) for i in np.argwhere(clash)[0])
    earlier = int(owner[node + (d,)])
    count = int(np.sum(clash & (owner[..., d] == earlier)))  # the nodes of this pair of boundaries
    a, b = _boundary_name(boundaries[earlier]), _boundary_name(boundaries[later])
    axis = "xyz"[d]
    va, vb = float(vel[node + (d,)]), float(v[node + (d,)])
    where = "nodes" if count > 1 else "node"
    raise ValueError(
        f"{a} and {b} prescribe different values of the velocity component v_{axis} on the {count} {where} "
        f"they share (an edge or corner, e.g. node {node}): v_{axis} = {va!r} on {a}, {vb!r} on {b}; make the two "
        f"agree (the same v_{axis} in both BoundaryCondition velocities), or leave v_{axis} free on one of them "
        f"(a roller prescribes only the component normal to its face; a free face none)")
