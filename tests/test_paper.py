"""The paper's Sec. 4 claims, in 3D and float64, and the examples as smoke tests.

Every run is the paper's set-up (bar: L = 25, Δx = 1, 2 points per cell per axis, E = 100,
ρ = 1, v₀ = 0.1, Δt = 0.1Δx/c; single point: m = V = 1, E = 4π², L = 1, x₀ = 0.5,
v₀ = 0.1, Δt = 0.1L/c), run for 10 exact periods as in the paper. Runs are cached so that
each happens once per device.
"""

import functools
import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from warpmpm.report import SUMMARY_KEYS, run_scene
from warpmpm.scenes import bar_scene, single_point_scene

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@functools.cache
def bar(device, mode, scheme, cells=25, periods=10.0):
    return run_scene(bar_scene(mode=mode, scheme=scheme, cells=cells, device=device), periods,
                     dict(problem="bar", mode=mode, cells=cells, ppc=2))


@functools.cache
def point(device, scheme, periods=10.0):
    return run_scene(single_point_scene(scheme=scheme, device=device), periods, dict(problem="single_point"))


def last_period_mean_ratio(run):
    return run.summary["energy_last_period_ratio"]


# -- Sec. 4.2, mode 1 (Figs. 5-7) ------------------------------------------------------------

def test_mode1_periods_exact_and_schemes_agree(device):
    usf, usl = bar(device, 1, "USF").summary, bar(device, 1, "USL").summary
    for s in (usf, usl):
        assert abs(s["period_ratio"] - 1) < 0.01, s["period_ratio"]
        assert abs(s["energy_ratio"] - 1) < 0.01, s["energy_ratio"]
    # "all centre-of-mass velocities overlie one another" (Fig. 5)
    assert abs(usf["period"] - usl["period"]) / usf["period_exact"] < 1e-3


# -- Sec. 4.2, mode 5 (Figs. 8-10) -----------------------------------------------------------

@pytest.mark.parametrize("scheme", ["USF", "USL"])
def test_mode5_period_about_5_percent_long(device, scheme):
    r = bar(device, 5, scheme).summary["period_ratio"]
    assert 1.03 < r < 1.07, r


def test_mode5_usl_dissipative_usf_conservative_on_average(device):
    assert bar(device, 5, "USL").summary["energy_ratio"] < 0.95
    assert abs(last_period_mean_ratio(bar(device, 5, "USF")) - 1) < 0.03


# -- Sec. 4.2, mode 10 (Figs. 11-13) ---------------------------------------------------------

@pytest.mark.parametrize("scheme", ["USF", "USL"])
def test_mode10_period_about_20_percent_long(device, scheme):
    r = bar(device, 10, scheme).summary["period_ratio"]
    assert 1.15 < r < 1.25, r


def test_mode10_usl_more_dissipative_usf_conservative_on_average(device):
    assert bar(device, 10, "USL").summary["energy_ratio"] < bar(device, 5, "USL").summary["energy_ratio"]
    assert abs(last_period_mean_ratio(bar(device, 10, "USF")) - 1) < 0.05


# -- Sec. 4.2, resolution ---------------------------------------------------------------------

@pytest.mark.parametrize("scheme", ["USF", "USL"])
def test_mode5_period_error_falls_with_resolution(device, scheme):
    """Doubling the cells along the bar (same ppc, Δt = 0.1Δx/c) reduces the period error —
    by about 4 (second order in Δx: 4.4% -> 1.1%); asserted: by more than 3."""
    coarse = bar(device, 5, scheme).summary["period_ratio"] - 1
    fine = bar(device, 5, scheme, cells=50).summary["period_ratio"] - 1
    assert 0 < fine < coarse / 3, (coarse, fine)


# -- Sec. 4.1 (Figs. 2-4) ---------------------------------------------------------------------

@pytest.mark.parametrize("scheme", ["USF", "USL"])
def test_single_point_period(device, scheme):
    assert abs(point(device, scheme).summary["period_ratio"] - 1) < 0.01


def test_single_point_usl_dissipative_usf_conservative_on_average(device):
    assert point(device, "USL").summary["energy_ratio"] < 0.05  # "strongly dissipative"
    assert abs(last_period_mean_ratio(point(device, "USF")) - 1) < 0.01


def test_single_point_error_signs(device):
    """Fig. 4 and Eqs. 61-62: the interpolation error is dissipative (≥ 0) every step; the
    algorithm error summed over each period is ≤ 0 for USF (supplying energy) and ≥ 0 for
    USL; for USL both tend to the same asymptote, so the total error is about twice the
    interpolation error (here within 2%)."""
    for scheme, sign in (("USF", -1), ("USL", +1)):
        run = point(device, scheme)
        t = run.terms
        e0 = run.ledger.energy_initial
        assert np.min(t["interpolation"]) >= -1e-12 * e0
        n = len(t["time"])
        per = int(n // 10)
        alg = np.add.reduceat(t["algorithm"][: 10 * per], np.arange(0, 10 * per, per))
        assert np.all(sign * alg > 0), (scheme, alg)
    t = point(device, "USL").terms
    ratio = -t["cum_error"][-1] / (2 * t["cum_interpolation"][-1])
    assert abs(ratio - 1) < 0.02, ratio


def test_energy_plus_errors_is_the_initial_energy(device):
    """The dashed line of Figs. 4/7/10/13: total energy + interpolation + algorithm error
    (− external work) stays at the initial energy (Eqs. 16-17), to round-off."""
    for run in (point(device, "USF"), point(device, "USL"), bar(device, 5, "USF"), bar(device, 5, "USL")):
        t = run.terms
        e0 = run.ledger.energy_initial
        line = t["total"] + t["cum_interpolation"] + t["cum_algorithm"] - t["cum_work"]
        assert np.max(np.abs(line - e0)) < 1e-10 * e0


@pytest.mark.slow
@pytest.mark.parametrize("scheme", ["USF", "USL"])
def test_mode5_period_error_second_order(device, scheme):
    """25, 50, 100 cells: the observed order of the period error is about 2."""
    err = [bar(device, 5, scheme, cells=c).summary["period_ratio"] - 1 for c in (25, 50, 100)]
    orders = np.log2(np.array(err[:-1]) / np.array(err[1:]))
    assert np.all((orders > 1.6) & (orders < 2.4)), (err, orders)


# -- the examples as smoke tests ----------------------------------------------------------------

def load_example(name, monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def check_outputs(out, schemes, csv=True):
    for fig in ("velocity.png", "energy.png", "errors.png"):
        p = out / fig
        assert p.is_file() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", p
    summaries = []
    for scheme in schemes:
        s = json.loads((out / scheme / "summary.json").read_text())
        missing = set(SUMMARY_KEYS) - set(s)
        assert not missing, missing
        assert s["scheme"] == scheme
        for k in SUMMARY_KEYS:
            if k not in ("scheme", "device", "precision", "mode"):
                assert isinstance(s[k], (int, float)) and math.isfinite(s[k]), (k, s[k])
        ledger = out / scheme / "ledger.csv"
        if csv:
            lines = ledger.read_text().splitlines()
            assert len(lines) == s["steps"] + 1 and lines[0].startswith("step,time,")
        else:
            assert not ledger.exists()
        summaries.append(s)
    return summaries


def test_bar_example(device, tmp_path, monkeypatch, capsys):
    mod = load_example("bar_vibration", monkeypatch)
    out = tmp_path / "bar"
    argv = ["--mode", "2", "--cells", "8", "--ppc", "1", "--periods", "2.5", "--scheme", "usf", "usl", "musl",
            "--device", device, "--out", str(out)]
    assert mod.main(argv) == 0
    for s in check_outputs(out, ["USF", "USL", "MUSL"]):
        assert (s["mode"], s["cells"], s["ppc"], s["particles"], s["device"]) == (2, 8, 1, 8, device)
        assert s["precision"] == "float64" and math.isclose(s["dt"], 0.1 * (25 / 8) / 10)
        assert abs(s["period_ratio"] - 1) < 0.1
    assert "MUSL" in capsys.readouterr().out


def test_single_point_example(device, tmp_path, monkeypatch):
    mod = load_example("single_point", monkeypatch)
    out = tmp_path / "sp"
    assert mod.main(["--periods", "3", "--dt-fraction", "0.2", "--precision", "float32", "--no-csv",
                     "--device", device, "--out", str(out)]) == 0
    for s in check_outputs(out, ["USF", "USL"], csv=False):
        assert s["precision"] == "float32" and s["mode"] is None and s["cells"] == 1
        assert math.isclose(s["dt"], 0.2 / (2 * math.pi), rel_tol=1e-12)
        assert abs(s["period_ratio"] - 1) < 0.02


def test_matrix_script(device, tmp_path, monkeypatch, capsys):
    mod = load_example("paper_matrix", monkeypatch)
    out = tmp_path / "m"
    assert mod.main(["--scheme", "usf", "--periods", "2", "--no-csv", "--no-resolution", "--device", device,
                     "--out", str(out)]) == 0
    rows = json.loads((out / "matrix.json").read_text())
    assert [r["case"] for r in rows] == ["single_point", "bar_mode1", "bar_mode5", "bar_mode10"]
    table = (out / "matrix.md").read_text()
    assert table.count("\n") == 2 + len(rows) and "bar mode 10" in table
    assert table.splitlines()[0] in capsys.readouterr().out


def test_example_rejects_unknown_scheme(monkeypatch, capsys):
    mod = load_example("bar_vibration", monkeypatch)
    with pytest.raises(SystemExit):
        mod.main(["--scheme", "usx"])
    err = capsys.readouterr().err
    assert "unknown scheme 'usx'" in err and "USF" in err


def test_example_reports_an_unstable_time_step(monkeypatch, capsys):
    mod = load_example("bar_vibration", monkeypatch)
    assert mod.main(["--dt-fraction", "1.0", "--device", "cpu", "--scheme", "usf"]) == 2
    assert "exceeds the stable limit" in capsys.readouterr().err
