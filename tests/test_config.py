"""Config loading: every scene loads, defaults fill gaps, bad keys and values are named, --set works."""

from pathlib import Path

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
