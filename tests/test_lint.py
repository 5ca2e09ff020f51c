"""``ruff check`` with the project's rule set (pyproject.toml: pyflakes and syntax errors)
finds nothing: an unused import or an undefined name fails the suite."""

import pathlib
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _ruff():
    try:
        import ruff  # noqa: F401  (the PyPI package ships the binary and finds it)

        return [sys.executable, "-m", "ruff"]
    except ImportError:
        exe = shutil.which("ruff")
        return [exe] if exe else None


def test_ruff_check_finds_nothing():
    cmd = _ruff()
    if cmd is None:
        pytest.skip("ruff is not installed: pip install -e '.[dev]'")
    r = subprocess.run([*cmd, "check", "--no-cache", "--output-format", "concise", "."], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"ruff check found problems:\n{r.stdout}{r.stderr}"


def test_the_package_repeats_no_run_of_six_lines():
    # a run of lines written twice is logic that two places keep in step by hand: share it
    exe = shutil.which("duplicates")
    if exe is None:
        pytest.skip("the duplicates tool is not installed")
    r = subprocess.run([exe, "--min-lines", "6", "--seconds", "120"], cwd=ROOT / "warpmpm", capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.startswith("no duplicates"), f"repeated runs of lines:\n{r.stdout}"
    assert "incomplete" not in r.stdout, r.stdout
