"""The benchmark scripts run end to end on tiny sizes and write what they promise (the GPU
session depends on them working on the first try). No speed is asserted here: figures are the
benchmarks' business; these tests check that they are produced and are sane."""

import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run(script, *args, tmp_path):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", script), *args], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out.stdout


def test_throughput_rows_and_kernel_times(tmp_path):
    path = tmp_path / "t.json"
    text = run("throughput.py", "--device", "cpu", "--sizes", "12", "--steps", "3", "--variants", "simple", "optimised",
               "--energy", "off", "on", "--materials", "hypoelastic", "j2", "--kernel-times", "--json", str(path),
               tmp_path=tmp_path)
    rows = json.loads(path.read_text())
    assert len(rows) == 2 * 2 * 2
    for r in rows:
        assert r["updates_per_s"] > 0 and r["bytes_per_particle"] > 80 and r["steps"] == 3
        assert r["kernel_ms"] and all(v >= 0 for v in r["kernel_ms"].values())
        # the step's kernels are all named: scatter, grid update, gather (fused with the stress or not)
        assert any("p2g" in k for k in r["kernel_ms"]) and any("g2p" in k for k in r["kernel_ms"])
    assert text.rstrip().splitlines()[-9].split()[:2] == ["material", "variant"]  # the table is printed last


def test_throughput_bandwidth_floor_counts_each_particle_array(tmp_path):
    path = tmp_path / "b.json"
    run("throughput.py", "--device", "cpu", "--sizes", "9", "--steps", "2", "--precision", "float32", "float64",
        "--materials", "hypoelastic", "j2", "--bandwidth", "--json", str(path), tmp_path=tmp_path)
    rows = {(r["material"], r["precision"]): r for r in json.loads(path.read_text())}
    # x⁰ read and x¹ written (3 + 3 words), v, V and σ read and written (2 × (3 + 1 + 9)), m read: 33 words
    assert rows["hypoelastic", "float32"]["floor_bytes_per_particle_step"] == 33 * 4
    assert rows["hypoelastic", "float64"]["floor_bytes_per_particle_step"] == 33 * 8
    # J2's 8 internal variables (back stress, equivalent plastic strain, plastic work) read and
    # written on top
    assert rows["j2", "float32"]["floor_bytes_per_particle_step"] == (33 + 2 * 8) * 4
    for r in rows.values():
        assert r["copy_bandwidth"] > 1e8
        assert r["floor_bandwidth"] == r["floor_bytes_per_particle_step"] * r["updates_per_s"]


def test_throughput_contact_rows(tmp_path):
    path = tmp_path / "c.json"
    run("throughput.py", "--device", "cpu", "--sizes", "10", "--steps", "2", "--contact", "--kernel-times",
        "--json", str(path), tmp_path=tmp_path)
    rows = json.loads(path.read_text())
    assert [r["variant"] for r in rows] == ["optimised/one-field", "optimised/contact"]
    assert all(r["updates_per_s"] > 0 for r in rows)
    assert any("contact" in k for k in rows[1]["kernel_ms"]) and not any("contact" in k for k in rows[0]["kernel_ms"])


def test_speed_vs_error_sweep_writes_table_json_and_plot(tmp_path):
    text = run("speed_vs_error.py", "--device", "cpu", "--cells", "25", "--ppc", "1", "--dt-fractions", "0.4",
               "--periods", "2", "--schemes", "USF", "--out", str(tmp_path / "sve"), tmp_path=tmp_path)
    rows = json.loads((tmp_path / "sve" / "speed_vs_error.json").read_text())
    assert len(rows) == 1 and rows[0]["pareto_period_error"] and rows[0]["pareto_energy_error"]
    assert 0 < rows[0]["period_error"] < 0.1  # 25 cells: ~5 % (second order in Δx)
    assert (tmp_path / "sve" / "speed_vs_error.png").stat().st_size > 10_000
    assert "front" in text


def test_compile_time_table(tmp_path):
    text = run("compile_time.py", "--variants", "optimised", "--precision", "float32", "--energy", "off",
               tmp_path=tmp_path)
    last = text.strip().splitlines()[-1].split()
    assert last[0] == "total" and int(last[1]) >= 4 and float(last[2]) > 0


def test_sass_counts_parses_a_listing_and_counts_the_scatter_ops(tmp_path):
    """benchmarks/sass_counts.py counts ops of a cuobjdump listing (offsets of any width,
    predicated ops by their op); with cuobjdump on PATH it also counts the real kernels: the
    tile block scatter's shared-memory float adds are compare-and-swap loops, the native array
    takes 3 barriers a block against the tile's one a stencil node, and the warp-summed
    scatter shuffles where the atomic one does not; the float64 atomic scatter adds by global
    reductions only (no shared-or-global compare-and-swap path); the packed grid's atomic scatter
    takes 40 global reductions fewer (56 scalar ones become 16 of four floats)."""
    import shutil

    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    from sass_counts import op_counts

    listing = """
        /*0a00*/  @P0 REDG.E.ADD.F32.FTZ.RN.STRONG.GPU desc[UR16][R28.64], R46 ;
        /*1f40*/       BAR.SYNC.DEFER_BLOCKING 0x0 ;
        /*10f40*/ @!P1 ATOMS.CAST.SPIN P1, [R3], R4, R5 ;
        /*10f50*/      SHFL.UP PT, R30, R26, 0x1, RZ ;
    """
    assert op_counts(listing) == {"REDG.E.ADD.F32.FTZ.RN.STRONG.GPU": 1, "BAR.SYNC.DEFER_BLOCKING": 1,
                                  "ATOMS.CAST.SPIN": 1, "SHFL.UP": 1}
    if shutil.which("cuobjdump") is None:
        return  # the kernels' own counts need cuobjdump (not a dependency)
    text = run("sass_counts.py", "--variants", "warp", "atomic", tmp_path=tmp_path)
    counts = {line.split()[0]: line.split() for line in text.splitlines()[-2:]}
    assert int(counts["warp"][6]) > 0 and int(counts["atomic"][6]) == 0  # shuffles only in the warp-summed one
    assert int(counts["warp"][3]) == int(counts["atomic"][3]) == 0  # no shared atomics, no barriers
    assert int(counts["warp"][4]) == int(counts["atomic"][4]) == 0
    # float64: CUDA's atomicAdd(double*), one global reduction a component, no generic-address CAS path
    text = run("sass_counts.py", "--variants", "atomic", "--precision", "float64", tmp_path=tmp_path)
    row = text.splitlines()[-1].split()
    assert row[0] == "atomic" and int(row[3]) == 0 and int(row[5]) >= 56
    # the packed grid: a node sum in 2 float4 reductions (16 for the 8 nodes) instead of 7 scalar ones
    text = run("sass_counts.py", "--variants", "atomic", "atomic-packed", tmp_path=tmp_path)
    plain, packed = (line.split() for line in text.splitlines()[-2:])
    assert packed[0] == "atomic-packed" and int(plain[5]) - int(packed[5]) == 40


def test_scaling_driver_launches_each_rank_count_and_prints_one_table(tmp_path):
    import importlib.util
    import shutil

    import pytest

    if importlib.util.find_spec("mpi4py") is None or shutil.which("mpiexec") is None:
        pytest.skip("mpi4py or mpiexec missing: pip install 'warpmpm[mpi]' (mpi4py, mpich)")
    path, md = tmp_path / "s.json", tmp_path / "s.md"
    # the driver bounds each launch (--timeout) so that a hung rank fails instead of blocking
    text = run("scaling.py", "--ranks", "2", "--mode", "both", "--log2n", "12", "--log2n-per-rank", "11", "--steps",
               "2", "--repeats", "1", "--timeout", "300", "--json", str(path), "--markdown", str(md), tmp_path=tmp_path)
    rows = json.loads(path.read_text())["rows"]
    assert [(r["mode"], r["ranks"]) for r in rows] == [("strong", 1), ("strong", 2), ("weak", 1), ("weak", 2)]
    strong1, strong2, weak1, weak2 = rows
    assert strong1["particles"] == strong2["particles"] == 4096 and strong2["blocks"] == [2, 1, 1]
    assert weak2["particles"] == 2 * weak1["particles"] and weak2["particles_per_rank"] == weak1["particles"]
    for r in rows:
        assert r["particle_updates_per_s"] > 0 and r["steps"] == 2 and r["rss_mib_max_rank"] > 0
        assert r["device"] == "cpu" and r["transport"] == (None if r["ranks"] == 1 else "views")
        assert abs(r["efficiency"] - r["speedup"] / r["ranks"]) < 1e-12
    assert strong1["speedup"] == weak1["speedup"] == 1.0 and strong1["halo_share"] == 0.0
    assert strong2["halo_share"] > 0 and 0 <= strong2["migration_share"] < 1
    lines = text.rstrip().splitlines()
    assert lines[-5].split()[:3] == ["mode", "ranks", "blocks"]  # the table is printed last
    assert md.read_text().count("\n| strong |") == 2


def test_largest_scene_fits_its_budget_and_books_its_energy(tmp_path):
    path = tmp_path / "l.json"
    text = run("largest_scene.py", "--device", "cpu", "--fill", "0.0005", "--max-particles", "60000", "--periods", "0.05",
               "--json", str(path), tmp_path=tmp_path)
    r = json.loads(path.read_text())
    assert 0 < r["particles"] <= 60000 and r["particles"] == (2 * r["cells"]) ** 3  # 8 particles a cell
    assert r["device_bytes"] <= 0.0005 * r["free_bytes_before"]
    # the three-term model of the probes predicts the scene's bytes
    model = r["model_bytes_fixed"] + r["model_bytes_per_particle"] * r["particles"] + r["model_bytes_per_node"] * r["nodes"]
    assert abs(model - r["device_bytes"]) <= 1e-6 * r["device_bytes"]
    assert r["updates_per_s"] > 0 and abs(r["energy_relative_error"]) < 0.05
    # the ledger's closing error is the particles' own books, to round-off
    assert abs(r["energy_relative_error"] - r["energy_relative_error_particles"]) < 1e-6
    assert text.rstrip().splitlines()[-2].split()[:3] == ["device", "ranks", "particles"]


def test_largest_scene_split_over_two_ranks_runs_the_same_cube(tmp_path):
    import importlib.util
    import shutil

    import pytest

    if importlib.util.find_spec("mpi4py") is None or shutil.which("mpiexec") is None:
        pytest.skip("mpi4py or mpiexec missing: pip install 'warpmpm[mpi]' (mpi4py, mpich)")
    rows = []
    for launch in ([], [shutil.which("mpiexec"), "-n", "2"]):
        path = tmp_path / f"l{len(launch)}.json"
        env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
        done = subprocess.run([*launch, sys.executable, os.path.join(ROOT, "benchmarks", "largest_scene.py"), "--device",
                               "cpu", "--cells", "6", "--periods", "0.05", "--json", str(path)], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
        rows.append(json.loads(path.read_text()))
    one, two = rows
    assert (one["ranks"], two["ranks"]) == (1, 2) and one["particles"] == two["particles"] == 12**3
    assert one["steps"] == two["steps"]
    assert abs(one["energy_relative_error"] - two["energy_relative_error"]) < 1e-6  # float32: sums in another order


def test_guard_cost_times_every_variant(tmp_path):
    text = run("guard_cost.py", "--log2n", "9", "--repeats", "2", tmp_path=tmp_path)
    rows = text.rstrip().splitlines()[-4:]
    assert [r.split()[0] for r in rows] == ["plain", "inside", "finite", "both"]
    assert all(float(r.split()[1]) > 0 for r in rows)
