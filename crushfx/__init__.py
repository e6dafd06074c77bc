"""CrushFX: a Taichi soft-body sandbox."""

from crushfx.errors import ConfigError, MeshError, UnstableError

__all__ = ["ConfigError", "MeshError", "UnstableError"]
