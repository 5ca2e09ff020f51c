"""Recorder, derived fields, ParaView files and energy plots."""

import os
import xml.etree.ElementTree as ET
from types import SimpleNamespace

import numpy as np
import pytest
import pyvista as pv

import warpmpm as mpm
from helpers import solver_config
from materials import Hypoelastic
from warpmpm.fields import FIELDS, SI, register_field
from warpmpm.io import BodyInfo, Frame, Recorder, _Shared, energy_balance, plot_energy, read_pvd, write_pvd
from warpmpm.scenes import bar_scene


def _frame(stress, v=None, material=None, internal=None, n_internal=0):
    n = len(stress)
    mat = material or Hypoelastic(E=200.0, nu=0.25)
    body = BodyInfo("b", mat, 2.0, slice(0, n), tuple(getattr(mat, "internal_names", ())))
    shared = _Shared(mass=np.full(n, 0.5), body=np.zeros(n, np.int32), x_initial=np.zeros((n, 3)),
                     volume_initial=np.full(n, 0.25), bodies=[body], bounds=(np.zeros(3), np.ones(3)), units=SI,
                     faces={})
    return Frame(0, 0.0, np.full((n, 3), 0.1), np.zeros((n, 3)) if v is None else v, np.full(n, 0.25),
                 np.asarray(stress, float), [internal if internal is not None else np.zeros((n, n_internal))], shared)


def test_stress_fields_closed_forms():
    uniaxial = np.diag([3.0, 0.0, 0.0])
    shear = np.array([[0, 2.0, 0], [2.0, 0, 0], [0, 0, 0]])
    hydro = -5.0 * np.eye(3)
    fr = _frame([uniaxial, shear, hydro], v=np.array([[3.0, 4.0, 0.0], [0, 0, 0], [0, 0, 1.0]]))
    # von Mises: σ for uniaxial stress, sqrt(3) τ for pure shear, 0 for a hydrostatic state
    assert np.allclose(fr.field("von_mises"), [3.0, 2.0 * np.sqrt(3.0), 0.0])
    assert np.allclose(fr.field("pressure"), [-1.0, 0.0, 5.0])
    assert np.allclose(fr.field("stress_xy"), [0.0, 2.0, 0.0])
    assert np.allclose(fr.field("speed"), [5.0, 0.0, 1.0])
    # ½ρ|v|² with ρ = m/V = 2
    assert np.allclose(fr.field("kinetic_energy_density"), [25.0, 0.0, 1.0])
    # ½σ:C⁻¹:σ: uniaxial σ²/2E; shear τ²/2G; hydrostatic p²/2K
    E, nu = 200.0, 0.25
    G, K = E / (2 * (1 + nu)), E / (3 * (1 - 2 * nu))
    assert np.allclose(fr.field("strain_energy_density"), [9 / (2 * E), 4 / (2 * G), 25 / (2 * K)])
    assert np.allclose(fr.field("displacement"), 0.1)
    assert np.allclose(fr.field("volume_ratio"), 1.0)
    assert fr.scalar("velocity", "y")[0] == 4.0 and fr.scalar("velocity")[0] == 5.0


def test_internal_variables_and_plastic_strain():
    mat = SimpleNamespace(n_internal=2, internal_names=("backstress_norm", "plastic_strain"), E=1.0, nu=0.0)
    q = np.array([[9.0, 0.01], [9.0, 0.02]])
    fr = _frame([np.eye(3), np.eye(3)], material=mat, internal=q)
    assert np.array_equal(fr.field("plastic_strain"), [0.01, 0.02])
    assert np.array_equal(fr.field("internal:backstress_norm"), [9.0, 9.0])
    assert "plastic_strain" in fr.available() and "internal:backstress_norm" in fr.available()
    # an elastic-plastic material with (E, ν) keeps the closed-form elastic energy
    assert np.all(np.isfinite(fr.field("strain_energy_density")))
    # a material with other internal state (viscoelastic, say) gets NaN, not a wrong number
    visco = SimpleNamespace(n_internal=1, internal_names=("branch",), E=1.0, nu=0.0)
    fv = _frame([np.eye(3)], material=visco, n_internal=1)
    assert np.isnan(fv.field("strain_energy_density")).all()
    assert "plastic_strain" not in fv.available()
    with pytest.raises(KeyError, match="plastic_strain"):
        fv.field("plastic_strain")
    with pytest.raises(ValueError, match="unknown field 'nope'.*von_mises"):
        fv.field("nope")


def test_register_field():
    f = register_field("test_trace", lambda fr: np.trace(fr.stress, axis1=1, axis2=2), "stress", "trace of σ")
    try:
        assert np.allclose(_frame([2 * np.eye(3)]).field("test_trace"), [6.0])
        with pytest.raises(ValueError, match="exists already"):
            register_field("test_trace", f.func, "stress", "again")
        with pytest.raises(ValueError, match="unknown quantity"):
            register_field("test_bad", f.func, "furlongs", "bad")
    finally:
        FIELDS.pop("test_trace")


@pytest.fixture(scope="module")
def bar_run():
    sc = bar_scene(mode=1, scheme="USF", cells=10, device="cpu")
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    rec = Recorder(sim, every=40)
    rec.run(300)
    return sc, sim, rec


def test_recorder_frames_and_energy(bar_run):
    sc, sim, rec = bar_run
    assert [f.step for f in rec.frames] == [0, 40, 80, 120, 160, 200, 240, 280, 300]
    assert np.allclose([f.time for f in rec.frames], sim.dt * np.array([f.step for f in rec.frames]))
    assert np.allclose(rec.frames[0].field("displacement"), 0.0, atol=1e-12)
    last = rec.frames[-1]
    p = sim.particles()
    assert np.array_equal(last.x, p["x"]) and np.array_equal(last.stress, p["stress"])
    # frames are copies: the first keeps the initial velocities
    assert not np.array_equal(rec.frames[0].v, last.v)
    # the energy density fields integrate to the ledger's energies
    terms = sim.ledger.terms()
    ke = np.sum(last.field("kinetic_energy_density") * last.volume)
    assert ke == pytest.approx(terms["kinetic"][-1], rel=1e-12)
    se = np.sum(last.field("strain_energy_density") * last.volume)
    assert se == pytest.approx(terms["strain"][-1], rel=1e-2)  # Eq. 30 summed vs ½σ:C⁻¹:σ V: 0.3% apart
    bal = energy_balance(sim, last)
    assert bal["relative_error"] == pytest.approx((terms["total"][-1] - sim.ledger.energy_initial)
                                                  / sim.ledger.energy_initial, abs=1e-12)



@pytest.mark.parametrize("case", ["removal", "local damping", "kinetic damping"])
def test_energy_balance_error_is_the_ledger_error_with_removal_and_damping(device, case):
    """The relative error of energy_balance (the progress bar's and summary.json's) is the
    ledger's cumulative total error over E₀ also when particles leave the grid or damping acts:
    their energy left the books but is no error (it was counted as one: −370 % for a block
    flying out of its grid whose ledger error is +3 %)."""
    removal = case == "removal"
    grid = mpm.Grid(cell_size=0.1, cells=(6, 6, 6), boundaries={} if removal else {"z-": "fixed"})
    body = mpm.Body(mpm.Box((0.15, 0.15, 0.1), (0.45, 0.45, 0.4)), Hypoelastic(E=1e4, nu=0.3), density=100.0, ppc=2,
                    velocity=lambda x: np.c_[1.0 + 0 * x[:, 0], 0.5 * x[:, 1] - 0.1, -0.3 + 0 * x[:, 0]])
    damping = {"local damping": mpm.LocalDamping(0.8), "kinetic damping": mpm.KineticDamping()}.get(case)
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme="MUSL", precision="float64", gravity=(0, 0, -9.81), cfl=0.3),
                           run=mpm.RunConfig(energy=True, out_of_grid="remove" if removal else "error"), device=device)
    sim = mpm.Simulation(grid, [body], cfg, damping=damping)
    sim.run(100)
    t = sim.ledger.terms()
    e0 = sim.ledger.energy_initial
    bal = energy_balance(sim)
    if removal:
        assert sim.removed > 0 and bal["removed"] > 0.1 * e0
    else:
        assert bal["damped"] > 0.1 * e0
    assert bal["relative_error"] == pytest.approx(t["cum_error"][-1] / e0, rel=1e-9, abs=1e-12)
    assert abs(bal["relative_error"]) < 0.5


def test_removed_particles_write_finite_fields_and_no_energy(tmp_path):
    """A particle removed on leaving the grid (volume and velocity zero) has kinetic energy
    density 0 in frames and .vtp files, not 0/0 = NaN, so that the density fields still
    integrate to the ledger's kinetic energy of the particles present."""
    grid = mpm.Grid(cell_size=0.1, cells=(6, 6, 6))
    body = mpm.Body(mpm.Box((0.15, 0.15, 0.1), (0.45, 0.45, 0.4)), Hypoelastic(E=1e4, nu=0.3), density=100.0, ppc=2,
                    velocity=lambda x: np.c_[1.0 + 0 * x[:, 0], 0.5 * x[:, 1] - 0.1, 0 * x[:, 0]])
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64", gravity=(0, 0, -9.81), cfl=0.3),
                           run=mpm.RunConfig(energy=True, out_of_grid="remove"), device="cpu")
    sim = mpm.Simulation(grid, [body], cfg)
    rec = Recorder(sim, every=40).run(80)
    assert 0 < sim.removed < sim.n_particles
    last = rec.frames[-1]
    ke = np.sum(last.field("kinetic_energy_density") * last.volume)
    assert ke == pytest.approx(sim.ledger.terms()["kinetic"][-1], rel=1e-12)
    mesh = pv.read(write_pvd(rec.frames, tmp_path, "r").replace("r.pvd", "r/r_0002.vtp"))
    for name in mesh.point_data.keys():
        assert np.all(np.isfinite(mesh.point_data[name])), name

def test_pvd_round_trip(bar_run, tmp_path):
    sc, sim, rec = bar_run
    pvd = write_pvd(rec.frames, tmp_path, "bar", fields=["velocity", "von_mises", "stress_xx", "displacement"])
    root = ET.parse(pvd).getroot()
    assert root.get("type") == "Collection" and len(root.findall(".//DataSet")) == len(rec.frames)
    # PyVista's PVD reader (as ParaView) sees the time series and the fields
    reader = pv.get_reader(pvd)
    assert np.allclose(reader.time_values, [f.time for f in rec.frames])
    reader.set_active_time_value(reader.time_values[4])
    mesh = reader.read()[0]
    fr = rec.frames[4]
    assert mesh.n_points == fr.n
    assert np.array_equal(mesh.points, fr.x)
    for name in ("velocity", "von_mises", "stress_xx", "displacement"):
        assert np.array_equal(mesh.point_data[name], fr.field(name)), name
    assert np.array_equal(mesh.point_data["stress"].reshape(-1, 3, 3), fr.stress)
    assert mesh.field_data["step"][0] == fr.step
    pairs = read_pvd(pvd)
    assert [t for t, _ in pairs] == [f.time for f in rec.frames]
    with pytest.raises(ValueError, match="unknown field"):
        write_pvd(rec.frames[:1], tmp_path, "x", fields=["no_such_field"])


def test_energy_plot(bar_run, tmp_path):
    sc, sim, rec = bar_run
    path = plot_energy(sim.ledger, tmp_path / "energy.png", title="bar")
    from PIL import Image

    img = np.asarray(Image.open(path).convert("RGB"))
    assert img.shape[0] > 300 and img.std() > 10
    from warpmpm.fields import SCENE_UNITS

    unit_free = np.asarray(Image.open(plot_energy(sim.ledger, tmp_path / "e2.png", units=SCENE_UNITS)).convert("RGB"))
    assert unit_free.shape == img.shape


def test_time_axis_one_unit_for_every_figure_of_a_run():
    from warpmpm.fields import SCENE_UNITS
    from warpmpm.io import time_axis

    assert time_axis(SI, 0.025) == (1e3, "time [ms]")  # a cantilever's few periods
    assert time_axis(SI, 12.0) == (1.0, "time [s]")
    assert time_axis(SCENE_UNITS, 0.5) == (1.0, "time")  # the paper's unit-free scenes: no unit
    assert SCENE_UNITS.length == "" and FIELDS["speed"].title(SCENE_UNITS) == FIELDS["speed"].label


def test_energy_error_field_is_recorded_and_written(tmp_path):
    """The per-particle energy-error field: recorded frames carry it (NaN when it is off), it
    sums to the ledger's cumulative error, and it reaches the VTP files."""
    sc = bar_scene(mode=5, scheme="USL", device="cpu")
    sim = mpm.Simulation(sc.grid, sc.bodies, solver_config(sc.config, particle_error=True))
    rec = Recorder(sim, every=50)
    rec.run(200)
    e = rec.frames[-1].field("energy_error")
    assert np.sum(e) == pytest.approx(sim.ledger.terms()["cum_error"][-1], abs=1e-12 * sim.ledger.energy_initial)
    assert np.all(rec.frames[0].field("energy_error") == 0.0)  # nothing accumulated at t = 0
    pvd = rec.write_pvd(tmp_path, fields=["energy_error"])
    mesh = read_pvd(pvd)[-1][1]
    np.testing.assert_allclose(np.asarray(mesh.point_data["energy_error"]), e, rtol=1e-6, atol=1e-15)
    off = Recorder(mpm.Simulation(sc.grid, sc.bodies, sc.config), every=10)
    assert np.all(np.isnan(off.frames[0].field("energy_error")))


def test_piece_writer_resumed_continues_the_series_before_the_checkpoint(tmp_path):
    from warpmpm.checkpoint import load_checkpoint, save_checkpoint
    from warpmpm.pieces import PieceWriter

    sc = bar_scene(mode=1, scheme="USF", cells=4, device="cpu")
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    writer = PieceWriter(sim, tmp_path, "bar")
    writer.write()
    sim.run(5)
    writer.write()
    ck = save_checkpoint(sim, tmp_path / "ck.npz")
    sim.run(5)
    writer.write()  # a step after the checkpoint's, which the resumed run replaces
    times = [t for t, _ in writer.paths]
    again = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    load_checkpoint(again, ck)
    resumed = PieceWriter(again, tmp_path, "bar", resume=True)
    assert [t for t, _ in resumed.paths] == times[:1]  # the step before the checkpoint's stays
    assert sorted(os.listdir(tmp_path / "bar")) == ["bar_0000000.pvtp", "bar_0000000_0.vtp"]
    resumed.write()
    again.run(2)
    resumed.write()
    pairs = read_pvd(tmp_path / "bar.pvd")
    assert [t for t, _ in pairs] == [times[0], times[1], again.time]
    assert sorted(os.listdir(tmp_path / "bar")) == [f"bar_{s:07d}{e}" for s in (0, 5, 7) for e in (".pvtp", "_0.vtp")]
    fresh = PieceWriter(again, tmp_path, "bar")  # not resumed: a new series, the old one's files gone
    assert fresh.paths == [] and os.listdir(tmp_path / "bar") == []
    fresh.write()
    assert [t for t, _ in read_pvd(tmp_path / "bar.pvd")] == [again.time]


def _listed_by_the_pvd_and_index(directory, name):
    """The (time, file) entries of ``name.pvd``, read as ParaView reads it (XML), after checking
    that ``name.series.json`` records the same files."""
    import json

    root = ET.parse(os.path.join(directory, f"{name}.pvd")).getroot()
    listed = [(float(d.get("timestep")), d.get("file")) for d in root.iter("DataSet")]
    with open(os.path.join(directory, f"{name}.series.json")) as fh:
        assert list(json.load(fh)["frames"]) == [rel for _, rel in listed]
    return listed


def test_a_piece_writer_frame_does_not_rewrite_the_earlier_entries(tmp_path, monkeypatch):
    """The bytes written to the .pvd and the series index for a frame stay the same however many
    frames came before."""
    import builtins

    from warpmpm.pieces import PieceWriter

    sc = bar_scene(mode=1, scheme="USF", cells=4, device="cpu")
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    writer = PieceWriter(sim, tmp_path, "bar")
    written, real_open = [0], builtins.open

    class Counting:
        def __init__(self, fh):
            self.fh = fh

        def write(self, text):
            written[0] += len(text)
            return self.fh.write(text)

        def __getattr__(self, key):
            return getattr(self.fh, key)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return self.fh.__exit__(*exc)

    def counting_open(path, mode="r", *args, **kwargs):
        fh = real_open(path, mode, *args, **kwargs)
        index = os.path.basename(os.fspath(path)).startswith(("bar.pvd", "bar.series.json"))
        return Counting(fh) if index and mode != "r" else fh

    monkeypatch.setattr(builtins, "open", counting_open)
    per_frame = []
    for _ in range(30):
        written[0] = 0
        writer.write()
        per_frame.append(written[0])
        sim.run(1)
    monkeypatch.setattr(builtins, "open", real_open)
    assert max(per_frame[2:]) <= per_frame[1] + 20, per_frame  # (a time may take a few more digits)
    assert len(_listed_by_the_pvd_and_index(tmp_path, "bar")) == 30


def test_the_pvd_lists_the_frames_so_far_after_each_frame_and_a_resume(tmp_path):
    from warpmpm.checkpoint import load_checkpoint, save_checkpoint
    from warpmpm.pieces import PieceWriter

    sc = bar_scene(mode=1, scheme="USF", cells=4, device="cpu")
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    writer = PieceWriter(sim, tmp_path, "bar", lineage=[("a", 0)])
    for step in range(4):
        if step == 2:
            ck = save_checkpoint(sim, tmp_path / "ck.npz")
        writer.write()
        assert _listed_by_the_pvd_and_index(tmp_path, "bar") == [(t, os.path.relpath(p, tmp_path))
                                                                 for t, p in writer.paths]
        assert [t for t, _ in read_pvd(tmp_path / "bar.pvd")] == [t for t, _ in writer.paths]
        sim.run(1)
    again = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    load_checkpoint(again, ck)
    resumed = PieceWriter(again, tmp_path, "bar", resume=True, lineage=[("a", 0), ("b", 2)])
    for step in range(2, 5):  # steps 0 and 1 stay; the resumed run's own replace steps 2 and 3
        resumed.write()
        listed = _listed_by_the_pvd_and_index(tmp_path, "bar")
        assert [int(rel[-12:-5]) for _, rel in listed] == list(range(step + 1))
        assert listed == [(t, os.path.relpath(p, tmp_path)) for t, p in resumed.paths]
        again.run(1)
    # a .pvd another writer changed in between is written whole again from this writer's entries
    (tmp_path / "bar.pvd").write_text((tmp_path / "bar.pvd").read_text().replace("  </Collection>", ""))
    resumed.write()
    assert len(_listed_by_the_pvd_and_index(tmp_path, "bar")) == 6


# -- continuing a series ----------------------------------------------------------------------------


def _frames(*steps_and_times):
    """Frames of one small body at the given (step, time): times need not be a multiple of the
    step (an adaptive Δt)."""
    from dataclasses import replace

    base = _frame([np.eye(3), 2 * np.eye(3)])
    return [replace(base, step=s, time=t, _cache={}) for s, t in steps_and_times]


def _listed(d, name="f"):
    """(step, file) of each entry of ``d/name.pvd``, the step read from the frame itself."""
    from warpmpm.io import _pvd_entries

    out = []
    for _, rel in _pvd_entries(d / f"{name}.pvd"):
        if rel.endswith(".pvtp"):
            out.append((int(rel.rsplit("_", 1)[1][:-len(".pvtp")]), rel))
        else:
            out.append((int(pv.read(str(d / rel)).field_data["step"][0]), rel))
    return out


def test_a_resumed_series_never_writes_over_a_kept_frame(tmp_path):
    write_pvd(_frames((0, 0.0), (2, 0.3), (4, 0.5), (6, 0.9)), tmp_path, "f")
    os.remove(tmp_path / "f" / "f_0001.vtp")  # a gap: the entry is dropped, f_0002 stays
    kept = (tmp_path / "f" / "f_0002.vtp").read_bytes()
    write_pvd(_frames((6, 0.9), (8, 1.4)), tmp_path, "f", resume=True)
    # the new frames are numbered after the largest number in use, not after the count of kept ones
    assert _listed(tmp_path) == [(0, "f/f_0000.vtp"), (4, "f/f_0002.vtp"), (6, "f/f_0003.vtp"), (8, "f/f_0004.vtp")]
    assert (tmp_path / "f" / "f_0002.vtp").read_bytes() == kept
    assert sorted(os.listdir(tmp_path / "f")) == ["f_0000.vtp", "f_0002.vtp", "f_0003.vtp", "f_0004.vtp"]


def test_a_resumed_series_keeps_only_the_frames_of_the_runs_it_continues(tmp_path):
    write_pvd(_frames((0, 0.0), (2, 0.1), (4, 0.2), (6, 0.3)), tmp_path, "f", lineage=[("other", 0)])
    # a run of another lineage (another Δt, say) in the folder: none of its frames is spliced in
    write_pvd(_frames((0, 0.0), (2, 0.2), (4, 0.4)), tmp_path, "f", lineage=[("a", 0)])
    write_pvd(_frames((4, 0.4), (6, 0.6), (8, 0.8)), tmp_path, "f", resume=True, lineage=[("a", 0), ("b", 4)])
    assert [s for s, _ in _listed(tmp_path)] == [0, 2, 4, 6, 8]
    # resumed at step 4 again (run c): b's frames are replaced, a's before step 4 stay
    write_pvd(_frames((4, 0.4), (6, 0.6)), tmp_path, "f", resume=True, lineage=[("a", 0), ("c", 4)])
    assert [s for s, _ in _listed(tmp_path)] == [0, 2, 4, 6]
    # resumed from b's checkpoint at step 8: c's frames at steps 4 and 6 are not b's, and go
    write_pvd(_frames((8, 0.8)), tmp_path, "f", resume=True, lineage=[("a", 0), ("b", 4), ("d", 8)])
    listed = _listed(tmp_path)
    assert [s for s, _ in listed] == [0, 2, 8]
    assert sorted(os.listdir(tmp_path / "f")) == sorted(os.path.basename(rel) for _, rel in listed)
    assert [str(pv.read(str(tmp_path / rel)).field_data["run"][0]) for _, rel in listed] == ["a", "a", "d"]
    # another run's frames from an unrelated folder are all replaced
    write_pvd(_frames((0, 0.0), (2, 0.5)), tmp_path, "g", lineage=[("other", 0)])
    write_pvd(_frames((2, 0.2)), tmp_path, "g", resume=True, lineage=[("a", 0), ("e", 2)])
    assert [s for s, _ in _listed(tmp_path, "g")] == [2]


def test_a_resumed_series_without_a_lineage_keeps_the_frames_before_in_step_and_time(tmp_path):
    write_pvd(_frames((0, 0.0), (2, 0.5), (4, 0.7)), tmp_path, "f")
    # step 2 is before the resumed run's step 4 but its time is not before 0.3: not of this run
    write_pvd(_frames((4, 0.3), (5, 0.4)), tmp_path, "f", resume=True)
    assert [s for s, _ in _listed(tmp_path)] == [0, 4, 5]
    write_pvd(_frames((5, 0.4), (6, 0.45)), tmp_path, "f", resume=True)
    assert [s for s, _ in _listed(tmp_path)] == [0, 4, 5, 6]


def test_a_resume_tells_the_kept_frames_without_reading_them(tmp_path, monkeypatch):
    from warpmpm.io import write_vtp

    write_pvd(_frames((0, 0.0), (3, 0.1), (7, 0.35), (9, 0.4)), tmp_path, "f", lineage=[("a", 0)])
    assert (tmp_path / "f.series.json").is_file()
    read = pv.read

    def no_reading(path, *args, **kwargs):
        raise AssertionError(f"read {path}")

    monkeypatch.setattr(pv, "read", no_reading)
    write_pvd(_frames((7, 0.35), (11, 0.5)), tmp_path, "f", resume=True, lineage=[("a", 0), ("b", 7)])
    monkeypatch.setattr(pv, "read", read)
    assert [s for s, _ in _listed(tmp_path)] == [0, 3, 7, 11]
    # without the index (or where a file changed since it was recorded) the frames themselves tell
    os.remove(tmp_path / "f.series.json")
    write_pvd(_frames((11, 0.5), (12, 0.55)), tmp_path, "f", resume=True, lineage=[("a", 0), ("b", 7), ("c", 11)])
    assert [s for s, _ in _listed(tmp_path)] == [0, 3, 7, 11, 12]
    write_vtp(_frames((20, 2.0))[0], tmp_path / "f" / "f_0001.vtp", run="b")  # no longer step 3
    write_pvd(_frames((12, 0.55)), tmp_path, "f", resume=True, lineage=[("a", 0), ("b", 7), ("c", 11), ("d", 12)])
    assert [s for s, _ in _listed(tmp_path)] == [0, 7, 11, 12]


def test_a_series_continues_across_pieces_and_single_files(tmp_path):
    """A series goes on whether the run that continues it writes one ``.vtp`` a frame (one
    process) or pieces and a ``.pvtp`` (``mpiexec``): the kept entries of either kind stay, and
    the dropped ones go with all of their files."""
    from warpmpm.checkpoint import load_checkpoint, save_checkpoint
    from warpmpm.pieces import PieceWriter

    sc = bar_scene(mode=1, scheme="USF", cells=4, device="cpu")

    def resumed(ck):
        sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
        load_checkpoint(sim, ck)
        return sim

    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    rec = Recorder(sim, every=5)
    rec.run(5)
    ck5 = save_checkpoint(sim, tmp_path / "ck5.npz")
    rec.run(5)
    rec.write_pvd(tmp_path, "bar", lineage=[("a", 0)])  # steps 0, 5, 10 as .vtp files
    # pieces resumed at step 5: the .vtp of step 0 stays, those of steps 5 and 10 go
    sim = resumed(ck5)
    writer = PieceWriter(sim, tmp_path, "bar", resume=True, lineage=[("a", 0), ("b", 5)])
    assert [os.path.basename(p) for _, p in writer.paths] == ["bar_0000.vtp"]
    assert os.listdir(tmp_path / "bar") == ["bar_0000.vtp"]
    writer.write()
    sim.run(5)
    ck10 = save_checkpoint(sim, tmp_path / "ck10.npz")
    writer.write()
    assert [s for s, _ in _listed(tmp_path, "bar")] == [0, 5, 10]
    # one process resumed at step 10: the .vtp of step 0 and the .pvtp of step 5 stay, step 10's pieces go
    sim = resumed(ck10)
    Recorder(sim, every=5).run(5).write_pvd(tmp_path, "bar", resume=True, lineage=[("a", 0), ("b", 5), ("c", 10)])
    assert _listed(tmp_path, "bar") == [(0, "bar/bar_0000.vtp"), (5, "bar/bar_0000005.pvtp"),
                                        (10, "bar/bar_0001.vtp"), (15, "bar/bar_0002.vtp")]
    assert sorted(os.listdir(tmp_path / "bar")) == ["bar_0000.vtp", "bar_0000005.pvtp", "bar_0000005_0.vtp",
                                                     "bar_0001.vtp", "bar_0002.vtp"]
    assert [round(t / sim.dt) for t, _ in read_pvd(tmp_path / "bar.pvd")] == [0, 5, 10, 15]
    # a new series in one process removes the pieces with their .pvtp
    rec = Recorder(mpm.Simulation(sc.grid, sc.bodies, sc.config), every=5)
    rec.write_pvd(tmp_path, "bar", lineage=[("e", 0)])
    assert os.listdir(tmp_path / "bar") == ["bar_0000.vtp"]


def test_a_pvd_entry_without_a_file_or_time_is_an_unreadable_collection(tmp_path):
    from warpmpm.io import _pvd_entries
    from warpmpm.pieces import PieceWriter

    for attributes in ('timestep="0.0"', 'file="f/f_0000.vtp"', 'timestep="0.0" file=""'):
        (tmp_path / "f.pvd").write_text(f'<VTKFile type="Collection"><Collection><DataSet {attributes}/>'
                                        f'</Collection></VTKFile>')
        with pytest.raises(ValueError, match=r"f\.pvd' is not a readable \.pvd collection \(.*\): remove it"):
            _pvd_entries(tmp_path / "f.pvd")
        with pytest.raises(ValueError, match="not a readable .pvd collection"):
            write_pvd(_frames((0, 0.0)), tmp_path, "f", resume=True)
        write_pvd(_frames((0, 0.0)), tmp_path, "f")  # a new series is written over it
        assert [s for s, _ in _listed(tmp_path)] == [0]
    sc = bar_scene(mode=1, scheme="USF", cells=4, device="cpu")
    sim = mpm.Simulation(sc.grid, sc.bodies, sc.config)
    (tmp_path / "bar.pvd").write_text('<VTKFile type="Collection"><Collection><DataSet timestep="0.0"/>'
                                      '</Collection></VTKFile>')
    with pytest.raises(ValueError, match="bar.pvd' is not a readable .pvd collection"):
        PieceWriter(sim, tmp_path, "bar", resume=True)
    assert PieceWriter(sim, tmp_path, "bar").paths == []


def test_a_run_s_last_frame_stays_where_the_next_run_wrote_none(tmp_path):
    # run a writes steps 0-6 and a checkpoint at 6; run b resumes it at 6 writing no frames and
    # saves at 10; run c resumes at 10: a's frame at step 6 is the state b started from
    write_pvd(_frames((0, 0.0), (3, 0.3), (6, 0.6)), tmp_path, "f", lineage=[("a", 0)])
    write_pvd(_frames((10, 1.0), (12, 1.2)), tmp_path, "f", resume=True, lineage=[("a", 0), ("b", 6), ("c", 10)])
    assert [s for s, _ in _listed(tmp_path)] == [0, 3, 6, 10, 12]
    # where b did write a frame at the step it started from, that one stays, not a's
    write_pvd(_frames((0, 0.0), (3, 0.3), (6, 0.6)), tmp_path, "g", lineage=[("a", 0)])
    write_pvd(_frames((6, 0.6), (8, 0.8)), tmp_path, "g", resume=True, lineage=[("a", 0), ("b", 6)])
    write_pvd(_frames((10, 1.0)), tmp_path, "g", resume=True, lineage=[("a", 0), ("b", 6), ("c", 10)])
    listed = _listed(tmp_path, "g")
    assert [s for s, _ in listed] == [0, 3, 6, 8, 10]
    assert [str(pv.read(str(tmp_path / rel)).field_data["run"][0]) for _, rel in listed] == ["a", "a", "b", "b", "c"]


def test_a_series_whose_pvd_was_lost_keeps_its_frames_on_a_resume(tmp_path):
    write_pvd(_frames((0, 0.0), (2, 0.2), (4, 0.4)), tmp_path, "f", lineage=[("a", 0)])
    before = {f: (tmp_path / "f" / f).read_bytes() for f in os.listdir(tmp_path / "f")}
    os.remove(tmp_path / "f.pvd")
    write_pvd(_frames((4, 0.4), (6, 0.6)), tmp_path, "f", resume=True, lineage=[("a", 0), ("b", 4)])
    # the unlisted frames on disk are not written over: the new ones are numbered after them
    assert [rel for _, rel in _listed(tmp_path)] == ["f/f_0003.vtp", "f/f_0004.vtp"]
    assert all((tmp_path / "f" / f).read_bytes() == data for f, data in before.items())
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]  # the .pvd was written whole, then renamed


def test_a_series_removes_no_file_outside_its_folder(tmp_path):
    # an entry that leads out of the folder through a link in it names no file of the series
    outside = tmp_path / "elsewhere"
    (outside / "inner").mkdir(parents=True)
    write_pvd(_frames((0, 0.0)), tmp_path / "run", "f")
    decoy = outside / "d.vtp"
    decoy.write_bytes((tmp_path / "run" / "f" / "f_0000.vtp").read_bytes())
    os.symlink(outside / "inner", tmp_path / "run" / "f" / "link")
    pvd = (tmp_path / "run" / "f.pvd").read_text()
    (tmp_path / "run" / "f.pvd").write_text(pvd.replace(
        "</Collection>", '<DataSet timestep="0.5" group="" part="0" file="f/link/../d.vtp" />\n</Collection>'))
    write_pvd(_frames((0, 0.0)), tmp_path / "run", "f")  # a new series drops that entry
    assert decoy.exists()


def test_a_malformed_series_index_is_not_trusted(tmp_path):
    import json

    write_pvd(_frames((0, 0.0), (2, 0.2), (4, 0.4)), tmp_path, "f", lineage=[("a", 0)])
    index = json.loads((tmp_path / "f.series.json").read_text())
    for rel, record in index["frames"].items():
        record["stat"] = 5  # valid JSON, not a file's size and time
    (tmp_path / "f.series.json").write_text(json.dumps(index))
    write_pvd(_frames((4, 0.4)), tmp_path, "f", resume=True, lineage=[("a", 0), ("b", 4)])  # the frames are read
    assert [s for s, _ in _listed(tmp_path)] == [0, 2, 4]


def test_a_file_the_series_still_lists_is_not_removed_under_another_spelling(tmp_path):
    write_pvd(_frames((0, 0.0), (3, 0.3), (6, 0.6)), tmp_path, "f", lineage=[("a", 0)])
    os.symlink(tmp_path / "nowhere", tmp_path / "f" / "link")
    pvd = (tmp_path / "f.pvd").read_text()
    (tmp_path / "f.pvd").write_text(pvd.replace("</Collection>", (
        '<DataSet timestep="0.3" group="" part="0" file="f/./f_0001.vtp" />\n'  # the kept step-3 frame again
        '<DataSet timestep="0.4" group="" part="0" file="f/link/../f_0001.vtp" />\n</Collection>')))
    write_pvd(_frames((6, 0.6), (9, 0.9)), tmp_path, "f", resume=True, lineage=[("a", 0), ("b", 6)])
    listed = _listed(tmp_path)
    assert [s for s, _ in listed] == [0, 3, 6, 9]
    assert all((tmp_path / rel).is_file() for _, rel in listed)  # every file it lists is there
