"""The energy ledger of Bardenhagen (2002), Sec. 3: every term, every step.

Device side, each step adds its terms into one row of a float64 array (columns below) and
into running totals, with no host synchronisation; rows are read back in batches. Host
side, :class:`EnergyLedger` holds the per-step history and derives the paper's terms.

Raw columns (per step, float64, energy units):

=================  ==========================================================================
``ke_points0/1``   ½Σ_p m_p|v_p|² before / after the step (Eq. 21)
``ke_grid0/1``     ½Σ_v m_v|v_v|² with v⁰ / v¹ (Eq. 20)
``grid_dv2``       ½Σ_v m_v|Δv_v|² (Eq. 24, first sum)
``point_dv2``      ½Σ_p m_p|Δv_p|² = ½Σ_vv' m_vv' Δv_v·Δv_v' (Eq. 24, second sum; Eq. 25)
``dse``            strain-energy increment ½Σ_p(σ⁰V¹ + σ¹V⁰):Δε (Eq. 30; Eq. 31 when V¹ = V⁰)
``lform``          ½Σ_p Δε:L:Δε V⁰ with the increment the stress update used (Eqs. 42, 50)
``dissipation``    energy dissipated by the materials (plastic, viscous work)
``w_ext``          work of the body force on the grid, Σ_v f_ext·½(v⁰+v¹)Δt
``w_bc``           work of the boundary reactions, Σ_v r_v·½(v⁰+v¹)Δt, r_v Δt = m_vΔv_v − (f_v + f_ext)Δt
``g_ext``          Σ_v Δv_v·f_ext Δt (enters the tangent forms when a body force acts)
``dke_grid_eq34``  −½Σ_p σ:(Δε⁰+Δε¹)V with the force-making stress (Eq. 34)
``musl_d``         MUSL only: D = Σ_v (v¹_v − ṽ_v)·(m_vΔv_v − f_ext Δt), ṽ re-mapped velocities
``momentum_x/y/z`` Σ_p m_p v¹_p after the step over the particles still present (not energy)
``dt``             the step's time step (time)
``removed_*``      mass, kinetic energy ½m|v¹|², strain energy and momentum of particles removed
                   this step on leaving the grid (``SolverConfig(out_of_grid="remove")``)
=================  ==========================================================================

Derived (per step):

* ΔKE_points (Eq. 21), ΔKE_grid (Eq. 20);
* interpolation error ΔE_interpolation = ΔKE_grid − ΔKE_points (Eq. 18), and the same from
  node velocity changes, ``grid_dv2 − point_dv2`` (Eq. 24): equal to round-off;
* external work W = w_ext + w_bc; algorithm error
  ΔE_algorithm = −ΔKE_grid + W − ΔSE (Eq. 19; W = 0 in free vibration);
* total error ΔE_error = −ΔE_interpolation − ΔE_algorithm (Eq. 17) = ΔKE_points + ΔSE − W;
* tangent-stiffness forms of the algorithm and total error (see :func:`tangent_algorithm_error`).

Balance: kinetic + strain (of the particles present) + removed = E₀ + Σ W + Σ ΔE_error, to
round-off at every step. (Within a step a removed particle still counts in ΔKE_points and
ΔSE, so the per-step error terms are those of the paper; its energy then leaves through
``removed``.)
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "COLUMNS",
    "N_COLUMNS",
    "EnergyLedger",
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
    "lform",
    "dissipation",
    "w_ext",
    "w_bc",
    "g_ext",
    "dke_grid_eq34",
    "musl_d",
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
)
N_COLUMNS = len(COLUMNS)
(
    KE_POINTS0,
    KE_POINTS1,
    KE_GRID0,
    KE_GRID1,
    GRID_DV2,
    POINT_DV2,
    DSE,
    LFORM,
    DISSIPATION,
    W_EXT,
    W_BC,
    G_EXT,
    DKE_GRID_EQ34,
    MUSL_D,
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
) = range(N_COLUMNS)


def tangent_algorithm_error(scheme: str, raw: dict[str, np.ndarray]) -> np.ndarray:
    """Algorithm error per step in the tangent-stiffness form of the scheme.

    With G = Σ_v Δv_v·f_ext Δt (zero without body force; the paper's Eq. 33 assumes f_ext = 0):

    * USF (Eq. 42): ΔE_alg = −½Σ m_v|Δv_v|² + ½G + ½Σ Δε⁰:L:Δε⁰ V
    * USL (Eq. 50): ΔE_alg = +½Σ m_v|Δv_v|² − ½G − ½Σ Δε¹:L:Δε¹ V
    * MUSL: the stress is updated with Δε̃ from the re-mapped velocities ṽ_v = Σ_p S_vp m_p v¹_p / m_v,
      forces come from σ⁰ as in USL. Starting from Eq. 35 with σ = σ⁰ and Δε = Δε̃,
      ΔE_alg = ½Σσ⁰:(Δε⁰ − Δε¹)V + Σσ⁰:(Δε¹ − Δε̃)V − ½ΣΔε̃:L:Δε̃ V.
      The first sum is USL's, ½Σ m_v|Δv_v|² − ½G (Eq. 44). In the second, Δε¹ − Δε̃ is the
      strain increment of the node field v¹ − ṽ, so by Eq. 9 it equals −Σ_v (v¹_v − ṽ_v)·f_v Δt,
      with f_v Δt = m_vΔv_v − f_ext Δt (constrained components drop out: there v¹ = ṽ). Hence
      ΔE_alg = ½Σ m_v|Δv_v|² − ½G − D − ½ΣΔε̃:L:Δε̃ V, D = Σ_v (v¹_v − ṽ_v)·(m_vΔv_v − f_ext Δt).
      Since m_v ṽ_v = m_v v⁰_v + Σ_v' m_vv' Δv_v', D measures the lumped-versus-consistent mass
      difference of the velocity update; it vanishes for a single material point.

    These equal Eq. 19 exactly when the update is σ¹ = σ⁰ + L:Δε (hypoelastic) and volumes
    are held fixed (Eq. 31); otherwise they differ by O(Δt³) per step.
    """
    half_g = 0.5 * raw["g_ext"]
    if scheme == "USF":
        return -(raw["grid_dv2"] - half_g) + raw["lform"]
    if scheme == "USL":
        return (raw["grid_dv2"] - half_g) - raw["lform"]
    if scheme == "MUSL":
        return (raw["grid_dv2"] - half_g) - raw["musl_d"] - raw["lform"]
    raise ValueError(f"no tangent form of the algorithm error is known for scheme {scheme!r}")


@dataclass
class EnergyLedger:
    """Host-side history of the energy ledger.

    Attributes:
        scheme: the update scheme's name (selects the tangent form).
        energy_initial: ½Σ m_p|v_p|² at the start (strain energy is measured from the
            initial state, so it starts at zero).
    """

    scheme: str
    energy_initial: float
    _chunks: list = field(default_factory=list)

    def append(self, rows: np.ndarray) -> None:
        """Add per-step rows, shape (steps, N_COLUMNS), float64."""
        if len(rows):
            self._chunks.append(np.array(rows, dtype=np.float64))

    @property
    def steps(self) -> int:
        return sum(len(c) for c in self._chunks)

    def raw(self) -> dict[str, np.ndarray]:
        """Raw per-step columns, each shape (steps,)."""
        data = np.concatenate(self._chunks) if self._chunks else np.zeros((0, N_COLUMNS))
        return {name: data[:, j] for j, name in enumerate(COLUMNS)}

    def terms(self) -> dict[str, np.ndarray]:
        """Every per-step term of the paper and the running sums, each shape (steps,).

        Keys: ``step``, ``time`` (after the step), the raw columns, ``dke_points`` (Eq. 21), ``dke_grid``
        (Eq. 20), ``interpolation`` (Eq. 18), ``interpolation_eq24`` (Eq. 24), ``work``,
        ``algorithm`` (Eq. 19), ``error`` (Eq. 17), ``algorithm_tangent`` and
        ``error_tangent`` (Eqs. 42-43 / 50-51 / MUSL), ``kinetic`` and ``strain`` (energies
        after each step, of the particles present), ``total`` (kinetic + strain), ``stored``
        (strain − dissipated), ``removed`` (energy carried off by removed particles),
        and ``cum_*`` running sums of interpolation, algorithm, error, work, dissipation.
        """
        r = self.raw()
        n = len(r["dse"])
        t: dict[str, np.ndarray] = {"step": np.arange(1, n + 1), "time": np.cumsum(r["dt"])}
        t.update(r)
        t["dke_points"] = r["ke_points1"] - r["ke_points0"]
        t["dke_grid"] = r["ke_grid1"] - r["ke_grid0"]
        t["interpolation"] = t["dke_grid"] - t["dke_points"]
        t["interpolation_eq24"] = r["grid_dv2"] - r["point_dv2"]
        t["work"] = r["w_ext"] + r["w_bc"]
        t["algorithm"] = -t["dke_grid"] + t["work"] - r["dse"]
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
        for name in ("interpolation", "algorithm", "error", "work", "dissipation"):
            t["cum_" + name] = np.cumsum(t[name])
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
