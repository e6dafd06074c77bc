"""CrushFX: a Taichi soft-body sandbox. See README.md for the API."""

from crushfx.config import Config, load_config
from crushfx.errors import ConfigError, MeshError, UnstableError
from crushfx.runtime import init
from crushfx.simulation import Simulation

__all__ = ["Config", "ConfigError", "MeshError", "Simulation", "UnstableError", "init", "load_config"]
