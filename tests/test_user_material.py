"""A user-defined material (examples/user_material.py, outside warpmpm/ and materials/) runs in
a simulation: its Kelvin-Voigt bar decays at the analytic rate γ = η_L β²/(2ρ)."""

import importlib.util
import pathlib

import pytest

EXAMPLE = pathlib.Path(__file__).resolve().parents[1] / "examples" / "user_material.py"


def load_example():
    spec = importlib.util.spec_from_file_location("user_material_example", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_user_material_bar_decays_at_kelvin_voigt_rate(device):
    ex = load_example()
    r = ex.main(["--periods", "2", "--device", device])
    assert r["tangent_error"] < 1e-6
    assert abs(r["gamma_measured"] / r["gamma_exact"] - 1) < 5e-3, r
    assert r["dissipation_min"] >= 0
    assert r["dissipated"] > 0.3 * r["energy_initial"]
    assert abs(r["cum_error"]) < 1e-2 * r["dissipated"]


def test_user_material_checks_its_parameters():
    ex = load_example()
    with pytest.raises(ValueError, match="eta must be >= 0"):
        ex.KelvinVoigt(E=1.0, eta=-1.0)
    with pytest.raises(ValueError, match="stability limit"):
        ex.run_bar(eta=100.0, device="cpu")
