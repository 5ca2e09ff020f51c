"""warpmpm.config: the configuration split into physics, run and perf parts, with the old flat
keywords still accepted (one DeprecationWarning per call naming the new place)."""

import dataclasses
import pathlib
import re
import warnings

import numpy as np
import pytest

from warpmpm.config import PerfConfig, PhysicsConfig, RunConfig, SolverConfig

# Today's flat SolverConfig defaults (warpmpm/solver.py), less the removed block_dim.
OLD_DEFAULTS = dict(
    scheme="MUSL", dt=None, cfl=0.5, precision="float32", device=None, energy=False, update_volume=True,
    gravity=(0.0, 0.0, 0.0), shape_function="linear", transfer="FLIP", flip_fraction=None,
    mass_tolerance=1e-10, ledger_chunk=4096, ledger_buckets=None, cuda_graph=True, adaptive_dt=False,
    out_of_grid="error", check_interval=1000, sort_interval=None, strain_increment_limit=0.5,
    last_good=None, particle_error=False, fuse=True, scatter=None, packed_grid=None,
)

PART_OF = {
    **{k: ("physics", PhysicsConfig) for k in ("scheme", "dt", "cfl", "adaptive_dt", "precision", "gravity",
                                              "shape_function", "transfer", "flip_fraction", "update_volume",
                                              "mass_tolerance")},
    **{k: ("run", RunConfig) for k in ("energy", "particle_error", "ledger_chunk", "check_interval",
                                      "out_of_grid", "strain_increment_limit", "last_good")},
    **{k: ("perf", PerfConfig) for k in ("sort_interval", "cuda_graph", "fuse", "scatter", "packed_grid",
                                        "ledger_buckets")},
}

# A value other than the default for every flat field, and the value stored.
NON_DEFAULT = {
    "scheme": ("musl", "MUSL"), "dt": (1e-4, 1e-4), "cfl": (0.25, 0.25), "adaptive_dt": (True, True),
    "precision": ("float64", "float64"), "gravity": ([0, 0, -9.81], (0.0, 0.0, -9.81)),
    "shape_function": ("Quadratic", "quadratic"), "transfer": ("apic", "APIC"), "flip_fraction": (0.9, 0.9),
    "update_volume": (False, False), "mass_tolerance": (1e-6, 1e-6),
    "energy": (True, True), "particle_error": (True, True), "ledger_chunk": (16, 16),
    "check_interval": (7, 7), "out_of_grid": ("remove", "remove"), "strain_increment_limit": (None, None),
    "last_good": (pathlib.Path("x.npz"), "x.npz"),
    "sort_interval": (0, 0), "cuda_graph": (False, False), "fuse": (False, False), "scatter": ("warp", "warp"),
    "packed_grid": (False, False), "ledger_buckets": (8, 8),
}
# Fields that need a companion to be valid on their own.
COMPANION = {"particle_error": {"energy": True}}


# Fields added since the split, which never had a flat keyword of their own.
NEW_FIELDS = {"fuse_steps": ("perf", PerfConfig), "deterministic": ("perf", PerfConfig), "cpu_fma": ("perf", PerfConfig),
              "min_volume_ratio": ("run", RunConfig)}


def test_parts_cover_the_old_fields():
    fields = {f.name for cls in (PhysicsConfig, RunConfig, PerfConfig) for f in dataclasses.fields(cls)}
    assert fields == set(PART_OF) | set(NEW_FIELDS)
    assert set(PART_OF) == set(OLD_DEFAULTS) - {"device"}
    for name, (part, cls) in NEW_FIELDS.items():
        assert name in {f.name for f in dataclasses.fields(cls)}, (name, part)
    assert [f.name for f in dataclasses.fields(SolverConfig)] == ["physics", "run", "perf", "device"]


def test_defaults_equal_todays():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cfg = SolverConfig()
    for name, value in OLD_DEFAULTS.items():
        assert getattr(cfg, name) == value, name
    assert cfg.alpha == 1.0 and cfg.transfer_kind == "flip"
    assert cfg == SolverConfig(PhysicsConfig(), RunConfig(), PerfConfig(), None)


def test_new_style_does_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cfg = SolverConfig(physics=PhysicsConfig(scheme="MUSL", cfl=0.3, transfer="PIC"),
                           run=RunConfig(energy=True, check_interval=10),
                           perf=PerfConfig(sort_interval=0, scatter="atomic"), device="cpu")
        # reading every old flat name through the configuration does not warn either
        read = {name: getattr(cfg, name) for name in OLD_DEFAULTS}
        alpha, kind = cfg.alpha, cfg.transfer_kind
    assert read["scheme"] == "MUSL" and read["cfl"] == 0.3 and read["energy"] is True
    assert read["check_interval"] == 10 and read["sort_interval"] == 0 and read["device"] == "cpu"
    assert alpha == 0.0 and kind == "pic"


@pytest.mark.parametrize("name", sorted(PART_OF))
def test_flat_keyword_routes_and_warns_once(name):
    part, cls = PART_OF[name]
    given, stored = NON_DEFAULT[name]
    extra = COMPANION.get(name, {})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cfg = SolverConfig(**{name: given}, **extra)
    dep = [w for w in caught if issubclass(w.category, DeprecationWarning)]
    assert len(dep) == 1, [str(w.message) for w in caught]
    message = str(dep[0].message)
    assert f"{name}=..." in message and f"{part}={cls.__name__}(" in message, message
    assert dep[0].filename == __file__  # the warning points at the caller
    assert getattr(getattr(cfg, part), name) == stored
    assert getattr(cfg, name) == stored
    for other, other_cls in (("physics", PhysicsConfig), ("run", RunConfig), ("perf", PerfConfig)):
        if other != part and not any(PART_OF[k][0] == other for k in extra):
            assert getattr(cfg, other) == other_cls()


def test_flat_keywords_warn_once_grouped_by_part():
    with pytest.warns(DeprecationWarning, match=re.escape(
            "SolverConfig(scheme=..., cfl=...) is deprecated: pass physics=PhysicsConfig(scheme=..., cfl=...)")):
        a = SolverConfig(scheme="MUSL", cfl=0.3)
    assert a == SolverConfig(physics=PhysicsConfig(scheme="MUSL", cfl=0.3))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        b = SolverConfig(scheme="MUSL", energy=True, sort_interval=0, device="cpu")
    assert len(caught) == 1
    message = str(caught[0].message)
    for piece in ("physics=PhysicsConfig(scheme=...)", "run=RunConfig(energy=...)",
                  "perf=PerfConfig(sort_interval=...)"):
        assert piece in message
    assert "device" not in message  # device stays first-class
    assert b == SolverConfig(PhysicsConfig(scheme="MUSL"), RunConfig(energy=True), PerfConfig(sort_interval=0), "cpu")


def test_flat_keyword_applies_to_the_given_part():
    with pytest.warns(DeprecationWarning, match=re.escape("physics=dataclasses.replace(physics, cfl=...)")):
        cfg = SolverConfig(physics=PhysicsConfig(scheme="USF"), cfl=0.2)
    assert cfg.physics == PhysicsConfig(scheme="USF", cfl=0.2)


def test_replace_on_both_styles():
    new = SolverConfig(physics=PhysicsConfig(scheme="MUSL"), run=RunConfig(energy=True), device="cpu")
    with pytest.warns(DeprecationWarning) as record:
        old = SolverConfig(scheme="MUSL", energy=True, device="cpu")
    assert len(record) == 1
    assert old == new
    for cfg in (new, old):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            r = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, check_interval=5), device=None)
        assert r.check_interval == 5 and r.scheme == "MUSL" and r.energy and r.device is None
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            r2 = dataclasses.replace(cfg, check_interval=5)
        assert len(caught) == 1 and issubclass(caught[0].category, DeprecationWarning)
        assert "run=dataclasses.replace(run, check_interval=...)" in str(caught[0].message)
        assert caught[0].filename == __file__  # not dataclasses.py
        assert r2 == dataclasses.replace(r, device="cpu")
    # the old code's pattern: a flat keyword over another config's fields
    with pytest.warns(DeprecationWarning, match=r"perf=dataclasses\.replace\(perf, fuse=\.\.\.\)"):
        f = SolverConfig(**{**new.__dict__, "fuse": False})
    assert f.fuse is False and f.scheme == "MUSL" and f.energy


def test_equality_hash_repr():
    a = SolverConfig(physics=PhysicsConfig(scheme="musl", gravity=[0, 0, -1]), device="cpu")
    b = SolverConfig(physics=PhysicsConfig(scheme="MUSL", gravity=(0.0, 0.0, -1.0)), device="cpu")
    c = SolverConfig(physics=PhysicsConfig(scheme="USL", gravity=(0.0, 0.0, -1.0)), device="cpu")
    assert a == b and hash(a) == hash(b) and a != c
    assert len({a, b, c}) == 2
    assert repr(a) == repr(b) and "PhysicsConfig(scheme='MUSL'" in repr(a) and "device='cpu'" in repr(a)
    assert eval(repr(a), {"SolverConfig": SolverConfig, "PhysicsConfig": PhysicsConfig,
                          "RunConfig": RunConfig, "PerfConfig": PerfConfig}) == a
    for part in (PhysicsConfig(), RunConfig(), PerfConfig()):
        assert hash(part) == hash(dataclasses.replace(part))


def test_frozen():
    cfg = SolverConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.physics = PhysicsConfig()
    with pytest.raises((dataclasses.FrozenInstanceError, AttributeError)):
        cfg.scheme = "MUSL"
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.physics.cfl = 0.1


def test_unknown_keyword():
    with pytest.raises(TypeError, match=r"unexpected keyword argument 'sheme'.*did you mean 'scheme'.*physics"):
        SolverConfig(sheme="MUSL")
    with pytest.raises(TypeError, match=r"'xyz'"):
        SolverConfig(xyz=1)
    with pytest.raises(TypeError):  # alpha is derived, not a field
        SolverConfig(alpha=0.5)


@pytest.mark.parametrize("kw,cls", [({"physics": RunConfig()}, "PhysicsConfig"), ({"run": PerfConfig()}, "RunConfig"),
                                    ({"perf": {"fuse": False}}, "PerfConfig"), ({"physics": "MUSL"}, "PhysicsConfig")])
def test_parts_of_the_wrong_type(kw, cls):
    with pytest.raises(TypeError, match=rf"SolverConfig\.{next(iter(kw))} must be a .*{cls}"):
        SolverConfig(**kw)


def test_positional_string_hints_keywords():
    with pytest.raises(TypeError, match=r"positional arguments are physics, run, perf, device"):
        SolverConfig("MUSL")


def test_device_type():
    with pytest.raises(TypeError, match=r"SolverConfig\.device must be a device name"):
        SolverConfig(device=0)


def test_block_scatter_removed():
    for make in (lambda: PerfConfig(scatter="block"), lambda: SolverConfig(perf=PerfConfig(scatter="block"))):
        with pytest.raises(ValueError, match=r"block scatter was removed.*'warp'.*'atomic'"):
            make()
    with pytest.raises(ValueError, match=r"block scatter was removed"), pytest.warns(DeprecationWarning):
        SolverConfig(scatter="block")
    for make in (lambda: PerfConfig(block_dim=128), lambda: SolverConfig(block_dim=128),
                 lambda: SolverConfig(perf=PerfConfig(), block_dim=64)):
        with pytest.raises(TypeError, match=r"block_dim.*block scatter was removed.*'warp'"):
            make()
    with pytest.raises(AttributeError, match=r"block scatter was removed"):
        SolverConfig().block_dim
    with pytest.raises(ValueError, match=r"PerfConfig\.scatter must be 'atomic', 'warp' or None"):
        PerfConfig(scatter="shared")


@pytest.mark.parametrize("cls,kw,exc,match", [
    (PhysicsConfig, {"cfl": 2.0}, ValueError, r"PhysicsConfig\.cfl must lie in \(0, 1\], got 2\.0"),
    (PhysicsConfig, {"cfl": 0.0}, ValueError, r"PhysicsConfig\.cfl must lie in \(0, 1\]"),
    (PhysicsConfig, {"cfl": float("nan")}, ValueError, r"PhysicsConfig\.cfl must lie in \(0, 1\]"),
    (PhysicsConfig, {"cfl": "0.5"}, TypeError, r"PhysicsConfig\.cfl must be a real number"),
    (PhysicsConfig, {"dt": 0.0}, ValueError, r"PhysicsConfig\.dt must be a positive time step or None"),
    (PhysicsConfig, {"dt": -1.0}, ValueError, r"PhysicsConfig\.dt must be a positive time step"),
    (PhysicsConfig, {"dt": float("inf")}, ValueError, r"PhysicsConfig\.dt must be a positive time step"),
    (PhysicsConfig, {"dt": "0.01"}, TypeError, r"PhysicsConfig\.dt must be a real number"),
    (PhysicsConfig, {"gravity": (0.0, 0.0, float("nan"))}, ValueError, r"PhysicsConfig\.gravity must be three finite"),
    (PhysicsConfig, {"gravity": (0.0, -9.8)}, ValueError, r"PhysicsConfig\.gravity must be three finite"),
    (PhysicsConfig, {"gravity": "down"}, TypeError, r"PhysicsConfig\.gravity"),
    (PhysicsConfig, {"mass_tolerance": 1.0}, ValueError, r"PhysicsConfig\.mass_tolerance must lie in \[0, 1\)"),
    (PhysicsConfig, {"mass_tolerance": -1e-3}, ValueError, r"PhysicsConfig\.mass_tolerance must lie in \[0, 1\)"),
    (PhysicsConfig, {"scheme": "XYZ"}, ValueError, r"unknown scheme 'XYZ'"),
    (PhysicsConfig, {"scheme": None}, ValueError, r"unknown scheme None"),
    (PhysicsConfig, {"precision": "float16"}, ValueError, r"unknown precision 'float16'"),
    (PhysicsConfig, {"shape_function": "cubic"}, ValueError,
     r"unknown shape function 'cubic' \(PhysicsConfig\.shape_function\).*\['linear', 'ugimp', 'quadratic'\]"),
    (PhysicsConfig, {"shape_function": 3}, ValueError, r"unknown shape function 3"),
    (PhysicsConfig, {"transfer": "MLS"}, ValueError, r"unknown transfer 'MLS' \(PhysicsConfig\.transfer\)"),
    (PhysicsConfig, {"transfer": "PIC", "flip_fraction": 0.5}, ValueError,
     r"PhysicsConfig\.flip_fraction blends FLIP with PIC and needs transfer='FLIP', got transfer='PIC'"),
    (PhysicsConfig, {"transfer": "APIC", "flip_fraction": 1.0}, ValueError, r"needs transfer='FLIP'"),
    (PhysicsConfig, {"flip_fraction": 1.5}, ValueError, r"PhysicsConfig\.flip_fraction must lie in \[0, 1\]"),
    (PhysicsConfig, {"adaptive_dt": True, "dt": 1e-3}, ValueError,
     r"PhysicsConfig: give either a fixed dt or adaptive_dt=True \(with dt=None\), not both"),
    (PhysicsConfig, {"adaptive_dt": 1}, TypeError, r"PhysicsConfig\.adaptive_dt must be True or False, got 1"),
    (PhysicsConfig, {"update_volume": 0}, TypeError, r"PhysicsConfig\.update_volume must be True or False"),
    (RunConfig, {"energy": 1}, TypeError, r"RunConfig\.energy must be True or False, got 1"),
    (RunConfig, {"energy": "no"}, TypeError, r"RunConfig\.energy must be True or False"),
    (RunConfig, {"particle_error": 1}, TypeError, r"RunConfig\.particle_error must be True or False"),
    (RunConfig, {"ledger_chunk": 0}, ValueError, r"RunConfig\.ledger_chunk must be an integer >= 1"),
    (RunConfig, {"ledger_chunk": 2.0}, TypeError, r"RunConfig\.ledger_chunk must be an integer"),
    (RunConfig, {"check_interval": 0}, ValueError, r"RunConfig\.check_interval must be an integer >= 1"),
    (RunConfig, {"check_interval": 1.5}, TypeError, r"RunConfig\.check_interval must be an integer"),
    (RunConfig, {"out_of_grid": "clamp"}, ValueError, r"RunConfig\.out_of_grid must be 'error' or 'remove'"),
    (RunConfig, {"strain_increment_limit": 0.0}, ValueError,
     r"RunConfig\.strain_increment_limit \(or None\) must be a finite number > 0"),
    (RunConfig, {"strain_increment_limit": "big"}, TypeError, r"RunConfig\.strain_increment_limit"),
    (RunConfig, {"min_volume_ratio": 1.0}, ValueError,
     r"RunConfig\.min_volume_ratio .*None or 0 turns the guard off\) must lie in the open interval \(0, 1\), got 1\.0"),
    (RunConfig, {"min_volume_ratio": -1e-3}, ValueError, r"RunConfig\.min_volume_ratio .*open interval \(0, 1\)"),
    (RunConfig, {"min_volume_ratio": float("nan")}, ValueError, r"RunConfig\.min_volume_ratio .*open interval \(0, 1\)"),
    (RunConfig, {"min_volume_ratio": "small"}, TypeError, r"RunConfig\.min_volume_ratio .* must be a real number"),
    (RunConfig, {"min_volume_ratio": True}, TypeError, r"RunConfig\.min_volume_ratio .* must be a real number"),
    (RunConfig, {"last_good": 3}, TypeError, r"RunConfig\.last_good must be a file path or None, got 3"),
    (PerfConfig, {"sort_interval": -1}, ValueError, r"PerfConfig\.sort_interval \(or None\) must be an integer >= 0"),
    (PerfConfig, {"sort_interval": 2.5}, TypeError, r"PerfConfig\.sort_interval \(or None\) must be an integer"),
    (PerfConfig, {"cuda_graph": 1}, TypeError, r"PerfConfig\.cuda_graph must be True or False, got 1"),
    (PerfConfig, {"fuse": 0}, TypeError, r"PerfConfig\.fuse must be True or False"),
    (PerfConfig, {"packed_grid": 1}, TypeError, r"PerfConfig\.packed_grid must be True, False or None"),
    (PerfConfig, {"ledger_buckets": 0}, ValueError, r"PerfConfig\.ledger_buckets must be an integer >= 1"),
    (PerfConfig, {"scatter": "block"}, ValueError, r"block scatter was removed"),
], ids=lambda v: v.__name__ if isinstance(v, type) else None)
def test_validation(cls, kw, exc, match):
    with pytest.raises(exc, match=match):
        cls(**kw)
    # the same error through the deprecated flat keywords
    with pytest.raises(exc, match=match), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        SolverConfig(**kw)


@pytest.mark.parametrize("physics,run,perf,match", [
    ({}, {"particle_error": True}, {}, r"particle_error needs the energy ledger .*got energy=False"),
    ({"transfer": "PIC"}, {"particle_error": True, "energy": True}, {},
     r"particle_error needs the energy ledger .*pure FLIP.*transfer='PIC'"),
    ({"flip_fraction": 0.95}, {"particle_error": True, "energy": True}, {}, r"pure FLIP.*flip_fraction=0\.95"),
    ({"precision": "float64"}, {}, {"packed_grid": True}, r"packed_grid packs float32 node sums.*'float64'"),
])
def test_cross_part_checks(physics, run, perf, match):
    with pytest.raises(ValueError, match=match):
        SolverConfig(physics=PhysicsConfig(**physics), run=RunConfig(**run), perf=PerfConfig(**perf))
    with pytest.raises(ValueError, match=match), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        SolverConfig(**physics, **run, **perf)
    # each part alone is valid: the check joins two parts
    PhysicsConfig(**physics), RunConfig(**run), PerfConfig(**perf)


def test_cross_part_checks_pass_when_consistent():
    cfg = SolverConfig(run=RunConfig(energy=True, particle_error=True),
                       perf=PerfConfig(packed_grid=True))
    assert cfg.particle_error and cfg.packed_grid
    SolverConfig(physics=PhysicsConfig(precision="float64"), perf=PerfConfig(packed_grid=False))


def test_numpy_bools_are_flags():
    cfg = SolverConfig(run=RunConfig(energy=np.bool_(True)), perf=PerfConfig(fuse=np.bool_(False)))
    assert cfg.energy and not cfg.fuse


def test_derived_properties():
    for transfer, fraction, alpha, kind in [("FLIP", None, 1.0, "flip"), ("FLIP", 0.0, 0.0, "pic"),
                                           ("FLIP", 0.5, 0.5, "blend"), ("PIC", None, 0.0, "pic"),
                                           ("APIC", None, 0.0, "apic")]:
        p = PhysicsConfig(transfer=transfer, flip_fraction=fraction)
        cfg = SolverConfig(physics=p)
        assert (p.alpha, p.transfer_kind) == (cfg.alpha, cfg.transfer_kind) == (alpha, kind)


def test_pickle_and_copy():
    import copy
    import pickle
    cfg = SolverConfig(physics=PhysicsConfig(scheme="MUSL"), run=RunConfig(last_good="a.npz"), device="cpu")
    assert pickle.loads(pickle.dumps(cfg)) == cfg
    assert copy.deepcopy(cfg) == cfg and copy.copy(cfg) == cfg


def test_numbers_of_any_real_type_are_stored_as_pythons_own_and_a_checkpoint_takes_them(tmp_path):
    # numpy scalars and fractions are accepted where a number is asked for; stored as they came,
    # they made every checkpoint and summary fail in json.dumps (float32 is not JSON)
    import fractions
    import json

    import warpmpm as mpm
    from materials import Hypoelastic
    from warpmpm.checkpoint import load_checkpoint, save_checkpoint
    from warpmpm.precision import get_precision

    physics = PhysicsConfig(cfl=np.float32(0.25), dt=None, flip_fraction=fractions.Fraction(1, 2),
                            mass_tolerance=np.float64(1e-9), update_volume=np.True_,
                            precision=get_precision("float64"))
    run = RunConfig(energy=np.True_, check_interval=np.int64(7), strain_increment_limit=np.float32(0.5))
    for cfg in (physics, run):
        for f in dataclasses.fields(cfg):
            value = getattr(cfg, f.name)
            assert type(value) in (bool, int, float, str, tuple, type(None)), (f.name, type(value))
    assert physics.precision == "float64" and physics.cfl == float(np.float32(0.25)) and run.check_interval == 7
    grid = mpm.Grid(cell_size=1.0, cells=(4, 4, 4))
    body = mpm.Body(mpm.Box((1.0, 1.0, 1.0), (3.0, 3.0, 3.0)), Hypoelastic(E=10.0, nu=0.3), density=1.0)
    config = SolverConfig(physics=physics, run=dataclasses.replace(run, last_good=str(tmp_path / "good")), device="cpu")
    sim = mpm.Simulation(grid, [body], config).run(3)
    json.dumps(sim.model.describe())
    assert load_checkpoint(mpm.Simulation(grid, [body], config), save_checkpoint(sim, tmp_path / "a")).steps == 3
