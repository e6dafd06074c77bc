"""Taichi initialisation, done once per process by the CLI, a test fixture or the first Simulation.

Backends (``--arch``): ``cpu`` (Taichi's x64/arm64 LLVM backend), ``vulkan``, ``cuda``, ``gpu`` (the best GPU
backend there is: CUDA, then Vulkan, then Metal, failing clearly when none) and ``auto`` (a GPU when there is one,
else the CPU). Some fast paths are correct only on the CPU (a serialized kernel whose inner loops must run in
order, Gauss-Seidel sweeps, plain adds in a serial loop): code chooses them with :func:`serial_ok`.

A GPU backend is checked once at init for a driver fault seen on lavapipe (Mesa 22.3, software Vulkan): with
Taichi's 128 threads per block, atomic adds made inside a loop whose trip count differs between the threads of a
block are lost (4096 threads adding 0-12 times each counted 23625 of 24570; self-contact's detection, whose inner
loops over hash cells take pair slots by atomic counter, found 2003 of the can's 2304 vertex-triangle pairs and let
a press run 18 mm into it). Blocks no wider than its SIMD width (8) count right, so where the check fails Taichi is
initialised again with ``SAFE_BLOCK_DIMS`` threads per block, the first that passes. Atomic operations made in a
branch, outside any inner loop, count right in Taichi's 128-thread blocks there (integer and float adds, float
minima: lost in 0 of 30 runs); where a second check finds that (with float maxima too), self-contact's and
fracture's loops that make no atomic operation inside an inner loop take 128-thread blocks back (:func:`gpu_wide_block`,
physics/loops.py): a loop's cost on lavapipe goes with its blocks.
"""

import contextlib
import io
import math
import numbers
import os
import sys

import numpy as np
import taichi as ti

from crushfx import frontend_cache
from crushfx.errors import ConfigError

ARCHS = ("cpu", "gpu", "vulkan", "cuda", "auto")
CPU_BACKENDS = ("x64", "arm64")
F64_BACKENDS = ("x64", "arm64", "cuda")  # 64-bit floats with transcendentals; elsewhere asked of the device once
# by _device_f64() (Taichi 1.7's SPIR-V code has no f64 exp even where the device has f64, as lavapipe does)
_ARCH = None  # the backend Taichi was initialised with in this process ("x64", "vulkan", "cuda", ...), or None
_F64 = None  # cached answer of _device_f64()
_BLOCK_DIM = None  # threads per GPU block forced at init (a backend that failed _atomics_in_loops_ok), or None
_WIDE_BLOCK = None  # threads per block for loops without atomics in inner loops, where _BLOCK_DIM is forced
WIDE_BLOCK = 128  # Taichi's default threads per GPU block
# Taichi starts every CPU thread it is given at init: --threads 100000 exhausted the machine's threads (and another
# process's init failed with "Resource temporarily unavailable") instead of being refused
MAX_THREADS = 256
_THREADS = None  # the CPU thread count asked of init (None: Taichi's default), for a worker process to match
SAFE_BLOCK_DIMS = (8, 1)  # tried in order; 8: lavapipe's SIMD width on 256-bit AVX
# Taichi's control-flow-graph passes (store-to-load forwarding, dead stores over the whole kernel) take most of the
# compile time of the big serialized step kernels, and LLVM, which runs after them on the CPU, makes nearly as fast
# code without them: the first frame of a contact or fracture scene compiles in 2.3-2.9x less CPU (metal_ball 16.6
# -> 5.7 s, glass_pane 23.4 -> 8.3 s) for a step a few per cent slower at most (BENCHMARKS.md "Compiling without
# Taichi's control-flow-graph passes"). Left on for GPU backends, whose kernels were not timed without them.
# TI_CFG_OPTIMIZATION=1 in the environment turns them on (0 off), on any backend.
CFG_ENV = "TI_CFG_OPTIMIZATION"
CPU_CFG_OPTIMIZATION = False


def _ti_init(**kwargs) -> None:
    """ti.init without the line it prints to stdout, "[Taichi] Starting on arch=x64" (the backend is in
    ``stats()["backend"]`` and every trace line; crushfx/__init__.py leaves out Taichi's import banner by setting
    ENABLE_TAICHI_HEADER_PRINT)."""
    with contextlib.redirect_stdout(io.StringIO()):
        ti.init(**kwargs)


def init(arch: str = "cpu", threads: int | None = None, debug: bool = False) -> str:
    """Initialise Taichi once on ``arch`` (one of :data:`ARCHS`) with ``threads`` CPU threads (an integer >= 1;
    None: Taichi's default). Returns the backend in use ("x64", "vulkan", "cuda", "metal", ...). A named GPU
    backend that is not available is refused (ConfigError naming --arch) rather than silently run on the CPU.
    A second call that asks for what the first set up returns it; one that asks for another backend or thread
    count is refused (Taichi is set up once per process: the first Simulation sets up the CPU when nobody did)."""
    global _ARCH, _THREADS
    if arch not in ARCHS:
        raise ConfigError(f"--arch: must be one of {', '.join(ARCHS)}, got {arch!r}")
    if threads is not None:
        check_threads(threads)
    if _ARCH is not None:
        _check_same_setup(arch, threads)
        return _ARCH
    frontend_cache.install()  # Taichi's frontend memoised (frontend_cache.py): the same kernels, compiled faster
    # a GPU arch probes the backends it may use: Taichi warns about each one missing (libcuda.so on a machine without
    # CUDA) and about falling back to the CPU, which is refused below in one line of its own; warnings after init show
    quiet = ti.WARN if arch == "cpu" else ti.ERROR
    kwargs = {"default_fp": ti.f32, "random_seed": 0, "debug": debug, "log_level": quiet}
    if threads is not None:
        kwargs["cpu_max_num_threads"] = int(threads)
    elif os.environ.get("CRUSHFX_THREADS"):
        kwargs["cpu_max_num_threads"] = env_int("CRUSHFX_THREADS", 1, maximum=MAX_THREADS)
    cfg_env = cfg_passes_env()
    if cfg_env is None and arch == "cpu":
        kwargs["cfg_optimization"] = CPU_CFG_OPTIMIZATION
    targets = {"cpu": ti.cpu, "vulkan": ti.vulkan, "cuda": ti.cuda, "gpu": ti.gpu, "auto": ti.gpu}
    try:
        _ti_init(arch=targets[arch], **kwargs)  # Taichi falls back to the CPU when the asked backend is missing
        used = _current()
        if arch != "auto" and arch != "cpu" and used in CPU_BACKENDS:
            ti.reset()
            what = "no GPU backend (CUDA, Vulkan, Metal)" if arch == "gpu" else f"the {arch} backend"
            raise ConfigError(f"--arch {arch}: {what} is not available here; use --arch cpu")
        if cfg_env is None and (used in CPU_BACKENDS) != (arch == "cpu"):  # "auto" landed on the CPU (or TI_ARCH
            # moved "cpu" to a GPU): initialise again with the setting of the backend in use
            kwargs["cfg_optimization"] = CPU_CFG_OPTIMIZATION if used in CPU_BACKENDS else True
            ti.reset()
            _ti_init(arch=targets[arch], **kwargs)
        if used not in CPU_BACKENDS and not _atomics_in_loops_ok():
            _reinit_narrow(targets[arch], used, kwargs)
    finally:
        ti.set_logging_level(ti.WARN)
    _ARCH, _THREADS = used, kwargs.get("cpu_max_num_threads")  # CRUSHFX_THREADS's, when it set them
    return _ARCH


def _check_same_setup(arch: str, threads: int | None) -> None:
    """ConfigError when a second init asks for a backend or a thread count other than the first one's."""
    on_cpu = _ARCH in CPU_BACKENDS
    fits = {"cpu": on_cpu, "gpu": not on_cpu, "auto": True}.get(arch, _ARCH == arch)
    if not fits:
        raise ConfigError(f"--arch {arch}: Taichi already runs on {_ARCH} in this process (it is set up once: call "
                          "crushfx.init before the first Simulation)")
    if threads is not None and threads != _THREADS:
        raise ConfigError(f"--threads {threads}: Taichi already runs with {_THREADS or 'its default'} CPU threads "
                          "in this process (set once: call crushfx.init before the first Simulation)")


def cfg_passes_env() -> bool | None:
    """CFG_ENV as this process has it: None when unset or empty (CrushFX chooses by backend), else True for 1 and
    False for 0; anything else is a ConfigError naming the variable (Taichi would stop with a traceback)."""
    value = os.environ.get(CFG_ENV, "").strip()
    if not value:
        return None
    if value not in ("0", "1"):
        raise ConfigError(f"{CFG_ENV}: must be 0 or 1, got {value!r}")
    return value == "1"


def compile_env() -> dict[str, str]:
    """The compile settings of this process's environment that a worker on another machine must share to compute
    the same bits (CFG_ENV, where set): a Ray task does not inherit the driver's environment."""
    value = cfg_passes_env()
    return {} if value is None else {CFG_ENV: "1" if value else "0"}


def check_threads(threads) -> None:
    """ConfigError "--threads: must be an integer from 1 to MAX_THREADS" unless ``threads`` is one (init's argument
    and the command lines' option alike)."""
    if isinstance(threads, bool) or not isinstance(threads, numbers.Integral) or not 1 <= threads <= MAX_THREADS:
        raise ConfigError(f"--threads: must be an integer from 1 to {MAX_THREADS}, got {threads!r}")


def env_int(name: str, minimum: int, default: int | None = None, maximum: int | None = None) -> int | None:
    """The integer in environment variable ``name`` (``default`` when unset or empty); ConfigError naming the
    variable when it is not an integer >= ``minimum`` (and <= ``maximum``, when given)."""
    value = os.environ.get(name, "").strip()
    if not value:
        return default
    try:
        number = int(value)
    except ValueError:
        number = None
    if number is None or number < minimum or (maximum is not None and number > maximum):
        bounds = f">= {minimum}" if maximum is None else f"from {minimum} to {maximum}"
        raise ConfigError(f"{name}: must be an integer {bounds}, got {value!r}")
    return number


def init_threads() -> int | None:
    """The ``threads`` this process was initialised with (a worker process initialises with the same)."""
    return _THREADS


def _reinit_narrow(target, used: str, kwargs: dict) -> None:
    """Initialise Taichi again with the first of :data:`SAFE_BLOCK_DIMS` threads per block whose atomics count
    right; ConfigError naming --arch when none does."""
    global _BLOCK_DIM, _WIDE_BLOCK
    for block_dim in SAFE_BLOCK_DIMS:
        ti.reset()
        _ti_init(arch=target, default_gpu_block_dim=block_dim, **kwargs)
        if _atomics_in_loops_ok():
            _BLOCK_DIM = block_dim
            _WIDE_BLOCK = WIDE_BLOCK if _atomics_in_branches_ok(WIDE_BLOCK) else None
            return
    ti.reset()
    raise ConfigError(f"--arch: the {used} backend here loses atomic adds made inside loops; use --arch cpu")


def _atomics_in_loops_ok(n: int = 4096) -> bool:
    """Do atomic adds inside an inner loop whose trip count differs between threads (0-12 for thread t % 13) all
    count? (On lavapipe with 128-thread blocks about 4 % are lost.)"""
    @ti.kernel
    def count(trips: ti.types.ndarray(dtype=ti.i32, ndim=1), total: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        for t in range(trips.shape[0]):
            for _ in range(trips[t]):
                ti.atomic_add(total[0], 1)

    trips_np = (np.arange(n) % 13).astype(np.int32)
    trips, total = ti.ndarray(ti.i32, n), ti.ndarray(ti.i32, 1)
    trips.from_numpy(trips_np)
    total.fill(0)
    count(trips, total)
    return int(total.to_numpy()[0]) == int(trips_np.sum())


def _atomics_in_branches_ok(block_dim: int, n: int = 4096) -> bool:
    """Do atomic operations made in a branch that some threads of a block take (thread t when t % 13 is odd), outside
    any inner loop, all count in ``block_dim``-thread blocks: an integer add, and a float add, minimum and maximum
    into 16 slots, in a loop whose bound is read at run time and in one whose bound is a constant of the kernel?"""
    @ti.func
    def one(t, form, trips: ti.template(), value: ti.template(), total: ti.template(), least: ti.template(),
            most: ti.template(), added: ti.template()):
        if trips[t] % 2 == 1:
            ti.atomic_add(total[form], trips[t])
            ti.atomic_min(least[form, t % 16], value[t])
            ti.atomic_max(most[form, t % 16], value[t])
            ti.atomic_add(added[form, t % 16], 1.0)

    @ti.kernel
    def count(trips: ti.types.ndarray(dtype=ti.i32, ndim=1), value: ti.types.ndarray(dtype=ti.f32, ndim=1),
              total: ti.types.ndarray(dtype=ti.i32, ndim=1), least: ti.types.ndarray(dtype=ti.f32, ndim=2),
              most: ti.types.ndarray(dtype=ti.f32, ndim=2), added: ti.types.ndarray(dtype=ti.f32, ndim=2)):
        ti.loop_config(block_dim=block_dim)
        for t in range(trips.shape[0]):  # a run-time bound
            one(t, 0, trips, value, total, least, most, added)
        ti.loop_config(block_dim=block_dim)
        for t in range(n):  # a compile-time bound (physics/loops.py span)
            one(t, 1, trips, value, total, least, most, added)

    trips_np = (np.arange(n) % 13).astype(np.int32)
    value_np = np.random.default_rng(0).uniform(0.0, 1.0, n).astype(np.float32)
    start = (trips_np, value_np, np.zeros(2, np.int32), np.full((2, 16), 2.0, np.float32),
             np.full((2, 16), -1.0, np.float32), np.zeros((2, 16), np.float32))
    arrays = []
    for a in start:
        arrays.append(ti.ndarray(ti.i32 if a.dtype == np.int32 else ti.f32, a.shape))
        arrays[-1].from_numpy(a)
    count(*arrays)
    taken = trips_np % 2 == 1
    slots = [taken & (np.arange(n) % 16 == k) for k in range(16)]
    expected = (np.full(2, trips_np[taken].sum(), np.int32),
                np.tile(np.array([value_np[m].min() for m in slots], np.float32), (2, 1)),
                np.tile(np.array([value_np[m].max() for m in slots], np.float32), (2, 1)),
                np.tile(np.array([m.sum() for m in slots], np.float32), (2, 1)))
    return all(np.array_equal(a.to_numpy(), e) for a, e in zip(arrays[2:], expected, strict=True))


def gpu_wide_block() -> int | None:
    """Threads per block for a GPU loop that makes no atomic operation inside an inner loop of run-time trip count,
    where :func:`gpu_block_dim` is forced and atomics in branches passed their check at WIDE_BLOCK; else None."""
    return _WIDE_BLOCK


def gpu_block_dim() -> int | None:
    """Threads per GPU block forced at init because the backend failed the atomics check, or None (Taichi's)."""
    return _BLOCK_DIM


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


@contextlib.contextmanager
def _no_fd1():
    """File descriptor 1 (what C++ code prints to) goes to /dev/null while this runs; nothing where it has none."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError, AttributeError):
        yield
        return
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)


def _device_f64() -> bool:
    @ti.kernel
    def probe(x: ti.f64) -> ti.f64:
        return x / 3.0 + ti.exp(x) + ti.sqrt(x)

    ti.set_logging_level(ti.CRITICAL)  # the failed compile is an answer here, not an error to show the user
    try:
        with _no_fd1():  # nor the blank lines its SPIR-V compiler writes to stdout on the way
            return abs(probe(1.0) - (1.0 / 3.0 + math.exp(1.0) + 1.0)) < 1e-14
    except Exception:  # noqa: BLE001 - Taichi raises assorted errors for an unsupported type
        return False
    finally:
        ti.set_logging_level(ti.WARN)
