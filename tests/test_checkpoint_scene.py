"""A checkpoint carries its scene's description (a readable summary and its digest): loading it
into another scene is an error that says what differs; particles whose masses or volumes were
altered are refused."""

import json

import numpy as np
import pytest

import warpmpm as mpm
from materials import Hypoelastic, J2Plasticity
from warpmpm.checkpoint import load_checkpoint, save_checkpoint


def _sim(material=None, cells=(6, 5, 5), faces=None, remove=False):
    grid = mpm.Grid(cell_size=1.0, cells=cells, boundaries=faces or {"x-": "fixed"})
    body = mpm.Body(mpm.Box((0.0, 1.0, 1.0), (4.0, 3.0, 3.0)), material or Hypoelastic(E=50.0, nu=0.3), density=1.0,
                    velocity=lambda x: np.c_[0.02 * np.sin(x[:, 0]), 0 * x[:, :2]])
    config = mpm.SolverConfig(physics=mpm.PhysicsConfig(precision="float64", dt=0.02),
                              run=mpm.RunConfig(out_of_grid="remove" if remove else "error"), device="cpu")
    return mpm.Simulation(grid, [body], config)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    sim = _sim()
    sim.run(5)
    return save_checkpoint(sim, tmp_path_factory.mktemp("ckpt") / "run.npz")


def test_a_checkpoint_describes_its_scene(saved):
    with np.load(saved) as f:
        scene = json.loads(str(f["scene"]))
        digest = str(f["scene_digest"])
    assert scene["grid.cells"] == [6, 5, 5]
    assert scene["body 0 (body).material"].startswith("Hypoelastic(E=50.0")
    assert scene["physics.scheme"] == "MUSL"
    assert len(digest) == 64
    load_checkpoint(_sim(), saved)  # the same scene loads


@pytest.mark.parametrize("other,names", [
    (lambda: _sim(Hypoelastic(E=60.0, nu=0.3)), ["material", "E=60.0", "E=50.0"]),
    (lambda: _sim(J2Plasticity(E=50.0, nu=0.3, yield_stress=1.0)), ["material", "J2Plasticity"]),
    (lambda: _sim(cells=(7, 5, 5)), ["grid.cells"]),
    (lambda: _sim(faces={"x-": "roller"}), ["grid.face x-", "roller", "fixed"]),
    (lambda: _sim(remove=True), ["run.out_of_grid", "remove"]),
])
def test_a_checkpoint_of_another_scene_is_refused_naming_what_differs(saved, other, names):
    with pytest.raises(ValueError, match="does not fit this scene") as err:
        load_checkpoint(other(), saved)
    for name in names:
        assert name in str(err.value), str(err.value)


@pytest.mark.parametrize("key,index,value", [("mass", 3, 0.0), ("mass", 0, 2.5), ("volume", 7, 0.0),
                                             ("volume", 2, -1.0)])
def test_altered_particles_are_refused(saved, key, index, value):
    sim = _sim()
    with np.load(saved) as f:
        state = {k: f[k] for k in f.files}
    state[key] = state[key].copy()
    state[key][index] = value
    with pytest.raises(ValueError, match=rf"particle {index} has mass"):
        sim.load_state_dict(state)


def test_removed_particles_load_where_removal_is_on(tmp_path):
    """Mass and volume zero is how a removed particle looks: accepted with out_of_grid='remove'."""
    sim = _sim(remove=True)
    sim.run(2)
    state = sim.state_dict()
    state["mass"][4] = 0.0
    state["volume"][4] = 0.0
    _sim(remove=True).load_state_dict(state)


def test_a_neo_hookean_checkpoint_whose_internal_variables_hold_f_is_refused():
    # NeoHookean's internal variables are H = F − I; a checkpoint written when they held F
    # (its scene description has no "deformation gradient" entry) would read F = I as H = I,
    # a body stretched to twice its size: refused, naming the entry
    import hashlib

    from materials import NeoHookean

    sim = _sim(NeoHookean(E=50.0, nu=0.3))
    state = sim.state_dict()
    scene = json.loads(str(state["scene"]))
    key = "body 0 (body).deformation gradient"
    assert scene[key] == "H = F - I in internal variables 0..8"
    _sim(NeoHookean(E=50.0, nu=0.3)).load_state_dict(dict(state))  # the same scene loads
    del scene[key]
    old = json.dumps(scene, sort_keys=True)
    state["scene"], state["scene_digest"] = np.str_(old), np.str_(hashlib.sha256(old.encode()).hexdigest())
    state["internal_0"] = state["internal_0"] + np.eye(3).ravel()  # F, as it was stored
    with pytest.raises(ValueError, match="does not fit this scene") as err:
        _sim(NeoHookean(E=50.0, nu=0.3)).load_state_dict(state)
    assert "deformation gradient" in str(err.value), str(err.value)
