"""A material of one's own, written outside ``warpmpm/`` and ``materials/``: a Kelvin-Voigt solid.
===============================================================================================

Kelvin-Voigt: a spring and a dashpot in parallel, σ = C:ε + 2η ė + ζ tr(ε̇) I, where
ė = dev ε̇ — isotropic elasticity (E, ν) plus shear viscosity η and bulk viscosity ζ. In a
bar with lateral rollers (ν = 0, uniaxial strain) the axial stress is σ = E ε + η_L ε̇,
η_L = 4η/3 + ζ, so mode n of the paper's bar (Sec. 4.2) is a damped oscillator
T'' + 2γ T' + ω² T = 0 with

    ω = β_n c,   γ = η_L β_n² / (2ρ):   the mechanical energy decays as exp(−2γt).

This script builds the material on warpmpm's public interface only — a ``wp.struct`` of
parameters and a ``wp.func`` of the fixed signature, returned by a cached factory — runs the
bar with it and compares the measured decay rate with γ. Run it from the repository root::

    PYTHONPATH=. python3 examples/user_material.py [--device cuda:0] [--periods 3] [--eta 6]

The update, per increment Δε over Δt (strain rate Δε/Δt held constant over the step):

* elastic stress σₑ (kept in the internal variables, 6 slots, Voigt order 11, 22, 33, 23, 13, 12):
  σₑ¹ = σₑ⁰ + λ tr(Δε) I + 2μ Δε;
* total stress σ¹ = σₑ¹ + (2η/Δt) dev Δε + (ζ/Δt) tr(Δε) I;
* tangent L = dσ¹/dΔε: isotropic with λ' = λ + (ζ − ⅔η)/Δt, μ' = μ + η/Δt;
* dissipation = the dashpot work (2η dev Δε : dev Δε + ζ tr(Δε)²)/Δt ≥ 0.

The dashpot adds an explicit-diffusion limit on the time step, Δt < ρ Δx² / (2 η_L); the
solver's wave-speed limit does not know it, so :func:`main` checks it.
"""

import argparse
import functools
import math
import sys
from dataclasses import dataclass

import numpy as np
import warp as wp

import warpmpm as mpm


@functools.cache
def _build(precision: mpm.Precision):
    """Parameter struct and update function for one precision (cached: the same objects
    every time, so the solver builds its stress kernel once)."""
    scalar, mat33, mat66 = precision.scalar, precision.mat33, precision.mat66

    @wp.struct
    class KelvinVoigtParams:
        lam: scalar  # Lamé λ (stress)
        mu: scalar  # shear modulus μ (stress)
        eta: scalar  # shear viscosity η (stress × time)
        zeta: scalar  # bulk viscosity ζ (stress × time)

    @wp.func
    def kelvin_voigt_update(
        p: KelvinVoigtParams,
        sigma: mat33,
        deps: mat33,
        dspin: mat33,
        dt: scalar,
        q: wp.array2d(dtype=scalar),
        row: int,
    ):
        eye = wp.identity(n=3, dtype=scalar)
        se = mat33(q[row, 0], q[row, 5], q[row, 4],
                   q[row, 5], q[row, 1], q[row, 3],
                   q[row, 4], q[row, 3], q[row, 2])
        tr = deps[0, 0] + deps[1, 1] + deps[2, 2]
        se = se + p.lam * tr * eye + scalar(2.0) * p.mu * deps
        q[row, 0] = se[0, 0]
        q[row, 1] = se[1, 1]
        q[row, 2] = se[2, 2]
        q[row, 3] = se[1, 2]
        q[row, 4] = se[0, 2]
        q[row, 5] = se[0, 1]
        dev = deps - (tr / scalar(3.0)) * eye
        inv_dt = scalar(1.0) / dt
        s1 = se + (scalar(2.0) * p.eta * inv_dt) * dev + (p.zeta * inv_dt * tr) * eye
        lam_t = p.lam + (p.zeta - scalar(2.0) * p.eta / scalar(3.0)) * inv_dt
        mu_t = p.mu + p.eta * inv_dt
        L = mat66()
        for i in range(3):
            for j in range(3):
                L[i, j] = lam_t
            L[i, i] = lam_t + scalar(2.0) * mu_t
            L[i + 3, i + 3] = mu_t
        diss = (scalar(2.0) * p.eta * wp.ddot(dev, dev) + p.zeta * tr * tr) * inv_dt
        return s1, L, diss

    return KelvinVoigtParams, kelvin_voigt_update


@dataclass(frozen=True)
class KelvinVoigt(mpm.Material):
    """Kelvin-Voigt viscoelastic solid.

    Attributes:
        E: Young's modulus (stress); > 0.
        nu: Poisson's ratio; in (-1, 0.5).
        eta: shear viscosity η (stress × time); ≥ 0.
        zeta: bulk viscosity ζ (stress × time); ≥ 0.
    Internal variables: the elastic stress σₑ (6 per particle).
    """

    E: float
    nu: float = 0.0
    eta: float = 0.0
    zeta: float = 0.0

    n_internal = 6

    def __post_init__(self):
        if not (math.isfinite(self.E) and self.E > 0):
            raise ValueError(f"KelvinVoigt: E must be > 0, got E={self.E!r}")
        if not (-1.0 < self.nu < 0.5):
            raise ValueError(f"KelvinVoigt: nu must lie in (-1, 0.5), got nu={self.nu!r}")
        for name in ("eta", "zeta"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"KelvinVoigt: {name} must be >= 0, got {name}={v!r}")

    @property
    def lame(self):
        return self.E * self.nu / ((1 + self.nu) * (1 - 2 * self.nu)), self.E / (2 * (1 + self.nu))

    def kernel(self, precision: mpm.Precision) -> mpm.MaterialKernel:
        params_type, update = _build(precision)
        p = params_type()
        lam, mu = self.lame
        p.lam, p.mu = precision.scalar(lam), precision.scalar(mu)
        p.eta, p.zeta = precision.scalar(self.eta), precision.scalar(self.zeta)
        return mpm.MaterialKernel(params=p, update=update)

    def wave_speed(self, density: float) -> float:
        lam, mu = self.lame
        return math.sqrt((lam + 2 * mu) / density)

    def viscous_dt_limit(self, density: float, cell_size: float) -> float:
        """Explicit-diffusion limit ρ Δx² / (2 η_L) of the dashpot (time), η_L = 4η/3 + ζ."""
        eta_l = 4 * self.eta / 3 + self.zeta
        return math.inf if eta_l == 0 else density * cell_size**2 / (2 * eta_l)


def run_bar(eta: float = 6.0, periods: float = 3.0, mode: int = 1, scheme: str = "USL", device=None,
            dt_fraction: float = 0.1) -> dict:
    """The paper's bar (length 25, Δx = 1, E = 100, ρ = 1, ν = 0, v₀ = 0.1) made of
    Kelvin-Voigt material with shear viscosity ``eta``. Returns the measured and exact decay
    rates γ and a few ledger figures."""
    length, dx, E, rho, v0 = 25.0, 1.0, 100.0, 1.0, 0.1
    material = KelvinVoigt(E=E, nu=0.0, eta=eta)
    c = math.sqrt(E / rho)
    dt = dt_fraction * dx / c
    if dt >= material.viscous_dt_limit(rho, dx):
        raise ValueError(f"dt={dt:g} exceeds the dashpot's stability limit {material.viscous_dt_limit(rho, dx):g}: "
                         f"lower eta or dt_fraction")
    beta = (2 * mode - 1) * math.pi / (2 * length)
    grid = mpm.Grid(cell_size=dx, cells=(int(length / dx) + 2, 1, 1),
                    boundaries={"x-": "fixed", "y-": "roller", "y+": "roller", "z-": "roller", "z+": "roller"})
    body = mpm.Body(mpm.Box((0, 0, 0), (length, dx, dx)), material, density=rho, ppc=2,
                    velocity=lambda x: np.c_[v0 * np.sin(beta * x[:, 0]), np.zeros((len(x), 2))], name="kv-bar")
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=scheme, dt=dt, precision="float64", update_volume=False),
                           run=mpm.RunConfig(energy=True),
                           device=device)
    sim = mpm.Simulation(grid, [body], cfg)
    omega = beta * c
    sim.run(int(round(periods * 2 * math.pi / omega / sim.dt)))
    t = sim.ledger.terms()
    mech = t["kinetic"] + t["stored"]  # kinetic + (strain − dissipated)
    # the energy of a damped mode oscillates at 2ω about exp(−2γt): average it over windows of
    # half a period, then fit log(mean energy) = a − 2γ t
    w = max(1, int(round(math.pi / omega / sim.dt)))
    k = len(mech) // w
    means = mech[: k * w].reshape(k, w).mean(axis=1)
    centres = t["time"][: k * w].reshape(k, w).mean(axis=1)
    slope = np.polyfit(centres, np.log(means), 1)[0]
    eta_l = 4 * eta / 3
    return {
        "gamma_measured": -0.5 * slope,
        "gamma_exact": eta_l * beta**2 / (2 * rho),
        "dissipation_min": float(t["dissipation"].min()),
        "dissipated": float(t["cum_dissipation"][-1]),
        "energy_initial": sim.ledger.energy_initial,
        "cum_error": float(t["cum_error"][-1]),
        "steps": sim.steps,
        "device": str(sim.device),
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--eta", type=float, default=6.0, help="shear viscosity η (stress × time)")
    ap.add_argument("--periods", type=float, default=3.0, help="periods of mode 1 to run")
    ap.add_argument("--scheme", default="USL", help="USF, USL, MUSL or USAVG")
    ap.add_argument("--device", default=None, help="Warp device (cpu, cuda:0); default: cuda:0 if present")
    args = ap.parse_args(argv)
    from warpmpm.warp_setup import quiet_warp

    quiet_warp()
    # first check the material's tangent L against central differences of its own update,
    # with the single-point driver (which runs any Material, not only the built-in ones)
    from materials.driver import PointDriver

    drv = PointDriver(KelvinVoigt(E=100.0, nu=0.25, eta=args.eta, zeta=1.0))
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 3)) * 1e-3
    L, L_fd = drv.tangent_fd(np.zeros((3, 3)), a + a.T, dt=0.01, q0=np.full(6, 0.1))
    tangent_error = float(np.max(np.abs(L - L_fd)) / np.max(np.abs(L)))
    print(f"Kelvin-Voigt tangent L against central differences: max relative error {tangent_error:.1e}")
    r = run_bar(eta=args.eta, periods=args.periods, scheme=args.scheme, device=args.device)
    r["tangent_error"] = tangent_error
    print(f"Kelvin-Voigt bar, mode 1, {r['steps']} steps on {r['device']} ({args.scheme})")
    print(f"  decay rate γ: measured {r['gamma_measured']:.5f}, exact η_L β²/(2ρ) = {r['gamma_exact']:.5f} "
          f"({(r['gamma_measured'] / r['gamma_exact'] - 1) * 100:+.2f} %)")
    print(f"  dissipated {r['dissipated']:.5f} of {r['energy_initial']:.5f} initial energy; "
          f"smallest per-step dissipation {r['dissipation_min']:.3e} (>= 0)")
    print(f"  ledger error (Eq. 17), cumulative: {r['cum_error']:.3e}")
    return r


if __name__ == "__main__":
    main(sys.argv[1:])
