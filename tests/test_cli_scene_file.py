"""``warpmpm run path/to/scene.py``, ``--set KEY=VALUE`` and what ``summary.json`` records to
reproduce a run."""

import json
import platform
import textwrap

import numpy as np
import pytest
import warp as wp

import warpmpm
from warpmpm.cli import main, parse_run

SCENE = '''
"""A free block drifting in x, for the scene-file tests."""
import warpmpm as mpm
from materials import Hypoelastic
from warpmpm.gallery import Setup

SCHEME = "USF"


def arguments(parser):
    parser.add_argument("--cells", type=int, default=3, help="cells along the block")
    parser.add_argument("--speed", type=float, default=0.5, help="initial speed")
    parser.add_argument("--spin", action="store_true", help="unused: a flag")


def setup(args):
    dx = 1.0 / (args.cells + 4)
    grid = mpm.Grid(cell_size=dx, cells=(args.cells + 4,) * 3)
    body = mpm.Body(mpm.Box((2 * dx,) * 3, (2 * dx + args.cells * dx,) * 3), Hypoelastic(E=1e3, nu=0.3),
                    density=1.0, ppc=2, velocity=(args.speed, 0.0, 0.0))
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(scheme=args.scheme, precision=args.precision),
                              run=mpm.RunConfig(energy=True), device=args.device)
    return Setup(grid, [body], config, period=1.0,
                 analyse=lambda sim, rec: {"speed_given": args.speed})
'''


@pytest.fixture
def scene(tmp_path):
    path = tmp_path / "drift.py"
    path.write_text(SCENE)
    return path


def _run(tmp_path, scene, *extra):
    return main(["run", str(scene), "--steps", "5", "--out", str(tmp_path / "out"), "--device", "cpu",
                 "--no-progress", "--no-animation", "--frames", "2", *extra])


def test_scene_file_runs_like_an_example(tmp_path, scene, capsys):
    assert _run(tmp_path, scene) == 0
    out = capsys.readouterr().out
    assert "A free block drifting in x" in out  # the docstring's first line is its summary
    d = tmp_path / "out" / "drift"
    assert {"drift.png", "drift.pvd", "ledger.csv", "energy.png", "summary.json"} <= {p.name for p in d.iterdir()}
    s = json.loads((d / "summary.json").read_text())
    assert s["example"] == "drift" and s["steps"] == 5 and s["scheme"] == "USF"  # the file's SCHEME
    assert s["speed_given"] == 0.5 and s["scene"]["file"] == str(scene) and len(s["scene"]["file_sha256"]) == 64


def test_summary_records_the_configuration_and_versions(tmp_path, scene):
    assert _run(tmp_path, scene, "--precision", "float32") == 0
    text = (tmp_path / "out" / "drift" / "summary.json").read_text()
    s = json.loads(text)  # strict JSON: no NaN
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert set(s["config"]) == {"physics", "run", "perf", "device"}
    assert s["config"]["physics"]["scheme"] == "USF" and s["config"]["physics"]["precision"] == "float32"
    assert s["config"]["run"]["energy"] is True and "cuda_graph" in s["config"]["perf"]
    assert s["config"]["device"] == "cpu"
    assert s["versions"] == {"warpmpm": warpmpm.__version__, "warp": wp.config.version,
                             "numpy": np.__version__, "python": platform.python_version()}
    assert s["scene"]["cells"] == 3 and s["scene"]["set"] == {}


def test_set_overrides_options_and_configuration(tmp_path, scene):
    assert _run(tmp_path, scene, "--set", "cells=2", "--set", "speed=0.25", "--set", "cfl=0.3",
                "--set", "physics.gravity=0/0/-1", "--set", "check_interval=2", "--set", "spin=true") == 0
    s = json.loads((tmp_path / "out" / "drift" / "summary.json").read_text())
    assert s["scene"]["cells"] == 2 and s["scene"]["spin"] is True and s["speed_given"] == 0.25
    assert s["particles"] == (2 * 2) ** 3
    phys = s["config"]["physics"]
    assert phys["cfl"] == 0.3 and phys["gravity"] == [0, 0, -1] and s["config"]["run"]["check_interval"] == 2
    assert s["scene"]["set"] == {"cfl": 0.3, "gravity": [0, 0, -1], "check_interval": 2}


def test_set_works_for_the_built_in_examples():
    _, args = parse_run(["cube", "--tiny", "--set", "cells=3", "--set", "transfer=PIC", "--device", "cpu"])
    assert args.cells == 3 and args.config_settings == {"transfer": "PIC"}


@pytest.mark.parametrize("extra,pattern", [
    (["--set", "colour=3"], "--set colour: unknown key; valid keys: drift's options: cells, speed, spin; "
                            "the solver configuration's dt, cfl"),
    (["--set", "scheme=USL"], "use --scheme"),
    (["--set", "cells=2.5"], "--cells is an integer"),
    (["--set", "speed=fast"], "--speed is a number"),
    (["--set", "spin=3"], "--spin is true or false"),
    (["--set", "cfl"], "write KEY=VALUE"),
    (["--set", "cfl=-1"], "--set cfl=-1: PhysicsConfig.cfl"),
    (["--set", "transfer=SPH"], "--set transfer='SPH'"),
])
def test_bad_settings_are_one_error_line(tmp_path, scene, capsys, extra, pattern):
    assert _run(tmp_path, scene, *extra) == 2
    err = capsys.readouterr().err
    assert err.startswith("warpmpm: error: ") and err.count("\n") == 1 and pattern in err, err



@pytest.mark.parametrize("ledger_off", ["--set", "scene file"])
def test_a_run_without_the_energy_ledger_is_refused_before_it_runs(tmp_path, scene, capsys, ledger_off):
    """Every command-line run writes ledger.csv and energy.png and reports the energy error, so
    a configuration without the ledger is one error line before the run (it was a RuntimeError
    traceback once the first frame asked for the energy error)."""
    if ledger_off == "--set":
        extra = ("--set", "energy=false")
        pattern = "--set energy=false turns off the energy ledger"
    else:
        scene.write_text(SCENE.replace("RunConfig(energy=True)", "RunConfig(energy=False)"))
        extra = ()
        pattern = "returned a configuration with RunConfig(energy=False)"
    assert _run(tmp_path, scene, *extra) == 2
    err = capsys.readouterr().err
    assert err.startswith("warpmpm: error: ") and err.count("\n") == 1 and pattern in err, err
    assert not (tmp_path / "out" / "drift" / "summary.json").exists()

@pytest.mark.parametrize("body,pattern", [
    ("x = 1\n", "defines no setup(args) function"),
    ("raise RuntimeError('broken scene')\n", "failed to load: RuntimeError: broken scene (line 1)"),
    ("def setup(args):\n    return 42\n", "returned a int, not a warpmpm.gallery.Setup"),
    ("import warpmpm\nSCHEME = 'USF'\ndef setup(args):\n    return warpmpm.gallery.Setup(None, [], None)\n",
     None),  # checked below: a Setup without a period needs --steps
])
def test_bad_scene_files_are_one_error_line(tmp_path, capsys, body, pattern):
    path = tmp_path / "bad.py"
    path.write_text(textwrap.dedent(body))
    argv = ["run", str(path), "--out", str(tmp_path / "out"), "--device", "cpu", "--no-progress"]
    if pattern is None:
        # no period, no --steps: refused before the scene is built into a simulation
        assert main(argv) == 2
        pattern = "has no characteristic period"
    else:
        assert main(argv + ["--steps", "5"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("warpmpm: error: ") and err.count("\n") == 1 and pattern in err, err


def test_missing_scene_file(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nowhere.py")]) == 2
    assert "scene file" in capsys.readouterr().err


def test_scene_file_help_lists_its_options(scene, capsys):
    with pytest.raises(SystemExit) as exc:
        parse_run([str(scene), "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--cells" in out and "--set KEY=VALUE" in out and "A free block drifting in x" in out


def test_ctrl_c_keeps_the_run_in_the_checkpoint_asked_for(tmp_path, scene, capsys, monkeypatch):
    """Ctrl-C during a command-line run with --checkpoint: one line naming the step and the
    checkpoint, exit status 130, and the state so far in the checkpoint, from which --resume
    goes on (it was a KeyboardInterrupt traceback, and the run was lost)."""
    import _thread

    from warpmpm.checkpoint import read_checkpoint
    from warpmpm.simulation import Simulation

    step = Simulation._step_eager

    def interrupted_step(sim):
        step(sim)
        if sim.steps == 3:
            _thread.interrupt_main()  # Ctrl-C: Simulation.run stops at the step boundary

    monkeypatch.setattr(Simulation, "_step_eager", interrupted_step)
    ck = tmp_path / "run.npz"
    argv = ["run", str(scene), "--out", str(tmp_path / "out"), "--device", "cpu", "--no-progress", "--no-pictures",
            "--checkpoint", str(ck)]
    assert main(argv + ["--steps", "50"]) == 130
    err = capsys.readouterr().err
    assert err == f"warpmpm: interrupted at step 3; the state is saved in {ck}: continue with --resume {ck}\n"
    state, _ = read_checkpoint(ck)
    assert int(state["steps"]) == 3
    from warpmpm.io import _pvd_entries

    def series():
        import pyvista as pv

        d = tmp_path / "out" / "drift"
        return [int(pv.read(str(d / rel)).field_data["step"][0]) for _, rel in _pvd_entries(d / "drift.pvd")]

    assert series() == [0, 2, 3]  # the frames so far are written too, the last at the checkpoint's step
    monkeypatch.setattr(Simulation, "_step_eager", step)
    assert main(argv[:-2] + ["--steps", "5", "--resume", str(ck)]) == 0
    s = json.loads((tmp_path / "out" / "drift" / "summary.json").read_text())
    assert s["steps"] == 5 and s["time"] == pytest.approx(8 * s["dt"], rel=1e-12)
    assert series() == [0, 2, 3, 4, 5, 6, 7, 8]  # the resumed run continues them
    capsys.readouterr()
    monkeypatch.setattr(Simulation, "_step_eager", interrupted_step)
    # without --checkpoint: the frames so far, and one line saying that the state is not kept
    assert main(argv[:-2] + ["--steps", "50"]) == 130
    pvd = tmp_path / "out" / "drift" / "drift.pvd"
    assert capsys.readouterr().err == (f"warpmpm: interrupted at step 3; the frames so far are in {pvd}; the state "
                                       f"is not saved (--checkpoint PATH keeps the state where Ctrl-C stops a run)\n")
    assert series() == [0, 2, 3]
    assert main(argv[:-2] + ["--no-vtk", "--steps", "50"]) == 130
    assert capsys.readouterr().err == ("warpmpm: interrupted at step 3; nothing is saved (--checkpoint PATH keeps the "
                                       "state where Ctrl-C stops a run)\n")


def test_the_checkpoint_is_saved_before_the_frames_that_may_fail(tmp_path, scene, capsys, monkeypatch):
    """Ctrl-C, or the end of a run: the state is in the checkpoint before the frames are
    written, so that frames that cannot be written (a full disk) do not lose the run."""
    import _thread

    from warpmpm.checkpoint import read_checkpoint
    from warpmpm.io import Recorder
    from warpmpm.simulation import Simulation

    step = Simulation._step_eager

    def interrupted_step(sim):
        step(sim)
        if sim.steps == 3:
            _thread.interrupt_main()

    def full_disk(*args, **kwargs):
        raise OSError("No space left on device")

    monkeypatch.setattr(Simulation, "_step_eager", interrupted_step)
    monkeypatch.setattr(Recorder, "write_pvd", full_disk)
    ck = tmp_path / "run.npz"
    argv = ["run", str(scene), "--out", str(tmp_path / "out"), "--device", "cpu", "--no-progress", "--no-pictures",
            "--checkpoint", str(ck)]
    assert main(argv + ["--steps", "50"]) == 130
    assert capsys.readouterr().err == (f"warpmpm: interrupted at step 3; the state is saved in {ck} (continue with "
                                       f"--resume {ck}), but the frames could not be written: No space left on "
                                       f"device\n")
    assert int(read_checkpoint(ck)[0]["steps"]) == 3
    monkeypatch.setattr(Simulation, "_step_eager", step)
    assert main(argv + ["--steps", "4", "--resume", str(ck)]) != 0
    assert capsys.readouterr().err == (f"warpmpm: error: No space left on device (the run's outputs are incomplete; "
                                       f"its state is saved in {ck}: continue with --resume {ck})\n")
    assert int(read_checkpoint(ck)[0]["steps"]) == 7


def test_sigterm_stops_a_run_as_ctrl_c_does(tmp_path, scene, capsys, monkeypatch):
    # a batch system's time limit and `kill` send SIGTERM: it used to end the process with
    # nothing written (no checkpoint, no frames)
    import os
    import signal

    from warpmpm.checkpoint import read_checkpoint
    from warpmpm.simulation import Simulation

    step = Simulation._step_eager

    def terminated_step(sim):
        step(sim)
        if sim.steps == 3:
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(Simulation, "_step_eager", terminated_step)
    ck = tmp_path / "run.npz"
    before = signal.getsignal(signal.SIGTERM)
    assert main(["run", str(scene), "--out", str(tmp_path / "out"), "--device", "cpu", "--no-progress",
                 "--no-pictures", "--checkpoint", str(ck), "--steps", "50"]) == 130
    assert capsys.readouterr().err == f"warpmpm: interrupted at step 3; the state is saved in {ck}: continue with --resume {ck}\n"
    state, _ = read_checkpoint(ck)
    assert int(state["steps"]) == 3 and (tmp_path / "out" / "drift" / "drift.pvd").exists()
    assert signal.getsignal(signal.SIGTERM) is before  # the handler is the command's only


def test_a_run_that_fails_keeps_its_frames_and_says_how_to_set_the_policy(tmp_path, scene, capsys, monkeypatch):
    from warpmpm.simulation import Simulation, SimulationError

    step = Simulation._step_eager

    def failing_step(sim):
        step(sim)
        if sim.steps == 3:
            raise SimulationError("particles left the grid: use SolverConfig(run=RunConfig(out_of_grid='remove'))")

    monkeypatch.setattr(Simulation, "_step_eager", failing_step)
    assert main(["run", str(scene), "--out", str(tmp_path / "out"), "--device", "cpu", "--no-progress",
                 "--no-pictures", "--steps", "50", "--frames", "25"]) == 2
    err = capsys.readouterr().err
    pvd = tmp_path / "out" / "drift" / "drift.pvd"
    assert f"the frames up to step 2 are in {pvd}" in err and "--set out_of_grid=remove" in err
    assert pvd.exists()


@pytest.mark.parametrize("extra, message", [
    (["--field", "energy_error"], "does not record 'energy_error': give --set particle_error=true"),
    (["--field", "contact"], "does not record 'contact'"),
    (["--deform-scale", "0"], "--deform-scale must be a finite number > 0"),
])
def test_options_that_would_show_nothing_are_refused(tmp_path, scene, capsys, extra, message):
    assert _run(tmp_path, scene, "--no-pictures", *extra) == 2
    assert message in capsys.readouterr().err


def test_list_and_fields_take_no_arguments(capsys):
    assert main(["list", "extra"]) == 2
    assert "'list' takes no arguments, got 'extra'" in capsys.readouterr().err


def test_a_resume_with_another_set_value_says_which_to_give(tmp_path, scene, capsys):
    ck = tmp_path / "run.npz"
    assert _run(tmp_path, scene, "--no-pictures", "--checkpoint", str(ck)) == 0
    capsys.readouterr()
    assert _run(tmp_path, scene, "--no-pictures", "--resume", str(ck), "--set", "cfl=0.3") == 2
    err = capsys.readouterr().err
    assert "cfl is" in err and "resume with --set cfl=" in err
    value = err.split("resume with --set cfl=")[1].split(",")[0]
    assert _run(tmp_path, scene, "--no-pictures", "--resume", str(ck), "--set", f"cfl={value}") == 0


def test_a_no_vtk_run_says_that_the_folders_series_is_an_earlier_runs(tmp_path, scene, capsys):
    assert _run(tmp_path, scene, "--no-pictures") == 0
    capsys.readouterr()
    assert _run(tmp_path, scene, "--no-pictures", "--no-vtk") == 0
    assert "drift.pvd and its frames are an earlier run's" in capsys.readouterr().out


def test_sigterm_stops_a_background_job_at_a_step_boundary_too(tmp_path, scene, capsys, monkeypatch):
    # a script's background job starts with SIGINT ignored: SIGTERM routed through SIGINT did
    # nothing there, and left at its default it ended the process with no checkpoint
    import os
    import signal

    from warpmpm.checkpoint import read_checkpoint
    from warpmpm.simulation import Simulation

    step = Simulation._step_eager
    seen = []

    def terminated_step(sim):
        step(sim)
        seen.append(signal.getsignal(signal.SIGINT))
        if sim.steps == 3:
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(Simulation, "_step_eager", terminated_step)
    ck = tmp_path / "run.npz"
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        assert main(["run", str(scene), "--out", str(tmp_path / "out"), "--device", "cpu", "--no-progress",
                     "--no-pictures", "--checkpoint", str(ck), "--steps", "50"]) == 130
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # Ctrl-C stays the job's to ignore
    finally:
        signal.signal(signal.SIGINT, before)
    assert capsys.readouterr().err == f"warpmpm: interrupted at step 3; the state is saved in {ck}: continue with --resume {ck}\n"
    assert int(read_checkpoint(ck)[0]["steps"]) == 3
    assert seen and all(h is signal.SIG_IGN for h in seen)


def test_sigterm_outside_the_steps_stops_the_command(tmp_path, scene, capsys, monkeypatch):
    # while the scene is set up (no step loop to stop at a boundary) SIGTERM ends the command
    # as Ctrl-C would, also with SIGINT ignored
    import os
    import signal

    from warpmpm.simulation import Simulation

    init = Simulation.__init__

    def terminated_init(self, *args, **kwargs):
        init(self, *args, **kwargs)
        os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(Simulation, "__init__", terminated_init)
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        assert main(["run", str(scene), "--out", str(tmp_path / "out"), "--device", "cpu", "--no-progress",
                     "--no-pictures", "--steps", "50"]) == 130
    finally:
        signal.signal(signal.SIGINT, before)
    assert capsys.readouterr().err.startswith("warpmpm: ")
