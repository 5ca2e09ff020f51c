"""Multi-body contact with friction, and friction walls.

The algorithm is that of Bardenhagen, Brackbill and Sulsky, "The material-point method for
granular materials" (CMAME 2000), with the normals of Bardenhagen, Guilkey, Roessig et al.,
"An improved contact algorithm for the material point method and application to stress
propagation in granular material" (CMES 2001).

Per-body velocity fields
    With contact on, each body (or each contact group, :attr:`Contact.groups`) scatters its
    mass, momentum and internal force to its own grid field b, and each field solves its own
    node velocities v⁰_b = p_b / m_b (Eq. 6) and v¹_b = v⁰_b + a_b Δt (Eqs. 10-11). At a node
    where two or more fields have mass, the centre-of-mass velocity is
    v_cm = Σ_b m_b v_b / Σ_b m_b, what a single shared field would give there.

Loads
    A load (:mod:`warpmpm.loads`) acts on one body, so its node forces f_ext,b go into that
    body's field alone, shared among the nodes where that field has mass, and the field's node
    update adds them: a_b = (f_b + f_ext,b)/m_b + g. The exchange on v¹ then corrects velocities
    that already carry every load, and v_cm is the velocity the summed forces of all fields
    give a shared node. A body held by another at rest therefore feels impulses J_b = m_b δ_b
    that cancel its loads and weight: the recorded contact force (impulse / Δt) is the reaction.
    The loads' work is booked with the velocities the gather uses, ``w_ext`` =
    Σ_b f_ext,b·½(v⁰_b + v¹_b) Δt (v⁰_b uncorrected, v¹_b corrected), so the balance and Eq. 34
    hold with loads as without.

Normals
    The normal at a node is that of the field with the most mass there: n = g_h / |g_h|,
    g_h = Σ_p∈h m_p ∇S_vp the mass gradient scattered with the shape function's gradients (as in
    the 2000 paper). ∇S_vp is taken at the particle, so g_h = −∇m_h with respect to the node
    position: it points out of the body, and n is the heaviest body's outward normal; every
    other body's is −n. The heaviest field's gradient is the best resolved at the node
    (most of its stencil is filled), while a body that reaches the node with a corner or edge
    has a gradient tilted by it: a block sliding on a larger body would otherwise meet its own
    leading edge's tilted normal at every step and be braked as if by a lip (the choice NairnMPM
    calls "max volume" for the same reason, against the 2001 paper's average of the two
    gradients). With two fields the two normals are exactly opposite, which is what makes the
    exchange conserve momentum to round-off. With the quadratic B-spline and uGIMP and the
    touch test, the pair's fronts (:func:`warpmpm.stages.contact.make_contact_reach`) also
    choose the normal where the gradient is not that of the face they touch by: where they
    overlap along a coordinate axis by 0.45 of a cell less than along n (0.09 where the lighter
    field has under a tenth of the heavier's mass), the axis is the normal, except on the nodes
    of a roller or fixed face. These stencils reach nodes a cell inside the heaviest body, where
    its gradient is that of its nearest free face: without this, a block on a base was held by
    its own front face and did not slide. Both normals are still exactly opposite. (The linear
    hat's stencil reaches only the cells around a node: a body is there only from the cells
    next to it.)

Detection and laws
    Body b approaches the others at the node when w_b·n_b > 0, w_b = v_b − v_cm. Then, with
    w_n = w_b·n_b and w_t = w_b − w_n n_b:

    * ``no_slip``: δ_b = −w_b (the body takes v_cm, as a shared field would give while the
      bodies press together);
    * ``frictionless``: δ_b = −w_n n_b (the tangential velocity is kept);
    * ``coulomb`` (the stick/slip split of the 2000 paper): the normal correction as above and
      the tangential one δ_t = −w_t where μ w_n ≥ |w_t| (stick), else
      δ_t = −μ w_n w_t / |w_t| (slip, the friction impulse μ times the normal one).

    A separating body (w_b·n_b ≤ 0) keeps its velocity: contact carries no tension. Where more
    than two fields meet, each body's law is that of its pair with the heaviest other field at
    the node, and the mean impulse Σ_b m_b δ_b / Σ_b m_b is taken back from every body so that
    the node's momentum is kept (with two fields it is zero to round-off). Components that a
    boundary prescribes are left alone.

Order in a step
    The exchange runs on v⁰ right after the velocity solve (so that USF's and USAVG's strain
    increments from v⁰ see it) and on v¹ right after the node update (so that x¹, the
    particle velocities and the strain increments from v¹ or ṽ see it): the same two stages in
    USF, USL, MUSL and USAVG (:func:`warpmpm.plan.with_contact`). The node update starts from
    the corrected v⁰; the gather's FLIP increment is measured from the uncorrected v⁰ = p/m,
    Δv_b = v¹_b − v⁰_b, so the particles receive both corrections and the total momentum
    Σ_p m_p v_p changes only by the external forces.

Energy
    The corrections are impulses on the grid, J_b = m_b δ_b at a node, booked like the boundary
    reactions: their work on the step's mean node velocity v̄_b = ½(v⁰_b + v¹_b), with v⁰_b the
    uncorrected p_b/m_b and v¹_b the corrected end velocity (the two the gather uses), goes to
    ``contact_work`` (``wall_work`` for walls), and both enter the ledger's external work W.
    Why this velocity and not the kinetic-energy change at the instant of each correction
    (m δ·(v + δ/2)): while two bodies press on each other, each node update lets the internal
    forces push the surface nodes into the other body and the exchange takes that back; the
    instantaneous energy changes of those two halves are O(m (aΔt)²) each step and do not
    cancel, although no energy leaves the bodies (the internal forces' work, measured with the
    same v̄, gives it back). With v̄ both are measured on the same velocity, and
    ΔKE_grid = Σ f·v̄ Δt + W holds exactly with contact: the gather's Eq. 34 column still equals
    ΔKE_grid − W.

    Friction (``contact_friction``, ``wall_friction``) is the negated work of the slip part of
    the impulses (Coulomb slip; a sticking exchange, like the normal one, is an inelastic
    exchange and stays in the rest). With two fields the slip impulses are opposite, so it is
    −Σ_b J_slip,b·(v̄_b − v̄_cm): the friction force against the sliding velocity, ≥ 0 but where a
    slip turns round within a step (parts in 10⁶ of the total in the oblique-impact test). The
    rest of the contact's work, ``contact_work`` + ``contact_friction``, is the inelastic normal
    (and sticking) exchange: negative in the head-on collisions of the tests, though not of one
    sign in general (below).

    What the paper's identities become, per field b (fields share nothing but the exchange):
    the ledger's grid kinetic energies are those of the velocities the gather uses,
    KE⁰_grid = Σ_b ½ m_b |p_b/m_b|², KE¹_grid = Σ_b ½ m_b |v¹_b|² after the exchange, and
    ``grid_dv2`` = Σ_b ½ m_b |v¹_b − v⁰_b|². The interpolation error (Eq. 18) then equals
    Eq. 24 exactly, field by field, because each field's scatter and gather are transposes of
    each other (Σ_p∈b m_p v⁰_p·Δv_p = Σ_v p_b·Δv_b). The algorithm error (Eq. 19) with
    W = w_ext + w_bc + contact work is −Σ f·v̄ Δt − ΔSE, the paper's form, so the balance
    kinetic + strain = E₀ + Σ W + Σ ΔE_error closes to round-off with contact on, the
    impulses' work in ``contact_work``. (The tangent-stiffness forms, Eqs. 42-51, assume that
    the node velocity change is the internal and external forces' alone, m Δv = (f + f_ext) Δt;
    with the exchange they differ from Eq. 19 by the impulses' terms J·Δv, and for USF and
    USAVG, whose strain increments take the corrected v⁰, by ½Σσ:(Δε(v⁰) − Δε(v⁰_c))V.)

    What this measure leaves open. An impulse that acts during the step is given the step's
    mean velocity; another convention (the corrections of v⁰ at their instant, those of v¹ and
    the internal forces on ½(v⁰_c + v¹)) closes as exactly and gives the same friction for a
    sliding block, but in impacts it moves energy between ``contact_work`` and the error. The
    one here gives the smaller error for the default scheme (MUSL): two spheres colliding
    head-on lose 0.10 E₀ to contact work against a total error of −0.08 E₀ at 7 cells a radius
    (the other: +0.03 and −0.21), the error falling with refinement; with USF at coarse
    resolution the other is the smaller. In an impact the exchange's sharp velocity jump also
    loses energy in the transfer to the particles, booked as interpolation error (Eq. 24), and
    at a wall or contact that vibrates the normal impulses' work can be positive, so the rest
    of the work (``contact_work`` + ``contact_friction``) has no sign.

    The split of the total error into interpolation (Eq. 18) and algorithm (Eq. 19) errors
    stays exact but loses its size in a sustained contact: each step the particles' velocities
    near the contact, re-projected, carry an approach that the correction of v⁰ removes, and
    since the gather's Δv is measured from the uncorrected v⁰ (so that the particles receive
    it), ½Σ m|Δv|² carries that correction every step. The two terms then grow together and
    cancel (cumulatively about ±4 E₀ in the sphere collision at 5-7 cells a radius), while their
    sum, the total error, stays at the figures above. Measuring the gather's Δv from v⁰_c
    instead is no way out: with FLIP increments the particles would never lose the approach
    velocity that the correction of v⁰ removes at the nodes (tried: the particles of the two
    spheres keep ±v₀ through the impact).

Friction walls
    :class:`FrictionWall` is a rigid obstacle at rest: a grid face, or an axis-aligned plane of
    nodes inside the domain, the body on one side. At the nodes of the plane and beyond it the
    same Coulomb law applies against a body of infinite mass, v_cm = 0, with the wall's normal:
    the approaching normal velocity is removed and the tangential one reduced by μ times it.
    With contact the walls correct each field before the exchange and again after it (the
    exchange can turn a field back into the wall at nodes two bodies share there). Its work
    and friction are booked in ``wall_work`` and ``wall_friction``.

Off by default: a scene without :class:`Contact` and walls allocates and launches nothing of
this, and its results are those of the single field bit for bit.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Literal, Mapping, Sequence

import numpy as np

from . import stages as S
from .boundaries import GridBoundary
from .checks import finite, real
from .geometry import Points, particles_per_cell

__all__ = ["Contact", "ContactLaw", "FrictionWall", "LAWS", "ContactSetup"]

LAWS = ("no_slip", "frictionless", "coulomb")
NO_SLIP, FRICTIONLESS, COULOMB = range(3)


def _mu(value, name: str) -> float:
    v = real(value, name)
    if not math.isfinite(v) or v < 0.0:
        raise ValueError(f"{name} must be a finite friction coefficient >= 0, got {v!r}")
    return v


@dataclass(frozen=True)
class ContactLaw:
    """The law between two bodies in contact.

    Attributes:
        kind: ``"no_slip"`` (they move together while pressed together), ``"frictionless"``
            (free tangential sliding) or ``"coulomb"`` (friction coefficient ``mu``).
        mu: Coulomb friction coefficient (dimensionless, ≥ 0); only for ``"coulomb"``.
    """

    kind: Literal["no_slip", "frictionless", "coulomb"] = "frictionless"
    mu: float = 0.0

    def __post_init__(self):
        if isinstance(self.kind, str):  # case-insensitive, as the scheme and transfer names
            object.__setattr__(self, "kind", self.kind.lower())
        if self.kind not in LAWS:
            raise ValueError(f"ContactLaw.kind {self.kind!r} is unknown: choose one of {', '.join(LAWS)}")
        mu = _mu(self.mu, "ContactLaw.mu")
        if mu > 0.0 and self.kind != "coulomb":
            raise ValueError(f"ContactLaw.mu={mu:g} applies to kind 'coulomb' only, not {self.kind!r}: "
                             f"use ContactLaw('coulomb', mu={mu:g}) or leave mu at 0")
        object.__setattr__(self, "mu", mu)

    @property
    def code(self) -> int:
        return LAWS.index(self.kind)


def _law(value, name: str) -> ContactLaw:
    if isinstance(value, ContactLaw):
        return value
    if isinstance(value, str):
        value = value.lower()
        if value not in LAWS:
            raise ValueError(f"{name} {value!r} is unknown: choose one of {', '.join(LAWS)} "
                             f"(or a ContactLaw('coulomb', mu=...))")
        return ContactLaw(value)
    raise TypeError(f"{name} must be a law name ({', '.join(LAWS)}) or a ContactLaw, got {type(value).__name__}")


@dataclass(frozen=True)
class Contact:
    """Multi-body contact: one velocity field per body (or per group), and a law between them.

    Args:
        law: the law of every pair (a name of :data:`LAWS` or a :class:`ContactLaw`).
        mu: friction coefficient when ``law`` is ``"coulomb"`` given by name (≥ 0).
        pairs: laws of particular pairs, ``{(name_a, name_b): law}``, by body name (or group
            name, see ``groups``); the other pairs take ``law``.
        groups: bodies that share one field and so stick together as today,
            ``{"group name": ["body", ...]}``; a body in no group has a field of its own.
            There must be at least two fields.
        touch: whether the exchange acts only where two bodies touch: at the nodes where their
            particles' undeformed domains overlap along the node's normal and the axes it leans
            on (every axis with the quadratic B-spline and uGIMP) (True, the default;
            :func:`warpmpm.stages.contact.make_contact_reach`). False
            acts at every node both fields reach, as Bardenhagen's algorithm does: bodies then
            meet up to a cell apart (a cushion of a cell in an impact), and a body resting on
            another under MUSL creeps up off it.

    Pass it as ``Simulation(..., contact=Contact(...))``.
    """

    law: ContactLaw | str = "frictionless"
    mu: float = 0.0
    pairs: Mapping = field(default_factory=dict)
    groups: Mapping | None = None
    touch: bool = True

    def __post_init__(self):
        if not isinstance(self.touch, (bool, np.bool_)):
            raise TypeError(f"Contact.touch must be True or False, got {self.touch!r}")
        object.__setattr__(self, "touch", bool(self.touch))
        mu = _mu(self.mu, "Contact.mu")
        if isinstance(self.law, str):  # case-insensitive, as the scheme and transfer names
            object.__setattr__(self, "law", self.law.lower())
        if isinstance(self.law, str) and self.law == "coulomb":
            law = ContactLaw("coulomb", mu)
        else:
            if mu > 0.0:
                raise ValueError(f"Contact.mu={mu:g} applies to law 'coulomb' only, not {self.law!r}: "
                                 f"use Contact(law='coulomb', mu={mu:g})")
            law = _law(self.law, "Contact.law")
        object.__setattr__(self, "law", law)
        if not isinstance(self.pairs, Mapping):
            raise TypeError(f"Contact.pairs must be a dict {{(name_a, name_b): law}}, got {type(self.pairs).__name__}")
        pairs = {}
        for key, value in self.pairs.items():
            if not (isinstance(key, tuple) and len(key) == 2 and all(isinstance(k, str) for k in key)):
                raise TypeError(f"Contact.pairs keys must be (name_a, name_b) tuples of names, got {key!r}")
            if key[0] == key[1]:
                raise ValueError(f"Contact.pairs {key!r}: a body has no contact with itself (a group's bodies "
                                 f"share one field)")
            law = _law(value, f"Contact.pairs[{key!r}]")
            if key[::-1] in pairs and pairs[key[::-1]] != law:
                # a pair has one law: the later entry would silently win
                raise ValueError(f"Contact.pairs gives {key!r} and {key[::-1]!r} different laws "
                                 f"({law.kind} and {pairs[key[::-1]].kind}): give the pair once")
            pairs[key] = law
        object.__setattr__(self, "pairs", pairs)
        if self.groups is not None and not isinstance(self.groups, Mapping):
            raise TypeError(f"Contact.groups must be a dict {{group name: [body names]}}, got "
                            f"{type(self.groups).__name__}")

    def setup(self, bodies) -> "ContactSetup":
        """The fields and law tables for these bodies (errors name the offending entry)."""
        names = [b.name for b in bodies]
        if len(set(names)) != len(names):
            raise ValueError(f"contact needs distinct body names (Body(name=...)), got {names}")
        field_of = [-1] * len(bodies)
        field_names: list[str] = []
        for group, members in (self.groups or {}).items():
            if isinstance(members, str) or not isinstance(members, Sequence) or not members:
                raise ValueError(f"Contact.groups[{group!r}] must be a non-empty list of body names, got {members!r}")
            for m in members:
                if m not in names:
                    raise ValueError(f"Contact.groups[{group!r}] names body {m!r}, which is not in the scene "
                                     f"(bodies: {', '.join(names)})")
                if field_of[names.index(m)] == len(field_names):
                    raise ValueError(f"Contact.groups[{group!r}] names body {m!r} twice")
                if field_of[names.index(m)] >= 0:
                    raise ValueError(f"Contact.groups: body {m!r} is in two groups")
                field_of[names.index(m)] = len(field_names)
            outside = [n for n in names if n == str(group) and n not in members]
            if outside:
                # fields are named by group or body name: pairs and contact_forces() would be ambiguous
                raise ValueError(f"Contact.groups: the group name {group!r} is also the name of a body outside it; "
                                 f"rename the group or the body")
            field_names.append(str(group))
        for i, name in enumerate(names):
            if field_of[i] < 0:
                field_of[i] = len(field_names)
                field_names.append(name)
        if len(field_names) < 2:
            raise ValueError(f"Contact needs at least two bodies (or groups) with a field each, got "
                             f"{len(field_names)} ({', '.join(field_names)}): with one body there is nothing to "
                             f"contact; leave contact=None")
        F = len(field_names)
        kind = np.full((F, F), self.law.code, dtype=np.int32)
        mu = np.full((F, F), self.law.mu, dtype=np.float64)
        for (a, b), law in self.pairs.items():
            for n in (a, b):
                if n not in field_names:
                    raise ValueError(f"Contact.pairs names {n!r}, which is no body or group with a field of its own "
                                     f"(fields: {', '.join(field_names)})")
            i, j = field_names.index(a), field_names.index(b)
            kind[i, j] = kind[j, i] = law.code
            mu[i, j] = mu[j, i] = law.mu
        return ContactSetup(tuple(field_names), tuple(field_of), kind, mu, self.touch)

    def describe(self) -> str:
        groups = "" if not self.groups else f", groups={ {k: list(v) for k, v in self.groups.items()} }"
        pairs = "".join(f", {a}-{b}: {law.kind} {law.mu:g}" for (a, b), law in sorted(self.pairs.items()))
        # named either way: a checkpoint of the one detection is refused by a scene of the other
        return f"{self.law.kind} mu={self.law.mu:g}{pairs}{groups}, touch={self.touch}"


@dataclass(frozen=True)
class ContactSetup:
    """A scene's resolved contact: ``fields`` the field names, ``field_of`` each body's field,
    ``kind`` and ``mu`` (fields × fields) the law codes (index in :data:`LAWS`) and friction
    coefficients, ``touch`` whether the exchange acts only where bodies touch."""

    fields: tuple
    field_of: tuple
    kind: np.ndarray
    mu: np.ndarray
    touch: bool = True

    @property
    def n_fields(self) -> int:
        return len(self.fields)


# how near the plane (in cells) a particle's domain counts as reaching it: the round-off of
# positions sampled on the plane, not a distance the wall acts across
REACH_TOLERANCE = 1e-3


def particle_half_widths(body, cell_size: float) -> tuple:
    """Half the extent of ``body``'s particles' undeformed domains along x, y, z (length): a
    lattice body's spacing over two (its ``ppc`` may differ by axis); (−1, −1, −1) for
    :class:`~warpmpm.geometry.Points`, whose kernels take the cube root of each particle's volume."""
    if isinstance(body.shape, Points):
        return (-1.0, -1.0, -1.0)
    return tuple(0.5 * cell_size / float(k) for k in particles_per_cell(body.ppc))


class FrictionWall(GridBoundary):
    """A rigid wall at rest with Coulomb friction: a grid face, or an axis-aligned plane of
    nodes inside the domain with the bodies on one side of it.

    Args:
        face: a grid face (``"x-"``, ..., ``"z+"``); the bodies lie inside the grid. Leave the
            face free in the :class:`~warpmpm.Grid` (the wall replaces a fixed or roller face).
        mu: friction coefficient (≥ 0; 0 is a frictionless wall that bodies can leave).
        axis, at, side: instead of ``face``, the plane x_axis = ``at`` (length; on a node plane
            of the grid) with the bodies on its ``side`` (``"+"``: at larger coordinates).

    The wall acts where a body reaches it: at the plane's nodes under the stencil of a particle
    whose undeformed domain (its lattice spacing; the cube root of its volume m_p / ρ for
    :class:`~warpmpm.geometry.Points`) touches or crosses the plane by the end of the step at its
    velocity (to a thousandth of a cell), and at the
    nodes beyond those (the wall's side, ghost layers included). There it removes the node
    velocity's component into the wall and, by the Coulomb law, up to μ times that from the
    tangential velocity (:mod:`warpmpm.contact`); a node moving away is left alone. A body
    within a cell of the plane that has not reached it is left free: acting on every node
    a body's stencils reach would hold it up to a cell off the wall and keep its upward swings,
    a creep up off the wall. Its work goes to the ledger's ``wall_work``, the frictional part to
    ``wall_friction``.
    """

    def __init__(self, face: str | None = None, mu: float = 0.0, *, axis: str | None = None,
                 at: float | None = None, side: str | None = None):
        self.mu = _mu(mu, "FrictionWall.mu")
        if face is not None:
            if axis is not None or at is not None or side is not None:
                raise ValueError("FrictionWall: give either face=... or axis=, at=, side=, not both")
            if face not in ("x-", "x+", "y-", "y+", "z-", "z+"):
                raise ValueError(f"FrictionWall.face {face!r} is unknown: one of x-, x+, y-, y+, z-, z+")
            self.axis = "xyz".index(face[0])
            self.side = "+" if face[1] == "-" else "-"  # the bodies lie inside
            self.face, self.at = face, None
        else:
            if axis not in ("x", "y", "z"):
                raise ValueError(f"FrictionWall.axis must be 'x', 'y' or 'z' (or give face=...), got {axis!r}")
            if side not in ("+", "-"):
                raise ValueError(f"FrictionWall.side must be '+' or '-' (the side the bodies are on), got {side!r}")
            self.axis, self.side, self.face = "xyz".index(axis), side, None
            self.at = finite(at, "FrictionWall.at")  # NaN or Inf would only fail later, in the node index
        self.layer = None  # set by bind()

    def describe(self) -> str:
        where = f"face {self.face}" if self.face else f"{'xyz'[self.axis]} = {self.at:g}, bodies on {self.side}"
        return f"FrictionWall({where}, mu={self.mu:g})"

    def bind(self, model) -> None:
        """The wall's node layer on the padded grid, and its slab (the layer and the layers
        beyond it)."""
        grid, pad = model.grid, model.pad
        n = int(grid.nodes[self.axis])
        if self.face is not None:
            plane = 0 if self.face[1] == "-" else n - 1
            if grid.boundaries.get(self.face) is not None and getattr(grid.boundaries[self.face], "kind", "free") != "free":
                raise ValueError(f"FrictionWall(face={self.face!r}): the grid's face {self.face} is also "
                                 f"{grid.boundaries[self.face].kind}; leave it free where the wall stands")
        else:
            if grid.periodic[self.axis]:
                # the wall stands on one side only: bodies coming round through the periodic
                # faces would enter the obstacle from behind, where nothing holds them
                raise ValueError(f"FrictionWall(axis={'xyz'[self.axis]!r}, at={self.at:g}): the grid is periodic "
                                 f"along {'xyz'[self.axis]}, and a wall across a periodic axis holds bodies on one side "
                                 f"only (they come round through the periodic faces to its other side): make the "
                                 f"{'xyz'[self.axis]} faces non-periodic for a wall across {'xyz'[self.axis]}")
            u = (self.at - grid.origin[self.axis]) / grid.cell_size
            plane = int(round(u))
            if abs(u - plane) > 1e-9 * max(1.0, abs(u)) or not 0 <= plane < n:
                raise ValueError(f"FrictionWall: the plane {'xyz'[self.axis]} = {self.at:g} must be a node plane of "
                                 f"the grid (origin {grid.origin[self.axis]:g} + k × {grid.cell_size:g}, "
                                 f"k = 0..{n - 1})")
            self._check_side(model)
        self.layer = plane + pad
        nodes = model.nodes[self.axis]
        if self.side == "+":
            self.start, self.count = 0, self.layer + 1
        else:
            self.start, self.count = self.layer, nodes - self.layer
        self.normal = [0.0, 0.0, 0.0]  # from the bodies into the wall
        self.normal[self.axis] = -1.0 if self.side == "+" else 1.0

    def _check_side(self, model) -> None:
        """Refuse a body with particles beyond the plane: the wall acts on every node from the
        plane on, so it would hold those particles inside the obstacle."""
        a = self.axis
        if any(smp is None for smp in model.samples):
            # a rank of a decomposed run, before it takes its particles: the whole scene's extent
            # (the ranks' shared scan), so that every rank decides alike
            lo, hi = float(model.scan.x_lo[a]), float(model.scan.x_hi[a])
            if (lo < self.at) if self.side == "+" else (hi > self.at):
                raise ValueError(f"{self.describe()}: particles lie beyond the wall ({'xyz'[a]} from {lo:g} to "
                                 f"{hi:g}, the wall at {self.at:g}): move the bodies to the {self.side} side, or set "
                                 f"side={'-' if self.side == '+' else '+'!r} if they belong there")
            return
        for body, smp in zip(model.bodies, model.samples):
            x = np.asarray(smp["x"])[:, a]
            beyond = np.flatnonzero(x < self.at if self.side == "+" else x > self.at)
            if beyond.size:
                raise ValueError(f"{self.describe()}: {beyond.size} of the {len(x)} particles of body "
                                 f"{body.name!r} lie beyond the wall ({'xyz'[a]} {'<' if self.side == '+' else '>'} "
                                 f"{self.at:g}), the first at {'xyz'[a]} = {x[beyond[0]]:g}: move the body to the "
                                 f"{self.side} side, or set side={'-' if self.side == '+' else '+'!r} if it belongs there")

    def after_scatter(self, plan, grid_m, grid_a, grid_b=None):
        """After the mass scatter: where field ``plan.field``'s particles reach the plane, at the
        positions the step's velocities come from (summed over the ranks: a particle on one
        rank reaches the nodes its neighbour owns)."""
        if grid_m is None:
            return  # a scatter of momentum or force alone (MUSL's re-map, the loads): the same positions
        state, model, P = plan.state, plan.model, plan.P
        reach = state.wall_reach_fields[model.walls.index(self)][plan.field]
        plan.memset(reach, "clear where the bodies reach the wall")
        kernel = S.make_wall_reach(P, model.shape, periodic=tuple(model.grid.periodic))
        tolerance = P.scalar(REACH_TOLERANCE * model.grid.cell_size)
        for (_, _, start, count, particles, f), body in zip(plan.for_each_body(), model.bodies):
            if f == plan.field:
                plan.launch(kernel, count, [start, particles, plan.fields[f]["grid"], reach.flatten(), self.axis,
                                            P.scalar(1.0 if self.side == "+" else -1.0),
                                            P.scalar(self.plane_at(model)),
                                            P.vec3(*particle_half_widths(body, model.grid.cell_size)),
                                            P.scalar(1.0 / body.density), tolerance, state.dt, self.layer],
                            f"where body {body.name!r} reaches {self.describe()}")
        if plan.exchange is not None:
            plan.host(functools.partial(plan.exchange.sum_to_owners, [reach]), "halo_sum",
                      "ghost nodes' wall reach to their owners (MPI)")
            # and back: a rank that owns nodes beyond the plane may hold the plane's as ghosts
            plan.host(functools.partial(plan.exchange.copy_to_ghosts, [reach]), "halo_copy",
                      "owners' wall reach to their ghosts (MPI)")

    def plane_at(self, model) -> float:
        """The plane's coordinate along :attr:`axis` (length)."""
        grid = model.grid
        return float(grid.origin[self.axis] + (self.layer - model.pad) * grid.cell_size)

    def after_velocity(self, plan, grid_v):
        level = {"grid_velocity": 0, "grid_update": 1, "remap": 2}.get(plan.current.split("(")[0])
        if level is None:
            return
        self.correct(plan, level)

    def correct(self, plan, level: int) -> None:
        """The wall's correction of field ``plan.field``'s v⁰ (``level`` 0) or v¹ (1): in the
        velocity solve's hooks, and again after the contact exchange, which can turn a field's
        velocity back into the wall at nodes the bodies share on it."""
        fld = plan.fields[plan.field]
        P = plan.P
        state = plan.state
        # the slab's layers within the state's box (the whole grid, or a rank's box), in the
        # box's node indices
        lo, hi = state.box[self.axis]
        first, last = max(self.start, lo), min(self.start + self.count, hi)
        if last <= first:
            return  # a rank whose box the wall's slab misses
        dims = list(state.dims)
        dims[self.axis] = last - first
        kernel = S.make_wall(P, level=level, has_bc=state.bc_mask is not None)
        reach = state.wall_reach_fields[plan.model.walls.index(self)][plan.field]
        layer = self.layer - lo if lo <= self.layer < hi else -1
        plan.launch(kernel, tuple(dims),
                    [fld["nodes"], fld["dv0"], fld["dvw"], fld["dvwt"], state.contact_flag, reach, self.axis,
                     first - lo, layer, P.vec3(*self.normal), P.scalar(self.mu), plan.m_tiny],
                    f"friction wall: Coulomb μ={self.mu:g} on {'v⁰' if level == 0 else 'v¹'}")
