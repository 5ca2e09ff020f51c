"""Small decomposed scenes for ``tests/test_mpi.py``, run under ``mpiexec -n N``: every rank
runs a scene split over ``MPI.COMM_WORLD``, rank 0 runs it again in one process and prints one
JSON line per case with the largest differences. Modes:

* ``compare CASE...``: CASE is ``scene:scheme:shape[:transfer]:steps`` (scenes below);
* ``write PATH STEPS [SCENE]`` / ``resume PATH STEPS TOTAL [SCENE]``: a checkpoint written after
  STEPS steps, and a run restored from it continued to TOTAL steps, against one process run
  TOTAL steps (SCENE: ``translate`` unless given);
* ``pieces DIR`` / ``fields DIR [SCENE]``: each rank writes its ParaView piece (with the output
  fields; SCENE ``pair`` unless given);
* ``fail out|nan|crush|modulus``: a particle leaves the grid / a velocity turns NaN on the last
  rank / a block is crushed against a fixed face (the collapse guard) / a material's
  wave_modulus gives the adaptive Δt M < 0; every
  rank prints the error it stopped with;
* ``follower STEPS``: a follower pressure on a pre-stretched face acts beyond the ghost layers;
  every rank prints the error it stopped with;
* ``rows CASE...``: each step's particles sent and received on every rank, with the rows and
  bytes migration moved between host and device in that step.
* ``comms``: runs built one after the other on one communicator, stepped in turns; every rank
  prints which communicators they talk over and rank 0 whether the turns changed the results;
* ``recorder``: a Recorder with the particles gathered on rank 0 (the default); every rank
  prints its frames and progress calls, rank 0 its frames' largest difference from one process;
* ``interrupt``: an interrupt (Ctrl-C) on the last rank alone, in a step of a run and in its
  last step; every rank prints the step it stopped at, and the run goes on against one process;
* ``save_load DIR``: a checkpoint saved (rank 0's file system slow) and loaded at once on
  every rank, then one that rank 0 cannot write; every rank prints what it got;
* ``pieces_fail DIR``: a PieceWriter whose output folder rank 0 cannot make, then one whose
  piece the last rank cannot write; every rank prints what it got;
* ``restore_memory DIR STEPS``: a checkpoint written after STEPS steps and restored; rank 0
  prints each rank's particles, capacity and the device bytes the restore allocated.
* ``evaluations [RX RY RZ]``: a body whose velocity, stress and internal functions count the
  rows they are called on; rank 0 prints every rank's counts;
* ``bad_stress``: a stress not symmetric at the body's last particle, blocks along z; every
  rank prints the error it stopped with and the one a single process stops with.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import sys
import warnings

import numpy as np

LOADS: list = []
CONTACT: list = []  # the scene's Contact, if it has one
WALLS: list = []  # the scene's friction walls
SPLIT: list = []  # the one axis a scene asks to split (0, 1, 2); empty: blocks chosen automatically


# the device of every run (the GPU session runs the same cases on CUDA, one GPU per rank)
DEVICE = os.environ.get("WARPMPM_TEST_DEVICE", "cpu")


def build(scene: str, scheme: str, shape: str, transfer: str = "FLIP", **extra):
    """(grid, bodies, config) of a scene; ``loads`` of the scene are in :data:`LOADS` after the call."""
    LOADS.clear()
    SPLIT.clear()
    CONTACT.clear()
    WALLS.clear()
    precision = "float64"
    if scene.endswith("_f32"):  # float32 with the packed grid (its default)
        scene, precision = scene[:-4], "float32"
    import warpmpm as mpm
    from helpers import solver_config
    from materials import Hypoelastic

    cfg = dict(precision=precision, device=DEVICE, energy=True, scheme=scheme, shape_function=shape, cfl=extra.pop("cfl", 0.4))
    if transfer != "FLIP":
        cfg["transfer"] = transfer
    if scene == "shear":  # a block sheared across the cut: particles cross both ways in one step
        grid = mpm.Grid(cell_size=1.0, cells=(18, 7, 7))
        body = mpm.Body(mpm.Box((7.0, 1.5, 1.5), (11.0, 5.5, 5.5)), Hypoelastic(E=60.0, nu=0.3), density=1.0, ppc=2,
                        velocity=lambda x: np.stack([1.5 * (x[:, 1] - 3.5), 0.0 * x[:, 0], 0.0 * x[:, 0]], axis=1))
        return grid, [body], solver_config(**cfg, gravity=(0.0, 0.0, 0.0), **extra)
    if scene == "exit_cut":  # a block across the cut leaving through z+: both ranks remove, at the cut too
        SPLIT.append(0)
        cfg["out_of_grid"] = "remove"
        grid = mpm.Grid(cell_size=1.0, cells=(8, 6, 6), boundaries={"y-": "roller"})
        body = mpm.Body(mpm.Box((2.0, 0.0, 1.5), (6.0, 3.0, 4.5)), Hypoelastic(E=60.0, nu=0.3), density=1.0, ppc=2,
                        velocity=lambda x: np.stack([0.05 * np.sin(x[:, 1]), 0.02 * x[:, 0], 3.0 + 0.1 * x[:, 0]], axis=1))
        return grid, [body], solver_config(**cfg, gravity=(0.0, -0.5, 0.0), **extra)
    if scene == "exit_contact":  # a body leaving through y+ beside one at rest, each with its own field
        # split along z, each rank holds particles of both: the leaving body's start on the rank
        # is past the other's particles there
        SPLIT.append(2)
        grid = mpm.Grid(cell_size=1.0, cells=(12, 6, 6))
        material = Hypoelastic(E=60.0, nu=0.3)
        a = mpm.Body(mpm.Box((1.0, 1.0, 1.0), (4.0, 4.0, 5.0)), material, density=1.0, ppc=2, name="a")
        b = mpm.Body(mpm.Box((7.0, 1.0, 1.0), (10.0, 3.0, 5.0)), material, density=1.0, ppc=2, name="b",
                     velocity=(0.0, 3.0, 0.0))
        CONTACT.append(mpm.Contact("frictionless"))
        return grid, [a, b], solver_config(**cfg, gravity=(0.0, 0.0, 0.0), **extra)
    if scene == "crush":  # a block driven into a fixed face at twice its wave speed, crushed across the ranks
        material = Hypoelastic(E=1e4, nu=0.3)
        grid = mpm.Grid(cell_size=0.1, cells=(14, 4, 4), boundaries={"x-": "fixed"})
        body = mpm.Body(mpm.Box((0.2, 0.1, 0.1), (0.6, 0.3, 0.3)), material, density=1.0,
                        velocity=(-2.0 * material.wave_speed(1.0), 0.0, 0.0))
        return grid, [body], solver_config(**dict(cfg, cfl=0.5), **extra)
    if scene == "bad_modulus":  # adaptive Δt from a material whose wave_modulus gives M < 0
        from helpers import BadModulus

        grid = mpm.Grid(cell_size=1.0, cells=(12, 6, 6))
        body = mpm.Body(mpm.Box((3.0, 0.0, 1.0), (9.0, 3.0, 4.0)), BadModulus(E=60.0, nu=0.3), density=1.0, ppc=2,
                        velocity=(1.2, 0.0, 0.0), name="block")
        return grid, [body], solver_config(**dict(cfg, adaptive_dt=True), **extra)
    if scene.startswith(("translate", "exit")):  # a block moving along x through the ranks, under gravity
        cells, lo, hi, speed = ((12, 6, 6), (1.0, 0.0, 1.0), (5.0, 3.0, 4.0), 1.2) if scene.startswith("translate") \
            else ((8, 6, 6), (4.0, 0.0, 1.0), (7.0, 3.0, 4.0), 3.0)
        if scene == "translate_adaptive":  # Δt from the largest speed on any rank, every step
            cfg["adaptive_dt"] = True
        if scene == "exit_remove":  # particles leaving through x+ removed, their energy booked
            cfg["out_of_grid"] = "remove"
        if scene == "translate_loaded":  # a point load on particles crossing ranks; per-particle errors
            cfg["particle_error"] = True
            LOADS.append(mpm.PointLoad(body=0, force=(0.5, 0.2, 0.0), particles=lambda x: x[:, 0] > 4.0))
        if scene == "translate_traction":  # a surface load, acting at the particles' faces, crossing ranks
            LOADS.append(mpm.Traction(body=0, face="x+", traction=(0.4, 0.1, 0.0)))
        grid = mpm.Grid(cell_size=1.0, cells=cells, boundaries={"y-": "roller"})

        def velocity(x):
            return np.stack([speed + 0.05 * np.sin(x[:, 1]), 0.02 * x[:, 0], 0.01 * x[:, 1]], axis=1)

        material = Hypoelastic(E=60.0, nu=0.3)
        if scene == "translate_neo":  # Δt from each rank's current wave speed too (a hyperelastic material)
            from materials import NeoHookean

            material, cfg["adaptive_dt"] = NeoHookean(E=60.0, nu=0.3), True
        body = mpm.Body(mpm.Box(lo, hi), material, density=1.0, velocity=velocity, ppc=2)
        cfg["gravity"] = (0.0, -0.5, 0.0)
        return grid, [body], solver_config(**cfg, **extra)
    if scene == "coarse_points":  # a traction acting 2.2 cells off its particles, past the next rank's first node
        # particles one cell apart, those of the x+ face holding 2.5³ cells each (so that an
        # explicit point of action may lie 2.2 cells off them); a second body beyond the face,
        # a cell and a half away, gives the nodes there mass, so that they take their shares
        SPLIT.append(0)
        axes = [np.arange(2.5, 6.0), np.arange(1.5, 4.0), np.arange(1.5, 4.0)]
        x = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        face = x[:, 0] == 5.5
        volume = np.where(face, 2.5**3, 1.0)
        grid = mpm.Grid(cell_size=1.0, cells=(12, 6, 6))
        material = Hypoelastic(E=60.0, nu=0.3)
        coarse = mpm.Body(mpm.Points(x, volume), material, density=1.0, name="coarse")
        beyond = mpm.Body(mpm.Box((7.0, 1.0, 1.0), (10.0, 4.0, 4.0)), material, density=1.0, ppc=2, name="beyond")
        LOADS.append(mpm.Traction(body=0, points=x[face] + np.array([2.2, 0.0, 0.0]),
                                  areas=np.tile([1.0, 0.0, 0.0], (int(face.sum()), 1)), traction=(0.3, 0.1, 0.0)))
        return grid, [coarse, beyond], solver_config(**cfg, gravity=(0.0, 0.0, 0.0), **extra)
    if scene == "follower_stretched":  # a follower pressure on a face pre-stretched 4 times along x
        from materials import NeoHookean

        SPLIT.append(0)
        grid = mpm.Grid(cell_size=1.0, cells=(12, 6, 6))
        stretch = NeoHookean.internal_of(np.diag([4.0, 1.0, 1.0]))
        body = mpm.Body(mpm.Box((2.0, 1.0, 1.0), (6.0, 4.0, 4.0)), NeoHookean(E=60.0, nu=0.3), density=1.0, ppc=1,
                        internal=lambda x: np.tile(stretch, (len(x), 1)))
        LOADS.append(mpm.Pressure(body=0, face="x+", pressure=0.5, follower=True))
        return grid, [body], solver_config(**cfg, gravity=(0.0, 0.0, 0.0), **extra)
    if scene == "periodic":  # periodic along z (not split), a roller floor, moving across x and z
        grid = mpm.Grid(cell_size=1.0, cells=(12, 6, 5), boundaries={"z-": "periodic", "z+": "periodic", "y-": "roller"})
        body = mpm.Body(mpm.Box((1.0, 0.0, 0.0), (5.0, 3.0, 5.0)), Hypoelastic(E=60.0, nu=0.3), density=1.0,
                        velocity=lambda x: np.stack([1.2 + 0.02 * x[:, 2], 0.0 * x[:, 0], 0.8 + 0.05 * x[:, 0]],
                                                    axis=1), ppc=2)
        return grid, [body], solver_config(**cfg, gravity=(0.0, -0.3, 0.0), **extra)
    if scene == "walls":  # a block between a fixed x- face and a roller x+ face: the split axis' folds
        grid = mpm.Grid(cell_size=1.0, cells=(12, 5, 5), boundaries={"x-": "fixed", "x+": "roller", "y-": "roller"})
        body = mpm.Body(mpm.Box((0.0, 0.0, 1.0), (12.0, 3.0, 4.0)), Hypoelastic(E=60.0, nu=0.3), density=1.0,
                        velocity=lambda x: np.stack([0.3 * np.sin(np.pi * x[:, 0] / 12.0), 0.02 * x[:, 0],
                                                     0.01 * x[:, 1]], axis=1), ppc=2)
        return grid, [body], solver_config(**cfg, gravity=(0.0, -0.5, 0.0), **extra)
    if scene == "pair":  # two bodies crossing the ranks in opposite directions; one carries internal variables
        from materials import J2Plasticity

        grid = mpm.Grid(cell_size=1.0, cells=(12, 6, 6))
        a = mpm.Body(mpm.Box((1.0, 0.5, 1.0), (4.0, 2.5, 4.0)), Hypoelastic(E=60.0, nu=0.3), density=1.0,
                     velocity=(1.5, 0.0, 0.1), ppc=2, name="right")
        b = mpm.Body(mpm.Box((7.0, 3.0, 1.0), (10.0, 5.0, 4.0)),
                     J2Plasticity(E=80.0, nu=0.25, yield_stress=0.02, isotropic_hardening=5.0, kinematic_hardening=2.0),
                     density=1.0, velocity=lambda x: np.stack([-1.5 + 0.1 * (x[:, 0] - 8.5), 0.0 * x[:, 1],
                                                               0.05 * x[:, 1]], axis=1), ppc=2, name="left")
        return grid, [a, b], solver_config(**cfg, **extra)
    if scene.startswith("spheres"):  # two spheres meeting obliquely on the cut between the ranks
        # spheres: Coulomb friction (slip and stick), one field a sphere; spheres_groups: a third
        # body sharing a field with the first, and a pair with its own law
        SPLIT.append(0)
        # spheres_wide: the grid reaches far beyond the spheres, so that on 3 ranks the last holds
        # no particle at the start
        grid = mpm.Grid(cell_size=0.25, cells=(28 if scene == "spheres_wide" else 20, 8, 8))
        material = Hypoelastic(E=50.0, nu=0.3)
        a = mpm.Body(mpm.Sphere((1.05, 0.95, 1.0), 0.55), material, density=1.0, ppc=2, name="a",
                     velocity=lambda x: np.stack([1.4 + 0.1 * (x[:, 1] - 1.0), 0.1 + 0.0 * x[:, 0],
                                                  0.05 * (x[:, 0] - 1.0)], axis=1))
        # the pair drifts along x while in contact: both cross the cut at x = 2.5
        b = mpm.Body(mpm.Sphere((2.95, 1.05, 1.0), 0.55), material, density=1.5, ppc=2, name="b", velocity=(-0.2, 0.0, 0.0))
        bodies = [a, b]
        contact = mpm.Contact("coulomb", mu=0.3)
        if scene == "spheres_groups":
            bodies.append(mpm.Body(mpm.Box((0.3, 0.3, 0.3), (0.8, 0.8, 0.8)), material, density=1.0, ppc=2, name="c",
                                   velocity=(0.8, 0.1, 0.0)))
            contact = mpm.Contact("coulomb", mu=0.3, groups={"left": ["a", "c"]},
                                  pairs={("left", "b"): "frictionless"})
        if scene == "spheres_floor":  # falling onto a friction floor while they collide
            WALLS.append(mpm.FrictionWall("y-", mu=0.4))
            cfg["gravity"] = (0.0, -2.0, 0.0)
        if scene == "spheres_loaded":  # loads on both fields: their node forces shared by each field's masses
            LOADS.append(mpm.BodyForce(body="b", acceleration=(-0.6, 0.2, 0.0)))
            LOADS.append(mpm.PointLoad(body="a", force=(0.05, 0.0, 0.02), particles=lambda x: x[:, 0] > 1.2))
        CONTACT.append(contact)
        cfg.setdefault("gravity", (0.0, 0.0, 0.0))
        return grid, bodies, solver_config(**cfg, **extra)
    if scene == "wall_at_cut":  # falling onto a wall inside the grid on the plane where 2 ranks meet
        SPLIT.append(1)
        grid = mpm.Grid(cell_size=1.0, cells=(6, 16, 6))
        WALLS.append(mpm.FrictionWall(axis="y", at=8.0, side="+", mu=0.3))
        body = mpm.Body(mpm.Box((1.0, 8.0, 1.0), (5.0, 11.0, 5.0)), Hypoelastic(E=60.0, nu=0.3), density=1.0,
                        ppc=2, velocity=(0.1, -3.0, 0.0))
        return grid, [body], solver_config(**cfg, gravity=(0.0, -2.0, 0.0), **extra)
    if scene == "sliding":  # a block sliding along x across the ranks on an inclined friction floor
        SPLIT.append(0)
        grid = mpm.Grid(cell_size=0.25, cells=(20, 4, 4))
        WALLS.append(mpm.FrictionWall("y-", mu=0.2))
        theta = np.radians(30.0)
        body = mpm.Body(mpm.Box((0.5, 0.0, 0.25), (1.5, 0.5, 0.75)), Hypoelastic(E=50.0, nu=0.3), density=1.0,
                        ppc=2, velocity=(1.5, 0.0, 0.0))
        return grid, [body], solver_config(**cfg, gravity=(2.0 * np.sin(theta), -2.0 * np.cos(theta), 0.0), **extra)
    if scene.startswith("bar"):  # the paper's bar, mode 5, fixed at x = 0, vibrating across the ranks' faces
        from warpmpm.scenes import bar_scene

        # bar_big: an amplitude of about a cell, so that particles cross the faces back and forth
        sc = bar_scene(mode=5, scheme=scheme, cells=16, ppc=2, device=DEVICE, v0=3.0 if scene == "bar_big" else 0.1)
        return sc.grid, sc.bodies, sc.config
    if scene.startswith("cantilever"):  # the gallery's cantilever: clamped on the grid's x- face, bending in y
        from helpers import solver_config as with_fields
        from warpmpm.scenes.cantilever import cantilever_scene

        # 12 cells along the beam, 2 across; its first bending mode plus gravity, so that it sags
        # while it vibrates. cantilever: blocks across the beam (the clamped face on rank 0 only);
        # cantilever_y: blocks along y, so that every rank holds part of the clamped face and the
        # beam's particles cross the cuts as it bends (a tip amplitude of 0.6 cells)
        if scene == "cantilever_y":
            SPLIT.append(1)
        sc = cantilever_scene(cells=2, ppc=2, slenderness=6.0, tip_amplitude=0.03 if scene == "cantilever_y" else 0.01,
                              scheme=scheme, device="cpu")
        return sc.grid, sc.bodies, with_fields(sc.config, gravity=(0.0, -9.81, 0.0), shape_function=shape)
    if scene in ("cube", "cube_z"):  # the free cube: spinning, twisting, drifting; blocks chosen automatically
        from warpmpm.scenes.cube import cube_scene

        if scene == "cube_z":  # blocks along z: each rank's particle indices follow the rows' points below it
            SPLIT.append(2)

        sc = cube_scene(cells=4, ppc=2, scheme=scheme, device=DEVICE)
        return sc.grid, sc.bodies, sc.config
    raise ValueError(f"unknown scene {scene!r}")


def compare(sim, ref) -> dict:
    """Largest differences of the decomposed run ``sim`` from the one-process ``ref`` (rank 0;
    None elsewhere). Collective: every rank calls it."""
    totals = sim.ledger_totals()
    removed = sim.removed
    got = sim.particles()
    internal = [sim.internal(b) for b in range(len(sim.bodies))]
    shares = sim.particle_energy_error() if sim.config.particle_error else None
    contact, corrects = sim.model.contact is not None, sim.model.corrects
    forces = sim.contact_forces() if contact else None
    flags = sim.contact_flags() if corrects else None
    if got is None:
        return None
    want = ref.particles()
    out = {"n": int(len(got["x"])), "n_ref": int(len(want["x"]))}
    out["internal"] = 0.0
    for b, q in enumerate(internal):
        q_ref = ref.internal(b)
        assert q.shape == q_ref.shape, (q.shape, q_ref.shape)
        if q.size:
            out["internal"] = max(out["internal"], float(np.max(np.abs(q - q_ref)) / max(np.max(np.abs(q_ref)), 1e-300)))
    for k in ("x", "v", "stress"):
        out[k] = float(np.max(np.abs(got[k] - want[k])) / max(float(np.max(np.abs(want[k]))), 1e-300))
    ref_totals = ref.ledger_totals()
    out["ledger_totals"] = float(np.max(np.abs(totals - ref_totals)) / np.max(np.abs(ref_totals)))
    t, t_ref = sim.ledger.terms(), ref.ledger.terms()
    scale = float(np.max(np.abs(t_ref["total"] + t_ref["removed"])))  # the run's energy
    out["ledger_terms"] = max(float(np.max(np.abs(t[k] - t_ref[k]))) / scale for k in
                              ("kinetic", "strain", "cum_error", "cum_work", "cum_interpolation", "cum_algorithm",
                               "ke_grid1", "grid_dv2", "point_dv2"))
    # the ledger closes over the ranks: kinetic + strain + removed = E₀ + Σ W + Σ ΔE_error at every step
    out["balance"] = float(np.max(np.abs(t["total"] + t["removed"] - sim.ledger.energy_initial - t["cum_work"]
                                         - t["cum_error"])) / scale)
    mom = np.sum(got["mass"][:, None] * got["v"], axis=0)
    mom_ref = np.sum(want["mass"][:, None] * want["v"], axis=0)
    out["momentum"] = float(np.max(np.abs(mom - mom_ref)) / max(float(np.max(np.abs(mom_ref))), 1e-300))
    out["mass"] = float(abs(np.sum(got["mass"]) - np.sum(want["mass"])) / np.sum(want["mass"]))
    out["removed"] = [removed, ref.removed]
    # the external work done on the run, over the ranks and in one process
    out["work"] = float(abs(t["cum_work"][-1] - t_ref["cum_work"][-1]) / max(abs(float(t_ref["cum_work"][-1])), 1e-300))
    out["work_ref"] = float(t_ref["cum_work"][-1])
    if contact:  # each body's contact force per step
        want_forces = ref.contact_forces()
        out["contact_forces"] = float(np.max(np.abs(forces - want_forces)) / max(float(np.max(np.abs(want_forces))),
                                                                                 1e-300))
        out["contact_peak"] = float(np.max(np.abs(want_forces)))
    if corrects:  # which particles touch a corrected node (contact or a wall), and the friction
        out["contact_flags"] = [int(np.sum(flags != ref.contact_flags())), int(np.sum(flags))]
        out["friction"] = [float(t["cum_friction"][-1]), float(t_ref["cum_friction"][-1])]
    out["particle_error"] = 0.0
    if shares is not None:  # each particle's share of the error, against its one-process share
        want_shares = ref.particle_energy_error()
        out["particle_error"] = float(np.max(np.abs(shares - want_shares)) / scale)
    return out


def main(argv):
    from mpi4py import MPI

    import warpmpm as mpm
    from warpmpm.checkpoint import load_checkpoint, save_checkpoint

    warnings.simplefilter("ignore")
    comm = MPI.COMM_WORLD
    # slabs of one or a few lattice planes: a rank's set-up streams every body in many slabs
    # (one process keeps its bodies whole), and the two must agree
    import warpmpm.geometry

    warpmpm.geometry.SLAB_POINTS = 50
    mode, args = argv[0], argv[1:]
    if mode == "compare":
        for case in args:
            scene, scheme, shape, *rest = case.split(":")
            transfer = rest[0] if len(rest) == 2 else "FLIP"
            steps = int(rest[-1])
            grid, bodies, cfg = build(scene, scheme, shape, transfer)
            ranks = tuple(comm.size if a in SPLIT else 1 for a in range(3)) if SPLIT else None
            contact = CONTACT[0] if CONTACT else None
            sim = mpm.Simulation(grid, bodies, cfg, loads=LOADS, contact=contact, boundaries=WALLS, comm=comm,
                                 ranks=ranks).run(steps)
            migrated = comm.allreduce(sim.communication["migrated"])
            capacity = comm.allgather(sim._particles_x.capacity)
            grid_nodes = comm.allgather(int(np.prod(sim.state.dims)))
            built = comm.allgather(len(sim.state.gid))  # the particles each rank built at start
            # the longest particle array a rank's model and state keep on the host from the set-up
            held = comm.allgather(max([len(a) for smp in sim.model.samples for a in smp.values()]
                                      + [len(sim.state.mass_initial)]))
            scans = comm.gather(_scan_values(sim.model.scan), root=0)  # each rank's share of the scan, combined
            ref = (mpm.Simulation(grid, bodies, cfg, loads=LOADS, contact=contact, boundaries=WALLS).run(steps)
                   if comm.rank == 0 else None)
            out = compare(sim, ref)
            got = sim.particles() if scene.endswith("_f32") else None  # (a collective)
            if out is not None and got is not None:
                # float32's own error, the decomposed run's and one process's, against float64
                grid64, bodies64, cfg64 = build(scene[:-4], scheme, shape, transfer)
                ref64 = mpm.Simulation(grid64, bodies64, cfg64, loads=LOADS, contact=CONTACT[0] if CONTACT else None,
                                       boundaries=WALLS).run(steps).particles()
                want = ref.particles()
                for key, run in (("f32_error", got), ("f32_error_ref", want)):
                    out[key] = {k: float(np.max(np.abs(run[k] - ref64[k])) / np.max(np.abs(ref64[k])))
                                for k in ("x", "v", "stress")}
            if out is not None:
                out["scan"] = sorted({k for got in scans for k in _scan_differs(got, _scan_values(ref.model.scan))})
                out.update(case=case, ranks=list(sim.domain.ranks), halo=sim.domain.halo, migrated=migrated,
                           capacity=capacity,
                           grid_nodes=grid_nodes, grid_nodes_ref=int(np.prod(ref.state.dims)), built=built,
                           held=held)
                print(json.dumps(out), flush=True)
    elif mode == "transports":  # the staged transport (the GPU's, run on the CPU) against numpy views
        from warpmpm.decomposition import Decomposition

        for case in args:
            grid, bodies, cfg, steps, ranks = _case(case)
            pair = ("views", "staged")
            if DEVICE != "cpu":  # CUDA: staged against a CUDA-aware MPI's device buffers, if it is one
                from warpmpm.halo import cuda_aware_mpi

                pair = ("staged", "device") if cuda_aware_mpi()[0] else ("staged", "auto")
            runs = [mpm.Simulation(grid, bodies, cfg, loads=LOADS, comm=Decomposition(comm, ranks, halo=h))
                    .run(steps) for h in pair]
            got = [(r.particles(), r.ledger_totals(), r.communication) for r in runs]
            if comm.rank == 0:
                (a, ta, ca), (b, tb, cb) = got
                same = all(np.array_equal(a[k], b[k]) for k in ("x", "v", "stress")) and np.array_equal(ta, tb)
                diff = max(float(np.max(np.abs(a[k] - b[k])) / max(float(np.max(np.abs(a[k]))), 1e-300))
                           for k in ("x", "v", "stress"))
                print(json.dumps({"case": case, "bitwise": bool(same), "max_relative_difference": diff,
                                  "transports": [ca["transport"], cb["transport"]],
                                  "reason": cb["transport_reason"], "sums": [ca["halo_sums"], cb["halo_sums"]]}),
                      flush=True)
    elif mode == "overlap":  # node kernels overlapping the exchanges against exchanges waited for at once
        from warpmpm.decomposition import Decomposition

        for case in args:
            grid, bodies, cfg, steps, ranks = _case(case)
            first, other = ("views", "staged") if DEVICE == "cpu" else ("staged", "auto")
            runs = [mpm.Simulation(grid, bodies, cfg, loads=LOADS, comm=Decomposition(comm, ranks, halo=h, overlap=o))
                    .run(steps) for h, o in ((first, False), (first, True), (other, True))]
            got = [(r.particles(), r.ledger_totals(), [r.internal(b) for b in range(len(bodies))]) for r in runs]
            overlapped = comm.allgather(_overlapped(runs[1].plan))
            if comm.rank == 0:
                (a, ta, qa), (b, tb, qb), (c, tc, _) = got
                same = all(np.array_equal(a[k], b[k]) for k in ("x", "v", "stress")) and all(
                    np.array_equal(p, q) for p, q in zip(qa, qb))
                print(json.dumps({
                    "case": case, "bitwise": bool(same),
                    "ledger": float(np.max(np.abs(ta - tb)) / np.max(np.abs(ta))),
                    "staged_bitwise": all(np.array_equal(b[k], c[k]) for k in ("x", "v", "stress"))
                    and bool(np.array_equal(tb, tc)),
                    "overlap": [r.communication["overlap"] for r in runs], "overlapped": overlapped,
                    "sums": [r.communication["halo_sums"] for r in runs],
                    "copies": [r.communication["halo_copies"] for r in runs]}), flush=True)
    elif mode in ("write", "resume"):
        path, steps = args[0], int(args[1])
        scene = args[2 if mode == "write" else 3] if len(args) > (2 if mode == "write" else 3) else "translate"
        grid, bodies, cfg = build(scene, "MUSL", "quadratic")
        contact = CONTACT[0] if CONTACT else None
        # a communicator of one rank: one process
        sim = mpm.Simulation(grid, bodies, cfg, contact=contact, comm=comm)
        if mode == "write":
            save_checkpoint(sim.run(steps), path)
        else:
            total = int(args[2])
            load_checkpoint(sim, path).run(total - steps)
            ref = mpm.Simulation(grid, bodies, cfg, contact=contact).run(total) if comm.rank == 0 else None
            out = compare(sim, ref) if comm.size > 1 else _compare_one(sim, ref)
            if out is not None:
                out["domain"] = sim.domain is not None
            if out is not None:
                out.update(case=f"resume on {comm.size}", steps=sim.steps)
                print(json.dumps(out), flush=True)
    elif mode == "pieces":  # each rank writes its piece; the index reads back as the whole run
        from warpmpm.pieces import PieceWriter

        grid, bodies, cfg = build("translate", "MUSL", "linear")
        sim = mpm.Simulation(grid, bodies, cfg, comm=comm)
        writer = PieceWriter(sim, args[0], "block")
        for _ in range(3):
            writer.write()
            sim.run(20)
        path = writer.write()
        x = sim.particles()
        if comm.rank == 0:
            import vtk
            from vtk.util.numpy_support import vtk_to_numpy

            frames = []
            for _, frame_path in writer.paths:  # every frame is the whole run, whichever ranks wrote it
                reader = vtk.vtkXMLPPolyDataReader()
                reader.SetFileName(frame_path)
                reader.Update()
                poly = reader.GetOutput()
                ids = vtk_to_numpy(poly.GetPointData().GetArray("id"))
                ranks = vtk_to_numpy(poly.GetPointData().GetArray("rank"))
                frames.append((ids, sorted(set(ranks.tolist())), vtk_to_numpy(poly.GetPoints().GetData())))
            ids, _, pts = frames[-1]
            order = np.argsort(ids)
            print(json.dumps({"points": [len(f[0]) for f in frames],
                              "ids": all(np.array_equal(np.sort(f[0]), np.arange(len(x["x"]))) for f in frames),
                              "x": float(np.max(np.abs(pts[order] - x["x"]))), "ranks": [f[1] for f in frames],
                              "pvd": os.path.exists(os.path.join(args[0], "block.pvd"))}), flush=True)
    elif mode == "fields":  # the pieces' output fields, each rank's own, against the gathered frames
        from warpmpm.io import Recorder, read_pvd
        from warpmpm.pieces import PieceWriter

        # two bodies, one with internal variables (or SCENE, e.g. with contact)
        grid, bodies, cfg = build(args[1] if len(args) > 1 else "pair", "MUSL", "linear")
        ranks = tuple(comm.size if a in SPLIT else 1 for a in range(3)) if SPLIT else None
        sim = mpm.Simulation(grid, bodies, cfg, contact=CONTACT[0] if CONTACT else None, comm=comm, ranks=ranks)
        sim.gather_root = None
        rec = Recorder(sim, every=20)
        names = rec.frames[-1].available()
        writer = PieceWriter(sim, args[0], "pair", fields=names)
        writer.write()
        rec.run(60, lambda s, frame: writer.write())
        if comm.rank == 0:
            worst, counts = 0.0, []
            for (_, cloud), frame in zip(read_pvd(os.path.join(args[0], "pair.pvd")), rec.frames, strict=True):
                ids = np.asarray(cloud.point_data["id"])
                counts.append(np.array_equal(np.sort(ids), np.arange(frame.n)))
                order = np.argsort(ids)
                for k in names:
                    got, want = np.asarray(cloud.point_data[k])[order], frame.field(k)
                    # NaN in both (a field the scene has not) agrees; NaN in one differs (max() skips a NaN)
                    d = float(np.max(np.where(np.isnan(got) & np.isnan(want), 0.0, np.abs(got - want))))
                    worst = max(worst, d) if d == d else float("inf")
            print(json.dumps({"frames": len(counts), "once": all(counts), "worst": worst,
                              "internal": sum(k.startswith("internal:") for k in names)}), flush=True)
    elif mode == "refuse":  # what a decomposed run refuses, with the same message on every rank
        from warpmpm.damping import LocalDamping

        grid, bodies, cfg = build("translate", "MUSL", "linear")

        def nan_beyond(x):  # NaN on the block's last slabs only: the last rank's share of the scan
            v = np.zeros_like(x)
            v[x[:, 0] > 4.5] = np.nan
            return v

        bad = [mpm.Body(bodies[0].shape, bodies[0].material, density=1.0, velocity=nan_beyond, ppc=2)]
        messages = []
        for scene, kwargs in ((bodies, dict(damping=LocalDamping(alpha=0.5))),
                              (bodies, dict(ranks=(1, 1, comm.size + 1))), (bad, dict(ranks=(comm.size, 1, 1))),
                              (bodies, dict(boundaries=[mpm.FrictionWall(axis="y", at=1.0, side="+", mu=0.2)]))):
            try:
                mpm.Simulation(grid, scene, cfg, comm=comm, **kwargs)
                messages.append("accepted")
            except ValueError as e:
                messages.append(str(e))
        rows = comm.gather(messages, root=0)
        if comm.rank == 0:
            print(json.dumps({"messages": rows}), flush=True)
    elif mode == "evaluations":  # the rows each rank evaluates the bodies' functions on while it sets up
        from materials import J2Plasticity

        grid, bodies, cfg = build("translate", "MUSL", "linear")
        rows = {"velocity": 0, "stress": 0, "internal": 0}
        plastic = J2Plasticity(E=60.0, nu=0.3, yield_stress=0.5)

        def counted(name, field):
            def f(x):
                rows[name] += len(x)
                return field(x)
            return f

        body = mpm.Body(bodies[0].shape, plastic, density=1.0, ppc=2,
                        velocity=counted("velocity", bodies[0].velocity),
                        stress=counted("stress", lambda x: np.zeros((len(x), 3, 3))),
                        internal=counted("internal", lambda x: plastic.initial_internal(len(x))))
        sim = mpm.Simulation(grid, [body], cfg, comm=comm, ranks=tuple(int(a) for a in args) or None)
        told = comm.gather({"rank": comm.rank, "rows": dict(rows), "own": sim.state.particles.n}, root=0)
        if comm.rank == 0:
            print(json.dumps({"ranks": told, "n": sim.n_particles}), flush=True)
    elif mode == "bad_stress":  # a stress not symmetric at one particle, the last of the body (on the top z-block)
        grid, bodies, cfg = build("translate", "MUSL", "linear")
        x_all = bodies[0].sample(grid.cell_size, grid.origin)["x"]
        target = x_all[-1]

        def stress(x):
            s = np.zeros((len(x), 3, 3))
            s[np.all(np.abs(x - target) < 1e-9, axis=1)] = np.triu(np.ones((3, 3)))
            return s

        bad = [mpm.Body(bodies[0].shape, bodies[0].material, density=1.0, velocity=bodies[0].velocity, ppc=2,
                        stress=stress, name="bad")]
        messages = {}
        for key, kwargs in (("one", {}), ("ranks", dict(comm=comm, ranks=(1, 1, comm.size)))):
            try:
                mpm.Simulation(grid, bad, cfg, **kwargs)
                messages[key] = ("none", "accepted")
            except Exception as e:
                messages[key] = (type(e).__name__, str(e))
        told = comm.gather({"rank": comm.rank, "n": len(x_all), **messages}, root=0)
        for row in told or ():
            print(json.dumps(row), flush=True)
    elif mode == "alone":  # set-up work that one rank alone fails stops every rank with its error
        import warpmpm.simulation as simulation

        grid, bodies, cfg = build("translate", "MUSL", "linear")
        last = comm.size - 1
        phases = {  # what fails, on which rank: a GPU out of memory stands behind the first two
            "state": (simulation, "State", last, MemoryError("out of memory allocating 1.2 GiB on cuda:1")),
            "plan": (simulation, "Plan", 0, RuntimeError("kernel compilation failed: no space left on device")),
            "own": (mpm.Model, "take_own", last, ValueError("a body's field function failed on these points")),
        }
        rows = []
        for phase, (owner, name, rank, error) in phases.items():
            real = getattr(owner, name)

            def failing(*a, _real=real, _rank=rank, _error=error, **k):
                if comm.rank == _rank:
                    raise _error
                return _real(*a, **k)

            setattr(owner, name, failing)
            try:
                mpm.Simulation(grid, bodies, cfg, comm=comm)
                rows.append({"phase": phase, "error": "none"})
            except Exception as e:
                rows.append({"phase": phase, "type": type(e).__name__, "error": str(e),
                             "chained": e.__cause__ is error})
            finally:
                setattr(owner, name, real)
        # the ranks' collectives still pair: a run built after the failures steps on every rank
        sim = mpm.Simulation(grid, bodies, cfg, comm=comm).run(3)
        p = sim.particles()  # a collective too
        out = comm.gather({"rank": comm.rank, "phases": rows, "steps": sim.steps,
                           "gathered": None if p is None else len(p["x"]), "n": sim.n_particles}, root=0)
        for row in out or ():
            print(json.dumps(row), flush=True)
    elif mode == "restores":  # restores refused or failing on one rank change nothing and stop every rank alike
        folder = args[0]
        grid, bodies, cfg = build("translate", "MUSL", "linear")
        other = build("translate", "MUSL", "linear", cfl=0.3)[2]  # another scene: another Δt
        path = save_checkpoint(mpm.Simulation(grid, bodies, other, comm=comm).run(4), os.path.join(folder, "other"))
        mine = save_checkpoint(mpm.Simulation(grid, bodies, cfg, comm=comm).run(4), os.path.join(folder, "mine"))
        sim = mpm.Simulation(grid, bodies, cfg, comm=comm).run(2)
        before = sim.state.particles.n
        row = {"rank": comm.rank}

        def attempt(name, call):
            try:
                call()
                row[name] = "accepted"
            except Exception as e:
                row[name] = f"{type(e).__name__}: {e}"

        attempt("other_scene", lambda: load_checkpoint(sim, path))
        row["kept"] = sim.state.particles.n == before
        attempt("missing_on_last", lambda: load_checkpoint(sim, mine if comm.rank < comm.size - 1
                                                           else os.path.join(folder, "elsewhere", "mine")))
        attempt("root_state", lambda: sim.load_state_dict(sim.state_dict(root=0)))
        attempt("counts", lambda: sim.run(3 if comm.rank else 2))
        attempt("negative_on_0", lambda: sim.run(-1 if comm.rank == 0 else 2))
        sim.run(4)  # what was refused changed nothing: the run goes on as if never asked
        ref = mpm.Simulation(grid, bodies, cfg, comm=comm).run(6)
        a, b = sim.particles(), ref.particles()
        row["steps"] = sim.steps
        row["x_diff"] = None if a is None else float(np.max(np.abs(a["x"] - b["x"])))
        # a ledger entry no run writes: refused before a rank rearranged anything
        bad = sim.state_dict()
        bad["ledger_energy_initial"] = np.zeros(2)
        attempt("bad_ledger", lambda: sim.load_state_dict(bad))
        row["kept_after_bad_ledger"] = sim.state.particles.n == before or comm.size == 1
        # a rank failing past the checks (out of memory for its particles' arrays): no rank
        # steps from the states left apart until a restore succeeds
        import warpmpm.migration as migration

        good, real = sim.state_dict(), migration.ParticleExchange._reallocate

        def reallocate(px, capacity):
            if comm.rank == comm.size - 1:
                raise MemoryError("out of memory allocating the rank's particles")
            return real(px, capacity)

        migration.ParticleExchange._reallocate = reallocate
        attempt("load_fails_on_last", lambda: sim.load_state_dict(good))
        migration.ParticleExchange._reallocate = real
        attempt("run_after_failed_load", lambda: sim.run(1))
        attempt("save_after_failed_load", lambda: save_checkpoint(sim, os.path.join(folder, "apart")))
        sim.load_state_dict(good)
        row["steps_after_good_load"] = sim.run(1).steps
        # an interrupt reaching the last rank while a recorder takes a frame: every rank stops at
        # the same step boundary
        import signal

        from warpmpm.io import Recorder

        rec = Recorder(sim, every=2)
        record, taken = rec.record, []

        def record_then_signal():
            frame = record()
            taken.append(sim.steps)
            if comm.rank == comm.size - 1 and len(taken) == 2:
                signal.raise_signal(signal.SIGINT)
            return frame

        rec.record = record_then_signal
        try:
            rec.run(10)
            row["recorder_interrupt"] = "not interrupted"
        except KeyboardInterrupt as e:
            row["recorder_interrupt"] = f"KeyboardInterrupt: {e}"
        row["recorder_steps"] = sim.steps
        # a state written with sorting on, in one process, keeps every particle's identity on the ranks
        sorted_cfg = build("translate", "MUSL", "linear", sort_interval=3)[2]
        if comm.rank == 0:
            save_checkpoint(mpm.Simulation(grid, bodies, sorted_cfg).run(7), os.path.join(folder, "sorted"))
        comm.Barrier()
        got = load_checkpoint(mpm.Simulation(grid, bodies, cfg, comm=comm), os.path.join(folder, "sorted")).run(3)
        want = mpm.Simulation(grid, bodies, cfg, comm=comm).run(10)
        a, b = got.particles(), want.particles()
        row["sorted_x_diff"] = None if a is None else float(np.max(np.abs(a["x"] - b["x"])))
        for r in comm.gather(row, root=0) or ():
            print(json.dumps(r), flush=True)
    elif mode == "restore_memory":  # the device memory a restore allocates, each rank's, against its share
        grid, bodies, cfg = build("translate", "MUSL", "linear")
        path = save_checkpoint(mpm.Simulation(grid, bodies, cfg, comm=comm).run(int(args[1])),
                               os.path.join(args[0], "run"))
        sim = mpm.Simulation(grid, bodies, cfg, comm=comm)
        with _counted_allocations(sim.device) as counted:
            load_checkpoint(sim, path)
        px, st = sim._particles_x, sim.state.particles
        rows = comm.gather({"rank": comm.rank, "n": st.n, "n_global": px.n_global, "capacity": px.capacity,
                            "slot_bytes": st.bytes() // px.capacity, "largest": counted.largest,
                            "peak": counted.peak}, root=0)
        for row in rows or ():
            print(json.dumps(row), flush=True)
    elif mode == "follower":  # a follower load reaching past the ghost layers stops every rank
        grid, bodies, cfg = build("follower_stretched", "MUSL", "linear", check_interval=1)
        sim = mpm.Simulation(grid, bodies, cfg, loads=LOADS, comm=comm)
        try:
            sim.run(int(args[0]))
            message = "no error"
        except mpm.SimulationError as e:
            message = str(e)
        rows = comm.gather({"rank": comm.rank, "error": message, "steps": sim.steps, "halo": sim.domain.halo}, root=0)
        for row in rows or ():
            print(json.dumps(row), flush=True)
    elif mode == "rows":  # what migration moves between host and device, step by step
        for case in args:
            grid, bodies, cfg, steps, ranks = _case(case)
            sim = mpm.Simulation(grid, bodies, cfg, loads=LOADS, comm=comm, ranks=ranks)
            px = sim._particles_x
            internal = [px.local_internal(b) for b in range(len(bodies))]
            per = sum(a.itemsize * int(np.prod(a.shape[1:])) for a in [*px.local_fields().values(), *internal])
            log = []
            for _ in range(steps):
                before = (px.migrated, sim.state.particles.n, px.host_rows, px.device_rows, px.host_bytes,
                          px.moved_rows, px.moved_internal_rows)
                ranges = list(sim.state.particles.ranges)
                sim.run(1)
                sent = px.migrated - before[0]
                log.append({"sent": sent, "received": sim.state.particles.n - before[1] + sent,
                            "host_rows": px.host_rows - before[2], "device_rows": px.device_rows - before[3],
                            "bytes": px.host_bytes - before[4], "moved": px.moved_rows - before[5],
                            "moved_internal": px.moved_internal_rows - before[6],
                            "n": sim.state.particles.n,
                            # how far the bodies' ranges' ends moved
                            "shift": sum(abs(s1 - s0) + abs(s1 + c1 - s0 - c0) for (s0, c0), (s1, c1)
                                         in zip(ranges, sim.state.particles.ranges))})
            logs = comm.gather(log, root=0)
            if comm.rank == 0:
                print(json.dumps({"case": case, "row_bytes": per, "n": sim.n_particles, "bodies": len(bodies),
                                  "steps": logs}), flush=True)
    elif mode == "comms":  # the runs on one communicator share one duplicate of it
        grid, bodies, cfg = build("translate", "MUSL", "linear")
        world = comm.Dup()  # a communicator of the caller's, freed below with the runs' duplicate
        runs = [mpm.Simulation(grid, bodies, cfg, comm=world) for _ in range(3)]
        for _ in range(20):  # in turns: each completes its messages before the next one's
            for sim in runs:
                sim.run(1)
        alone = mpm.Simulation(grid, bodies, cfg, comm=world).run(20)
        got = [sim.particles() for sim in runs + [alone]]
        row = {"rank": comm.rank, "shared": all(sim.comm == runs[0].comm for sim in runs[1:] + [alone]),
               "own": MPI.Comm.Compare(world, runs[0].comm) == MPI.CONGRUENT}
        world.Free()
        if comm.rank == 0:
            row["same"] = all(np.array_equal(p["x"], got[-1]["x"]) and np.array_equal(p["v"], got[-1]["v"])
                              for p in got[:-1])
        rows = comm.gather(row, root=0)
        for row in rows or ():
            print(json.dumps(row), flush=True)
    elif mode == "recorder":  # frames where the particles are gathered (rank 0), none elsewhere
        from warpmpm.io import Recorder

        grid, bodies, cfg = build("pair", "MUSL", "linear")
        sim = mpm.Simulation(grid, bodies, cfg, comm=comm)
        calls = []
        rec = Recorder(sim, every=10).run(30, lambda s, frame: calls.append(frame is not None))
        row = {"rank": comm.rank, "frames": len(rec.frames), "calls": calls}
        # the reads that sum over the particles, on every rank (no frame at hand)
        from warpmpm.io import energy_balance
        from warpmpm.report import com_velocity

        row["balance"] = energy_balance(sim)
        row["com_velocity"] = float(com_velocity(sim)[1][-1])
        if rec.frames:
            one = mpm.Simulation(grid, bodies, cfg)
            ref = Recorder(one, every=10).run(30)
            row["worst"] = max(float(np.max(np.abs(a.field(k) - b.field(k)))) for a, b in zip(rec.frames, ref.frames)
                               for k in ("velocity", "displacement", "von_mises", "internal:plastic_strain"))
            row["balance_ref"] = energy_balance(one)
            row["com_velocity_ref"] = float(com_velocity(one)[1][-1])
        rows = comm.gather(row, root=0)
        for row in rows or ():
            print(json.dumps(row), flush=True)
    elif mode == "interrupt":  # Ctrl-C reaching one rank only: every rank stops at the same step
        import signal

        grid, bodies, cfg = build("bar", "MUSL", "linear")
        sim = mpm.Simulation(grid, bodies, cfg, comm=comm)
        step, at = sim._step_eager, []

        def step_then_signal():  # the signal arrives while the step at[0] runs, on the last rank
            step()
            if comm.rank == comm.size - 1 and at and sim.steps == at[0]:
                signal.raise_signal(signal.SIGINT)

        sim._step_eager = step_then_signal
        row = {"rank": comm.rank, "stopped": []}
        for steps, when in ((40, 12), (20, 32)):  # in the run, and in its last step
            at[:] = [when]
            try:
                sim.run(steps)
            except KeyboardInterrupt:
                pass
            row["stopped"].append(sim.steps)
        at.clear()
        sim.run(10)
        ref = mpm.Simulation(grid, bodies, cfg).run(sim.steps) if comm.rank == 0 else None
        got = sim.particles()
        if got is not None:
            row["x"] = float(np.max(np.abs(got["x"] - ref.particles()["x"])))
        rows = comm.gather(row, root=0)
        for row in rows or ():
            print(json.dumps(row), flush=True)
    elif mode == "save_load":  # a load right after a save reads rank 0's file on every rank
        import time

        import warpmpm.checkpoint

        grid, bodies, cfg = build("translate", "MUSL", "linear")
        sim = mpm.Simulation(grid, bodies, cfg, comm=comm).run(10)
        savez = np.savez

        def slow(*a, **k):  # a slow file system under rank 0, the one writer
            time.sleep(0.5)
            return savez(*a, **k)

        warpmpm.checkpoint.np.savez = slow
        path = os.path.join(args[0], "run.npz")
        row = {"rank": comm.rank}
        try:
            load_checkpoint(sim, save_checkpoint(sim, path))
            row["restored"] = sim.steps
        except Exception as e:
            row["restored"] = f"{type(e).__name__}: {e}"
        os.makedirs(os.path.join(args[0], "folder.npz"), exist_ok=True)  # a file rank 0 cannot write
        comm.Barrier()
        try:
            save_checkpoint(sim, os.path.join(args[0], "folder.npz"))
            row["unwritable"] = "saved"
        except Exception as e:
            row["unwritable"] = f"{type(e).__name__}: {e}"
        rows = comm.gather(row, root=0)
        for row in rows or ():
            print(json.dumps(row), flush=True)
    elif mode == "pieces_fail":  # a write failing on one rank stops every rank with its error
        import warpmpm.pieces
        from warpmpm.pieces import PieceWriter

        grid, bodies, cfg = build("translate", "MUSL", "linear")
        sim = mpm.Simulation(grid, bodies, cfg, comm=comm).run(2)
        row = {"rank": comm.rank}
        blocked = os.path.join(args[0], "blocked")
        if comm.rank == 0:
            open(blocked, "w").close()  # a file where the output folder should go
        comm.Barrier()
        try:
            PieceWriter(sim, blocked, "cube")
            row["folder"] = "made"
        except Exception as e:
            row["folder"] = f"{type(e).__name__}: {e}"
        writer = PieceWriter(sim, args[0], "cube")
        if comm.rank == comm.size - 1:
            def full(path, data):  # this rank's disk is full
                raise OSError(28, "No space left on device", path)

            warpmpm.pieces._write_vtp = full
        try:
            writer.write()
            row["piece"] = "written"
        except Exception as e:
            row["piece"] = f"{type(e).__name__}: {e}"
        row["paths"] = len(writer.paths)
        sim.run(1)  # every rank still takes part in the next step
        row["steps"] = sim.steps
        rows = comm.gather(row, root=0)
        for row in rows or ():
            print(json.dumps(row), flush=True)
    elif mode == "fail":
        scene = {"out": "exit", "out_contact": "exit_contact", "crush": "crush", "modulus": "bad_modulus"}.get(args[0], "translate")
        grid, bodies, cfg = build(scene, "MUSL", "linear", check_interval=10)
        ranks = tuple(comm.size if a in SPLIT else 1 for a in range(3)) if SPLIT else None
        sim = mpm.Simulation(grid, bodies, cfg, contact=CONTACT[0] if CONTACT else None, comm=comm, ranks=ranks)
        start = sim.state_dict()
        try:
            if args[0] == "nan":
                sim.run(60)
                target = max(r for r, n in enumerate(comm.allgather(sim.state.particles.n)) if n > 0)
                if comm.rank == target:
                    sim.state.particles.v.numpy()[0] = np.nan  # a CPU view: the rank's first particle
            sim.run(200)
            message = "no error"
        except mpm.SimulationError as e:
            message = str(e)
        row = {"rank": comm.rank, "error": message, "steps": sim.steps}
        named = re.search(r"among them particle (\d+)", message)
        p = sim.particles()  # a collective: gathered on rank 0
        if named and p is not None:  # where the particle named is, in the whole run's order
            i = int(named.group(1))
            row["named_body"] = int(p["body"][i])
            row["named_inside"] = bool(np.all((p["x"][i] >= grid.lower) & (p["x"][i] < grid.upper)))
        try:  # the failed state: refused at once on every rank, without a step or a collective
            sim.run(5)
            row["again"] = "ran"
        except mpm.SimulationError as e:
            row["again"] = str(e)
        row["steps_again"] = sim.steps
        if len(args) > 1:  # then a checkpoint of the failed state: refused on every rank, nothing written
            try:
                save_checkpoint(sim, args[1])
                row["save"] = "saved"
            except ValueError as e:
                row["save"] = str(e)
            row["written"] = os.path.exists(args[1])
        if args[0] != "modulus":  # (that material's modulus fails in every state)
            sim.load_state_dict(start)  # a good state restored: the run goes on
            sim.run(5)
            row["steps_restored"] = sim.steps
        rows = comm.gather(row, root=0)
        for row in rows or ():  # one writer: the ranks' lines would interleave
            print(json.dumps(row), flush=True)
    else:
        raise SystemExit(f"unknown mode {mode!r}")
    return 0


class _CountingAllocator:
    """A device's allocator, counting the largest allocation and the most bytes held at once
    by the allocations made through it."""

    def __init__(self, inner):
        self.inner, self.live, self.held, self.largest, self.peak = inner, {}, 0, 0, 0
        self.memory_kind = getattr(inner, "memory_kind", None)
        self.deallocate_requires_context_guard = getattr(inner, "deallocate_requires_context_guard", True)

    def allocate(self, size: int) -> int:
        ptr = self.inner.allocate(size)
        self.live[ptr] = size
        self.held += size
        self.largest, self.peak = max(self.largest, size), max(self.peak, self.held)
        return ptr

    def deallocate(self, ptr: int, size: int) -> None:
        self.held -= self.live.pop(ptr, 0)
        self.inner.deallocate(ptr, size)


@contextlib.contextmanager
def _counted_allocations(device):
    """The allocations made on ``device`` (a Warp device) inside the block, counted."""
    import warp as wp

    counter = _CountingAllocator(device.get_allocator())
    if device.is_cuda:
        with wp.ScopedAllocator(device, counter):
            yield counter
        return
    device.default_allocator = counter
    try:
        yield counter
    finally:
        device.default_allocator = counter.inner


def _scan_values(sc) -> dict:
    """What a model's scan of the scene found, as plain values."""
    return dict(counts=list(sc.counts), v_max=sc.v_max, volume_range=list(sc.volume_range),
                x_lo=sc.x_lo.tolist(), x_hi=sc.x_hi.tolist(), free_surface=bool(sc.free_surface),
                mass_sum=sc.mass_sum, kinetic=sc.kinetic, outside=[o is None for o in sc.outside])


def _scan_differs(got: dict, want: dict) -> list:
    """The names whose values differ (the sums beyond 1e-13 relative, the rest at all)."""
    return [k for k in want if (abs(got[k] - want[k]) > 1e-13 * abs(want[k]) if k in ("mass_sum", "kinetic")
                                else got[k] != want[k])]


def _case(case: str):
    """(grid, bodies, config, steps, ranks) of ``scene:scheme:shape[:transfer]:steps[@px,py,pz]``
    (ranks None: chosen by the decomposition)."""
    spec, _, blocks = case.partition("@")
    ranks = tuple(int(r) for r in blocks.split(",")) if blocks else None
    scene, scheme, shape, *rest = spec.split(":")
    grid, bodies, cfg = build(scene, scheme, shape, rest[0] if len(rest) == 2 else "FLIP")
    return grid, bodies, cfg, int(rest[-1]), ranks


def _overlapped(plan) -> int:
    """Kernels a step launches while an exchange is in flight (between its start and finish)."""
    n, in_flight = 0, False
    for launch in plan.steps[0]:
        if launch.name.endswith("_start"):
            in_flight = True
        elif launch.name.endswith("_finish"):
            in_flight = False
        elif in_flight and launch.kernel is not None:
            n += 1
    return n


def _compare_one(sim, ref):
    got, want = sim.particles(), ref.particles()
    out = {"n": int(len(got["x"])), "n_ref": int(len(want["x"]))}
    for k in ("x", "v", "stress"):
        out[k] = float(np.max(np.abs(got[k] - want[k])) / max(float(np.max(np.abs(want[k]))), 1e-300))
    out["ledger_totals"] = float(np.max(np.abs(sim.ledger_totals() - ref.ledger_totals()))
                                 / np.max(np.abs(ref.ledger_totals())))
    return out


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
