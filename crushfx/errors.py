"""The three error classes of the public API."""


class ConfigError(ValueError):
    """A configuration key is unknown, of the wrong type or out of range. The message names the key."""


class MeshError(ValueError):
    """A mesh file or procedural mesh request cannot become a valid body. The message names the file."""


class UnstableError(RuntimeError):
    """The simulation state became non-finite. The message gives the time, where, and a stable dt."""
