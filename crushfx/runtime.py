"""Taichi initialisation, done once per process by the CLI, a test fixture or the first Simulation.

Backends (``--arch``): ``cpu`` (Taichi's x64/arm64 LLVM backend), ``vulkan``, ``cuda``, ``gpu`` (the best GPU
backend there is: CUDA, then Vulkan, then Metal, failing clearly when none) and ``auto`` (a GPU when there is one,
else the CPU). Some fast paths are correct only on the CPU (a serialized kernel whose inner loops must run in
order, Gauss-Seidel sweeps, plain adds in a serial loop): code chooses them with :func:`serial_ok`.
"""

import math
import os

import taichi as ti

from crushfx.errors import ConfigError

ARCHS = ("cpu", "gpu", "vulkan", "cuda", "auto")
CPU_BACKENDS = ("x64", "arm64")
F64_BACKENDS = ("x64", "arm64", "cuda")  # 64-bit floats with transcendentals; elsewhere asked of the device once
# by _device_f64() (Taichi 1.7's SPIR-V code has no f64 exp even where the device has f64, as lavapipe does)
_ARCH = None  # the backend Taichi was initialised with in this process ("x64", "vulkan", "cuda", ...), or None
_F64 = None  # cached answer of _device_f64()


def init(arch: str = "cpu", threads: int | None = None, debug: bool = False) -> str:
    """Initialise Taichi once on ``arch`` (one of :data:`ARCHS`). Returns the backend in use ("x64", "vulkan",
    "cuda", "metal", ...). A second call is a no-op. A named GPU backend that is not available is refused
    (ConfigError naming --arch) rather than silently run on the CPU."""
    global _ARCH
    if _ARCH is not None:
        return _ARCH
    if arch not in ARCHS:
        raise ConfigError(f"--arch: must be one of {', '.join(ARCHS)}, got {arch!r}")
    kwargs = {"default_fp": ti.f32, "random_seed": 0, "debug": debug, "log_level": ti.WARN}
    if threads is not None:
        kwargs["cpu_max_num_threads"] = int(threads)
    elif os.environ.get("CRUSHFX_THREADS"):
        kwargs["cpu_max_num_threads"] = int(os.environ["CRUSHFX_THREADS"])
    targets = {"cpu": ti.cpu, "vulkan": ti.vulkan, "cuda": ti.cuda, "gpu": ti.gpu, "auto": ti.gpu}
    ti.init(arch=targets[arch], **kwargs)  # Taichi falls back to the CPU when the asked backend is missing
    used = _current()
    if arch != "auto" and arch != "cpu" and used in CPU_BACKENDS:
        ti.reset()
        what = "no GPU backend (CUDA, Vulkan, Metal)" if arch == "gpu" else f"the {arch} backend"
        raise ConfigError(f"--arch {arch}: {what} is not available here; use --arch cpu")
    _ARCH = used
    return _ARCH


def _current() -> str:
    return str(ti.lang.impl.current_cfg().arch).split(".")[-1]


def initialized() -> bool:
    return _ARCH is not None


def backend() -> str:
    """The Taichi backend in use ("x64", "arm64", "vulkan", "cuda", "metal"); Taichi's current one when Taichi
    was initialised without :func:`init` (a script calling ``ti.init`` itself)."""
    return _ARCH if _ARCH is not None else _current()


def serial_ok() -> bool:
    """May CPU-only serialized forms be used? True only on a CPU backend: there a ``ti.loop_config(serialize=True)``
    loop runs its body, inner loops included, in order on one thread, so Gauss-Seidel sweeps and plain adds are
    correct. On a GPU backend use a parallel form (Jacobi or graph-coloured sweeps, one kernel per phase)."""
    return backend() in CPU_BACKENDS


def f64_ok() -> bool:
    """Does the backend in use support 64-bit floats (solver.precision = "f64")? On a backend outside
    :data:`F64_BACKENDS` a tiny f64 kernel is run once: it must compile and compute 1/3 to f64 accuracy."""
    global _F64
    if backend() in F64_BACKENDS:
        return True
    if _F64 is None:
        _F64 = _device_f64()
    return _F64


def _device_f64() -> bool:
    @ti.kernel
    def probe(x: ti.f64) -> ti.f64:
        return x / 3.0 + ti.exp(x) + ti.sqrt(x)

    ti.set_logging_level(ti.CRITICAL)  # the failed compile is an answer here, not an error to show the user
    try:
        return abs(probe(1.0) - (1.0 / 3.0 + math.exp(1.0) + 1.0)) < 1e-14
    except Exception:  # noqa: BLE001 - Taichi raises assorted errors for an unsupported type
        return False
    finally:
        ti.set_logging_level(ti.WARN)
