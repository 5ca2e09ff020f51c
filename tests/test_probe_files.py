"""Adversarial probes of the files warpmpm reads and writes: checkpoints that are damaged,
foreign or tampered with must be a ValueError naming the file and what is wrong (never an
unpickling, never a raw zipfile or numpy error), and the JSON warpmpm writes must be strict
JSON (no bare NaN)."""

import json
import os
import pickle
import re

import numpy as np
import pytest

import warpmpm as mpm
from materials import Hypoelastic
from warpmpm.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint
from warpmpm.report import json_ready, write_json


def tiny_sim():
    grid = mpm.Grid(cell_size=1.0, cells=(4, 4, 4))
    body = mpm.Body(mpm.Box((1, 1, 1), (3, 3, 3)), Hypoelastic(E=1.0, nu=0.2), density=1.0)
    return mpm.Simulation(grid, [body], mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64"), device="cpu"))


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A real checkpoint after 3 steps, and its arrays."""
    path = str(tmp_path_factory.mktemp("ck") / "good.npz")
    save_checkpoint(tiny_sim().run(3), path, options={"example": "probe", "scene": {"cells": 4}})
    with np.load(path) as f:
        return path, {k: f[k] for k in f.files}


def _write(path, data: bytes):
    with open(path, "wb") as f:
        f.write(data)
    return str(path)


def _tampered(tmp_path, state, **changes):
    path = str(tmp_path / "tampered.npz")
    np.savez(path, **{**state, **changes})
    return path


# (id, make(tmp_path, good) -> path, pattern of what is wrong)
DAMAGED = [
    ("empty file", lambda d, g: _write(d / "e.npz", b""), r"empty"),
    ("random bytes", lambda d, g: _write(d / "r.npz", bytes(range(256)) * 3), r"not an \.npz archive"),
    ("text", lambda d, g: _write(d / "t.npz", b"steps = 3\n"), r"not an \.npz archive"),
    ("truncated", lambda d, g: _write(d / "tr.npz", open(g[0], "rb").read()[:300]), r"damaged|truncated"),
    ("corrupted in the middle", lambda d, g: _write(d / "c.npz", _corrupt(open(g[0], "rb").read())),
     r"damaged"),
    ("a .npy array", lambda d, g: (np.save(d / "a.npy", np.ones(3)), str(d / "a.npy"))[1], r"single numpy array"),
    ("a pickle", lambda d, g: _write(d / "p.pkl", pickle.dumps({"steps": 3})), r"pickle, which is never loaded"),
    ("an npz with object arrays", lambda d, g: _obj_npz(d), r"pickled Python objects"),
    ("an npz of something else", lambda d, g: (np.savez(d / "o.npz", a=np.ones(3)), str(d / "o.npz"))[1],
     r"no format_version"),
    ("a folder", lambda d, g: (os.makedirs(d / "dir.npz", exist_ok=True), str(d / "dir.npz"))[1], r"folder"),
    ("another format version", lambda d, g: _tampered(d, g[1], format_version=np.int64(99)), r"format 99"),
    ("no steps", lambda d, g: _tampered_without(d, g[1], "steps"), r"lacks the entry 'steps'"),
    ("negative step count", lambda d, g: _tampered(d, g[1], steps=np.int64(-5)), r"step count is -5"),
    ("parity 7", lambda d, g: _tampered(d, g[1], parity=np.int64(7)), r"parity .* is 7"),
    ("fractional steps", lambda d, g: _tampered(d, g[1], steps=np.float64(2.5)), r"'steps' must be one integer"),
    ("NaN positions", lambda d, g: _tampered(d, g[1], x0=np.full_like(g[1]["x0"], np.nan)), r"'x0' holds \d+ NaN"),
    ("negative masses", lambda d, g: _tampered(d, g[1], mass=-g[1]["mass"]), r"'mass' holds negative"),
    ("negative volumes", lambda d, g: _tampered(d, g[1], volume=-g[1]["volume"]), r"'volume' holds negative"),
    ("velocities as text", lambda d, g: _tampered(d, g[1], v=np.array(["fast"] * 3)), r"'v' has dtype"),
    ("options not JSON", lambda d, g: _tampered(d, g[1], run_options=np.str_("{nope")), r"not valid JSON"),
    ("a damaged array header", lambda d, g: _write(d / "h.npz", _damaged_header(open(g[0], "rb").read())),
     r"header of one of its arrays is damaged"),
    ("damaged member flags: strong encryption",
     lambda d, g: _write(d / "f6.npz", _member_flags(open(g[0], "rb").read(), 0x40)), r"damaged"),
    ("damaged member flags: encrypted",
     lambda d, g: _write(d / "f0.npz", _member_flags(open(g[0], "rb").read(), 0x01)), r"damaged"),
]


def _corrupt(data: bytes) -> bytes:
    # flip 64 bytes in the middle: zeroing them could leave bytes that were zero already as they were
    b = bytearray(data)
    mid = len(b) // 2
    b[mid:mid + 64] = bytes(x ^ 0xFF for x in b[mid:mid + 64])
    return bytes(b)


def _damaged_header(data: bytes) -> bytes:
    # the closing brace of the header after the stresses turned to a space: its dict never closes, and
    # numpy's tokenizer of the header stops with tokenize.TokenError (a small member is read
    # whole, and its CRC fails first)
    start = data.index(b"{'descr'", data.index(b"stress.npy"))
    end = data.index(b"}", start)
    return data[:end] + b" " + data[end + 1:]


def _member_flags(data: bytes, bits: int) -> bytes:
    # general-purpose flag bits set in the first member's central-directory entry: zipfile takes
    # them for encryption or patched data (NotImplementedError, RuntimeError)
    b = bytearray(data)
    b[data.index(b"PK\x01\x02") + 8] |= bits
    return bytes(b)


def _obj_npz(d):
    path = str(d / "obj.npz")
    np.savez(path, format_version=np.int64(1), x=np.array([{"a": 1}], dtype=object))
    return path


def _tampered_without(d, state, key):
    path = str(d / "without.npz")
    np.savez(path, **{k: v for k, v in state.items() if k != key})
    return path


@pytest.mark.parametrize("make, pattern", [c[1:] for c in DAMAGED], ids=[c[0] for c in DAMAGED])
def test_damaged_checkpoint_is_a_value_error_naming_the_file(tmp_path, good, make, pattern):
    path = make(tmp_path, good)
    with pytest.raises(ValueError) as err:
        read_checkpoint(path)
    assert err.type is ValueError
    message = str(err.value)
    assert repr(os.fspath(path)) in message, f"the message does not name the file: {message}"
    assert re.search(pattern, message), f"the message does not say what is wrong: {message}"


@pytest.mark.parametrize("make, pattern", [c[1:] for c in DAMAGED[:8]], ids=[c[0] for c in DAMAGED[:8]])
def test_load_checkpoint_refuses_it_before_touching_the_simulation(tmp_path, good, make, pattern):
    sim = tiny_sim()
    with pytest.raises(ValueError, match=pattern):
        load_checkpoint(sim, make(tmp_path, good))
    assert sim.steps == 0


def test_the_name_given_to_save_checkpoint_loads_it(tmp_path):
    """save_checkpoint adds .npz to a name without it; that same name reads and loads the file
    (it was 'no checkpoint at', so --checkpoint run and --resume run did not meet)."""
    sim = tiny_sim().run(2)
    assert save_checkpoint(sim, tmp_path / "run") == str(tmp_path / "run.npz")
    state, _ = read_checkpoint(tmp_path / "run")
    assert int(state["steps"]) == 2
    assert load_checkpoint(tiny_sim(), str(tmp_path / "run")).steps == 2


def test_missing_checkpoint_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"no checkpoint at .*none\.npz"):
        read_checkpoint(tmp_path / "none.npz")


@pytest.mark.parametrize("path", [None, 3, ["a.npz"]], ids=["None", "int", "list"])
def test_checkpoint_path_of_another_type(path):
    with pytest.raises(TypeError, match=r"checkpoint path must be a file path"):
        read_checkpoint(path)


def test_good_checkpoint_round_trips_with_its_options(good):
    state, options = read_checkpoint(good[0])
    assert options == {"example": "probe", "scene": {"cells": 4}}
    assert "format_version" not in state and int(state["steps"]) == 3
    sim = load_checkpoint(tiny_sim(), good[0])
    assert sim.steps == 3


def test_saving_under_a_file_is_an_os_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OSError):
        save_checkpoint(tiny_sim(), blocker / "ck.npz")


# -- JSON --------------------------------------------------------------------------------------


def _strict(text):
    def refuse(name):
        raise AssertionError(f"bare {name} in the JSON")

    return json.loads(text, parse_constant=refuse)


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf"), np.float32("nan"), np.float64("inf")],
                         ids=["nan", "inf", "-inf", "float32 nan", "float64 inf"])
def test_unmeasurable_figures_are_null_with_a_reason(tmp_path, value):
    path = write_json(tmp_path / "s.json", {"period": value, "frequency_error": value, "steps": np.int64(3),
                                            "series": [1.0, value], "nested": {"amplitude_ratio": value}})
    data = _strict(open(path).read())
    assert data["period"] is None and "zero" in data["period_reason"]
    assert data["frequency_error"] is None and data["frequency_error_reason"]
    assert data["steps"] == 3 and data["series"] == [1.0, None]
    assert data["nested"]["amplitude_ratio"] is None and "peaks" in data["nested"]["amplitude_ratio_reason"]


def test_unknown_unmeasurable_figure_gets_a_generic_reason():
    out = json_ready({"whatever": float("nan")})
    assert out["whatever"] is None and "not measurable" in out["whatever_reason"]


def test_finite_figures_are_left_alone():
    numbers = {"a": 1.5, "b": "text", "c": None, "d": [1, 2], "e": True}
    assert json_ready(numbers) == numbers
