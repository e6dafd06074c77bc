"""CrushFX: a Taichi soft-body sandbox. See README.md for the API."""

import os as _os

# Taichi prints "[Taichi] version ..." to stdout when it is imported: noise on every command, in a bench's table or a
# piped output (and a second line beside a bad input's one). Off unless the environment asks for it.
_os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")

from crushfx.config import Config, load_config  # noqa: E402
from crushfx.errors import ConfigError, MeshError, UnstableError  # noqa: E402
from crushfx.runtime import init  # noqa: E402
from crushfx.simulation import Simulation  # noqa: E402

__all__ = ["Config", "ConfigError", "MeshError", "Simulation", "UnstableError", "init", "load_config"]
