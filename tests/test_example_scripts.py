"""Every script in examples/ (the documentation's gallery) runs as ``python examples/NAME.py``
with tiny options, on the CPU: a script that no longer runs fails the suite."""

import pathlib
import runpy
import sys

import pytest

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"
sys.path.insert(0, str(EXAMPLES))
from _smoke import SMOKE_ARGS  # noqa: E402

sys.path.remove(str(EXAMPLES))


def test_every_script_has_smoke_options():
    scripts = {p.name for p in EXAMPLES.glob("*.py") if not p.name.startswith("_")}
    assert scripts == set(SMOKE_ARGS)


def _run_script(name, args, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the scripts' default output folders land here
    monkeypatch.syspath_prepend(str(EXAMPLES))  # as `python examples/NAME.py` does
    monkeypatch.setattr(sys, "argv", [str(EXAMPLES / name), *args, "--device", "cpu"])
    try:
        runpy.run_path(str(EXAMPLES / name), run_name="__main__")
    except SystemExit as exc:
        assert exc.code in (0, None), f"{name} exited with {exc.code}"


@pytest.mark.parametrize("name", sorted(SMOKE_ARGS))
def test_example_script_runs(name, tmp_path, monkeypatch, capsys):
    _run_script(name, SMOKE_ARGS[name], tmp_path, monkeypatch)
    assert capsys.readouterr().out.strip() or any(tmp_path.rglob("*")), f"{name} printed and wrote nothing"


def test_column_collapse_animation(tmp_path, monkeypatch):
    # the smoke run with its off-screen animation, a few frames far apart
    from PIL import Image

    _run_script("column_collapse.py", [*SMOKE_ARGS["column_collapse.py"], "--animate", "anim", "--frame-interval", "3"],
                tmp_path, monkeypatch)
    gif, png = tmp_path / "anim" / "collapse_a0.50.gif", tmp_path / "anim" / "collapse_a0.50.png"
    with Image.open(gif) as im:
        assert im.n_frames >= 3
    with Image.open(png) as im:
        assert im.size == (960, 480)
