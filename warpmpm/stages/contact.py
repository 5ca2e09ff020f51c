"""Contact stages (Bardenhagen et al., CMAME 2000 and CMES 2001; :mod:`warpmpm.contact` has the
algorithm and the energy derivation): the scatter of each field's mass gradient (the normals),
the exchange between per-body fields at nodes shared by two or more, the friction wall, the
restoration of the uncorrected v⁰ for the gather, the per-step record of the contact forces and
the particles' contact flag.

Per-body fields are stacked along a leading axis: ``m`` (fields, *nodes), ``v0``, ``v1``,
``grad``, ``dv0`` (fields, *nodes) vec3, so one launch over the nodes sees every field there.
"""

import functools

import warp as wp

from .. import energy as E
from ..precision import Precision
from ..shape import ShapeFunction
from .common import (KERNEL_OPTIONS, grid_nodes_struct, grid_view_struct, node_index,
                     particles_struct, stencil_helpers, stencil_node)
from .ledger import ledger_add_func, node_bucket
from .p2g import gradient_scatter_func

__all__ = ["contact_fields_struct", "contact_fields", "make_mass_gradient", "make_contact", "make_restore_v0", "make_wall",
           "make_wall_reach", "make_contact_reach", "make_contact_normals",
           "make_contact_record", "make_contact_particles", "law_func"]

NO_SLIP, FRICTIONLESS, COULOMB = 0, 1, 2


@functools.cache
def contact_fields_struct(prec: Precision):
    """The stacked per-field node arrays of the exchange: ``m`` (fields, *nodes) masses, ``v0``
    and ``v1`` velocities, ``grad`` mass gradients Σ_p m_p ∇S_vp (mass/length), ``dv0`` the
    corrections of v⁰ so far this step, ``dvc`` the contact's corrections of v⁰ and v¹ and ``dvct`` their slip parts; ``kind`` and ``mu`` (fields, fields) the pair laws
    (codes of :data:`warpmpm.contact.LAWS`) and friction coefficients; ``impulse`` (fields, 3)
    float64 the step's contact impulse on each field (force × time); ``flag`` (*nodes) int32, 1
    where a correction acted this step; ``reach`` (fields × ``FRONTS``, *nodes) int32 each field's
    fronts along the node's normal and the axes (:func:`make_contact_reach`), ``normal`` (*nodes) that normal and
    ``heaviest`` (*nodes) int32 the field it is the outward normal of (−1 where fewer than two
    fields meet; :func:`make_contact_normals`); ``bc_mask`` the prescribed components (empty
    without)."""
    s, v = prec.scalar, prec.vec3
    cls = type(f"ContactFields_{prec.name}", (), {"__annotations__": {
        "m": wp.array4d(dtype=s), "v0": wp.array4d(dtype=v), "v1": wp.array4d(dtype=v),
        "grad": wp.array4d(dtype=v), "dv0": wp.array4d(dtype=v), "dvc": wp.array4d(dtype=v), "dvct": wp.array4d(dtype=v), "kind": wp.array2d(dtype=wp.int32),
        "mu": wp.array2d(dtype=s), "impulse": wp.array2d(dtype=wp.float64), "flag": wp.array3d(dtype=wp.int32),
        "reach": wp.array4d(dtype=wp.int32), "normal": wp.array3d(dtype=v), "heaviest": wp.array3d(dtype=wp.int32),
        "bc_mask": wp.array3d(dtype=wp.int32)},
        "__module__": __name__, "__doc__": contact_fields_struct.__doc__})
    return wp.struct(cls)


def contact_fields(prec: Precision, m, v0, v1, grad, dv0, dvc, dvct, kind, mu, impulse, flag, reach, normal,
                   heaviest, bc_mask=None):
    """A :func:`contact_fields_struct` of these arrays (``kind``, ``mu``: numpy (fields,
    fields) tables, copied to the device of ``m``)."""
    c = contact_fields_struct(prec)()
    c.m, c.v0, c.v1, c.grad, c.dv0, c.dvc, c.dvct = m, v0, v1, grad, dv0, dvc, dvct
    c.impulse, c.flag = impulse, flag
    if reach is not None:  # (without the touch test: none)
        c.reach, c.normal, c.heaviest = reach, normal, heaviest
    c.kind = wp.array(kind, dtype=wp.int32, device=m.device)
    c.mu = wp.array(mu, dtype=prec.scalar, device=m.device)
    if bc_mask is not None:
        c.bc_mask = bc_mask
    return c


@functools.cache
def law_func(prec: Precision):
    """``wp.func`` law(w, n, kind, mu) -> (δ, δ_slip): the velocity correction δ of a body whose
    velocity relative to the other side is ``w``, outward unit normal ``n``, and its tangential
    part where the body slips (the Coulomb friction's; zero where it sticks, a sticking
    exchange being inelastic like the normal one, and for the other laws). Zero unless the body
    approaches (w·n > 0): separation is free."""
    scalar, vec3 = prec.scalar, prec.vec3

    @wp.func
    def law(w: vec3, n: vec3, kind: int, mu: scalar):
        wn = wp.dot(w, n)
        delta = vec3()
        tangential = vec3()
        if wn > scalar(0.0):
            wt = w - wn * n
            dt = vec3()
            if kind == NO_SLIP:
                dt = -wt
            if kind == COULOMB:
                st = wp.length(wt)
                if mu * wn >= st:
                    dt = -wt  # stick
                else:
                    dt = -(mu * wn / st) * wt  # slip
                    tangential = dt
            delta = -wn * n + dt
        return delta, tangential

    return law


@functools.cache
def make_mass_gradient(prec: Precision, shape: ShapeFunction, *, plain_atomics: bool = False):
    """Scatter of a body's mass gradient ∇m_v = Σ_p m_p ∇S_vp (mass/length) into ``G.v0`` (the
    field's ``grad``, flat). Kernel ``mass_gradient(P, G)`` over the body's particles."""
    scatter_gradient = gradient_scatter_func(prec, shape, plain_atomics=plain_atomics)
    Particles, GridView = particles_struct(prec), grid_view_struct(prec)

    @wp.kernel(**KERNEL_OPTIONS)
    def mass_gradient(P: Particles, G: GridView):
        p = wp.tid()
        scatter_gradient(P.x[p], G, G.v0, P.m[p])

    return mass_gradient


# a field's front at a node (cells, within ±FRONT_LIMIT) as an int32: (front + FRONT_OFFSET) ×
# FRONT_SCALE, 0 where none of its particles reaches the node. Integers, so that the largest is
# found by atomics whose result does not depend on their order (Warp's deterministic mode
# included) and that zeroing clears; 2⁻²⁶ of a cell is far below the tolerance
FRONT_SCALE, FRONT_OFFSET, FRONT_LIMIT = float(2 ** 26), 8.0, 7.9
# how far apart (cells) two bodies' fronts may be and still count as touching: the round-off of
# bodies sampled face to face, not a distance contact acts across
TOUCH_TOLERANCE = 1e-3
# a field's fronts a node: along the normal, then toward +x, −x, +y, −y, +z and −z. Bodies
# apart along an axis are apart, whatever the normal says (at a flush edge the normal tilts,
# and along it bodies a cell apart overlap): the touch test reads the axes the normal leans on
# by at least AXIS_TEST, and with the wide stencils' axis normals every axis both ways
# (:func:`make_contact`)
FRONTS, AXIS_TEST = 7, 0.3
# (wide stencils) how much more two touching bodies' fronts may overlap along the mass-gradient
# normal than along an axis (cells) before the axis is taken as the normal of their contact
# instead. The quadratic and uGIMP stencils reach nodes a cell inside the heaviest body, where
# its gradient is that of its nearest free face or of round-off, not of the face by which it
# touches the other: a block on a base was held by its own front face. (The linear hat's
# reaches only the cells around a node, so a body is there only from the cells next to it.)
# The margin keeps the gradient on curved bodies, whose fronts along it overlap more than a
# lattice's along an axis (spheres gained energy in their exchange below 0.3 of a cell); it is
# smaller where the lighter field is only the skirt of a stencil reaching across the face
# (under SKIRT of the heavier's mass), where the tilt of the gradient braked a sliding block by
# 3 %. Neither is a multiple of 1/ppc: a lattice body's fronts are, and a margin equal to their
# difference would leave the choice to round-off (mirror-image scenes differed)
AXIS_NORMAL_MARGIN = 0.45
SKIRT, SKIRT_MARGIN = 0.1, 0.09


@wp.func
def axis_row(t: int, positive: bool) -> int:
    """The row of a field's ``FRONTS`` that holds its front toward +axis ``t`` (or −)."""
    r = 1 + 2 * t
    if not positive:
        r += 1
    return r


@functools.cache
def heaviest_func(prec: Precision, n_fields: int):
    """``wp.func`` (C, i, j, k, m_tiny) -> (count, h1): how many fields have mass above
    ``m_tiny`` at the node and the heaviest of them (−1 for none; the first of equal ones)."""
    scalar = prec.scalar
    F = int(n_fields)
    Fields = contact_fields_struct(prec)

    @wp.func
    def heaviest(C: Fields, i: int, j: int, k: int, m_tiny: scalar):
        count = int(0)
        h1 = int(-1)
        m1 = scalar(0.0)
        for b in range(F):
            m = C.m[b, i, j, k]
            if m > m_tiny:
                count += 1
                if m > m1:
                    h1 = b
                    m1 = m
        return count, h1

    return heaviest


@functools.cache
def make_contact_normals(prec: Precision, n_fields: int):
    """At every node where two or more fields have mass above ``m_tiny``: the heaviest field's
    outward normal (its mass gradient, normalised: the best resolved at the node) into
    ``C.normal`` and that field into ``C.heaviest``; −1 there elsewhere (and where its gradient
    vanishes). The exchange uses this normal, and the fronts are measured along it. Kernel
    ``contact_normals(C, m_tiny)`` over the padded grid's nodes."""
    scalar = prec.scalar
    heaviest = heaviest_func(prec, n_fields)
    Fields = contact_fields_struct(prec)

    @wp.kernel(**KERNEL_OPTIONS)
    def contact_normals(C: Fields, m_tiny: scalar):
        i, j, k = wp.tid()
        count, h1 = heaviest(C, i, j, k, m_tiny)
        C.heaviest[i, j, k] = -1
        if count >= 2:
            gh = C.grad[h1, i, j, k]
            lh = wp.length(gh)
            if lh > scalar(0.0):
                C.normal[i, j, k] = gh / lh
                C.heaviest[i, j, k] = h1

    return contact_normals




@functools.cache
def make_contact_reach(prec: Precision, shape: ShapeFunction, *, periodic: tuple = (False, False, False)):
    """Each field's front at the nodes where fields meet: at every stencil node i of a particle
    with a normal n (:func:`make_contact_normals`, the outward normal of the heaviest field
    there), the largest (x_p − x_i)·n_b + r_p over the field's particles (cells; n_b = n for the
    heaviest field, −n for the others; r_p = |h ∘ n| the extent along n of an ellipsoid of
    semi-axes h = ``half``: length, a lattice body's spacing over two per axis, or, negative, the
    cube root of each particle's volume m_p / ρ, the same along every axis), encoded by
    ``FRONT_SCALE`` into the field's ``reach``. (Unlike the walls' test, no look-ahead by the
    step's travel: meeting a step early, spheres colliding head-on lost more energy and
    restitution.) Also the fronts toward +x, −x, +y, −y, +z and −z, ±(x_p − x_i)_a + h_a, rows
    1-6 of the field's ``FRONTS`` rows (:func:`axis_row`). Two bodies touch at a node when their
    fronts overlap along n and along each axis a on which n leans by at least ``AXIS_TEST``
    (toward sign(n_b,a)), or, with the wide stencils' axis normals, along every axis both ways
    (the body's front toward +a with the other's toward −a, and toward −a with +a): each sum at
    least −``TOUCH_TOLERANCE`` (between the fields of a group after the first, whose leader is
    not the node's heaviest, along the axes only: the fronts along n are the heaviest's). The
    exchange acts only there
    (:func:`make_contact`): a body within a cell of another that has not reached it moves
    freely, where the shared nodes alone would join them up to a cell apart. One normal for
    both: each body's own normal tilts at its edges and corners, where fronts measured along
    the two would part bodies that touch. A stencil node on the upper face of a ``periodic``
    axis is the image of the lower face's, whose normal it reads and whose front it sets.
    Kernel ``contact_reach(start, P, G, N, H, reach, field, half, inv_density)`` over one body's
    particles from ``start``: ``G`` a grid view (its box), ``N`` and ``H`` the nodes' normals
    and heaviest fields (flat), ``reach`` the body's field's ``FRONTS`` rows of int32 nodes, flat."""
    scalar, vec3 = prec.scalar, prec.vec3
    S = shape.stencil
    stencil_base, stencil_inside = stencil_helpers(prec, shape)
    Particles, GridView = particles_struct(prec), grid_view_struct(prec)
    wrap = wp.vec3i(*(1 if p else 0 for p in periodic))
    scale, offset, limit = scalar(FRONT_SCALE), scalar(FRONT_OFFSET), scalar(FRONT_LIMIT)

    @wp.func
    def code(front: scalar) -> int:
        return int((wp.clamp(front, -limit, limit) + offset) * scale)

    @wp.kernel(**KERNEL_OPTIONS)
    def contact_reach(start: int, P: Particles, G: GridView, N: wp.array(dtype=vec3), H: wp.array(dtype=wp.int32),
                      reach: wp.array(dtype=wp.int32), field: int, half: vec3, inv_density: scalar):
        p = start + wp.tid()
        m = P.m[p]
        if m <= scalar(0.0):
            return  # removed
        xg, b = stencil_base(P.x[p], G.origin, G.inv_dx)
        if not stencil_inside(xg, G.nodes):
            return
        hw = half * G.inv_dx  # cells
        if half[0] < scalar(0.0):
            c = scalar(0.5) * wp.cbrt(m * inv_density) * G.inv_dx
            hw = vec3(c, c, c)
        rows = G.dims[0] * G.dims[1] * G.dims[2]
        for a in range(S):
            for c in range(S):
                for d in range(S):
                    node = b + wp.vec3i(a, c, d)
                    at = vec3(scalar(node[0]), scalar(node[1]), scalar(node[2]))  # the node as the particle sees it
                    for t in range(3):
                        if wrap[t] == 1 and node[t] == G.nodes[t] - 1:
                            node[t] = 0
                    idx = node_index(node - G.lo, G.dims)
                    heavy = H[idx]
                    if heavy >= 0:
                        n = N[idx]
                        if heavy != field:
                            n = -n
                        # the domain's extent along n, as an ellipsoid's of semi-axes hw: a box's
                        # corners (its support) made two spheres colliding head-on meet early and
                        # rebound less
                        r = wp.length(wp.cw_mul(n, hw))
                        wp.atomic_max(reach, idx, code(wp.dot(xg - at, n) + r))
                        for t in range(3):
                            off = xg[t] - at[t]
                            wp.atomic_max(reach, (1 + 2 * t) * rows + idx, code(off + hw[t]))
                            wp.atomic_max(reach, (2 + 2 * t) * rows + idx, code(-off + hw[t]))

    return contact_reach


@functools.cache
def make_contact(prec: Precision, n_fields: int, *, level: int, has_bc: bool, touch: bool = True,
                 axis_normals: bool = False):
    """The exchange between fields at every node where two or more have mass above ``m_tiny``
    (:mod:`warpmpm.contact`): normals from the heaviest field's mass gradient (with ``touch`` and
    ``axis_normals``, the wide stencils', an axis instead where the pair's fronts overlap less
    along it than along that normal by ``AXIS_NORMAL_MARGIN``, or ``SKIRT_MARGIN`` where the
    lighter field has under ``SKIRT`` of the heavier's mass), approach w_b·n_b > 0 with
    w_b = v_b − v_cm, with ``touch`` only between bodies that touch there (their fronts overlap,
    :func:`make_contact_reach`), the pair's law, the node's momentum kept. With ``touch`` the
    fields meet in groups: the heaviest with those touching it, then the heaviest of the rest
    with those of the rest touching it, and so on, each group with its own centre of mass,
    normal and momentum. ``level`` 0 corrects v⁰ (and
    accumulates the corrections in ``dv0``), 1 corrects v¹; both add them to ``dvc`` (and their
    tangential parts to ``dvct``), from which :func:`make_restore_v0` books the contact work and
    friction. Kernel ``contact(C, m_tiny)``
    over the padded grid's nodes."""
    scalar, vec3 = prec.scalar, prec.vec3
    F = int(n_fields)
    law = law_func(prec)
    f64 = wp.float64
    Fields = contact_fields_struct(prec)
    heaviest = heaviest_func(prec, F)
    # fronts' codes summing to at least this overlap (the two offsets less the tolerance)
    least = int((2.0 * FRONT_OFFSET - TOUCH_TOLERANCE) * FRONT_SCALE)
    lean = scalar(AXIS_TEST)
    margin = int(AXIS_NORMAL_MARGIN * FRONT_SCALE)
    margin_skirt = int(SKIRT_MARGIN * FRONT_SCALE)
    skirt = scalar(SKIRT)
    Flags = wp.types.vector(length=F, dtype=wp.int32)  # a flag a field

    @wp.func
    def overlap(C: Fields, rb: int, ro: int, i: int, j: int, k: int) -> bool:
        qb = C.reach[rb, i, j, k]
        qo = C.reach[ro, i, j, k]
        return qb > 0 and qo > 0 and qb + qo >= least

    @wp.func
    def touching(C: Fields, o: int, h: int, i: int, j: int, k: int, nh: vec3, along: bool) -> bool:
        # field o and the heaviest field h (outward normal nh) overlap along nh and along the
        # axes nh leans on, toward each other; with axis normals along every axis, both ways
        # (domains that meet overlap in every projection), so that no axis along which they
        # are apart becomes their normal. Not ``along`` (a group after the first, whose leader h
        # is not the node's heaviest): the axes alone, the fronts along the node's normal being
        # the heaviest field's
        ok = True
        if along:
            ok = overlap(C, FRONTS * o, FRONTS * h, i, j, k)
        for t in range(3):
            up = nh[t] > scalar(0.0)
            if wp.static(axis_normals):
                ok = ok and overlap(C, FRONTS * o + axis_row(t, up), FRONTS * h + axis_row(t, not up), i, j, k)
                ok = ok and overlap(C, FRONTS * o + axis_row(t, not up), FRONTS * h + axis_row(t, up), i, j, k)
            elif wp.abs(nh[t]) >= lean:
                ok = ok and overlap(C, FRONTS * o + axis_row(t, not up), FRONTS * h + axis_row(t, up), i, j, k)
        return ok

    @wp.func
    def pair_normal(C: Fields, h: int, o: int, i: int, j: int, k: int, nh: vec3, first: bool) -> vec3:
        # the outward normal of h's contact with o: nh, unless along an axis (either way) their
        # fronts overlap less than along nh by the margin, the axis then (its way from h to o).
        # After the first group the fronts along nh are not measured (they are along the
        # heaviest field's normal): the axis of least overlap
        if not wp.static(touch and axis_normals):
            return nh
        n = nh
        along = C.reach[FRONTS * h, i, j, k] + C.reach[FRONTS * o, i, j, k]
        best = along - margin
        if C.m[o, i, j, k] < skirt * C.m[h, i, j, k]:
            best = along - margin_skirt
        if not first:
            best = int(2147483647)
        for t in range(3):
            for w in range(2):
                up = w == 0
                q = C.reach[FRONTS * h + axis_row(t, up), i, j, k] + C.reach[FRONTS * o + axis_row(t, not up), i, j, k]
                if q < best:
                    best = q
                    n = vec3()
                    n[t] = scalar(1.0)
                    if not up:
                        n[t] = scalar(-1.0)
        return n

    @wp.func
    def field_velocity(C: Fields, b: int, i: int, j: int, k: int):
        # the velocity this level corrects: v⁰ or v¹
        v = C.v0[b, i, j, k]
        if wp.static(level == 1):
            v = C.v1[b, i, j, k]
        return v

    @wp.func
    def correction(C: Fields, b: int, i: int, j: int, k: int, g: int, g2: int, nl: vec3, vcm: vec3, mask: int):
        # field b's correction δ_b (and its tangential part) by the law of its pair with the
        # group's leader g (the leader's with its partner g2), along its outward normal (nl the
        # leader's); constrained components none
        other = g
        nb = -nl
        if b == g:
            other = g2
            nb = nl
        d, dtan = law(field_velocity(C, b, i, j, k) - vcm, nb, C.kind[b, other], C.mu[b, other])
        for c in range(3):
            if (mask >> c) & 1:
                d[c] = scalar(0.0)
                dtan[c] = scalar(0.0)
        return d, dtan

    @wp.kernel(**KERNEL_OPTIONS)
    def contact(C: Fields, m_tiny: scalar):
        i, j, k = wp.tid()
        count, h1 = heaviest(C, i, j, k, m_tiny)  # the heaviest field at the node
        if count < 2:
            return
        # the heaviest field's outward normal (its mass gradient is the best resolved at the
        # node): Σ m_p ∇S_vp, the gradients taken at the particles, points out of the body
        if wp.length(C.grad[h1, i, j, k]) == scalar(0.0):
            return
        mask = int(0)
        if wp.static(has_bc):
            mask = C.bc_mask[i, j, k]
        # The exchange acts in groups: the heaviest field with the fields that touch it, then,
        # among the fields left, the heaviest with those that touch it, and so on, so that two
        # bodies that touch each other beside a heavier third that touches neither still meet
        # (with one group, a body half a cell away changed their rebound). A field is in one
        # group at most; each group keeps its own momentum.
        done = Flags()
        # (a run-time bound, which Warp does not unroll: each group takes at least one field)
        for group in range(count):
            g = int(-1)  # the group's leader: the heaviest field left
            mg = scalar(0.0)
            for c in range(F):
                mc = C.m[c, i, j, k]
                if done[c] == 0 and mc > m_tiny and mc > mg:
                    g = c
                    mg = mc
            if g < 0:
                return
            done[g] = 1
            first = group == 0
            gh = C.grad[g, i, j, k]
            lg = wp.length(gh)
            if lg > scalar(0.0):
                ng = gh / lg
                # its members: the fields left that touch the leader (with touch), else all
                members = Flags()
                g2 = int(-1)  # the leader's partner: the heaviest of them
                m2 = scalar(0.0)
                for c in range(F):
                    mc = C.m[c, i, j, k]
                    if done[c] == 0 and mc > m_tiny:
                        part = True
                        if wp.static(touch):
                            part = touching(C, c, g, i, j, k, ng, first)
                        if part:
                            members[c] = 1
                            if mc > m2:
                                g2 = c
                                m2 = mc
                if g2 >= 0:
                    members[g] = 1
                    mass = scalar(0.0)
                    mom = vec3()
                    for b in range(F):
                        if members[b] == 1:
                            m = C.m[b, i, j, k]
                            done[b] = 1
                            mass += m
                            if wp.static(level == 0):
                                mom += m * C.v0[b, i, j, k]
                            else:
                                mom += m * C.v1[b, i, j, k]
                    vcm = mom / mass
                    # one normal for every field of the group: that of the leader's contact with
                    # its partner (on a roller or fixed face's nodes the gradient's: the axis made
                    # a resting bar's bounce grow); after the first group, with the wide
                    # stencils, the axis of least overlap (the fronts along the normal are the
                    # heaviest field's, not the leader's)
                    nl = ng
                    if mask == 0:
                        nl = pair_normal(C, g, g2, i, j, k, ng, first)
                    # first pass: the group's residual impulse Σ m_b δ_b (zero to round-off for two fields)
                    resid = vec3()
                    acted = int(0)
                    for b in range(F):
                        if members[b] == 1:
                            d, dtan = correction(C, b, i, j, k, g, g2, nl, vcm, mask)
                            if wp.length_sq(d) > scalar(0.0):
                                acted = 1
                            resid += C.m[b, i, j, k] * d
                    if acted == 1:
                        C.flag[i, j, k] = 1
                        fix = resid / mass
                        for b in range(F):
                            if members[b] == 1:
                                m = C.m[b, i, j, k]
                                v = field_velocity(C, b, i, j, k)
                                d, dtan = correction(C, b, i, j, k, g, g2, nl, vcm, mask)
                                d = d - fix
                                if wp.static(level == 0):
                                    C.v0[b, i, j, k] = v + d
                                    C.dv0[b, i, j, k] = C.dv0[b, i, j, k] + d
                                else:
                                    C.v1[b, i, j, k] = v + d
                                C.dvc[b, i, j, k] = C.dvc[b, i, j, k] + d
                                C.dvct[b, i, j, k] = C.dvct[b, i, j, k] + dtan
                                J = m * d
                                for c in range(3):
                                    wp.atomic_add(C.impulse, b, c, f64(J[c]))
            if not wp.static(touch):
                return  # every field was in the first group

    return contact


@functools.cache
def make_restore_v0(prec: Precision, *, with_ledger: bool, with_contact: bool, with_walls: bool,
                    with_loads: bool = False, plain_atomics: bool = False):
    """After the step's last correction of v¹, on one field: the uncorrected v⁰ = v⁰_c − δ⁰
    (``dv0``) back into ``N.v0``, so the gather's FLIP increment Δv = v¹ − v⁰ carries every
    correction to the particles, and the corrections' arrays cleared for the next step.

    Ledger (:mod:`warpmpm.contact`): with δ¹ = δ_c + δ_w − δ⁰ the corrections of v¹ (``dvc``
    the contact's, ``dvw`` the walls', each of v⁰ and v¹), the grid terms that the node update
    booked with v⁰_c and the uncorrected v¹ = v¹_c − δ¹ are moved to the velocities the gather
    uses (``ke_grid0``, ``ke_grid1``, ``grid_dv2``, the body force's ``w_ext`` and ``g_ext``
    with the mean velocity v̄ = ½(v⁰ + v¹_c)), and the impulses J = m δ do the work J·v̄
    (``contact_work``, ``wall_work``). Then ΔKE_grid = Σ f·v̄ Δt + W exactly, which is Eq. 34's
    form of the gather. The tangential parts' work, negated, is the friction (``contact_friction``
    from ``dvct``, ``wall_friction`` from ``dvwt``): with two fields the tangential impulses are
    opposite, so it is −Σ_b J_t,b·(v̄_b − v̄_cm), the friction force against the slip. Kernel
    ``restore_v0(N, dv0, dvc, dvct, dvw, dvwt, dt_arr, gravity, ledger)`` over the padded
    grid's nodes."""
    ledger_add = ledger_add_func(plain_atomics)  # Warp's own atomic add in deterministic mode
    scalar, vec3 = prec.scalar, prec.vec3
    f64 = wp.float64
    Nodes = grid_nodes_struct(prec)

    @wp.func
    def ke(m: scalar, v: vec3):
        return f64(0.5) * f64(m) * f64(wp.dot(v, v))

    @wp.kernel(**KERNEL_OPTIONS)
    def restore_v0(N: Nodes, dv0: wp.array3d(dtype=vec3), dvc: wp.array3d(dtype=vec3), dvct: wp.array3d(dtype=vec3),
                   dvw: wp.array3d(dtype=vec3), dvwt: wp.array3d(dtype=vec3), dt_arr: wp.array(dtype=scalar),
                   gravity: vec3, ledger: wp.array2d(dtype=wp.float64)):
        i, j, k = wp.tid()
        d0 = dv0[i, j, k]
        dc = vec3()
        dw = vec3()
        tc = vec3()
        tw = vec3()
        if wp.static(with_contact):
            dc = dvc[i, j, k]
            tc = dvct[i, j, k]
        if wp.static(with_walls):
            dw = dvw[i, j, k]
            tw = dvwt[i, j, k]
        if wp.length_sq(d0) + wp.length_sq(dc) + wp.length_sq(dw) == scalar(0.0):
            return
        v0c = N.v0[i, j, k]
        v0 = v0c - d0
        N.v0[i, j, k] = v0
        dv0[i, j, k] = vec3()
        if wp.static(with_contact):
            dvc[i, j, k] = vec3()
            dvct[i, j, k] = vec3()
        if wp.static(with_walls):
            dvw[i, j, k] = vec3()
            dvwt[i, j, k] = vec3()
        if wp.static(with_ledger):
            m = N.m[i, j, k]
            dt = dt_arr[0]
            v1c = N.v1[i, j, k]
            d1 = dc + dw - d0
            v1 = v1c - d1
            fext_dt = (m * dt) * gravity
            if wp.static(with_loads):
                fext_dt = fext_dt + dt * N.fext[i, j, k]
            vbar = scalar(0.5) * (v0 + v1c)
            r = node_bucket(i, j, k, N.m.shape[1], N.m.shape[2], ledger.shape[0])
            ledger_add(ledger, r, E.KE_GRID0, ke(m, v0) - ke(m, v0c))
            ledger_add(ledger, r, E.KE_GRID1, ke(m, v1c) - ke(m, v1))
            ledger_add(ledger, r, E.GRID_DV2, ke(m, v1c - v0) - ke(m, v1 - v0c))
            ledger_add(ledger, r, E.W_EXT, f64(scalar(0.5) * wp.dot(fext_dt, d1 - d0)))
            ledger_add(ledger, r, E.G_EXT, f64(wp.dot(fext_dt, d0 + d1)))
            if wp.static(with_contact):
                ledger_add(ledger, r, E.CONTACT_WORK, f64(m) * f64(wp.dot(dc, vbar)))
                ledger_add(ledger, r, E.CONTACT_FRICTION, -f64(m) * f64(wp.dot(tc, vbar)))
            if wp.static(with_walls):
                ledger_add(ledger, r, E.WALL_WORK, f64(m) * f64(wp.dot(dw, vbar)))
                ledger_add(ledger, r, E.WALL_FRICTION, -f64(m) * f64(wp.dot(tw, vbar)))

    return restore_v0


@functools.cache
def make_wall_reach(prec: Precision, shape: ShapeFunction, *, periodic: tuple = (False, False, False)):
    """Where the particles' domains reach a friction wall's plane: each particle of the field
    whose domain (half-widths ``half``, length: a lattice body's spacing over two per axis; a
    negative one for the cube root of each particle's undeformed volume m_p / ρ) reaches the plane in
    this step, s (x_a − at) − r_p − max(−s v_a, 0) Δt ≤ ``tolerance`` (length; ``side`` s = +1 with
    the bodies at larger x_a, −1 else), adds 1 at
    the plane's nodes under its stencil (its tangential stencil nodes on the plane's layer
    ``layer``, a padded-grid index). The wall then acts only at nodes so marked: a node on the
    plane within a cell of a body that has not reached it yet is left alone, which otherwise holds
    the body up off the wall and keeps its upward swings (a creep up off it). A node on the
    upper face of a ``periodic`` tangential axis is the image of the lower face's, which it marks
    instead. The undeformed extent, not the current one: a body squeezed along the plane keeps
    its extent across it. This step's travel: a fast body is held from the step in which it
    reaches the plane, not one later, when it is already inside. Integer counts: their sums
    over the ranks are exact in any order. Kernel ``wall_reach(start, P, G, reach, axis, side,
    at, half, inv_density, tolerance, dt, layer)`` over one body's particles from ``start``,
    ``reach`` the flat int32 node array of the grid view's box."""
    scalar, vec3 = prec.scalar, prec.vec3
    S = shape.stencil
    stencil_base, stencil_inside = stencil_helpers(prec, shape)
    Particles, GridView = particles_struct(prec), grid_view_struct(prec)
    wrap = wp.vec3i(*(1 if p else 0 for p in periodic))

    @wp.kernel(**KERNEL_OPTIONS)
    def wall_reach(start: int, P: Particles, G: GridView, reach: wp.array(dtype=wp.int32), axis: int, side: scalar,
                   at: scalar, half: vec3, inv_density: scalar, tolerance: scalar, dt: wp.array(dtype=scalar),
                   layer: int):
        p = start + wp.tid()
        m = P.m[p]
        if m <= scalar(0.0):
            return  # removed
        x = P.x[p]
        r = half[axis]
        if r < scalar(0.0):
            r = scalar(0.5) * wp.cbrt(m * inv_density)
        travel = wp.max(-side * P.v[p][axis], scalar(0.0)) * dt[0]  # toward the plane in this step
        if side * (x[axis] - at) - r - travel > tolerance:
            return
        xg, b = stencil_base(x, G.origin, G.inv_dx)
        if not stencil_inside(xg, G.nodes):
            return
        rel = b - G.lo
        rel[axis] = layer - G.lo[axis]
        if rel[axis] < 0 or rel[axis] >= G.dims[axis]:
            return  # the plane lies outside this rank's box
        t1 = (axis + 1) % 3
        t2 = (axis + 2) % 3
        for a in range(S):
            for c in range(S):
                n = rel
                n[t1] = n[t1] + a
                n[t2] = n[t2] + c
                for t in range(3):
                    if wrap[t] == 1 and n[t] == G.dims[t] - 1:
                        n[t] = 0  # a periodic axis is never split over ranks: its box is the whole axis
                if n[t1] >= 0 and n[t2] >= 0 and n[t1] < G.dims[t1] and n[t2] < G.dims[t2]:
                    wp.atomic_add(reach, node_index(n, G.dims), 1)

    return wall_reach


@functools.cache
def make_wall(prec: Precision, *, level: int, has_bc: bool):
    """A friction wall at rest on one field's nodes (:class:`warpmpm.contact.FrictionWall`):
    at each node of the slab (the wall's node plane and beyond it) that the field's particles
    reach (``reach`` at its node on the plane, box index ``layer``, from :func:`make_wall_reach`;
    a rank whose box misses the plane tests nothing) with mass above ``m_tiny`` moving into the wall (v·n > 0, ``normal`` n from the bodies into the wall), the Coulomb
    correction against v_cm = 0 with friction coefficient ``mu``. ``level`` 0 corrects v⁰ (and
    adds the correction to ``dv0``), 1 corrects v¹; both add it to ``dvw`` and its tangential
    part to ``dvwt``, whose work and friction :func:`make_restore_v0` books; 2 corrects MUSL's
    re-mapped ṽ, which only the stress update reads (no work: the particles' velocities and
    positions come from v¹). Kernel ``wall(N,
    dv0, dvw, dvwt, flag, reach, axis, start, layer, normal, mu, m_tiny)`` over the slab (the padded grid's node counts with ``axis`` cut to the
    slab's layers, the first at ``start``)."""
    scalar, vec3 = prec.scalar, prec.vec3
    law = law_func(prec)
    Nodes = grid_nodes_struct(prec)

    @wp.kernel(**KERNEL_OPTIONS)
    def wall(N: Nodes, dv0: wp.array3d(dtype=vec3), dvw: wp.array3d(dtype=vec3), dvwt: wp.array3d(dtype=vec3),
             flag: wp.array3d(dtype=wp.int32), reach: wp.array3d(dtype=wp.int32),
             axis: int, start: int, layer: int, normal: vec3, mu: scalar, m_tiny: scalar):
        i0, j0, k0 = wp.tid()
        t = wp.vec3i(i0, j0, k0)
        t[axis] = t[axis] + start
        i = t[0]
        j = t[1]
        k = t[2]
        m = N.m[i, j, k]
        if m <= m_tiny:
            return
        if layer >= 0:
            on_plane = t
            on_plane[axis] = layer
            if reach[on_plane[0], on_plane[1], on_plane[2]] == 0:
                return
        v = N.v0[i, j, k]
        if wp.static(level == 1):
            v = N.v1[i, j, k]
        if wp.static(level == 2):
            v = N.vt[i, j, k]
        d, dtan = law(v, normal, COULOMB, mu)
        if wp.static(has_bc):
            mask = N.bc_mask[i, j, k]
            for c in range(3):
                if (mask >> c) & 1:
                    d[c] = scalar(0.0)
                    dtan[c] = scalar(0.0)
        if wp.length_sq(d) == scalar(0.0):
            return
        if wp.static(level == 2):
            N.vt[i, j, k] = v + d
            return
        flag[i, j, k] = 1
        if wp.static(level == 0):
            N.v0[i, j, k] = v + d
            dv0[i, j, k] = dv0[i, j, k] + d
        else:
            N.v1[i, j, k] = v + d
        dvw[i, j, k] = dvw[i, j, k] + d
        dvwt[i, j, k] = dvwt[i, j, k] + dtan

    return wall


@functools.cache
def make_contact_record(prec: Precision):
    """End of a step with contact: the contact force on each field, impulse / Δt (force), into
    row ``ledger_row[0]`` of ``rows`` (ledger rows, fields, 3), and the impulses cleared.
    Kernel ``contact_record(impulse, dt_arr, rows, ledger_row)`` over the fields."""
    scalar = prec.scalar

    @wp.kernel(**KERNEL_OPTIONS)
    def contact_record(impulse: wp.array2d(dtype=wp.float64), dt_arr: wp.array(dtype=scalar),
                       rows: wp.array3d(dtype=wp.float64), ledger_row: wp.array(dtype=wp.int32)):
        b = wp.tid()
        inv_dt = wp.float64(1.0) / wp.float64(dt_arr[0])
        r = ledger_row[0]
        for c in range(3):
            rows[r, b, c] = impulse[b, c] * inv_dt
            impulse[b, c] = wp.float64(0.0)

    return contact_record


@functools.cache
def make_contact_particles(prec: Precision, shape: ShapeFunction):
    """Each particle's contact flag: 1 where a node of its stencil (at its current position)
    took a contact or wall correction in the last step, else 0. Kernel
    ``contact_particles(x, flag, origin, inv_dx, nodes, out)`` over the particles."""
    S = shape.stencil
    stencil_base, stencil_inside = stencil_helpers(prec, shape)
    vec3, scalar = prec.vec3, prec.scalar

    @wp.kernel(**KERNEL_OPTIONS)
    def contact_particles(x: wp.array(dtype=vec3), flag: wp.array(dtype=wp.int32), origin: vec3, inv_dx: scalar,
                          nodes: wp.vec3i, out: wp.array(dtype=wp.int32)):
        p = wp.tid()
        xg, b = stencil_base(x[p], origin, inv_dx)
        out[p] = 0
        if not stencil_inside(xg, nodes):
            return
        base = node_index(b, nodes)
        hit = int(0)
        for a in range(S):
            for c in range(S):
                for d in range(S):
                    hit = wp.max(hit, flag[stencil_node(base, a, c, d, nodes)])
        out[p] = hit

    return contact_particles
