"""Config loading: every scene loads, defaults fill gaps, bad keys and values are named, --set works."""

from pathlib import Path

import numpy as np
import pytest

from crushfx.config import Config, ConfigError, WallType, load_config, parse_override

SCENES = sorted(Path("configs").glob("*.toml"))


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.stem)
def test_every_scene_loads(path):
    cfg = load_config(path)
    assert isinstance(cfg, Config) and cfg.source == str(path)
    assert load_config(cfg.to_dict()) == cfg  # a config survives a round trip through plain values


def test_defaults_fill_missing_keys():
    cfg = load_config({"springs": {"stiffness": 5.0}})
    assert cfg.springs.stiffness == 5.0 and cfg.springs.damping == Config().springs.damping
    assert cfg.gravity == (0.0, -9.81, 0.0)


@pytest.mark.parametrize("data,key", [
    ({"springs": {"stiffness": -1.0}}, "springs.stiffness"),
    ({"solver": {"dt": 0.0}}, "solver.dt"),
    ({"solver": {"dt": "fast"}}, "solver.dt"),
    ({"solver": {"substeps": 2.5}}, "solver.substeps"),
    ({"plasticity": {"yield_strain": 0.0}}, "plasticity.yield_strain"),
    ({"springs": {"stiffnes": 1.0}}, "springs.stiffnes"),
    ({"bogus": 1}, "bogus"),
    ({"gravity": [0, 0]}, "gravity"),
    ({"gravity": "down"}, "gravity"),
    ({"plasticity": {"enabled": "yes"}}, "plasticity.enabled"),
    ({"walls": [{"type": "wall"}]}, "walls[0].type"),
    ({"walls": [{"type": "box", "min": [0, 0, 0], "max": [1, -1, 1]}]}, "walls[0]"),
    ({"walls": [{"type": "plane", "normal": [0, 0, 0]}]}, "walls[0].normal"),
    ({"walls": [{"type": "plane"}, {"type": "plane", "velocity": [0, -1, 0]}]}, "walls[1].velocity"),  # presses move
    ({"walls": [{"type": "box", "velocity": [1, 0, 0]}]}, "walls[0].velocity"),
    ({"body": {"mass": float("nan")}}, "body.mass"),
    ({"body": {"mass": float("inf")}}, "body.mass"),  # inf only where a key says what it means (toughness)
    ({"fracture": {"toughness": float("nan")}}, "fracture.toughness"),
    ({"fracture": {"toughness": float("-inf")}}, "fracture.toughness"),
    ({"body": {"mass_distribution": "volume"}}, "body.mass_distribution"),
    # a configuration audit: keys that were ignored, spellings that leaked, values that overflowed downstream
    ({"render": {"camera_position": [1, 2, 3], "camera_lookat": [1, 2, 3]}}, "render.camera_lookat"),
    ({"fracture": {"lam": 5.0}}, "fracture.lam"),  # the key is "lambda"; lam is Python's name for it
    ({"contact": {"self_": True}}, "contact.self_"),
    ({"springs": {"dihedral_damping": 1.0}}, "springs.dihedral_damping"),  # hinges are xpbd's
    ({"solver": {"integrator": "xpbd"}, "springs": {"dihedral_damping": 1.0}}, "springs.dihedral_damping"),  # none
    ({"walls": [{"type": "plane", "travel": 0.1}]}, "walls[0].travel"),
    ({"walls": [{"type": "box", "retract": True}]}, "walls[0].retract"),
    ({"walls": [{"type": "box", "size": 1.0}]}, "walls[0].size"),
    ({"body": {"scale": 1e300}}, "body.scale"),  # the weld tolerance overflowed
    ({"gravity": [0, -1e300, 0]}, "gravity[1]"),
    ({"body": {"mass": 1e-300}}, "body.mass"),  # 0 in float32: a stable dt of nan
    ({"solver": {"dt": 1e-300}}, "solver.dt"),
    ({"contact": {"thickness": 1e-300}}, "contact.thickness"),
    ({"solver": {"substeps": 10**400}}, "solver.substeps"),  # float() of it raised OverflowError
    ({"walls": [{"type": "press", "retract": True}]}, "walls[0].retract"),  # no travel: it never stops
    ({"render": {"camera_position": [0.0, 0.0, 1e-13], "camera_lookat": [0, 0, 0]}}, "render.camera_lookat"),
])
def test_bad_values_name_the_key(data, key):
    with pytest.raises(ConfigError) as info:
        load_config(data)
    assert key in str(info.value) and "\n" not in str(info.value)


def test_missing_and_invalid_scene_files(tmp_path):
    with pytest.raises(ConfigError, match="no such scene file"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[springs\nstiffness = 1")
    with pytest.raises(ConfigError, match="bad.toml: invalid TOML"):
        load_config(bad)


def test_infinite_toughness_is_accepted():
    """fracture.toughness = inf (TOML's inf, also as --set): an elastic membrane that never cracks."""
    assert load_config({"fracture": {"enabled": True, "toughness": float("inf")}}).fracture.toughness == float("inf")
    assert parse_override("fracture.toughness=inf") == ("fracture.toughness", float("inf"))


def test_overrides():
    assert parse_override("springs.stiffness=2e4") == ("springs.stiffness", 2e4)
    assert parse_override("gravity=[0,0,0]") == ("gravity", [0, 0, 0])
    assert parse_override("body.mesh=parts/can.obj") == ("body.mesh", "parts/can.obj")  # not TOML: a string
    cfg = load_config("configs/can_crush.toml", ["springs.stiffness=2e4", "gravity=[0,0,0]", "walls.1.friction=0.9",
                                                 "solver.dt=1e-5", "fracture.lambda=3"])
    assert cfg.springs.stiffness == 2e4 and cfg.gravity == (0, 0, 0) and cfg.solver.dt == 1e-5
    assert cfg.walls[1].type is WallType.PRESS and cfg.walls[1].friction == 0.9
    assert cfg.fracture.lam == 3.0
    with pytest.raises(ConfigError, match="springs.nope"):
        load_config({}, ["springs.nope=1"])
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        load_config({}, ["springs.stiffness"])


def test_numpy_values_are_numbers_in_a_dict_config():
    """numpy's integers, floats, bools and (3,) arrays are what a script computes: taken as Python's (np.int64 was
    refused while np.float64 passed); numpy bools are still not numbers, nor a (3, 1) array a vector."""
    cfg = load_config({"solver": {"substeps": np.int64(30)}, "gravity": np.array([0.0, -1.0, 0.0]),
                       "plasticity": {"enabled": np.bool_(True)}, "springs": {"stiffness": np.float32(5.0)}})
    assert cfg.solver.substeps == 30 and type(cfg.solver.substeps) is int
    assert cfg.gravity == (0.0, -1.0, 0.0) and cfg.plasticity.enabled is True
    assert cfg.springs.stiffness == 5.0 and type(cfg.springs.stiffness) is float
    for data, key in (({"solver": {"substeps": np.bool_(True)}}, "solver.substeps"),
                      ({"gravity": np.zeros((3, 1))}, "gravity")):
        with pytest.raises(ConfigError, match=key) as info:
            load_config(data)
        assert "\n" not in str(info.value)


def test_a_seed_takes_any_64_bit_value():
    assert load_config({"direct": {"seed": 2**63 - 1}}).direct.seed == 2**63 - 1


def test_set_on_an_item_of_a_list_the_scene_lacks_says_so():
    with pytest.raises(ConfigError, match=r"--set pins.0.min: the scene has no pins, so no item 0; give the whole "
                                          r"list: --set 'pins=\[\{\.\.\.\}\]'"):
        load_config("configs/bouncy.toml", ["pins.0.min=[0, 0, 0]"])


def test_every_key_is_in_the_readmes_configuration_reference():
    """The README's reference names every key of every section (an audit found direct.c not named at all; names
    only: the defaults and ranges beside them are read by hand); walls' and pins' keys are named in their rows and
    paragraph."""
    import dataclasses
    import typing

    from crushfx import config as cfgmod

    text = Path(__file__).resolve().parent.parent.joinpath("README.md").read_text(encoding="utf-8")
    reference = text[text.index("## Configuration reference"):text.index("## The physics")]
    hints = typing.get_type_hints(Config)
    missing = []
    for f in dataclasses.fields(Config):
        if f.name == "source":
            continue
        tp = hints[f.name]
        inner = typing.get_args(tp)[0] if typing.get_origin(tp) is tuple else tp
        if not dataclasses.is_dataclass(inner):
            names = [f"`{f.name}`"]
        elif inner in (cfgmod.WallConfig, cfgmod.PinConfig):
            names = [f"`{g.name}`" for g in dataclasses.fields(inner)]
        else:
            names = [f"`{f.name}.{cfgmod._ATTR_ALIASES.get(g.name, g.name)}`" for g in dataclasses.fields(inner)]
        missing += [n for n in names if n not in reference]
    assert missing == []
