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
