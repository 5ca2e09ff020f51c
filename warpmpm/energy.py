"""The energy ledger of Bardenhagen (2002), Sec. 3: every term, every step.

Device side, each step adds its terms into one row of a float64 array (columns below) and
into running totals, with no host synchronisation; rows are read back in batches. Host
side, :class:`EnergyLedger` holds the per-step history and derives the paper's terms.

Raw columns (per step, float64, energy units):

=================  ==========================================================================
``ke_points0/1``   ½Σ_p m_p|v_p|² before / after the step (Eq. 21); with APIC plus the
                   kinetic energy of the particles' affine velocity fields (see below)
``ke_grid0/1``     ½Σ_v m_v|v_v|² with v⁰ / v¹ (Eq. 20)
``grid_dv2``       ½Σ_v m_v|Δv_v|² (Eq. 24, first sum)
``point_dv2``      ½Σ_p m_p|Σ_v S_vp Δv_v|² = ½Σ_vv' m_vv' Δv_v·Δv_v' (Eq. 24, second sum; Eq. 25)
``dse``            strain-energy increment ½Σ_p(σ⁰V¹ + σ¹V⁰):Δε (Eq. 30; Eq. 31 when V¹ = V⁰),
                   summed over the step's stress stages (each with its own increment)
``lform_early``    ½Σ_p δε:L:δε V⁰ over the stress stages before the force scatter, δε the
                   increment the stage applied (Eq. 42 for USF; δε = Δε⁰/2 for USAVG)
``lform_late``     the same over the stress stages after the force scatter (Eq. 50 for USL)
``dissipation``    energy dissipated by the materials (plastic, viscous work)
``w_ext``          work of the body force on the grid, Σ_v f_ext·½(v⁰+v¹)Δt
``w_bc``           work of the boundary reactions, Σ_v r_v·½(v⁰+v¹)Δt, r_v Δt = m_vΔv_v − (f_v + f_ext)Δt
``g_ext``          Σ_v Δv_v·f_ext Δt (enters the tangent forms when a body force acts)
``dke_grid_eq34``  −½Σ_p σ:(Δε⁰+Δε¹)V with the force-making stress (Eq. 34)
``musl_d``         MUSL only: D = Σ_v (v¹_v − ṽ_v)·(m_vΔv_v − f_ext Δt), ṽ re-mapped velocities
``pic_start``      PIC, blend, APIC: ½Σ_p m_p Σ_v S_vp |u⁰_p(x_v) − v⁰_v|², the spread of the
                   particles' velocity fields about the node velocities they made
``pic_end``        PIC, blend, APIC: ½Σ_p m_p Σ_v S_vp |v¹_v − u¹_p(x_v)|², what the gather's fit
                   u¹_p (constant for PIC, affine for APIC) misses of the node velocities
``flip_memory``    blend only: ½Σ_p m_p |v⁰_p − Σ_v S_vp v⁰_v|²
``affine_drift``   APIC only: ½Σ_p m_p tr(B¹_p (D_p(x¹)⁻¹ − D_p(x⁰)⁻¹) B¹_pᵀ) (zero for the
                   quadratic B-spline, whose D_p is constant)
``bc_p2g``         Σ_v v⁰_v·(p_v − m_v v⁰_v) over constrained nodes: what imposing a node velocity
                   does to the scattered momentum (zero unless a prescribed velocity is non-zero)
``momentum_x/y/z`` Σ_p m_p v¹_p after the step over the particles still present (not energy)
``dt``             the step's time step (time)
``removed_*``      mass, kinetic energy ½m|v¹|², strain energy and momentum of particles removed
                   this step on leaving the grid (``RunConfig(out_of_grid="remove")``)
``damping_local``  energy taken out by local (Cundall) damping forces f_d on the grid,
                   −Σ_v f_d·½(v⁰+v¹)Δt (:mod:`warpmpm.damping`; zero without it)
``damping_kinetic`` kinetic energy ½Σ_p m_p|v_p|² removed by kinetic-peak dynamic relaxation,
                   which zeroes the particle velocities before the step's scatter
``dse_exact``      Σ_p V⁰_p (W(F¹_p) − W(F⁰_p)), the exact stored-energy change of materials
                   with a stored-energy function W (hyperelastic; zero for the others)
``contact_work``   work of the body-body contact impulses J = m δ on the grid, Σ J·½(v⁰ + v¹) with
                   v⁰ = p/m and v¹ the corrected end velocity (:mod:`warpmpm.contact`)
``contact_friction`` the negated work of their Coulomb slip parts: frictional dissipation, ≥ 0
``wall_work``      the same for friction walls (:class:`~warpmpm.contact.FrictionWall`)
``wall_friction``  the negated work of the walls' slip impulses, ≥ 0
=================  ==========================================================================

Derived (per step):

* ΔKE_points (Eq. 21), ΔKE_grid (Eq. 20);
* interpolation error ΔE_interpolation = ΔKE_grid − ΔKE_points (Eq. 18), and the same from
  node velocities (``interpolation_eq24``): Eq. 24, ``grid_dv2 − point_dv2``, for FLIP, and
  the forms of :func:`interpolation_node_form` for PIC, blends and APIC; equal to round-off;
* external work W = w_ext + w_bc + contact_work + wall_work (the contact corrections are
  impulses on the grid, booked like the boundary reactions); algorithm error
  ΔE_algorithm = −ΔKE_grid + W − D_local − ΔSE (Eq. 19; W = 0 in free vibration; D_local the
  energy local damping takes out of the grid, a work term of the node update like W);
* total error ΔE_error = −ΔE_interpolation − ΔE_algorithm (Eq. 17) = ΔKE_points + ΔSE − W;
* tangent-stiffness forms of the algorithm and total error (see :func:`tangent_algorithm_error`).

Balance: kinetic + strain (of the particles present) + removed + damped = E₀ + Σ W + Σ ΔE_error,
to round-off at every step (``balance`` is the difference). Damped energy counts both damping
columns: local damping's through the algorithm error above, kinetic damping's because its reset
lies between two steps (the next step's ke_points0 starts from the zeroed velocities), outside
every per-step term. (Within a step a removed particle still counts in ΔKE_points and
ΔSE, so the per-step error terms are those of the paper; its energy then leaves through
``removed``.)

What depends on the shape function and the transfer. The paper derives its terms for linear
hats and FLIP increments (Eqs. 12-13). Eqs. 18-19, 30-31 and 34, the tangent forms and
Eq. 24 hold for any shape functions that are a partition of unity with consistent gradients
(the same S_vp scatters mass and momentum and gathers the velocity, and ∇S_vp makes both
the internal force and the strain increment): nothing in their derivation uses the hat's
form. Near a folded grid face the functions are different per velocity component (odd or
even images, :mod:`warpmpm.shape`); the identities still hold there because the momentum
scatter and the gather of each component use the same functions (transposes of each other)
and the face's constrained components have zero velocity. The transfer changes Eq. 13 and
hence ΔKE_points and the interpolation error; the algorithm error and its tangent forms
involve only grid velocities and stresses and do not change (:func:`interpolation_node_form`).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "COLUMNS",
    "N_COLUMNS",
    "WORK_COLUMNS",
    "EnergyLedger",
    "interpolation_node_form",
    "tangent_algorithm_error",
]

COLUMNS = (
    "ke_points0",
    "ke_points1",
    "ke_grid0",
    "ke_grid1",
    "grid_dv2",
    "point_dv2",
    "dse",
    "lform_early",
    "lform_late",
    "dissipation",
    "w_ext",
    "w_bc",
    "g_ext",
    "dke_grid_eq34",
    "musl_d",
    "pic_start",
    "pic_end",
    "flip_memory",
    "affine_drift",
    "bc_p2g",
    "momentum_x",
    "momentum_y",
    "momentum_z",
    "dt",
    "removed_mass",
    "removed_ke",
    "removed_se",
    "removed_px",
    "removed_py",
    "removed_pz",
    "damping_local",
    "damping_kinetic",
    "dse_exact",
    "contact_work",
    "contact_friction",
    "wall_work",
    "wall_friction",
)
N_COLUMNS = len(COLUMNS)
#: the columns whose sum is the step's external work W (Eq. 19)
WORK_COLUMNS = ("w_ext", "w_bc", "contact_work", "wall_work")
(
    KE_POINTS0,
    KE_POINTS1,
    KE_GRID0,
    KE_GRID1,
    GRID_DV2,
    POINT_DV2,
    DSE,
    LFORM_EARLY,
    LFORM_LATE,
    DISSIPATION,
    W_EXT,
    W_BC,
    G_EXT,
    DKE_GRID_EQ34,
    MUSL_D,
    PIC_START,
    PIC_END,
    FLIP_MEMORY,
    AFFINE_DRIFT,
    BC_P2G,
    MOMENTUM_X,
    MOMENTUM_Y,
    MOMENTUM_Z,
    DT,
    REMOVED_MASS,
    REMOVED_KE,
    REMOVED_SE,
    REMOVED_PX,
    REMOVED_PY,
    REMOVED_PZ,
    DAMPING_LOCAL,
    DAMPING_KINETIC,
    DSE_EXACT,
    CONTACT_WORK,
    CONTACT_FRICTION,
    WALL_WORK,
    WALL_FRICTION,
) = range(N_COLUMNS)


def tangent_algorithm_error(scheme, raw: dict[str, np.ndarray]) -> np.ndarray:
    """Algorithm error per step in the tangent-stiffness form of the scheme (a registered
    name or a :class:`~warpmpm.scheduler.Scheme`).

    With G = Σ_v Δv_v·f_ext Δt (zero without body force; the paper's Eq. 33 assumes f_ext = 0):

    * A scheme that applies a fraction a of the increment from v⁰ before the force scatter and
      b = 1 − a from v¹ after it (at most one stress stage on each side). The force-making
      stress is σ_f = σ⁰ + a L:Δε⁰ and σ¹ = σ_f + b L:Δε¹. With volumes fixed and the
      trapezoid rule (Eq. 31) over each partial update,
      ΔSE = Σ[½(σ⁰+σ_f):aΔε⁰ + ½(σ_f+σ¹):bΔε¹]V
          = Σ[a σ_f:Δε⁰ − ½a² Δε⁰:L:Δε⁰ + b σ_f:Δε¹ + ½b² Δε¹:L:Δε¹]V.
      Eq. 35 with σ = σ_f then gives, since a − ½ = ½ − b,
      ΔE_alg = ½Σσ_f:(Δε⁰+Δε¹)V − ΔSE = (b − ½)Σσ_f:(Δε⁰ − Δε¹)V + ½a²ΣΔε⁰:L:Δε⁰V − ½b²ΣΔε¹:L:Δε¹V,
      and by Eqs. 9, 10, 22 (the strain increment of the node field Δv is Δε¹ − Δε⁰),
      Σσ_f:(Δε¹ − Δε⁰)V = −Σ_v f_v·Δv_v Δt = −Σ_v m_v|Δv_v|² + G (constrained components
      have Δv = 0). Hence
      ΔE_alg = (2b − 1)(½Σ m_v|Δv_v|² − ½G) + ``lform_early`` − ``lform_late``,
      where the ledger's columns hold ½Σ δε:L:δε V of each stage's own increment δε.
      USF (a = 1, b = 0) is Eq. 42: −½Σ m_v|Δv_v|² + ½G + ½ΣΔε⁰:L:Δε⁰ V.
      USL (a = 0, b = 1) is Eq. 50: +½Σ m_v|Δv_v|² − ½G − ½ΣΔε¹:L:Δε¹ V.
      USAVG (a = b = ½, σ½ = σ⁰ + L:Δε⁰/2 makes the forces, σ¹ = σ½ + L:Δε¹/2):
      ΔE_alg = ⅛Σ(Δε⁰:L:Δε⁰ − Δε¹:L:Δε¹)V — the grid term cancels, leaving the difference of
      two strain-energy-like terms of opposite time levels, of either sign (its total error
      is ΔE_error = −ΔE_interpolation − ⅛Σ(Δε⁰:L:Δε⁰ − Δε¹:L:Δε¹)V, Eq. 17 with Eq. 24).
    * MUSL: the stress is updated with Δε̃ from the re-mapped velocities ṽ_v = Σ_p S_vp m_p u¹_p / m_v
      (u¹_p the particle's velocity field after the gather), forces come from σ⁰ as in USL.
      Starting from Eq. 35 with σ = σ⁰ and Δε = Δε̃,
      ΔE_alg = ½Σσ⁰:(Δε⁰ − Δε¹)V + Σσ⁰:(Δε¹ − Δε̃)V − ½ΣΔε̃:L:Δε̃ V.
      The first sum is USL's, ½Σ m_v|Δv_v|² − ½G (Eq. 44). In the second, Δε¹ − Δε̃ is the
      strain increment of the node field v¹ − ṽ, so by Eq. 9 it equals −Σ_v (v¹_v − ṽ_v)·f_v Δt,
      with f_v Δt = m_vΔv_v − f_ext Δt (constrained components drop out: there v¹ = ṽ). Hence
      ΔE_alg = ½Σ m_v|Δv_v|² − ½G − D − ½ΣΔε̃:L:Δε̃ V, D = Σ_v (v¹_v − ṽ_v)·(m_vΔv_v − f_ext Δt).
      With FLIP, m_v ṽ_v = m_v v⁰_v + Σ_v' m_vv' Δv_v' + Σ_p S_vp m_p(v⁰_p − Σ_v' S_v'p v⁰_v'), so
      D measures the lumped-versus-consistent mass difference of the velocity update; it
      vanishes for a single material point. The derivation holds for any transfer.

    None of this depends on the shape function or the transfer: only grid velocities, the
    force-making stress and the strain increments enter. These equal Eq. 19 exactly when the
    update is σ¹ = σ⁰ + L:Δε (hypoelastic) and volumes are held fixed (Eq. 31); otherwise they
    differ by O(Δt³) per step.
    """
    from .scheduler import Scheme, get_scheme

    sch = scheme if isinstance(scheme, Scheme) else get_scheme(scheme)
    stress = [(i, s) for i, s in enumerate(sch.stages) if s.kind == "stress"]
    i_f = sch.force_index()
    early = [s for i, s in stress if i < i_f]
    late = [s for i, s in stress if i > i_f]
    half_g = 0.5 * raw["g_ext"]
    if [s.field for s in early] == [] and [s.field for s in late] == ["vt"]:
        return (raw["grid_dv2"] - half_g) - raw["musl_d"] - raw["lform_late"]
    if (len(early) <= 1 and len(late) <= 1 and all(s.field == "v0" for s in early)
            and all(s.field == "v1" for s in late)):
        b = sum(s.fraction for s in late)
        return (2.0 * b - 1.0) * (raw["grid_dv2"] - half_g) + raw["lform_early"] - raw["lform_late"]
    raise ValueError(f"no tangent form of the algorithm error is known for scheme {sch.name!r}")


def interpolation_node_form(transfer: str, flip_fraction: float, raw: dict[str, np.ndarray]) -> np.ndarray:
    """The interpolation error of Eq. 18 from node and particle velocities (the paper's Eq. 24
    for FLIP), for transfer ``"FLIP"`` (``flip_fraction`` α: 1 pure FLIP, 0 PIC, between a
    blend) or ``"APIC"``.

    Notation: u_p(x) is particle p's velocity field (v_p for FLIP and PIC; v_p + C_p(x − x_p)
    for APIC), the scatter gives p_v = Σ_p S_vp m_p u_p(x_v), m_v v⁰_v = p_v except at
    constrained nodes, v̄_p = Σ_v S_vp v_v the gathered node velocity. Transfers gather
    FLIP (Eq. 13): v¹_p = v⁰_p + Σ_v S_vp Δv_v; PIC: v¹_p = v̄¹_p;
    blend: v¹_p = α(v⁰_p + Σ_v S_vp Δv_v) + (1 − α) v̄¹_p = v̄¹_p + α δ_p, δ_p = v⁰_p − v̄⁰_p;
    APIC: v¹_p = v̄¹_p, B¹_p = Σ_v S_vp v¹_v ⊗ (x_v − x_p), C_p = B_p D_p⁻¹,
    D_p = Σ_v S_vp (x_v − x_p)⊗(x_v − x_p) (diagonal; Δx²/4 for the quadratic B-spline).

    * FLIP (Eq. 24): Σ_p m_p v⁰_p·Δv_p = Σ_v p_v·Δv_v = Σ_v m_v v⁰_v·Δv_v, hence
      E_F = ½Σ_v m_v|Δv_v|² − ½Σ_p m_p|Σ_v S_vp Δv_v|² (``grid_dv2 − point_dv2``) ≥ 0.
      This needs only that the scatter and the gather use the same S_vp, not the hat's form.
    * PIC and APIC: write Eq. 18 as (KE¹_grid − KE¹_points) + (KE⁰_points − KE⁰_grid) and take
      as the particles' kinetic energy that of their velocity fields spread by the shape
      function, ½m_p Σ_v S_vp |u_p(x_v)|² = ½m_p(|v_p|² + tr(C_p D_p C_pᵀ)) (Σ_v S_vp(x_v − x_p) = 0;
      for PIC C_p = 0, the usual ½m_p|v_p|²). Expanding the squares with Σ_p S_vp m_p = m_v:
      KE⁰_points − KE⁰_grid = ½Σ_p m_p Σ_v S_vp|u⁰_p(x_v) − v⁰_v|² + Σ_v v⁰_v·(p_v − m_v v⁰_v)
      (``pic_start + bc_p2g``), and since the gather's u¹_p is the S_vp-weighted least-squares
      fit of the node velocities (a constant for PIC, an affine field for APIC), its residual
      is orthogonal to the fit and KE¹_grid − KE¹_fit = ½Σ_p m_p Σ_v S_vp|v¹_v − u¹_p(x_v)|²
      (``pic_end``). APIC's fit is made at x⁰ with D_p(x⁰); the particle then carries B¹_p to
      x¹, where its kinetic energy is measured with D_p(x¹): ``affine_drift`` is that change.
      E_PIC = pic_start + pic_end + bc_p2g ≥ 0 when no prescribed velocity is non-zero;
      E_APIC = pic_start + pic_end + bc_p2g − affine_drift (≥ 0 for the quadratic B-spline).
    * Blend α: KE¹_points(α) = ½Σm_p|v̄¹_p + αδ_p|² is quadratic in α, so
      E(α) = α E_F + (1 − α) E_PIC + α(1 − α) ``flip_memory``, with flip_memory = ½Σm_p|δ_p|²;
      each term ≥ 0.

    APIC's B_p is stored (not C_p): P2G with C_p = B_p D_p(x_p)⁻¹ conserves angular momentum
    Σ_p (x_p × m_p v_p + m_p ε:B_pᵀ) exactly for every shape function.
    """
    t = transfer.upper()
    flip = raw["grid_dv2"] - raw["point_dv2"]
    pic = raw["pic_start"] + raw["pic_end"] + raw["bc_p2g"]
    if t == "APIC":
        return pic - raw["affine_drift"]
    if t in ("FLIP", "PIC"):
        a = 0.0 if t == "PIC" else float(flip_fraction)
        if a == 1.0:
            return flip
        return a * flip + (1.0 - a) * pic + a * (1.0 - a) * raw["flip_memory"]
    raise ValueError(f"unknown transfer {transfer!r}: choose 'FLIP', 'PIC' or 'APIC'")


@dataclass
class EnergyLedger:
    """Host-side history of the energy ledger.

    Attributes:
        scheme: the update scheme's name (selects the tangent form).
        energy_initial: ½Σ m_p|v_p|² at the start (strain energy is measured from the
            initial state, so it starts at zero).
        transfer: ``"FLIP"``, ``"PIC"`` or ``"APIC"`` (selects the node form of the
            interpolation error, :func:`interpolation_node_form`).
        flip_fraction: the FLIP fraction α of a ``"FLIP"`` transfer (1: pure FLIP).
    """

    scheme: str
    energy_initial: float
    transfer: str = "FLIP"
    flip_fraction: float = 1.0
    _chunks: list = field(default_factory=list)

    def append(self, rows: np.ndarray) -> None:
        """Add per-step rows, shape (steps, N_COLUMNS), float64."""
        if len(rows):
            self._chunks.append(np.array(rows, dtype=np.float64))

    @property
    def steps(self) -> int:
        return sum(len(c) for c in self._chunks)

    def raw(self, since: int = 0) -> dict[str, np.ndarray]:
        """Raw per-step columns, each shape (steps − since,): the steps after the first ``since``
        (read from the chunks that hold them only)."""
        chunks, first = [], self.steps
        for c in reversed(self._chunks):
            if first <= since:
                break
            first -= len(c)
            chunks.insert(0, c)
        data = np.concatenate(chunks)[max(since - first, 0):] if chunks else np.zeros((0, N_COLUMNS))
        return {name: data[:, j] for j, name in enumerate(COLUMNS)}

    def terms(self) -> dict[str, np.ndarray]:
        """Every per-step term of the paper and the running sums, each shape (steps,).

        Keys: ``step``, ``time`` (after the step), the raw columns, ``dke_points`` (Eq. 21), ``dke_grid``
        (Eq. 20), ``interpolation`` (Eq. 18), ``interpolation_eq24`` (Eq. 24 for FLIP; the node
        form of :func:`interpolation_node_form` for the other transfers), ``work``,
        ``algorithm`` (Eq. 19), ``error`` (Eq. 17), ``algorithm_tangent`` and
        ``error_tangent`` (Eqs. 42-43 / 50-51 / USAVG / MUSL), ``kinetic`` and ``strain`` (energies
        after each step, of the particles present), ``total`` (kinetic + strain), ``stored``
        (strain − dissipated), ``removed`` (energy carried off by removed particles), ``damped``
        (energy taken out by damping), ``strain_exact`` (Σ V⁰ W(F) − its start, for materials with
        a stored-energy function), ``contact`` (work of the contact and wall corrections, part of
        ``work``), ``friction`` (its frictional part, ≥ 0, dissipated), ``cum_*`` running sums of
        interpolation, algorithm, error, work, dissipation, contact, friction, and ``balance`` =
        total + removed + damped − E₀ − cum_work − cum_error (zero to round-off).
        """
        r = self.raw()
        n = len(r["dse"])
        t: dict[str, np.ndarray] = {"step": np.arange(1, n + 1), "time": np.cumsum(r["dt"])}
        t.update(r)
        t["dke_points"] = r["ke_points1"] - r["ke_points0"]
        t["dke_grid"] = r["ke_grid1"] - r["ke_grid0"]
        t["interpolation"] = t["dke_grid"] - t["dke_points"]
        t["interpolation_eq24"] = interpolation_node_form(self.transfer, self.flip_fraction, r)
        t["work"] = sum(r[c] for c in WORK_COLUMNS)
        t["contact"] = r["contact_work"] + r["wall_work"]
        t["friction"] = r["contact_friction"] + r["wall_friction"]
        t["algorithm"] = -t["dke_grid"] + t["work"] - r["damping_local"] - r["dse"]
        t["error"] = -t["interpolation"] - t["algorithm"]
        try:
            t["algorithm_tangent"] = tangent_algorithm_error(self.scheme, r)
            t["error_tangent"] = -t["interpolation_eq24"] - t["algorithm_tangent"]
        except ValueError:
            pass
        t["kinetic"] = r["ke_points1"] - r["removed_ke"]
        t["strain"] = np.cumsum(r["dse"] - r["removed_se"])
        t["total"] = t["kinetic"] + t["strain"]
        t["stored"] = t["strain"] - np.cumsum(r["dissipation"])
        t["removed"] = np.cumsum(r["removed_ke"] + r["removed_se"])
        t["damped"] = np.cumsum(r["damping_local"] + r["damping_kinetic"])
        t["strain_exact"] = np.cumsum(r["dse_exact"])
        for name in ("interpolation", "algorithm", "error", "work", "dissipation", "contact", "friction"):
            t["cum_" + name] = np.cumsum(t[name])
        t["balance"] = (t["total"] + t["removed"] + t["damped"] - self.energy_initial - t["cum_work"]
                        - t["cum_error"])
        return t

    def to_csv(self, path) -> None:
        """Write :meth:`terms` as CSV, one row per step, full float64 precision."""
        t = self.terms()
        names = list(t)
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(names)
            for i in range(len(t["step"])):
                w.writerow([repr(float(t[k][i])) if k not in ("step",) else int(t[k][i]) for k in names])
