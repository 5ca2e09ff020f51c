"""Strong and weak scaling over MPI ranks (CPU ranks, or one GPU a rank): particle-updates per
second (particles × steps / s), speed-up and efficiency against one process, and the share of
the step spent in halo exchanges and in migration.

Scenes (float32 with the packed grid, USL, ledger off, 2×2×2 particles per cell, linear hat,
as :func:`throughput.block_scene`: a free hypoelastic block in a slow breathing motion):

* ``strong``: the standard block of ``2^--log2n`` particles (default 2^20: a cube of 51³
  cells), the same scene on every rank count; speed-up S = rate(N) / rate(1), efficiency S / N.
* ``weak``: ``2^--log2n-per-rank`` particles a rank (default 2^18: 32³ cells), a block N
  times as long along x as it is wide, so that each of the N blocks (cut across x) is the
  one-rank cube and every cut has the same area; efficiency rate(N) / (N rate(1)), which is
  the one-rank step time over the N-rank step time. The grid is cut evenly, its 2 cells of
  margin at either end included, so with more than 2 ranks the end blocks hold about 1/k
  fewer particles and the inner ones 1/k more (k = 32 cells); ``particles_max_rank`` in the
  JSON is the busiest rank's count.

``--contact`` (strong only) times the block's halves as two bodies in frictionless contact
(:func:`throughput.halves_scene`: each half its own velocity field), so the per-body fields'
halo sums and the exchange's copies to the ghosts count. On 2 ranks the cut falls on the
halves' interface and the squeeze moves no particle across it: migration is not exercised.

``--device cuda`` runs each rank on a GPU of its own (``cuda:<local rank>``, as a decomposed
``Simulation`` on ``device="cuda"`` does) and the one-process baseline on ``cuda:0``; the rows
then say which halo transport the ranks used (device buffers through a CUDA-aware MPI, or
staged through host memory).

Timing is after warm-up (kernels built, 4 steps run), between barriers: the faster of
``--repeats`` windows of ``--steps`` steps. ``halo`` and ``migration`` are the mean over the
ranks of each rank's host time in them (``Simulation.communication``, waiting for the other
ranks included) over the window's wall time; ``cpu s`` is the busiest rank's own CPU time
(MPICH polls while it waits, so that counts waiting too; on a machine shared with other work,
wall time counts theirs as well); ``rss`` the largest resident set of a rank (MiB). ``--overlap
off`` waits for every halo exchange before the next launch (``Decomposition(overlap=False)``).

One measurement, one rank count (rank 0 prints one line a mode):

    python3 benchmarks/scaling.py --mode strong --log2n 16                # one process
    mpiexec -n 2 python3 benchmarks/scaling.py --mode both --log2n 16 --log2n-per-rank 14

The driver: launches itself for each mode and rank count (``mpiexec -n N``; one process for
1, which is always measured, as the baseline; a launch that runs past ``--timeout`` seconds is
ended with its ranks), then prints one table:

    python3 benchmarks/scaling.py --ranks 1 2 --mode both --json scaling.json --markdown scaling.md
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import platform
import resource
import shlex
import signal
import subprocess
import sys
import tempfile
import time
import warnings

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

MODES = ("strong", "weak")


def _cells_of(log2n: int) -> int:
    """Cells along each side of the cube of 8 particles a cell nearest 2^log2n particles."""
    return max(2, round((2**log2n / 8) ** (1 / 3)))


def weak_scene(log2n_per_rank: int, ranks: int, scheme: str, precision: str, energy: bool, device: str = "cpu"):
    """(grid, bodies, config) of the weak-scaling block: ``ranks`` cubes of the standard block
    of 2^log2n_per_rank particles side by side along x (k·ranks × k × k cells, 2 cells of
    margin), the standard block's material, motion and configuration."""
    import warpmpm as mpm
    from throughput import block_scene

    _, (cube,), cfg = block_scene(log2n_per_rank, scheme, precision, device, energy)
    k, margin = _cells_of(log2n_per_rank), 2
    length = k * ranks
    grid = mpm.Grid(cell_size=1.0, cells=(length + 2 * margin, k + 2 * margin, k + 2 * margin))
    centre = (margin + length / 2, margin + k / 2, margin + k / 2)

    def velocity(x):
        return 1e-3 * (x - centre)  # slow breathing: stays well inside its cells for the timing

    body = mpm.Body(mpm.Box((margin,) * 3, (margin + length, margin + k, margin + k)), cube.material,
                    density=cube.density, ppc=2, velocity=velocity)
    return grid, [body], cfg


def _scene(mode: str, a, ranks: int):
    """(grid, bodies, config, contact) of ``mode``'s scene."""
    from throughput import block_scene, halves_scene

    if a.contact:  # the block's halves as two bodies in frictionless contact, cut across their interface
        return halves_scene(a.log2n, a.scheme, a.precision, a.device, a.energy == "on", halves="contact")
    if mode == "strong":
        return (*block_scene(a.log2n, a.scheme, a.precision, a.device, a.energy == "on"), None)
    return (*weak_scene(a.log2n_per_rank, ranks, a.scheme, a.precision, a.energy == "on", a.device), None)


def measure(mode: str, a, comm) -> dict:
    """One row: ``mode``'s scene on this launch's ranks (collective in a decomposed run)."""
    import warpmpm as mpm

    size = 1 if comm is None else comm.size
    t_setup = time.perf_counter()
    grid, bodies, cfg, contact = _scene(mode, a, size)
    if comm is None:
        sim = mpm.Simulation(grid, bodies, cfg, contact=contact)
    else:
        from warpmpm.decomposition import Decomposition

        sim = mpm.Simulation(grid, bodies, cfg, contact=contact, comm=Decomposition(comm, overlap=a.overlap == "on"))
    n = sim.model.n_particles
    sim.run(4)  # warm-up: modules loaded, first steps
    setup = time.perf_counter() - t_setup
    best = None
    for _ in range(max(1, a.repeats)):
        c0 = sim.communication
        if comm is not None:
            comm.Barrier()
        t0, p0 = time.perf_counter(), time.process_time()
        sim.run(a.steps)
        cpu = time.process_time() - p0  # this rank's own CPU time: what it computed (and polled)
        if comm is not None:
            comm.Barrier()
        dt = time.perf_counter() - t0
        c1 = sim.communication
        window = (dt, c1["halo_seconds"] - c0["halo_seconds"], c1["migration_seconds"] - c0["migration_seconds"], cpu)
        faster = best is None or dt < best[0]
        if comm is not None:  # every rank keeps the same window: rank 0's wall time decides
            faster = comm.bcast(faster, root=0)
        if faster:
            best = window
    dt, halo, mig, cpu = best
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux -> MiB
    if comm is not None:
        from mpi4py import MPI

        halo_all, mig_all = comm.allgather(halo), comm.allgather(mig)
        cpu = comm.allreduce(cpu, op=MPI.MAX)
        rss = comm.allreduce(rss, op=MPI.MAX)
        migrated = comm.allreduce(sim.communication["migrated"])
        most = comm.allreduce(sim.state.particles.n, op=MPI.MAX)
    else:
        halo_all, mig_all, migrated, most = [0.0], [0.0], 0, n
    return {"mode": mode, "contact": a.contact, "particles": n, "particles_per_rank": n / size,
            "particles_max_rank": most, "ranks": size,
            "blocks": list(sim.domain.ranks) if sim.domain is not None else [1, 1, 1],
            "log2n": a.log2n if mode == "strong" else a.log2n_per_rank, "scheme": a.scheme,
            "precision": a.precision, "energy": a.energy == "on", "overlap": sim.communication["overlap"],
            "device": str(sim.model.device), "transport": sim.communication.get("transport"),
            "steps": a.steps, "seconds": dt,
            "seconds_per_step": dt / a.steps, "particle_updates_per_s": n * a.steps / dt,
            "halo_share": sum(halo_all) / len(halo_all) / dt, "halo_share_max_rank": max(halo_all) / dt,
            "migration_share": sum(mig_all) / len(mig_all) / dt, "migration_share_max_rank": max(mig_all) / dt,
            "cpu_seconds_max_rank": cpu, "rss_mib_max_rank": rss, "setup_seconds": setup,
            "migrated": migrated, "load_average": os.getloadavg()[0]}


def add_speedups(rows: list[dict]) -> list[dict]:
    """Speed-up and efficiency of each row against the one-process row of its mode and
    settings (size, scheme, precision, ledger; None where there is none)."""
    def key(r):
        return r["mode"], r.get("contact", False), r["log2n"], r["scheme"], r["precision"], r["energy"]

    base = {key(r): r for r in rows if r["ranks"] == 1}
    for r in rows:
        b = base.get(key(r))
        if b is None:
            r["speedup"] = r["efficiency"] = None
            continue
        r["speedup"] = r["particle_updates_per_s"] / b["particle_updates_per_s"]
        r["efficiency"] = r["speedup"] / r["ranks"]
    return rows


_COLUMNS = ("mode", "ranks", "blocks", "particles", "particle-updates/s", "speed-up", "efficiency", "halo",
            "migration", "s/step", "cpu s", "rss MiB", "load")


def _cells(r: dict) -> list[str]:
    def pct(v):
        return "–" if r["ranks"] == 1 else f"{100 * v:.1f}%"

    mode = r["mode"] + (" (contact)" if r.get("contact") else "")
    return [mode, str(r["ranks"]), "×".join(map(str, r["blocks"])), f"{r['particles']:,}",
            f"{r['particle_updates_per_s']:.3e}", "–" if r.get("speedup") is None else f"{r['speedup']:.2f}×",
            "–" if r.get("efficiency") is None else f"{100 * r['efficiency']:.0f}%", pct(r["halo_share"]),
            pct(r["migration_share"]), f"{r['seconds_per_step']:.4f}", f"{r['cpu_seconds_max_rank']:.2f}",
            f"{r['rss_mib_max_rank']:.0f}", f"{r['load_average']:.1f}"]


def table(rows: list[dict]) -> str:
    """The rows as an aligned text table."""
    body = [list(_COLUMNS)] + [_cells(r) for r in rows]
    widths = [max(len(line[i]) for line in body) for i in range(len(_COLUMNS))]
    return "\n".join("  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(line, widths)))
                     for line in body)


def markdown(rows: list[dict], meta: dict) -> str:
    """The rows as a markdown table, with how they were made."""
    lines = ["# Scaling over MPI ranks", "",
             f"Command: `{meta['command']}`  ", f"Commit {meta['commit']}, {meta['date']}, {meta['machine']}, "
             f"{meta['cpus']} CPUs, Python {meta['python']}.", "",
             "| " + " | ".join(_COLUMNS) + " |", "|" + "---|" * len(_COLUMNS)]
    lines += ["| " + " | ".join(_cells(r)) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _line(r: dict) -> str:
    speed = "" if r.get("speedup") is None else f", {r['speedup']:.2f}× one process ({100 * r['efficiency']:.0f}%)"
    return (f"{r['mode']}: {r['particles']} particles, {r['ranks']} rank(s) {'×'.join(map(str, r['blocks']))}, "
            f"{r['precision']}, {r['scheme']}: {r['particle_updates_per_s']:.3e} particle-updates/s{speed}; halo "
            f"{100 * r['halo_share']:.1f}%, migration {100 * r['migration_share']:.1f}% of the step; busiest rank's "
            f"CPU time {r['cpu_seconds_max_rank']:.2f} s of {r['seconds']:.2f} s wall; rss {r['rss_mib_max_rank']:.0f} "
            f"MiB; load average {r['load_average']:.1f}")


def _modes(mode: str) -> list[str]:
    return list(MODES) if mode == "both" else [mode]


def worker(a) -> int:
    """One launch: every mode on this launch's ranks; rank 0 prints and writes."""
    from warpmpm import StabilityWarning
    from warpmpm.decomposition import launched_world
    from warpmpm.warp_setup import quiet_warp

    quiet_warp()
    # the block breathes slowly inside its cells: USL's warning about particles crossing into
    # empty cells does not apply to the timed steps
    warnings.filterwarnings("ignore", category=StabilityWarning)
    comm = launched_world()
    rows = [measure(m, a, comm) for m in _modes(a.mode)]
    if comm is not None and comm.rank != 0:
        return 0
    if a.baseline:
        base = [r for r in json.loads(pathlib.Path(a.baseline).read_text()) if r["ranks"] == 1]
        add_speedups(base + rows)
    else:
        add_speedups(rows)
    for r in rows:
        print(_line(r), flush=True)
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, capture_output=True, text=True,
                              timeout=10).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _launch(cmd: list[str], timeout: float) -> int | None:
    """Run ``cmd`` in its own process group; its exit status, or None when it ran past
    ``timeout`` seconds (the launcher and every rank it started are then ended)."""
    proc = subprocess.Popen(cmd, start_new_session=True)
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # the group this launch made: mpiexec and its ranks
        proc.wait()
        return None


def driver(a, argv: list[str]) -> int:
    """Launch :func:`worker` once per mode and rank count (one process for 1), then print the
    table. One launch a mode, so that each row's memory peak is its own run's."""
    counts = sorted(set([1] + a.ranks))  # one process is the baseline of the speed-ups
    passed = ["--log2n", str(a.log2n), "--log2n-per-rank", str(a.log2n_per_rank), "--scheme", a.scheme,
              "--precision", a.precision, "--energy", a.energy, "--steps", str(a.steps), "--repeats", str(a.repeats),
              "--overlap", a.overlap, "--device", a.device, *(["--contact"] if a.contact else [])]
    rows = []
    with tempfile.TemporaryDirectory(prefix="warpmpm-scaling-") as tmp:
        for mode in _modes(a.mode):
            for n in counts:
                out = os.path.join(tmp, f"{mode}{n}.json")
                launch = [] if n == 1 else [*shlex.split(a.mpiexec), "-n", str(n)]
                cmd = [*launch, sys.executable, str(pathlib.Path(__file__).resolve()), "--mode", mode, *passed,
                       "--json", out]
                print(f"$ {' '.join(cmd[:-2])}", flush=True)
                status = _launch(cmd, a.timeout)
                if status is None:
                    print(f"scaling: {mode}, {n} rank(s) did not finish in {a.timeout:g} s (--timeout)",
                          file=sys.stderr)
                    return 1
                if status != 0:
                    print(f"scaling: {mode}, {n} rank(s) failed (exit status {status})", file=sys.stderr)
                    return 1
                rows += json.loads(pathlib.Path(out).read_text())
    rows.sort(key=lambda r: (MODES.index(r["mode"]), r["ranks"]))
    add_speedups(rows)
    meta = {"command": " ".join(["python3", "benchmarks/scaling.py", *argv]), "commit": _commit(),
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "python": platform.python_version()}
    print(table(rows), flush=True)
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")
    if a.markdown:
        pathlib.Path(a.markdown).write_text(markdown(rows, meta))
    return 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mode", choices=[*MODES, "both"], default="strong")
    ap.add_argument("--ranks", type=int, nargs="+", default=None,
                    help="driver: launch one run per rank count (mpiexec -n N; one process for 1)")
    ap.add_argument("--log2n", type=int, default=20, help="strong: log2 of the particle count (default 20)")
    ap.add_argument("--log2n-per-rank", type=int, default=18,
                    help="weak: log2 of the particle count a rank (default 18)")
    ap.add_argument("--scheme", default="USL")
    ap.add_argument("--precision", default="float32")
    ap.add_argument("--energy", choices=["on", "off"], default="off")
    ap.add_argument("--overlap", choices=["on", "off"], default="on",
                    help="node kernels overlapping the halo exchanges (Decomposition(overlap=...), default on)")
    ap.add_argument("--device", default="cpu",
                    help="cpu, or cuda: one GPU a rank (cuda:<the rank's index on its host>), one process on cuda:0")
    ap.add_argument("--contact", action="store_true",
                    help="strong only: the block's halves as two bodies in frictionless contact "
                         "(throughput.halves_scene)")
    ap.add_argument("--steps", type=int, default=20, help="steps a timed window (default 20)")
    ap.add_argument("--repeats", type=int, default=2, help="timed windows; the fastest counts (default 2)")
    ap.add_argument("--json", default=None, help="write the rows here (rank 0 / the driver)")
    ap.add_argument("--markdown", default=None, help="driver: write the table here as markdown")
    ap.add_argument("--baseline", default=None,
                    help="one launch: a JSON of this script's one-process rows, for the speed-ups")
    ap.add_argument("--mpiexec", default="mpiexec", help="driver: the launcher and its options (default mpiexec)")
    ap.add_argument("--timeout", type=float, default=3600.0,
                    help="driver: seconds one launch may take before it counts as hung (default 3600)")
    a = ap.parse_args(argv)
    if a.contact and a.mode != "strong":
        ap.error("--contact goes with --mode strong (the halves scene has no weak-scaling form)")
    if a.ranks is not None:
        if any(n < 1 for n in a.ranks):
            ap.error("--ranks takes positive rank counts")
        return driver(a, argv)
    if a.markdown:
        ap.error("--markdown goes with the driver (--ranks ...)")
    return worker(a)


if __name__ == "__main__":
    sys.exit(main())
