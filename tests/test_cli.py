"""The command line: listing, option checking, a run, ``python -m warpmpm``."""

import json
import os
import subprocess
import sys

import pytest

from warpmpm.cli import main, parse_run
from warpmpm.gallery import DEFAULT_EXAMPLE, EXAMPLES


def test_list_names_every_example(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name, ex in EXAMPLES.items():
        assert name in out and ex.summary in out
    assert {"bar", "cantilever", "cube", "cantilever-damped"} <= set(EXAMPLES)
    assert main(["fields"]) == 0
    assert "von_mises" in capsys.readouterr().out


@pytest.mark.parametrize("argv,needle,valid", [
    (["run", "pendulum"], "unknown example 'pendulum'", ["bar", "cantilever", "cube"]),
    (["run", "cube", "--scheme", "RK4"], "unknown scheme 'RK4'", ["USF", "USL", "MUSL"]),
    (["run", "cube", "--device", "tpu:3"], "unknown device 'tpu:3'", ["cpu"]),
    (["run", "cube", "--precision", "float16"], "unknown precision 'float16'", ["float32", "float64"]),
    (["run", "cube", "--field", "colour"], "unknown field 'colour'", ["von_mises", "speed"]),
    (["frobnicate"], "unknown command 'frobnicate'", ["run EXAMPLE", "list"]),
])
def test_unknown_choices_are_rejected_with_the_valid_ones(capsys, argv, needle, valid):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err
    for v in valid:
        assert v in err


def test_parse_run_defaults_and_tiny():
    ex, args = parse_run(["cantilever", "--scheme", "usf", "--tiny", "--cells", "3"])
    assert ex.name == "cantilever" and args.scheme == "USF"  # case-insensitive scheme names
    assert args.cells == 3  # later options override --tiny's
    assert args.periods == 0.3 and args.device in ("cpu", "cuda:0")
    with pytest.raises(SystemExit):
        parse_run(["cube", "--steps", "10", "--periods", "2"])  # mutually exclusive


def test_run_writes_outputs_and_resumes(tmp_path, capsys):
    out = str(tmp_path)
    ck = str(tmp_path / "ck.npz")
    argv = ["run", "cube", "--tiny", "--out", out, "--no-pictures", "--no-progress", "--device", "cpu"]
    assert main(argv + ["--steps", "6", "--checkpoint", ck]) == 0
    d = tmp_path / "cube"
    assert {"cube.pvd", "ledger.csv", "energy.png", "signal.png", "summary.json"} <= set(os.listdir(d))
    s = json.loads((d / "summary.json").read_text())
    assert s["steps"] == 6 and s["device"] == "cpu" and s["momentum_drift"] < 1e-12
    first = s["run"]
    assert first["first_step"] == 0 and first["lineage"] == [[first["id"], 0]] and first["resumed_from"] is None
    # resume from the checkpoint for 6 more steps: the ledger continues from step 6
    assert main(argv + ["--steps", "6", "--resume", ck]) == 0
    assert "resumed at step 6" in capsys.readouterr().out
    rows = (d / "ledger.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 12
    again = json.loads((d / "summary.json").read_text())["run"]  # a run of its own, continuing the first
    assert again["id"] != first["id"] and again["lineage"] == [[first["id"], 0], [again["id"], 6]]
    assert again["first_step"] == 6 and again["resumed_from"] == ck
    assert main(argv + ["--steps", "2", "--resume", ck[:-len(".npz")]]) == 0  # the name save_checkpoint was given
    assert json.loads((d / "summary.json").read_text())["run"]["resumed_from"] == ck  # the file read
    assert main(argv + ["--steps", "6", "--resume", str(tmp_path / "none.npz")]) == 2


def _series(d, name="cube"):
    """(step, time, file) of each entry of ``d/name.pvd``, the step read from the frame itself."""
    import pyvista as pv

    from warpmpm.io import _pvd_entries

    return [(int(pv.read(str(d / rel)).field_data["step"][0]), t, rel) for t, rel in _pvd_entries(d / f"{name}.pvd")]


def test_resume_into_the_same_folder_continues_the_frame_series(tmp_path):
    out, ck = str(tmp_path), str(tmp_path / "ck.npz")
    argv = ["run", "cube", "--tiny", "--out", out, "--no-pictures", "--no-progress", "--device", "cpu", "--frames", "3"]
    d = tmp_path / "cube"
    assert main(argv + ["--steps", "6", "--checkpoint", ck]) == 0
    first = _series(d)
    assert [s for s, _, _ in first] == [0, 2, 4, 6]
    # resumed at step 6: the earlier frames stay as they were, the new ones are numbered after them
    assert main(argv + ["--steps", "6", "--resume", ck]) == 0
    second = _series(d)
    assert [s for s, _, _ in second] == [0, 2, 4, 6, 8, 10, 12]
    assert second[:3] == first[:3]
    assert [rel for _, _, rel in second] == [f"cube/cube_{i:04d}.vtp" for i in range(7)]
    assert all(a[1] < b[1] for a, b in zip(second, second[1:]))  # times strictly increase
    # resumed at step 6 again, going less far: the frames after step 6 of the run before are replaced,
    # not kept next to the new ones, and their files are gone
    assert main(argv + ["--steps", "2", "--frames", "1", "--resume", ck]) == 0
    third = _series(d)
    assert [s for s, _, _ in third] == [0, 2, 4, 6, 8]
    assert sorted(os.listdir(d / "cube")) == [f"cube_{i:04d}.vtp" for i in range(5)]
    # a run that does not resume starts the series anew and leaves no stale frames behind
    assert main(argv + ["--steps", "2", "--frames", "1"]) == 0
    assert [s for s, _, _ in _series(d)] == [0, 2]
    assert sorted(os.listdir(d / "cube")) == ["cube_0000.vtp", "cube_0001.vtp"]


def test_resume_refuses_an_unreadable_series_before_running(tmp_path, capsys):
    out, ck = str(tmp_path), str(tmp_path / "ck.npz")
    argv = ["run", "cube", "--tiny", "--out", out, "--no-pictures", "--no-progress", "--device", "cpu"]
    assert main(argv + ["--steps", "2", "--checkpoint", ck]) == 0
    (tmp_path / "cube" / "cube.pvd").write_text("<VTKFile><Collection>")
    capsys.readouterr()
    assert main(argv + ["--steps", "2", "--resume", ck]) == 2
    err = capsys.readouterr().err
    assert "cube.pvd" in err and "not a readable .pvd collection" in err and "remove it" in err
    assert main(argv + ["--steps", "2"]) == 0  # a run that does not resume writes a new series over it
    assert [s for s, _, _ in _series(tmp_path / "cube")] == [0, 1, 2]


def test_resume_after_a_frame_was_deleted_writes_over_no_kept_frame(tmp_path):
    out, ck = str(tmp_path), str(tmp_path / "ck.npz")
    argv = ["run", "cube", "--tiny", "--out", out, "--no-pictures", "--no-progress", "--device", "cpu", "--frames", "3",
            "--steps", "6"]
    d = tmp_path / "cube"
    assert main(argv + ["--checkpoint", ck]) == 0
    (d / "cube" / "cube_0001.vtp").unlink()
    kept = (d / "cube" / "cube_0002.vtp").read_bytes()
    assert main(argv + ["--resume", ck]) == 0
    series = _series(d)
    assert [s for s, _, _ in series] == [0, 4, 6, 8, 10, 12]
    assert len({rel for _, _, rel in series}) == len(series)  # no file listed twice
    assert (d / "cube" / "cube_0002.vtp").read_bytes() == kept


def test_resume_replaces_the_frames_of_another_run_in_the_folder(tmp_path):
    """A checkpoint continues the frames of the run that wrote it only: a run with another Δt
    written into the folder since is replaced, not spliced in by its step numbers."""
    ck = str(tmp_path / "ck.npz")
    argv = ["run", "cube", "--tiny", "--no-pictures", "--no-progress", "--device", "cpu"]
    assert main(argv + ["--out", str(tmp_path / "elsewhere"), "--frames", "3", "--steps", "6", "--checkpoint", ck]) == 0
    assert main(argv + ["--out", str(tmp_path), "--frames", "10", "--steps", "20", "--set", "cfl=0.2"]) == 0
    assert main(argv + ["--out", str(tmp_path), "--frames", "3", "--steps", "6", "--resume", ck]) == 0
    series = _series(tmp_path / "cube")
    assert [s for s, _, _ in series] == [6, 8, 10, 12]
    assert sorted(os.listdir(tmp_path / "cube" / "cube")) == [f"cube_{i:04d}.vtp" for i in range(4)]
    # and the runs it descends from are kept: resumed from the resumed run's checkpoint, in its folder
    ck2 = str(tmp_path / "ck2.npz")
    assert main(argv + ["--out", str(tmp_path), "--frames", "1", "--steps", "2", "--resume", ck,
                        "--checkpoint", ck2]) == 0
    assert main(argv + ["--out", str(tmp_path), "--frames", "1", "--steps", "2", "--resume", ck2]) == 0
    assert [s for s, _, _ in _series(tmp_path / "cube")] == [6, 8, 10]


@pytest.mark.parametrize("dataset", ['timestep="0.0" group="" part="0"', 'group="" part="0" file="cube/cube_0000.vtp"'])
def test_a_series_entry_without_a_file_or_a_time_is_refused_before_a_resume(tmp_path, capsys, dataset):
    out, ck = str(tmp_path), str(tmp_path / "ck.npz")
    argv = ["run", "cube", "--tiny", "--out", out, "--no-pictures", "--no-progress", "--device", "cpu", "--steps", "2"]
    assert main(argv + ["--checkpoint", ck]) == 0
    pvd = tmp_path / "cube" / "cube.pvd"
    pvd.write_text(f'<?xml version="1.0"?><VTKFile type="Collection"><Collection><DataSet {dataset}/></Collection>'
                   f'</VTKFile>')
    capsys.readouterr()
    assert main(argv + ["--resume", ck]) == 2
    err = capsys.readouterr().err
    assert "cube.pvd" in err and "not a readable .pvd collection" in err and "remove it" in err
    assert "resumed at step" not in capsys.readouterr().out  # refused before it ran
    assert main(argv) == 0  # a run that does not resume writes a new series over it
    assert [s for s, _, _ in _series(tmp_path / "cube")] == [0, 1, 2]


def test_python_m_warpmpm_entry_point():
    env = dict(os.environ, PYTHONPATH=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    r = subprocess.run([sys.executable, "-m", "warpmpm", "list"], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode == 0 and DEFAULT_EXAMPLE in r.stdout and "(default)" in r.stdout


def test_version_names_warpmpm_and_warp(capsys):
    import warp

    import warpmpm

    assert main(["--version"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"warpmpm {warpmpm.__version__} ") and f"Warp {warp.config.version}" in out


def test_cuda_device_without_a_gpu_says_none_is_present(capsys):
    import warp as wp

    if wp.is_cuda_available():
        pytest.skip("a CUDA device is present")
    assert main(["run", "cube", "--tiny", "--device", "cuda:0"]) == 2
    err = capsys.readouterr().err
    assert "no CUDA device is present" in err and "cpu" in err and "unknown device" not in err


def test_a_time_step_that_would_take_forever_is_refused_before_the_run(tmp_path, capsys):
    # cfl=1e-300 made the cube's half period 7.7e300 steps: a run that never ends
    assert main(["run", "cube", "--tiny", "--set", "cfl=1e-300", "--no-pictures", "--out", str(tmp_path)]) != 0
    err = capsys.readouterr().err
    assert "would take 7.71e+300 steps" in err and "give --steps" in err


_QUIET_SCRIPT = """
import sys
from warpmpm.warp_setup import quiet_warp
quiet_warp(verbose=len(sys.argv) > 1)
import warp as wp
wp.get_devices()
print("done")
"""


def test_quiet_warp_hides_the_banner_and_the_driver_warning_and_verbose_shows_the_banner():
    env = dict(os.environ, PYTHONPATH=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env.pop("WARPMPM_VERBOSE", None)
    quiet = subprocess.run([sys.executable, "-c", _QUIET_SCRIPT], capture_output=True, text=True, env=env,
                           timeout=120)
    assert quiet.returncode == 0 and quiet.stdout == "done\n", quiet.stdout + quiet.stderr
    assert "Could not find or load" not in quiet.stderr and "initialized" not in quiet.stderr
    loud = subprocess.run([sys.executable, "-c", _QUIET_SCRIPT, "verbose"], capture_output=True, text=True,
                          env=env, timeout=120)
    assert loud.returncode == 0 and "Warp" in loud.stdout and "initialized" in loud.stdout


def test_the_energy_error_of_a_run_from_rest_is_given_in_energy_units():
    # a body released from rest has no initial energy: per cent of it was "+nan%"
    from warpmpm.gallery import _energy_error_text

    books = dict(kinetic=2.0, strain=1.0, removed=0.0, damped=0.0, work=3.5)
    assert _energy_error_text({**books, "initial": 0.0, "relative_error": float("nan")}) == \
        "-0.5 (energy units; the initial energy is zero)"
    assert _energy_error_text({**books, "initial": 1.0, "relative_error": -0.5}, short=True) == "-50.000%"


def test_tiny_reads_the_users_abbreviated_options_as_argparse_does(tmp_path):
    # --step (for --steps) replaced the tiny preset's --periods only when typed in full
    out = str(tmp_path / "out")
    assert main(["run", "cube", "--tiny", "--step", "2", "--out", out, "--no-pictures", "--no-progress",
                 "--device", "cpu"]) == 0
    assert json.loads((tmp_path / "out" / "cube" / "summary.json").read_text())["steps"] == 2


@pytest.mark.filterwarnings("default::warpmpm.StabilityWarning")
def test_the_solvers_warnings_are_one_line_of_the_command(tmp_path, capsys):
    # the paper's bar runs USL with the linear hat and a free end: the StabilityWarning came
    # with the gallery's source file and line, which say nothing to a command-line user
    assert main(["run", "bar", "--steps", "2", "--no-progress", "--no-pictures", "--no-vtk", "--device", "cpu",
                 "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "warpmpm: warning (StabilityWarning): scheme 'USL' with the linear hat" in err
    assert "gallery.py" not in err


def test_an_examples_option_errors_point_to_that_examples_help(capsys):
    # 'warpmpm run --help' does not list an example's own options (--material here)
    assert main(["run", "cantilever-damped"]) == 2
    assert "--material (see 'warpmpm run cantilever-damped --help')" in capsys.readouterr().err
    assert main(["run", "cube", "--bogus"]) == 2
    assert "unrecognized arguments: --bogus (see 'warpmpm run cube --help')" in capsys.readouterr().err
