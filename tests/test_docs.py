"""The documentation: the API page documents the package's exported names only, every
figure a page shows exists, the README's test command is the one CI runs, and the site
(API reference from the docstrings included) builds with warnings as errors."""

import importlib.util
import pathlib
import re
import subprocess
import sys

import pytest

import materials
import warpmpm

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def test_api_reference_names_only_exported_objects():
    names = re.findall(r"\.\. auto\w+:: ([\w.]+)", (DOCS / "api.md").read_text())
    assert names
    for name in names:
        package, _, attr = name.partition(".")
        module = {"warpmpm": warpmpm, "materials": materials}[package]
        assert "." not in attr and attr in module.__all__, name


def test_api_reference_documents_every_exported_object():
    text = (DOCS / "api.md").read_text()
    # an autodoc entry, or a name the page describes in its text (`warpmpm.SCHEMES`)
    documented = set(re.findall(r"\.\. auto\w+:: ([\w.]+)", text)) | set(re.findall(r"`((?:warpmpm|materials)\.\w+)`", text))
    for package, module in (("warpmpm", warpmpm), ("materials", materials)):
        missing = [n for n in module.__all__ if f"{package}.{n}" not in documented]
        assert not missing, f"docs/api.md does not document {package}: {missing}"


def test_every_page_and_figure_the_docs_name_exists():
    for page in [*DOCS.glob("*.md"), ROOT / "README.md"]:
        text = page.read_text()
        for target in re.findall(r"\]\(([^)#\s]+)\)", text):
            if "://" in target:
                continue
            assert (page.parent / target).exists(), f"{page.name}: {target}"


def test_readme_test_command_is_the_one_ci_runs():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    install, test = re.search(r"```bash\n(python3 -m pip install [^&]+?) &&.*\n(python3 -m pytest[^#\n]*?)\s+#",
                              readme).groups()
    assert install.strip() in ci and test.strip() in ci


def test_docs_build_with_warnings_as_errors(tmp_path):
    # CI runs the README's test command only, so the docs build is a test: a docstring that
    # breaks the API reference fails the suite
    missing = [m for m in ("sphinx", "furo", "myst_parser") if importlib.util.find_spec(m) is None]
    if missing:
        pytest.skip(f"the docs build needs {', '.join(missing)}: pip install -e '.[dev]' (or '.[docs]')")
    r = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(DOCS),
                        str(tmp_path / "html")], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert r.returncode == 0, f"sphinx -W failed:\n{r.stderr[-6000:]}"
    assert (tmp_path / "html" / "api.html").exists()
