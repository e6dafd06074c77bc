"""Where variants run: ``local`` (a pool of worker processes on this machine) or ``ray`` (one Ray task each).

Every variant runs ``python -m crushfx.wedge.worker`` as a subprocess, in its own session, with its Taichi CPU
thread count (and numpy's) set, so workers do not oversubscribe the cores and a crash or a Taichi state cannot
leak between variants. The local engine's worker writes straight into ``DIR/.tmp-<id>``. A Ray task runs the
worker in a temporary folder of whatever node it lands on and returns the folder's files through Ray; the driver
writes them to ``DIR/.tmp-<id>``, so the nodes need no shared filesystem (only crushfx installed, and any mesh file
of the scene at the same path).

An engine has ``capacity`` (variants in flight), ``submit(job) -> handle``, ``wait(handles) -> done handles``,
``result(handle, job) -> (exit code, folder)``, ``stop(handles)`` (Ctrl-C: interrupt what runs) and ``close()``.
A job is a dict: id, scene_toml, frames, export_format, threads, arch.
"""

from __future__ import annotations

import concurrent.futures as cf
import importlib.util
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

INTERRUPTED = (130, 143, -signal.SIGINT, -signal.SIGTERM)  # the worker was stopped: not a failure, not complete


def cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _env(threads: int, compile_env: dict | None = None) -> dict:
    """The worker's environment: this process's, the thread counts, and the driver's compile settings
    (runtime.compile_env, carried in the job so that a Ray task on another node compiles as the driver does)."""
    env = {**os.environ, **(compile_env or {})}
    for name in ("CRUSHFX_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[name] = str(threads)
    return env


class Processes:
    """The running worker processes of one engine, so that ``stop()`` can interrupt each of them by id."""

    def __init__(self):
        self.lock = threading.Lock()
        self.running: set[subprocess.Popen] = set()
        self.stopping = False

    def add(self, proc: subprocess.Popen) -> None:
        with self.lock:
            self.running.add(proc)
            stopping = self.stopping
        if stopping:
            proc.terminate()

    def discard(self, proc: subprocess.Popen) -> None:
        with self.lock:
            self.running.discard(proc)

    def terminate_all(self) -> None:
        with self.lock:
            self.stopping = True
            procs = list(self.running)
        for proc in procs:
            proc.terminate()  # SIGTERM: the worker finishes its frame and exits 143 without metrics.json


def run_job(job: dict, folder: Path, procs: Processes | None = None) -> int:
    """Run one variant's worker in ``folder`` (created; ``scene.toml`` written there); returns its exit code.

    After a run that was not interrupted ``folder/metrics.json`` exists: the worker's, or one made here from the exit
    code and the last line of its log when it died; ``wall_seconds`` is the process's wall time."""
    from crushfx.wedge.variant import METRICS, SCENE, read_metrics
    from crushfx.wedge.worker import write_metrics

    folder.mkdir(parents=True, exist_ok=True)
    (folder / SCENE).write_text(job["scene_toml"], encoding="utf-8")
    cmd = [sys.executable, "-m", "crushfx.wedge.worker", str(folder), "--frames", str(job["frames"]),
           "--threads", str(job["threads"]), "--arch", job["arch"]]
    if job.get("export_format"):
        cmd += ["--export-format", job["export_format"]]
    start = time.perf_counter()
    with open(folder / "log.txt", "wb") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=_env(job["threads"], job.get("compile_env")), start_new_session=True)
        if procs is not None:
            procs.add(proc)
        try:
            rc = proc.wait()
        except BaseException:  # a cancelled Ray task (KeyboardInterrupt): stop the worker first
            proc.terminate()
            proc.wait()
            raise
        finally:
            if procs is not None:
                procs.discard(proc)
    if rc in INTERRUPTED:
        return rc
    metrics = read_metrics(folder) if (folder / METRICS).is_file() else {}
    if not metrics:
        lines = (folder / "log.txt").read_text(encoding="utf-8", errors="replace").strip().splitlines()
        metrics = {"exit_code": rc, "message": lines[-1] if lines else f"the worker exited with {rc}"}
    metrics["exit_code"] = rc
    metrics["wall_seconds"] = time.perf_counter() - start
    write_metrics(folder, metrics)
    return rc


class LocalEngine:
    """A pool of ``workers`` worker processes on this machine."""

    name = "local"

    def __init__(self, out: Path, workers: int):
        self.out, self.capacity = out, workers
        self.pool = cf.ThreadPoolExecutor(max_workers=workers)
        self.procs = Processes()

    def describe(self) -> str:
        return f"local: {self.capacity} worker processes"

    def submit(self, job: dict):
        tmp = self.out / f".tmp-{job['id']}"
        if tmp.exists():
            shutil.rmtree(tmp)
        return self.pool.submit(run_job, job, tmp, self.procs)

    def wait(self, handles):
        return cf.wait(handles, return_when=cf.FIRST_COMPLETED).done

    def result(self, handle, job: dict) -> tuple[int, Path]:
        return handle.result(), self.out / f".tmp-{job['id']}"

    def stop(self, handles) -> None:
        self.procs.terminate_all()
        self.pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        self.pool.shutdown(wait=True)


def _ray_task(job: dict) -> dict:
    """A Ray task: the worker in a temporary folder on this node; returns exit code and files {relative path: bytes}."""
    root = Path(tempfile.mkdtemp(prefix=f"crushfx-wedge-{job['id']}-"))
    try:
        rc = run_job(job, root / "v")
        files = {str(p.relative_to(root / "v")): p.read_bytes() for p in (root / "v").rglob("*") if p.is_file()}
        return {"rc": rc, "files": files}
    finally:
        shutil.rmtree(root, ignore_errors=True)


class EngineError(Exception):
    """The engine cannot start (a Ray cluster that cannot be joined): one line, exit 2."""


RAY_CLIENT_HINT = "Ray Client (ray://) needs pip install 'ray[client]'"


def check_address(address: str, timeout: float = 5.0) -> None:
    """EngineError (one line) unless something answers at ``address`` (``ray://HOST[:PORT]``, ``HOST:PORT``,
    ``[IPv6]:PORT``; "auto" and "local" are Ray's own lookups) within ``timeout`` s: Ray itself retries an address
    with nothing behind it for minutes."""
    if address in ("auto", "local"):
        return
    client = address.startswith("ray://")
    if client and importlib.util.find_spec("grpc") is None:  # what ray[client] adds
        raise EngineError(f"--address {address}: {RAY_CLIENT_HINT}, or join from the head with --address auto")
    where = address.removeprefix("ray://")
    host, sep, port = where.rpartition(":")
    if not sep or "]" in port:  # no port: Ray Client's default (a GCS address always names its port)
        host, port = where, "10001" if client else ""
    host = host.strip("[]")
    if not host or not port.isdigit():
        raise EngineError(f"--address {address}: expected auto, ray://HOST[:PORT] or HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise EngineError(f"--address {address}: nothing answers at {host}:{port} ({exc.strerror or exc}); start "
                          "the cluster with ray start --head, or check the address") from None


class RayEngine:
    """One Ray task per variant with ``num_cpus = threads`` (and one GPU with ``--arch gpu``).

    ``address`` None starts a local Ray instance (shut down by ``close``); ``"auto"`` or ``ray://host:10001`` joins
    a running cluster. ``workers`` caps the variants in flight (default: the cluster's CPUs / threads)."""

    name = "ray"

    def __init__(self, out: Path, address: str | None, workers: int | None, threads: int, arch: str):
        import ray

        self.ray, self.out = ray, out
        try:
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(address="local", num_cpus=workers or cpu_count(), include_dashboard=False,
                         log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:  # no cluster there, a client package missing
            message = " ".join(str(exc).split())
            what = f"--address {address}" if address else "--engine ray (a local instance)"
            raise EngineError(f"{what}: Ray could not start: {message[:300]}") from None
        self.address = address or ray.get_runtime_context().gcs_address
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.capacity = workers or max(1, cpus // threads)
        self.task = ray.remote(_ray_task).options(num_cpus=threads, num_gpus=1 if arch == "gpu" else 0,
                                                  max_retries=0)
        self.started = not address

    def describe(self) -> str:
        where = f"a local instance at {self.address} (shut down at the end)" if self.started else self.address
        return f"ray: {where}, {self.capacity} tasks in flight"

    def submit(self, job: dict):
        return self.task.remote(job)

    def wait(self, handles):
        ready, _ = self.ray.wait(list(handles), num_returns=1)
        return ready

    def result(self, handle, job: dict) -> tuple[int, Path]:
        tmp = self.out / f".tmp-{job['id']}"
        if tmp.exists():
            shutil.rmtree(tmp)
        try:
            reply = self.ray.get(handle)
        except Exception as exc:  # the task's node or process died: a failed attempt with Ray's message
            from crushfx.wedge.worker import write_metrics

            tmp.mkdir(parents=True)
            write_metrics(tmp, {"exit_code": -1, "message": f"ray: {exc.__class__.__name__}: {exc}".splitlines()[0]})
            return -1, tmp
        for rel, data in reply["files"].items():
            path = tmp / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
        return reply["rc"], tmp

    def stop(self, handles) -> None:
        """Cancel what runs (each task stops its worker process first) and what waits, then disconnect."""
        refs = list(handles)
        for ref in refs:
            self.ray.cancel(ref)
        if refs:
            self.ray.wait(refs, num_returns=len(refs), timeout=30)
        self.close()

    def close(self) -> None:
        self.ray.shutdown()
