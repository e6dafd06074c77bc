"""Taichi initialisation, done once per process by the CLI, a test fixture or the first Simulation."""

from __future__ import annotations

import os

import taichi as ti

from crushfx.errors import ConfigError

_ARCH = None  # the arch Taichi was initialised with in this process, or None


def init(arch: str = "cpu", threads: int | None = None, debug: bool = False) -> str:
    """Initialise Taichi once: ``arch`` is "cpu", "gpu" (CUDA/Vulkan/Metal, failing clearly when none) or "auto"
    (a GPU when there is one, else the CPU). Returns the arch in use. A second call is a no-op."""
    global _ARCH
    if _ARCH is not None:
        return _ARCH
    if arch not in ("cpu", "gpu", "auto"):
        raise ConfigError(f"--arch: must be cpu, gpu or auto, got {arch!r}")
    kwargs = {"default_fp": ti.f32, "random_seed": 0, "debug": debug, "log_level": ti.WARN}
    if threads is not None:
        kwargs["cpu_max_num_threads"] = int(threads)
    elif os.environ.get("CRUSHFX_THREADS"):
        kwargs["cpu_max_num_threads"] = int(os.environ["CRUSHFX_THREADS"])
    if arch == "cpu":
        ti.init(arch=ti.cpu, **kwargs)
    else:
        ti.init(arch=ti.gpu, **kwargs)
        if ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64) and arch == "gpu":
            raise ConfigError("--arch gpu: no GPU backend (CUDA, Vulkan, Metal) is available here; use --arch cpu")
    _ARCH = str(ti.lang.impl.current_cfg().arch).split(".")[-1]
    return _ARCH


def initialized() -> bool:
    return _ARCH is not None
