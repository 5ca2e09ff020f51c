"""Prescribed velocities where grid faces meet: one value per component on the nodes two faces
share, or a clear error at set-up."""

import numpy as np
import pytest

import warpmpm as mpm
from materials import Hypoelastic


def _sim(boundaries, shape_function="linear", precision="float64"):
    grid = mpm.Grid(cell_size=0.5, cells=(4, 4, 4), boundaries=boundaries)
    body = mpm.Body(mpm.Box((0.5, 0.5, 0.5), (1.5, 1.5, 1.5)), Hypoelastic(E=100.0), density=1.0)
    cfg = mpm.SolverConfig(physics=mpm.PhysicsConfig(cfl=0.3, precision=precision, shape_function=shape_function),
                           device="cpu")
    return mpm.Simulation(grid, [body], cfg)


@pytest.mark.parametrize("faces,first,second,axis,va,vb,nodes", [
    # a fixed face moving along x beside a fixed face at rest: their edge, v_x 0.1 against 0
    ({"x-": mpm.BoundaryCondition("fixed", (0.1, 0.0, 0.0)), "y-": "fixed"}, "x-", "y-", "x", 0.1, 0.0, 5),
    # a roller's normal velocity against the fixed face beside it (listed first, in FACES order)
    ({"y+": mpm.BoundaryCondition("roller", 0.2), "x+": "fixed"}, "x+", "y+", "y", 0.0, 0.2, 5),
    # three fixed faces, one moving along z: the error names the pair of the first node in conflict, the
    # corner of the three, where y- (after x-, agreeing with it) prescribed v_z last; their edge has 5 nodes
    ({"x-": "fixed", "y-": "fixed", "z+": mpm.BoundaryCondition("fixed", (0.0, 0.0, -0.3))}, "y-", "z+", "z", 0.0, -0.3, 5),
])
def test_conflicting_components_on_a_shared_edge_are_refused_naming_both_faces(faces, first, second, axis, va, vb,
                                                                             nodes):
    with pytest.raises(ValueError) as err:
        _sim(faces)
    message = str(err.value)
    assert message.startswith(f"face {first!r} and face {second!r} prescribe different values of the velocity "
                              f"component v_{axis} on the {nodes} nodes they share"), message
    assert f"v_{axis} = {va!r} on face {first!r}, {vb!r} on face {second!r};" in message, message
    assert "make the two agree" in message and f"leave v_{axis} free on one of them" in message


def test_agreeing_components_where_faces_meet_are_kept():
    moving = (0.1, 0.0, 0.0)
    faces = {"x-": mpm.BoundaryCondition("fixed", moving), "z-": mpm.BoundaryCondition("fixed", moving),
             "y-": "roller", "y+": "roller", "x+": mpm.BoundaryCondition("roller", 0.1)}
    sim = _sim(faces)
    mask, vel = sim.model.constraints
    # the edge x- ∩ z- keeps the common (0.1, 0, 0); x+ ∩ z- has v_x = 0.1 from both, v_y, v_z from z-
    assert np.all(mask[0, :, 0] == 7) and np.all(vel[0, :, 0] == moving)
    assert np.all(mask[-1, :, 0] == 7) and np.all(vel[-1, :, 0] == moving)
    # a roller beside a fixed face: the fixed face's v_y = 0 agrees with the roller's
    assert np.all(mask[0, 0, :] == 7) and np.all(vel[0, 0, :, 1] == 0.0)
    sim.run(3)
    assert np.all(np.isfinite(sim.particles()["x"]))


@pytest.mark.parametrize("faces", [
    {"x-": "fixed", "y-": "roller", "y+": "roller", "z-": "roller", "z+": "roller"},  # the bar's faces
    {"x-": "fixed", "x+": "fixed", "y-": "fixed", "y+": "fixed", "z-": "fixed", "z+": "fixed"},
    {"x-": "periodic", "x+": "periodic", "z-": "fixed", "y-": "roller"},
])
def test_faces_at_rest_combine_freely(faces):
    assert _sim(faces).model.constraints is not None


def test_a_moving_roller_beside_a_fixed_face_needs_the_same_normal_velocity_on_it():
    ok = {"x-": mpm.BoundaryCondition("fixed", (0.0, 0.0, 0.25)), "z+": mpm.BoundaryCondition("roller", 0.25)}
    mask, vel = _sim(ok).model.constraints
    assert np.all(vel[0, :, -1, 2] == 0.25)
    with pytest.raises(ValueError, match=r"face 'x-' and face 'z\+' .* v_z = 0\.0 on face 'x-', 0\.25 on face 'z\+'"):
        _sim({"x-": "fixed", "z+": mpm.BoundaryCondition("roller", 0.25)})


def test_values_equal_in_the_run_s_precision_agree():
    # 0.1 + 0.2 and 0.3 differ in float64 but not in float32, where the kernels impose them
    faces = {"x-": mpm.BoundaryCondition("fixed", (0.0, 0.0, 0.1 + 0.2)), "y-": mpm.BoundaryCondition("fixed", (0.0, 0.0, 0.3))}
    assert _sim(faces, precision="float32").model.constraints is not None
    with pytest.raises(ValueError, match=r"v_z = 0\.30000000000000004 on face 'x-', 0\.3 on face 'y-'"):
        _sim(faces, precision="float64")
