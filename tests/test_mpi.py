"""Decomposed runs over MPI on the CPU: 2 and 3 ranks (``mpiexec`` from the ``mpich`` wheel)
against the one-process run, checkpoints moving between rank counts, failures stopping every
rank. Each test spawns ``mpiexec -n N python tests/mpi_scene.py ...`` with a timeout, so a
hang fails instead of blocking the suite. The decomposition's geometry is tested in-process."""

from __future__ import annotations

import importlib.util
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

import warpmpm as mpm
from materials import Hypoelastic
from warpmpm.decomposition import Domain, choose_ranks

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENE = ROOT / "tests" / "mpi_scene.py"
MPIEXEC = shutil.which("mpiexec")
needs_mpi = pytest.mark.skipif(importlib.util.find_spec("mpi4py") is None or MPIEXEC is None,
                               reason="mpi4py or mpiexec missing: pip install 'warpmpm[mpi]' (mpi4py, mpich)")

TOL = 1e-12  # float64; halo sums add a node's partial sums in another order than one process
TOL_F32 = 2e-5  # float32 (the ledger's sums are float64 either way)


def run_mpi(n: int, *args: str, timeout: float = 240) -> list[dict]:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [MPIEXEC, "-n", str(n), sys.executable, str(SCENE), *args]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT)
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"{' '.join(cmd[1:4])} {' '.join(args)} did not finish in {timeout} s (a rank hangs?)\n"
                    f"{(e.stderr or b'')[-3000:]}")
    assert done.returncode == 0, f"mpiexec -n {n} {' '.join(args)} failed:\n{done.stderr[-4000:]}"
    return [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]


# scene:scheme:shape[:transfer]:steps (tests/mpi_scene.py): the block crossing every rank under
# gravity with a roller face; two bodies crossing in opposite ways (one plastic, with internal
# variables); the paper's bar in mode 5 (fixed face, 200 steps; bar_big: vibrating across the
# ranks' faces, an amplitude of a cell); the free cube (spinning, every
# axis); particles removed on leaving the grid; adaptive Δt; a periodic axis (not split); a point
# load on particles that cross, with per-particle errors; float32 with the packed grid; fixed and
# roller faces across the split axis (3-node stencils fold their ghost layers on the end ranks); a
# traction on a face crossing the ranks (acting at the particles' faces); adaptive Δt from a
# hyperelastic material's current wave speed; the gallery's cantilever, cut across and along it; the cube cut along z;
# a block across the cut leaving through a face along it (removed on every rank, at the cut too)
CASES = {
    2: ["translate:MUSL:linear:60", "translate:USL:quadratic:40", "bar:USL:linear:200", "bar:MUSL:linear:200",
        "cantilever:USL:linear:200", "cantilever_y:MUSL:linear:200", "cube:MUSL:linear:60",
        "exit_remove:MUSL:linear:15", "periodic:USF:linear:60", "translate_loaded:MUSL:linear:60",
        "translate_f32:USL:quadratic:60", "walls:MUSL:quadratic:60", "translate_traction:USL:linear:60",
        "cube_z:MUSL:linear:30", "exit_cut:MUSL:linear:25"],
    3: ["translate:USF:ugimp:APIC:40", "translate:MUSL:quadratic:60", "bar_big:MUSL:linear:300",
        "cantilever:MUSL:quadratic:200", "cantilever_y:USF:ugimp:200", "cube:USF:linear:60",
        "pair:MUSL:linear:60", "translate_adaptive:MUSL:linear:60", "walls:USL:ugimp:40",
        "translate_traction:MUSL:ugimp:40", "translate_neo:MUSL:linear:40", "cube_z:USF:linear:30",
        "exit_cut:USF:quadratic:25"],
    # blocks along two axes (chosen automatically: 2×2×1): edge and corner nodes shared by four ranks
    4: ["cube:MUSL:linear:60", "cube:USF:quadratic:40"],
}


@needs_mpi
@pytest.mark.parametrize("n", [2, 3, 4])
def test_decomposed_run_matches_one_process(n):
    rows = run_mpi(n, "compare", *CASES[n])
    assert [r["case"] for r in rows] == CASES[n]
    for r in rows:
        what = f"{r['case']} on {n} ranks {r['ranks']}"
        tol = TOL_F32 if "_f32" in r["case"] else TOL
        assert r["n"] == r["n_ref"], what
        assert r["scan"] == [], f"{what}: the ranks' shared scan differs from one process's in {r['scan']}"
        for key in ("x", "v", "stress", "internal", "ledger_totals", "ledger_terms", "momentum", "particle_error"):
            assert r[key] <= tol, f"{what}: {key} differs by {r[key]:.3g} (relative)"
        assert r["balance"] <= tol, f"{what}: the ledger summed over ranks does not close ({r['balance']:.3g})"
        assert r["mass"] == 0.0, what
        assert r["removed"][0] == r["removed"][1], what
        if r["case"].startswith("exit"):
            assert r["removed"][1] > 0, f"{what}: no particle left the grid"
        if n == 4:
            assert sorted(r["ranks"]) == [1, 2, 2], what
            assert max(r["capacity"]) < r["n_ref"], f"{what}: a rank holds arrays for the whole scene"
        # each rank built its own particles only at start, and its grid arrays hold its box
        # (owned nodes and ghosts), not the whole grid
        assert sum(r["built"]) == r["n_ref"], f"{what}: ranks built {r['built']} particles"
        # ... and its model and state hold no particle array longer than its own particles
        assert r["held"] == r["built"], f"{what}: ranks hold {r['held']} rows, they own {r['built']}"
        assert max(r["grid_nodes"]) < r["grid_nodes_ref"], f"{what}: a rank holds the whole grid"
        assert sum(r["grid_nodes"]) < r["grid_nodes_ref"] * (1 + 0.5 * n), what
        if r["case"].startswith(("translate", "pair", "periodic", "bar_big", "cantilever_y")):
            assert r["migrated"] > 0, f"{what}: no particle crossed a rank boundary"


# two spheres meeting obliquely with Coulomb friction while drifting across the cut (one field
# a sphere), with a third body in one sphere's group and the pair frictionless, and with loads on
# both spheres
CONTACT_CASES = ["spheres:MUSL:linear:60", "spheres:USF:linear:150", "spheres:USL:quadratic:120",
                 "spheres_groups:MUSL:linear:150", "spheres_loaded:MUSL:ugimp:120"]


@needs_mpi
@pytest.mark.parametrize("n", [2, 3])
def test_decomposed_contact_matches_one_process(n):
    # each body's field summed over the ranks, the exchange on the owners, its velocities back
    # to the ghosts: the collision, its forces and its friction as in one process
    rows = run_mpi(n, "compare", *CONTACT_CASES)
    assert [r["case"] for r in rows] == CONTACT_CASES
    for r in rows:
        what = _check_corrected_run(r, n, ("contact_forces",))
        assert r["ledger_totals"] <= 1e-10, f"{what}: ledger_totals differs by {r['ledger_totals']:.3g} (relative)"
        assert r["contact_peak"] > 1.0, f"{what}: the bodies never met"
        assert (r["friction"][1] > 0) == (not r["case"].startswith("spheres_groups")), what  # Coulomb slips; frictionless not
    assert rows[0]["contact_flags"][1] > 0  # mid-collision: particles in contact, flagged alike


def _check_corrected_run(r, n: int, keys) -> str:
    """The checks of a decomposed run with contact or walls against one process (``keys`` to
    TOL besides the particles'); returns its description."""
    what = f"{r['case']} on {n} ranks {r['ranks']}"
    assert r["n"] == r["n_ref"] and r["mass"] == 0.0, what
    for key in ("x", "v", "stress", "momentum", "balance", *keys):
        assert r[key] <= TOL, f"{what}: {key} differs by {r[key]:.3g} (relative)"
    # a step's grid kinetic energy can differ by ~1e-10 of the run's energy: at a node of a
    # sphere's edge whose mass is 1e-5..1e-7 of its neighbours', v¹ = v⁰ + f Δt/m amplifies the
    # order of the force's partial sums (which the halo sums change) by that ratio; its weight
    # in the particles' gather is as small, so they agree to TOL. Whether two bodies touch at a
    # node is a threshold on their fronts, which such sums move too
    assert r["ledger_terms"] <= 5e-9, f"{what}: ledger_terms differs by {r['ledger_terms']:.3g} (relative)"
    assert r["contact_flags"][0] == 0, f"{what}: {r['contact_flags'][0]} particles' contact flags differ"
    friction, friction_ref = r["friction"]
    assert abs(friction - friction_ref) <= TOL * max(friction_ref, 1e-300), what
    assert r["migrated"] > 0, f"{what}: no particle crossed a rank boundary"
    return what


@needs_mpi
def test_decomposed_contact_with_a_rank_that_holds_no_particle():
    # the last of 3 ranks starts with none of the particles: its bodies' bundles still build
    (r,) = run_mpi(3, "compare", "spheres_wide:MUSL:linear:60")
    assert r["built"][-1] == 0 and min(r["built"][:-1]) > 0, r["built"]
    assert r["n"] == r["n_ref"] and r["contact_peak"] > 1.0, r
    for key in ("x", "v", "stress", "contact_forces"):
        assert r[key] <= TOL, f"{key} differs by {r[key]:.3g} (relative)"
    assert r["contact_flags"][0] == 0, r["contact_flags"]


# a block sliding across the ranks on an inclined friction floor, and the spheres colliding
# while they fall onto one
WALL_CASES = ["sliding:MUSL:linear:150", "sliding:USF:quadratic:120", "spheres_floor:MUSL:linear:100",
              "spheres_floor:USL:ugimp:100"]


@needs_mpi
@pytest.mark.parametrize("n", [2, 3])
def test_decomposed_friction_walls_match_one_process(n):
    # each rank corrects the wall's nodes in its box, and its owners' corrected velocities
    # reach the ghosts (whose massless nodes the wall leaves alone)
    rows = run_mpi(n, "compare", *WALL_CASES)
    assert [r["case"] for r in rows] == WALL_CASES
    for r in rows:
        what = _check_corrected_run(r, n, ("ledger_totals", "work"))
        assert r["contact_flags"][1] > 0 and r["friction"][1] > 0, f"{what}: {r['contact_flags']}, {r['friction']}"


@needs_mpi
def test_a_friction_wall_on_the_plane_where_two_ranks_meet_matches_one_process():
    # the rank above the plane holds the plane's nodes as ghosts, and the wall acts on the nodes
    # beyond the plane where the plane's nodes are reached: the owners' counts must come back
    (r,) = run_mpi(2, "compare", "wall_at_cut:MUSL:quadratic:100")
    assert r["ranks"] == [1, 2, 1] and r["n"] == r["n_ref"], r
    for key in ("x", "v", "stress", "momentum", "balance", "ledger_totals", "work"):
        assert r[key] <= TOL, f"{key} differs by {r[key]:.3g} (relative)"
    assert r["contact_flags"][0] == 0 and r["contact_flags"][1] > 0 and r["friction"][1] > 0, r


# float32: the Coulomb law's switch between stick and slip amplifies round-off, so the ranks'
# other order of sums moves the particles by about float32's own error
F32_CORRECTED_CASES = ["spheres_f32:MUSL:linear:80", "spheres_floor_f32:MUSL:linear:100",
                       "sliding_f32:USF:quadratic:120"]


@needs_mpi
def test_decomposed_float32_contact_and_walls_are_as_accurate_as_one_process():
    rows = run_mpi(2, "compare", *F32_CORRECTED_CASES)
    assert [r["case"] for r in rows] == F32_CORRECTED_CASES
    for r in rows:
        what = f"{r['case']} on 2 ranks"
        assert r["n"] == r["n_ref"] and r["mass"] == 0.0 and r["contact_flags"][1] > 0, what
        for k in ("x", "v", "stress"):
            # against float64, the decomposed float32 run is within twice one process's error
            got, ref = r["f32_error"][k], r["f32_error_ref"][k]
            assert got <= 2.0 * ref, f"{what}: {k} is {got:.3g} from float64, one process {ref:.3g}"
            assert r[k] <= TOL_F32 * 10, f"{what}: {k} differs from one process by {r[k]:.3g} (relative)"
        assert r["ledger_totals"] <= TOL_F32, what
        friction, friction_ref = r["friction"]
        assert abs(friction - friction_ref) <= TOL_F32 * 10 * friction_ref, what


@needs_mpi
def test_a_checkpoint_with_contact_written_on_2_ranks_resumes_on_3_and_1(tmp_path):
    # the node contact flags and the contact-force history are the whole run's in the file
    path = str(tmp_path / "spheres.npz")
    run_mpi(2, "write", path, "50", "spheres")
    rows = run_mpi(3, "resume", path, "50", "100", "spheres") + run_mpi(1, "resume", path, "50", "100", "spheres")
    assert [r["case"] for r in rows] == ["resume on 3", "resume on 1"]
    for r in rows:
        assert r["steps"] == 100 and r["n"] == r["n_ref"]
        for key in ("x", "v", "stress"):
            assert r[key] <= TOL, f"{r['case']}: {key} differs by {r[key]:.3g} from 100 steps in one process"
        assert r["ledger_totals"] <= 1e-10, r  # (see test_decomposed_contact_matches_one_process)
    assert rows[0]["contact_forces"] <= TOL and rows[0]["contact_flags"][0] == 0, rows[0]


# a block moving into the next rank (quiet steps first, then particles crossing every step),
# two bodies crossing in opposite ways (one with internal variables: the multi-body layout) and
# a block sheared across the cut (as many particles leave a rank as arrive in a step)
ROWS_CASES = ["translate:MUSL:linear:40", "pair:MUSL:linear:30", "shear:MUSL:linear:30@2,1,1"]


@needs_mpi
def test_migration_moves_only_the_crossing_particles_rows_between_host_and_device():
    rows = run_mpi(2, "rows", *ROWS_CASES)
    assert [r["case"] for r in rows] == ROWS_CASES
    for r in rows:
        steps = [s for log in r["steps"] for s in log]
        assert any(s["sent"] for s in steps), f"{r['case']}: no particle crossed"
        for s in steps:  # the leavers' rows to the host, the arrivals' back; nothing else
            assert s["host_rows"] == s["sent"] and s["device_rows"] == s["received"], (r["case"], s)
            if not s["sent"] and not s["received"]:  # the count of leavers only
                assert s["bytes"] <= 16, (r["case"], s)
            # on the device, a particle changes slots only where its body's range moved past it,
            # and its internal variables (kept by slot too) with it
            assert s["moved"] <= s["shift"] <= 2 * r["bodies"] * (s["sent"] + s["received"]), (r["case"], s)
            assert s["moved_internal"] <= s["moved"], (r["case"], s)
        quiet = [s for s in steps if not s["sent"] and not s["received"]]
        assert quiet or r["case"].startswith("pair"), f"{r['case']}: no step without crossings"
        assert sum(s["moved"] for s in steps) < 0.2 * sum(s["n"] for s in steps), r["case"]
    block, _, shear = rows
    assert any(s["sent"] and s["received"] for log in shear["steps"] for s in log), "no step crossed both ways"
    for s in (s for log in block["steps"] for s in log):  # one body: the crossing rows and their slots
        assert s["bytes"] <= (s["sent"] + s["received"]) * (block["row_bytes"] + 32) + 16, s


# the staged transport (what a GPU without a CUDA-aware MPI uses: slabs packed on the device,
# through host buffers, added by a kernel) run on the CPU: the same bits as numpy views
TRANSPORT_CASES = ["walls:USL:ugimp:40", "translate_traction:MUSL:ugimp:40", "translate_adaptive:MUSL:linear:30",
                   "translate_f32:USL:quadratic:30"]


# blocks as thin as the ghost layers (3 cells for uGIMP with a surface load; the cube's 2 × 2
# blocks of 2 cells for the quadratic B-spline), where two neighbours exchange the same box and
# diagonal neighbours share edges: every neighbour needs a receive buffer of its own
THIN_CASES = ["translate_traction:MUSL:ugimp:20@4,1,1", "cube:USF:quadratic:30"]


@needs_mpi
@pytest.mark.parametrize("n, cases", [(3, TRANSPORT_CASES), (4, THIN_CASES)])
def test_staged_halo_transport_gives_the_bits_of_numpy_views(n, cases):
    rows = run_mpi(n, "transports", *cases)
    assert [r["case"] for r in rows] == cases
    for r in rows:
        assert r["transports"] == ["views", "staged"], r
        assert r["sums"][0] == r["sums"][1] > 0, r
        assert r["bitwise"], f"{r['case']}: the staged transport changed the results"


# node kernels on each rank's core while the exchanges are in flight, against every exchange
# waited for at once: one scheme each (USL, MUSL with its re-map, USF), loads, adaptive Δt,
# float32, 3-node stencils with folds, and (4 ranks) blocks as thin as the ghost layers, where
# the middle ranks have no core and overlap nothing
OVERLAP_CASES = {
    2: ["translate:USL:linear:30", "walls:MUSL:quadratic:30", "translate_loaded:MUSL:linear:30"],
    3: ["translate:USF:ugimp:APIC:30", "translate_adaptive:MUSL:linear:30", "translate_f32:USL:quadratic:20",
        "cube:USF:linear:30"],
    4: THIN_CASES,
}


@needs_mpi
@pytest.mark.parametrize("n", [2, 3, 4])
def test_overlapped_exchanges_give_the_bits_of_exchanges_waited_for(n):
    rows = run_mpi(n, "overlap", *OVERLAP_CASES[n])
    assert [r["case"] for r in rows] == OVERLAP_CASES[n]
    for r in rows:
        assert r["overlap"] == [False, True, True], r
        assert r["sums"][0] == r["sums"][1] == r["sums"][2] > 0 and len(set(r["copies"])) == 1, r
        # every node gets the same values, so the particles do; the ledger's buckets add the
        # nodes' terms in another order
        assert r["bitwise"], f"{r['case']}: overlapping the exchanges changed the particles"
        assert r["ledger"] <= 1e-14, f"{r['case']}: ledger totals differ by {r['ledger']:.3g} (relative)"
        assert r["staged_bitwise"], f"{r['case']}: the staged transport changed the overlapped results"
        assert max(r["overlapped"]) > 0, f"{r['case']}: no kernel ran while an exchange was in flight"
    if n == 4:  # the thin blocks' middle ranks have no core
        assert min(rows[0]["overlapped"]) == 0, rows[0]


@needs_mpi
def test_halo_transport_is_chosen_validated_and_overridable(monkeypatch):
    import warp as wp
    from warpmpm.decomposition import Decomposition
    from warpmpm.halo import choose_transport, cuda_aware_mpi

    ok, how = cuda_aware_mpi()
    assert isinstance(ok, bool) and how
    cpu = wp.get_device("cpu")
    monkeypatch.delenv("WARPMPM_HALO", raising=False)
    assert choose_transport(None, cpu)[0] == "views"
    assert choose_transport("staged", cpu) == ("staged", "requested")
    monkeypatch.setenv("WARPMPM_HALO", "staged")
    assert choose_transport(None, cpu) == ("staged", "WARPMPM_HALO")
    with pytest.raises(ValueError, match="needs the CPU"):
        choose_transport("views", type("Dev", (), {"is_cpu": False})())
    with pytest.raises(ValueError, match="CUDA buffers"):
        choose_transport("device", cpu)
    with pytest.raises(ValueError, match="must be one of"):
        choose_transport("pigeon", cpu)
    with pytest.raises(ValueError, match="Decomposition.halo"):
        Decomposition(comm=None, halo="pigeon")
    with pytest.raises(TypeError, match="Decomposition.overlap"):
        Decomposition(comm=None, overlap="yes")


@needs_mpi
def test_checkpoint_written_on_3_ranks_resumes_on_2_and_1(tmp_path):
    path = str(tmp_path / "run.npz")
    run_mpi(3, "write", path, "30")
    rows = run_mpi(2, "resume", path, "30", "60") + run_mpi(1, "resume", path, "30", "60")
    assert [r["case"] for r in rows] == ["resume on 2", "resume on 1"]
    assert not rows[1]["domain"]  # a communicator of one rank is the one-process run
    for r in rows:
        assert r["steps"] == 60 and r["n"] == r["n_ref"]
        for key in ("x", "v", "stress", "ledger_totals"):
            assert r[key] <= TOL, f"{r['case']}: {key} differs by {r[key]:.3g} from 60 steps in one process"


@needs_mpi
def test_a_checkpoint_of_two_bodies_one_with_internal_variables_resumes_on_2_ranks(tmp_path):
    # the body with internal variables is not the only one: its rows are not the scene's
    path = str(tmp_path / "pair.npz")
    run_mpi(2, "write", path, "20", "pair")
    rows = run_mpi(2, "resume", path, "20", "40", "pair")
    assert [r["case"] for r in rows] == ["resume on 2"]
    r = rows[0]
    assert r["steps"] == 40 and r["n"] == r["n_ref"]
    for key in ("x", "v", "stress", "ledger_totals"):
        assert r[key] <= TOL, f"{key} differs by {r[key]:.3g} from 40 steps in one process"


@needs_mpi
def test_runs_built_on_one_communicator_share_one_duplicate_of_it():
    # a duplicate per run would use up the MPI library's communicators (MPICH: about a thousand)
    rows = run_mpi(2, "comms", timeout=120)
    assert sorted(r["rank"] for r in rows) == [0, 1]
    for r in rows:
        assert r["shared"] and r["own"], r
    assert rows[0]["same"], rows[0]  # runs stepped in turns give the bits of a run alone


@needs_mpi
def test_a_recorder_keeps_its_frames_where_the_particles_are_gathered():
    rows = run_mpi(2, "recorder", timeout=120)
    assert sorted(r["rank"] for r in rows) == [0, 1]
    first, second = rows
    assert first["frames"] == 4 and first["calls"] == [True] * 3, first
    assert second["frames"] == 0 and second["calls"] == [False] * 3, second  # every rank made the calls
    assert first["worst"] <= 1e-12, first
    for r in rows:  # energy_balance and com_velocity sum over the ranks, on each of them
        for key, want in first["balance_ref"].items():
            assert abs(r["balance"][key] - want) <= 1e-12 * max(abs(want), 1.0), (r["rank"], key, r["balance"][key], want)
        assert abs(r["com_velocity"] - first["com_velocity_ref"]) <= 1e-12, r


@needs_mpi
def test_an_interrupt_reaching_one_rank_stops_every_rank_at_the_same_step():
    rows = run_mpi(2, "interrupt", timeout=60)
    assert sorted(r["rank"] for r in rows) == [0, 1]
    for r in rows:  # the last rank alone interrupted, after step 12 and in the last step (32)
        assert r["stopped"] == [12, 32], rows
    assert rows[0]["x"] <= 1e-12, rows[0]  # and run() goes on as if never interrupted


@needs_mpi
def test_a_checkpoint_loads_on_every_rank_right_after_it_is_saved(tmp_path):
    # rank 0 alone writes the file; every rank reads it: no rank may return from the save before
    # the file is in place, nor go on when rank 0 could not write it
    rows = run_mpi(2, "save_load", str(tmp_path), timeout=120)
    assert sorted(r["rank"] for r in rows) == [0, 1]
    assert [r["restored"] for r in rows] == [10, 10], rows
    errors = [r["unwritable"] for r in rows]
    assert all(e.startswith(("IsADirectoryError", "OSError")) and "folder.npz" in e for e in errors), errors


@needs_mpi
def test_an_output_write_failing_on_one_rank_is_raised_on_every_rank(tmp_path):
    # a rank that cannot write its piece (or rank 0 its folder) must not leave the others
    # waiting for it at the next collective
    rows = run_mpi(2, "pieces_fail", str(tmp_path), timeout=120)
    assert sorted(r["rank"] for r in rows) == [0, 1]
    for r in rows:
        assert r["folder"].startswith(("FileExistsError", "NotADirectoryError", "OSError")), r
        assert r["piece"].startswith("OSError") and "No space left" in r["piece"], r
        assert r["paths"] == 0 and r["steps"] == 3, r  # nothing indexed that was not written


@needs_mpi
@pytest.mark.parametrize("n, failure, words", [(2, "out", "left the grid"), (3, "nan", "non-finite")])
def test_failure_on_one_rank_stops_every_rank(n, failure, words):
    rows = run_mpi(n, "fail", failure, timeout=120)
    assert sorted(r["rank"] for r in rows) == list(range(n))
    messages = {r["error"] for r in rows}
    assert len(messages) == 1, f"the ranks stopped with different errors: {messages}"
    message = messages.pop()
    assert words in message and f"of {n})" in message and "among them particle" in message, message
    assert len({r["steps"] for r in rows}) == 1
    for r in rows:  # run() again refuses the failed state on every rank, and a restored state runs
        assert r["again"].startswith("Simulation.run refused: the state failed the run checks") and words in r["again"], r
        assert r["steps_again"] == r["steps"] and r["steps_restored"] == 5, r


@needs_mpi
def test_a_body_leaving_the_grid_under_contact_is_named_by_its_own_particle():
    # each body's kernels see the rank's particles of that body alone, from 0: the index they
    # record must be the rank's slot, which the ranks map to the whole run's index
    rows = run_mpi(2, "fail", "out_contact", timeout=120)
    assert len({r["error"] for r in rows}) == 1
    root = next(r for r in rows if r["rank"] == 0)
    assert "left the grid" in root["error"] and "(body 'b', Hypoelastic, on rank " in root["error"], root["error"]
    assert root["named_body"] == 1 and not root["named_inside"], root


def _the_one_error(rows) -> str:
    """The error every rank stopped with (they must agree)."""
    messages = {r["error"] for r in rows}
    assert len(messages) == 1, f"the ranks stopped with different errors: {messages}"
    return messages.pop()


@needs_mpi
def test_a_collapse_on_one_rank_stops_every_rank_naming_the_particle_and_its_volume_ratio():
    rows = run_mpi(2, "fail", "crush", timeout=120)
    message = _the_one_error(rows)
    assert re.search(r"collapse at step \d+ .*: the volume of particle \d+ \(body '\w+', Hypoelastic, on rank \d "
                     r"of 2\) fell to J = [0-9.e-]+ of its initial volume, below RunConfig\.min_volume_ratio = 0\.001", message), message
    for r in rows:
        assert r["again"].startswith("Simulation.run refused") and r["steps_restored"] == 5, r


@needs_mpi
def test_an_unusable_wave_modulus_on_one_rank_stops_every_rank_naming_the_body():
    rows = run_mpi(2, "fail", "modulus", timeout=120)
    message = _the_one_error(rows)
    assert message.startswith("the wave modulus of body 'block' (BadModulus: its MaterialKernel's wave_modulus"), message
    assert "was NaN, infinite or ≤ 0 at step 1 " in message, message
    for r in rows:
        assert r["again"].startswith("Simulation.run refused") and "wave modulus" in r["again"], r


@needs_mpi
def test_a_rank_evaluates_the_stress_and_internal_functions_on_its_own_particles_only():
    # the scan reads positions, masses, volumes and speeds: velocity is evaluated there and on
    # the rank's own particles, the stress and internal variables once a particle, by its owner
    (row,) = run_mpi(2, "evaluations", "1", "1", "2")
    n, told = row["n"], row["ranks"]
    assert all(r["own"] > 0 for r in told), told  # every rank owns some: no empty sample is made
    total = {f: sum(r["rows"][f] for r in told) for f in ("velocity", "stress", "internal")}
    assert total == {"velocity": 2 * n, "stress": n, "internal": n}, (total, n)
    for r in told:
        assert r["rows"]["stress"] == r["rows"]["internal"] == r["own"], r


@needs_mpi
def test_a_stress_not_symmetric_at_one_particle_stops_every_rank_naming_it_as_one_process_does():
    # the particle is the body's last, on the top z-block: its rank finds it among particles that
    # are not consecutive in the body (the rows' columns of its block), every rank raises it
    rows = run_mpi(2, "bad_stress")
    assert sorted(r["rank"] for r in rows) == [0, 1]
    one = rows[0]["one"]
    assert one[0] == "ValueError" and "must be symmetric" in one[1], one
    named = re.search(r"particle \d+ at \[[^]]*\]", one[1]).group(0)
    assert named.startswith(f"particle {rows[0]['n'] - 1} at "), one
    assert rows[0]["ranks"] == rows[1]["ranks"], rows  # the same error on every rank
    kind, message = rows[0]["ranks"]
    assert kind == "ValueError" and "sampling the rank's own particles: rank 1 of 2: " in message, message
    assert named in message, (named, message)


@needs_mpi
@pytest.mark.parametrize("n", [2, 3])
def test_set_up_work_that_one_rank_fails_is_raised_on_every_rank(n):
    # a rank out of memory while allocating its state, failing to build the plan or to sample its
    # own particles must not leave the others waiting at the next collective (they used to hang)
    rows = run_mpi(n, "alone", timeout=120)
    assert sorted(r["rank"] for r in rows) == list(range(n))
    want = {"state": ("MemoryError", "allocating the rank's state", n - 1, "out of memory"),
            "plan": ("RuntimeError", "building the plan", 0, "no space left"),
            "own": ("ValueError", "sampling the rank's own particles", n - 1, "field function failed")}
    for r in rows:
        assert [p["phase"] for p in r["phases"]] == list(want), r
        for p in r["phases"]:
            kind, what, rank, words = want[p["phase"]]
            assert p["type"] == kind and what in p["error"] and words in p["error"], p
            assert f"rank {rank} of {n}: " in p["error"], p
            assert p["chained"] == (r["rank"] == rank), p  # the failing rank keeps its own error as the cause
        # the collectives still pair afterwards: a run built next steps and gathers on every rank
        assert r["steps"] == 3 and r["gathered"] == (r["n"] if r["rank"] == 0 else None), r


@needs_mpi
def test_restores_and_runs_refused_on_one_rank_or_all_change_nothing_and_stop_every_rank(tmp_path):
    rows = run_mpi(2, "restores", str(tmp_path), timeout=180)
    assert sorted(r["rank"] for r in rows) == [0, 1]
    for r in rows:
        # another scene's checkpoint: refused on every rank before a rank rearranged its particles
        assert r["other_scene"].startswith("ValueError: Simulation.load_state_dict: checkpoint does not fit"), r
        assert r["kept"], r
        # the file missing where the last rank looks: every rank raises that rank's error
        assert r["missing_on_last"].startswith("FileNotFoundError: load_checkpoint(") and "rank 1 of 2: no checkpoint" \
            in r["missing_on_last"], r
        assert r["root_state"].startswith("TypeError") and "rank 1 of 2" in r["root_state"] and "root=None" \
            in r["root_state"], r
        assert "different step counts (rank 0: 2, rank 1: 3)" in r["counts"], r
        assert r["negative_on_0"] == "ValueError: steps must be an integer >= 0, got -1", r
        assert r["steps"] == 6, r  # the refused calls stepped no rank
        assert r["bad_ledger"].startswith("ValueError") and "'ledger_energy_initial' must be one finite" \
            in r["bad_ledger"] and r["kept_after_bad_ledger"], r
        # a rank failing past the checks: every rank raises, and none steps until a restore succeeds
        assert r["load_fails_on_last"].startswith("MemoryError") and "rank 1 of 2" in r["load_fails_on_last"], r
        assert r["run_after_failed_load"].startswith("SimulationError: Simulation.run refused: a restore failed"), r
        assert r["save_after_failed_load"].startswith("ValueError: Simulation.state_dict refused"), r  # no mixed file
        assert r["steps_after_good_load"] == 7, r
        assert r["recorder_interrupt"].startswith("KeyboardInterrupt"), r
    assert len({r["recorder_steps"] for r in rows}) == 1, rows  # the ranks stopped at one step
    (root,) = [r for r in rows if r["rank"] == 0]
    assert root["x_diff"] == 0.0, root  # and the run goes on bit for bit as one never asked
    # a one-process checkpoint written with sorting on: each particle keeps its identity on the ranks
    # (it used to be restored in the sorted order, moving particles by about the block's size)
    assert root["sorted_x_diff"] <= 1e-12, root


@needs_mpi
def test_a_restore_allocates_on_each_rank_its_own_particles_arrays_only(tmp_path):
    # after 30 steps the block has begun to cross: the last rank holds an eighth of it
    rows = run_mpi(2, "restore_memory", str(tmp_path), "30", timeout=120)
    assert sorted(r["rank"] for r in rows) == [0, 1]
    small = [r for r in rows if 0 < r["n"] and r["capacity"] < r["n_global"]]
    assert small, rows  # a rank whose share is well under the whole scene: what the test can tell apart
    for r in rows:
        # the largest array is a particle array of the rank's capacity (a stress row: 9 float64),
        # and all it allocates at once no more than its particle arrays (some slack for a device's scratch)
        assert r["largest"] <= r["capacity"] * 72 < r["n_global"] * 72 or r["capacity"] == r["n_global"], r
        assert r["peak"] <= 1.5 * r["capacity"] * r["slot_bytes"], r


@needs_mpi
def test_a_checkpoint_of_a_failed_state_is_refused_on_every_rank(tmp_path):
    path = str(tmp_path / "failed.npz")
    rows = run_mpi(2, "fail", "nan", path, timeout=120)
    assert sorted(r["rank"] for r in rows) == [0, 1]
    for r in rows:
        assert "non-finite" in r["error"], r
        assert r["save"].startswith("save_checkpoint: nothing written") and "NaN or Inf" in r["save"], r
        assert not r["written"], r


# a traction acting 2.2 cells off coarse particles (explicit points of action) at nodes beyond the
# next rank's first: the ghost layers widen so that each rank weighs and loads every node the
# one-process run does (before, the shares beyond them went to the nodes left inside the box).
# uGIMP takes no particles coarser than the cells, and needs one layer more only
COARSE_CASES = ["coarse_points:MUSL:linear:30", "coarse_points:USF:quadratic:30"]


@needs_mpi
def test_surface_loads_far_off_their_particles_do_the_work_of_one_process_on_2_ranks():
    rows = run_mpi(2, "compare", *COARSE_CASES)
    assert [r["case"] for r in rows] == COARSE_CASES
    for r in rows:
        what = f"{r['case']} on 2 ranks {r['ranks']} ({r['halo']} ghost layers)"
        assert r["ranks"] == [2, 1, 1] and r["work_ref"] > 0.0, what
        for key in ("work", "x", "v", "stress", "ledger_totals", "ledger_terms", "momentum"):
            assert r[key] <= TOL, f"{what}: {key} differs by {r[key]:.3g} (relative)"


@needs_mpi
def test_a_follower_load_reaching_past_the_ghost_layers_stops_every_rank():
    rows = run_mpi(2, "follower", "5", timeout=120)
    assert sorted(r["rank"] for r in rows) == [0, 1]
    messages = {r["error"] for r in rows}
    assert len(messages) == 1, f"the ranks stopped with different errors: {messages}"
    message = messages.pop()
    assert "beyond their rank's 2 ghost layers" in message and "one process" in message, message
    assert {r["steps"] for r in rows} == {1}  # checked every step: stopped at the first


@needs_mpi
def test_each_rank_writes_its_piece_and_the_index_reads_as_the_whole_run(tmp_path):
    (row,) = run_mpi(3, "pieces", str(tmp_path))
    assert row["points"] == [288] * 4 and row["ids"] and row["x"] == 0.0 and row["pvd"], row
    assert row["ranks"][0] == [0, 1], row  # the first frame has pieces of two ranks


@needs_mpi
def test_each_rank_computes_the_output_fields_of_its_piece(tmp_path):
    (row,) = run_mpi(3, "fields", str(tmp_path))
    # every field of the gathered frames, internal variables included, from the ranks' own particles
    assert row["frames"] == 4 and row["once"] and row["internal"] > 0 and row["worst"] == 0.0, row


@needs_mpi
@pytest.mark.parametrize("n", [1, 2])
def test_the_pieces_contact_field_holds_each_particles_contact_flag(tmp_path, n):
    # the pieces' "contact" field, from each rank's particles and the whole grid's node flags,
    # as the gathered frames' (one process: the same writer on the whole run)
    (row,) = run_mpi(n, "fields", str(tmp_path), "spheres")
    assert row["frames"] == 4 and row["once"] and row["worst"] == 0.0, row


@needs_mpi
def test_what_a_decomposed_run_refuses_it_refuses_on_every_rank():
    (row,) = run_mpi(2, "refuse")
    first, second = row["messages"]
    assert first == second
    assert "damping" in first[0] and "product must equal" in first[1], first
    # a velocity NaN on the last rank's slabs of the shared scan: every rank stops with its error
    assert "NaN" in first[2] and "evaluated on the slab of particles" in first[2], first
    # a body reaching beyond an inside friction wall: decided on the whole scene's extent
    assert "lie beyond the wall" in first[3] and "y from 0.25 to 2.75" in first[3], first


# -- the decomposition's geometry, in one process ----------------------------------------------


def _model(cells=(12, 6, 6), shape="linear"):
    grid = mpm.Grid(cell_size=1.0, cells=cells, boundaries={"x-": "fixed"})
    body = mpm.Body(mpm.Box((1.0, 1.0, 1.0), (9.0, 4.0, 4.0)), Hypoelastic(E=10.0, nu=0.3), density=1.0)
    return mpm.Model(grid, [body], mpm.SolverConfig(
        physics=mpm.PhysicsConfig(precision="float64", shape_function=shape), device="cpu"))


@pytest.mark.parametrize("shape", ["linear", "quadratic"])
def test_owned_nodes_partition_the_grid_and_boxes_hold_the_stencils(shape):
    model = _model(shape=shape)
    size = 4
    doms = [Domain(model, size, r, (2, 2, 1)) for r in range(size)]
    count = np.zeros(model.nodes, dtype=int)
    for d in doms:
        count[d.box_slices(d.owned[d.rank])] += 1
    assert np.all(count == 1)
    x = np.concatenate([s["x"] for s in model.samples])
    owner = doms[0].owner(x)
    reach = (0, 1) if shape == "linear" else (-1, 2)
    for r, d in enumerate(doms):
        xg = (x[owner == r] - model.origin) * model.inv_dx
        base = np.floor(xg - (0.0 if shape == "linear" else 0.5)).astype(int)
        for a in range(3):
            lo, hi = d.my_box[a]
            assert np.all(base[:, a] + (0 if shape == "linear" else 0) >= lo)
            assert np.all(base[:, a] + (1 if shape == "linear" else 2) < hi), (r, a, reach)
        for s in d.neighbours:  # ghosts and shared nodes are each other's
            assert doms[s].shared_with[r] == d.ghosts_of[s]


@pytest.mark.parametrize("shape, size, ranks", [("linear", 4, (2, 2, 1)), ("quadratic", 3, (3, 1, 1)),
                                                ("quadratic", 6, (6, 1, 1))])
def test_the_core_meets_no_exchanged_node_and_the_shell_covers_the_rest(shape, size, ranks):
    from warpmpm.decomposition import shell

    model = _model(shape=shape)
    for r in range(size):
        d = Domain(model, size, r, ranks)
        count = np.zeros(model.nodes, dtype=int)
        parts = shell(d.my_box, d.core) + ([d.core] if d.core is not None else [])
        for box in parts:
            count[d.box_slices(box)] += 1
        inside = np.zeros(model.nodes, dtype=bool)
        inside[d.box_slices()] = True
        assert np.all(count[inside] == 1) and np.all(count[~inside] == 0), r  # disjoint, covering the box
        if d.core is None:  # a middle block no thicker than its two sides' shared layers
            (lo, hi) = d.owned[r][0]
            assert 0 < d.coords[0] < ranks[0] - 1 and hi - lo <= 2 * d.halo, r
            continue
        core = _mask(model, d.core)
        for s in d.neighbours:
            for box in (d.ghosts_of[s], d.shared_with[s]):
                if box is not None:
                    assert not np.any(core[d.box_slices(box)]), (r, s)


def _mask(model, box):
    m = np.zeros(model.nodes, dtype=bool)
    m[tuple(slice(lo, hi) for lo, hi in box)] = True
    return m


@pytest.mark.parametrize("shape", ["linear", "quadratic"])
def test_boxes_hold_the_stencils_of_surface_loads_acting_off_their_particles(shape):
    import mpi_scene
    from warpmpm.decomposition import load_layers

    grid, bodies, cfg = mpi_scene.build("coarse_points", "MUSL", shape)
    model = mpm.Model(grid, bodies, cfg, loads=mpi_scene.LOADS)
    b = 0.5 * (model.shape.stencil - 2)  # the first stencil node: ⌊xg − b⌋
    doms = [Domain(model, 2, r, (2, 1, 1)) for r in range(2)]
    assert load_layers(model) >= 2 and doms[0].halo == model.shape.stencil - 1 + load_layers(model)
    x = np.concatenate([s["x"] for s in model.samples])
    loaded = np.any(model.load_forces[0] != 0, axis=1)
    at = x + model.load_offsets[0]
    # the scene shifted along x through the loaded particles' cell, the last of rank 0's block
    for shift in np.linspace(0.0, 0.49, 25):
        s = np.array([shift, 0.0, 0.0])
        owner = doms[0].owner(x + s)
        assert np.all(owner[loaded] == 0)
        for r, d in enumerate(doms):
            mine = loaded & (owner == r)
            base = np.floor((at[mine] + s - model.origin) * model.inv_dx - b).astype(int)
            for a in range(3):
                lo, hi = d.my_box[a]
                assert np.all(base[:, a] >= lo) and np.all(base[:, a] + model.shape.stencil - 1 < hi), (shift, r, a)


@pytest.mark.parametrize("shape", ["linear", "quadratic", "ugimp"])
def test_surface_loads_on_particles_no_coarser_than_the_cells_need_one_ghost_layer_more(shape):
    import mpi_scene
    from warpmpm.decomposition import load_layers

    assert load_layers(_model(shape=shape)) == 0
    grid, bodies, cfg = mpi_scene.build("translate_traction", "MUSL", shape)
    assert load_layers(mpm.Model(grid, bodies, cfg, loads=mpi_scene.LOADS)) == 1
    grid = mpm.Grid(cell_size=1.0, cells=(12, 6, 6))
    ball = mpm.Body(mpm.Sphere((6.0, 3.0, 3.0), 2.0), Hypoelastic(E=10.0, nu=0.3), density=1.0, ppc=1)
    loads = [mpm.Pressure(body=0, face="surface", pressure=1.0), mpm.Traction(body=0, face="x+", traction=(1, 0, 0))]
    assert load_layers(mpm.Model(grid, [ball], cfg, loads=loads)) == 1


@pytest.mark.parametrize("precision, ranks", [("float64", (3, 1, 1)), ("float32", (2, 2, 1)), ("float32", (1, 2, 3))])
def test_the_device_lists_the_leavers_the_owner_assigns(precision, ranks):
    import warp as wp
    from warpmpm.migration import LeaverList

    grid = mpm.Grid(cell_size=0.7, cells=(12, 12, 12), origin=(-1.3, 0.2, 0.0))
    body = mpm.Body(mpm.Box((0.0, 0.5, 0.5), (6.0, 6.0, 6.0)), Hypoelastic(E=10.0, nu=0.3), density=1.0)
    model = mpm.Model(grid, [body], mpm.SolverConfig(physics=mpm.PhysicsConfig(precision=precision), device="cpu"))
    P, rng = model.precision, np.random.default_rng(3)
    # positions on and next to every cell face, outside the grid, far off, and not finite
    faces = (model.origin + grid.cell_size * rng.integers(-3, 16, size=(4000, 3))).astype(P.numpy)
    x = np.concatenate([faces, np.nextafter(faces, P.numpy(-np.inf)), rng.uniform(-12, 20, (4000, 3)),
                        rng.uniform(-1e30, 1e30, (50, 3))]).astype(P.numpy)
    for k, bad in enumerate((np.nan, np.inf, -np.inf)):
        x[k::89, k] = bad
    far = np.any(np.isfinite(x) & (np.abs(x) > 1e20), axis=1)  # beyond the owner's int64 cell index
    for rank in range(int(np.prod(ranks))):
        dom = Domain(model, int(np.prod(ranks)), rank, ranks)
        out, dest = LeaverList(dom, P, wp.get_device("cpu")).find(wp.array(x, dtype=P.vec3, device="cpu"), len(x))
        owner = dom.owner(x)
        want = np.flatnonzero((owner >= 0) & (owner != rank) & ~far)
        assert len(want) and np.array_equal(out[~far[out]], want), rank
        assert np.array_equal(dest[~far[out]], owner[want]), rank
        assert not np.any(dom.leaving(x[want]) == 0), rank


def test_decomposition_is_validated():
    model = _model()
    with pytest.raises(ValueError, match="product must equal"):
        Domain(model, 2, 0, (3, 1, 1))
    with pytest.raises(ValueError, match="thinner"):
        Domain(model, 6, 0, (1, 6, 1))
    with pytest.raises(ValueError, match="three positive integers"):
        Domain(model, 2, 0, (2, 1))
    with pytest.raises(ValueError, match="needs comm"):
        mpm.Simulation(model.grid, model.bodies, model.config, ranks=(2, 1, 1))
    assert choose_ranks(2, (12, 6, 6)) == (2, 1, 1)
    assert choose_ranks(4, (12, 12, 2)) == (2, 2, 1)
    with pytest.raises(ValueError, match="cannot split"):
        choose_ranks(8, (4, 2, 2))


@needs_mpi
def test_command_line_runs_decomposed_under_mpiexec(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    args = ["-m", "warpmpm", "run", "bar", "--mode", "5", "--cells", "16", "--steps", "200", "--frames", "4",
            "--no-pictures", "--no-progress"]
    done = subprocess.run([MPIEXEC, "-n", "2", sys.executable, *args, "--out", str(tmp_path / "two")],
                          capture_output=True, text=True, timeout=240, env=env, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "2 MPI ranks, blocks 2×1×1" in done.stdout, done.stdout
    from warpmpm.cli import main  # the one-process reference, here

    assert main(args[2:] + ["--out", str(tmp_path / "one")]) == 0
    summaries = [json.loads((tmp_path / k / "bar" / "summary.json").read_text()) for k in ("two", "one")]
    two, one = summaries
    assert two["particles"] == one["particles"] == 128
    for key in ("period", "energy_relative_error", "energy_ratio", "time"):
        assert abs(two[key] - one[key]) <= TOL * max(abs(one[key]), 1.0), (key, two[key], one[key])

    # the ParaView files: one piece a rank a frame, written by that rank, nothing gathered; the
    # .pvd lists every frame, and each frame holds every particle exactly once, as one process has it
    from warpmpm.io import read_pvd

    folder = tmp_path / "two" / "bar" / "bar"
    steps = [0, 50, 100, 150, 200]
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        [f"bar_{k:07d}.pvtp" for k in steps] + [f"bar_{k:07d}_{r}.vtp" for k in steps for r in (0, 1)])
    pieces, gathered = (read_pvd(tmp_path / k / "bar" / "bar.pvd") for k in ("two", "one"))
    assert [t for t, _ in pieces] == [t for t, _ in gathered] and len(pieces) == len(steps)
    for (t, cloud), (_, ref) in zip(pieces, gathered):
        ids = np.asarray(cloud.point_data["id"])
        assert np.array_equal(np.sort(ids), np.arange(128)), f"t = {t}: not every particle exactly once"
        assert set(np.asarray(cloud.point_data["rank"]).tolist()) == {0, 1}, t
        order = np.argsort(ids)
        scale = np.max(np.abs(ref.points))
        assert np.max(np.abs(np.asarray(cloud.points)[order] - ref.points)) <= TOL * scale, t
        for name in ("velocity", "stress", "displacement", "von_mises", "body"):
            got, want = np.asarray(cloud.point_data[name])[order], np.asarray(ref.point_data[name])
            assert np.max(np.abs(got - want)) <= TOL * max(np.max(np.abs(want)), 1e-300), (t, name)


@needs_mpi
def test_a_decomposed_run_resumed_into_its_folder_continues_the_pieces_series(tmp_path):
    """As in one process: the steps before the checkpoint's stay in the .pvd, the resumed run's
    follow, and the steps of a run that went further before are replaced, their pieces removed."""
    from warpmpm.io import _pvd_entries

    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    ck = str(tmp_path / "ck.npz")
    base = ["-m", "warpmpm", "run", "bar", "--mode", "5", "--cells", "16", "--no-pictures", "--no-progress",
            "--out", str(tmp_path)]

    def run(*extra):
        done = subprocess.run([MPIEXEC, "-n", "2", sys.executable, *base, *extra], capture_output=True, text=True,
                              timeout=240, env=env, cwd=tmp_path)
        assert done.returncode == 0, done.stderr[-3000:]
        return [int(rel.rsplit("_", 1)[1][:-len(".pvtp")]) for _, rel in _pvd_entries(tmp_path / "bar" / "bar.pvd")]

    def files(steps):
        return sorted([f"bar_{k:07d}.pvtp" for k in steps] + [f"bar_{k:07d}_{r}.vtp" for k in steps for r in (0, 1)])

    assert run("--steps", "100", "--frames", "2", "--checkpoint", ck) == [0, 50, 100]
    assert run("--steps", "100", "--frames", "2", "--resume", ck) == [0, 50, 100, 150, 200]
    assert run("--steps", "50", "--frames", "1", "--resume", ck) == [0, 50, 100, 150]
    assert sorted(p.name for p in (tmp_path / "bar" / "bar").iterdir()) == files([0, 50, 100, 150])
    # one process resumed from it: the steps before it stay, pieces and all, and the later ones go with theirs
    done = subprocess.run([sys.executable, *base, "--steps", "50", "--frames", "1", "--resume", ck],
                          capture_output=True, text=True, timeout=240, env=env, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    assert [rel for _, rel in _pvd_entries(tmp_path / "bar" / "bar.pvd")] == [
        "bar/bar_0000000.pvtp", "bar/bar_0000050.pvtp", "bar/bar_0000.vtp", "bar/bar_0001.vtp"]
    assert sorted(p.name for p in (tmp_path / "bar" / "bar").iterdir()) == sorted(
        files([0, 50]) + ["bar_0000.vtp", "bar_0001.vtp"])


@needs_mpi
def test_ctrl_c_of_the_command_line_under_mpiexec_saves_the_checkpoint_and_it_resumes(tmp_path):
    # mpiexec forwards SIGINT to every rank; they stop at one step boundary they agree on, save
    # the checkpoint together and exit 130 (they used to abort with nothing saved)
    import signal
    import time

    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    ck = tmp_path / "ck"
    log = open(tmp_path / "log.txt", "w+")
    args = ["-m", "warpmpm", "run", "bar", "--tiny", "--steps", "10000000", "--frames", "3", "--no-pictures",
            "--no-vtk", "--no-progress"]
    proc = subprocess.Popen([MPIEXEC, "-n", "2", sys.executable, *args, "--checkpoint", str(ck), "--out",
                             str(tmp_path / "out")], stdout=log, stderr=subprocess.STDOUT, env=env, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 120
        while "steps of dt" not in (tmp_path / "log.txt").read_text() and time.monotonic() < deadline:
            assert proc.poll() is None, (tmp_path / "log.txt").read_text()[-3000:]
            time.sleep(0.2)
        time.sleep(2.0)  # stepping by now
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = (tmp_path / "log.txt").read_text()
    assert rc == 130, text[-3000:]
    assert "the state is saved in" in text and "continue with --resume" in text and "MPI_Abort" not in text, text
    saved = int(text.split("interrupted at step ")[1].split(";")[0])
    from warpmpm.checkpoint import read_checkpoint

    state, options = read_checkpoint(ck)
    assert int(state["steps"]) == saved > 0 and options is not None
