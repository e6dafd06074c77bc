"""The window's simulation on a second process, ahead of the drawing.

Taichi holds Python's GIL through a kernel launch, and GGUI's ``window.show()`` holds it until lavapipe has
rasterized the frame (``VulkanSurface::present_image`` ends in ``vkQueueWaitIdle``), so in one process a window
frame costs simulate + draw even though the serialized xpbd frame kernel keeps only one of the cores busy. Here a
worker process owns its own copy of the simulation and steps frames k + 1 and k + 2 (:data:`DEPTH` in flight)
while the window draws frame k from its own :class:`~crushfx.simulation.Simulation`, which is never stepped and
serves as a mirror: after each frame the worker sends the dynamic state (the fields of :data:`STATE`, time and
step count) and the window writes it into the mirror, so the view, the panel's read-outs, picking and the trace
read the mirror exactly as they read a stepped simulation. A frame then costs max(simulate, draw) when two cores
are free. What is drawn is the same sequence of states; input (push, pick) reaches the simulation DEPTH frames
after the picture that prompted it.

Only spring scenes on a CPU backend without fracture go through the worker (fracture changes the topology every
crack; the direct model and the GPU backends keep the in-process loop). ``CRUSHFX_WINDOW_PIPELINE=0`` turns it off,
``=1`` keeps one frame in flight instead of :data:`DEPTH`'s two.
"""

import collections
import math
import multiprocessing as mp
import os
import signal
import sys
import time
import types

import numpy as np
import taichi as ti

from crushfx import runtime
from crushfx.errors import UnstableError

# The dynamic state a frame changes: copied worker -> mirror each frame, and old -> new simulation on a window
# rebuild (window.py _carry_state).
STATE = ("particle_x", "particle_x_prev", "particle_v", "spring_rest_length", "spring_plastic_strain")
PINS = ("particle_pinned", "particle_pin_velocity")  # sent once at start (a resumed checkpoint may change them)
# Frames in flight: with two the worker finds frame k + 2 queued when it finishes k + 1 and never waits for the
# window to wake, receive and answer (1-2 ms a frame on a quiet machine, a scheduler tick or more on a loaded one);
# input reaches the simulation two frames after the picture that prompted it (67 ms at 30 fps).
# CRUSHFX_WINDOW_PIPELINE=0: no worker (problem()), =1: one frame in flight; anything but an integer >= 0 is refused
DEPTH = max(1, runtime.env_int("CRUSHFX_WINDOW_PIPELINE", 0, 2))


def problem(sim) -> str | None:
    """None when ``sim`` can be stepped on a worker process, else why not."""
    from crushfx.config import Model

    if runtime.env_int("CRUSHFX_WINDOW_PIPELINE", 0, 2) == 0:
        return "CRUSHFX_WINDOW_PIPELINE=0"
    if getattr(sim.cfg, "model", None) is not Model.SPRINGS:
        return "not a spring model"
    solver = sim.solver
    if getattr(solver, "fracture", None) is not None or getattr(solver, "xpbd_fracture", None) is not None:
        return "fracture changes the topology"
    if runtime.backend() not in runtime.CPU_BACKENDS:
        return "GPU backend"
    return None


def snapshot(sim, names=STATE) -> dict:
    """The named state fields as numpy arrays, with time and step count. :data:`STATE` goes through one kernel
    (five to_numpy calls cost 1.4 ms on the can, in the worker's part of the frame)."""
    state = sim.solver.state
    if names == STATE:
        x = np.empty(state.particle_x.shape + (3,), sim.solver.model.np_real)
        rest = np.empty(state.spring_rest_length.shape, x.dtype)
        out = {"particle_x": x, "particle_x_prev": np.empty_like(x), "particle_v": np.empty_like(x),
               "spring_rest_length": rest, "spring_plastic_strain": np.empty_like(rest)}
        _pack(state, *out.values())
    else:
        out = {n: getattr(state, n).to_numpy() for n in names if getattr(state, n, None) is not None}
    out.update(time=sim.solver.time, n_steps=sim.solver.n_steps)
    return out


def load(sim, snap: dict) -> None:
    """Write a :func:`snapshot` into ``sim`` (fields present in both with the same shape)."""
    state = sim.solver.state
    if STATE[0] in snap and all(n in snap for n in STATE):
        _unpack(state, *(snap[n] for n in STATE))
    for name, array in snap.items():
        field = getattr(state, name, None) if name not in STATE + ("time", "n_steps") else None
        if field is not None and tuple(field.shape) == array.shape[: len(field.shape)]:
            field.from_numpy(array)
    sim.solver.time, sim.solver.n_steps = snap["time"], snap["n_steps"]


@ti.kernel
def _pack(state: ti.template(), x: ti.types.ndarray(), x_prev: ti.types.ndarray(), v: ti.types.ndarray(),
          rest: ti.types.ndarray(), plastic: ti.types.ndarray()):
    for i in range(x.shape[0]):
        for k in ti.static(range(3)):
            x[i, k] = state.particle_x[i][k]
            x_prev[i, k] = state.particle_x_prev[i][k]
            v[i, k] = state.particle_v[i][k]
    for s in range(rest.shape[0]):
        rest[s] = state.spring_rest_length[s]
        plastic[s] = state.spring_plastic_strain[s]


@ti.kernel
def _unpack(state: ti.template(), x: ti.types.ndarray(), x_prev: ti.types.ndarray(), v: ti.types.ndarray(),
            rest: ti.types.ndarray(), plastic: ti.types.ndarray()):
    for i in range(x.shape[0]):
        for k in ti.static(range(3)):
            state.particle_x[i][k] = x[i, k]
            state.particle_x_prev[i][k] = x_prev[i, k]
            state.particle_v[i][k] = v[i, k]
    for s in range(rest.shape[0]):
        state.spring_rest_length[s] = rest[s]
        state.spring_plastic_strain[s] = plastic[s]


class SimWorker:
    """A worker process stepping a copy of ``sim``. :meth:`submit` starts a frame, :meth:`collect` waits for it
    and writes its state into ``sim``; one frame in flight at most."""

    def __init__(self, sim):

        ctx = mp.get_context("spawn")  # a fork would copy Taichi's and GGUI's threads and devices
        self.conn, child = ctx.Pipe()
        init = {**snapshot(sim, STATE + PINS), "push": sim.solver.push}
        # One Taichi thread unless asked otherwise: the frame is mostly the serialized kernel, and the other core
        # is lavapipe's (two busy Taichi threads made the can's frame 56 ms instead of 35, and its drawing 34 ms
        # instead of 21: measured under Xvfb, 2 vCPUs).
        threads = runtime.init_threads() or int(os.environ.get("CRUSHFX_THREADS") or 1)
        self.proc = ctx.Process(target=_serve, args=(child, sim.cfg, threads, init), daemon=True,
                                name="crushfx-sim")
        _start_clean(self.proc)
        child.close()
        self.pending = collections.deque()  # what each frame in flight was sent with (dicts), oldest first
        self.wait_ms = 0.0  # how long the last receive waited for the worker

    def submit(self, substeps: int, push, pick: tuple, meta: dict) -> None:
        """Queue one frame of ``substeps`` steps under ``push`` (3,) and ``pick`` (set_pick's arguments)."""
        assert len(self.pending) < DEPTH, "too many frames in flight"
        try:
            self.conn.send(("step", int(substeps), np.asarray(push, float), pick))
        except OSError:
            self.proc.join(timeout=1)
            raise RuntimeError(f"the simulation worker exited ({self.proc.exitcode})") from None
        self.pending.append(meta)

    def receive(self) -> tuple[dict, dict] | None:
        """Wait for the oldest frame in flight: (the worker's reply, the meta it was submitted with), None when
        nothing was in flight. UnstableError when the worker's state went non-finite."""
        if not self.pending:
            return None
        meta = self.pending.popleft()
        t0 = time.perf_counter()
        reply = self._recv()
        self.wait_ms = 1e3 * (time.perf_counter() - t0)
        if "error" in reply:
            raise UnstableError(reply["error"])
        return reply, meta

    def collect(self, sim) -> tuple[float, dict] | None:
        """:meth:`receive`, with the state written into ``sim``: (simulation ms, meta) or None."""
        got = self.receive()
        if got is None:
            return None
        load(sim, got[0]["state"])
        return got[0]["ms"], got[1]

    def discard(self, deadline: float = math.inf) -> None:
        """Wait for the frames in flight, if any, and drop them (before a reset; at :meth:`close`, only until
        ``deadline``, perf_counter s). A dead worker is found by the next :meth:`submit`."""
        while self.pending:
            self.pending.popleft()
            try:
                if self._recv(deadline) is None:
                    break
            except RuntimeError:
                break
        self.pending.clear()

    def call(self, op: str, *args) -> None:
        """Run ``op`` on the worker after the frames in flight (``tune``: Tuning.apply; ``reset``). A dead worker
        is found by the next :meth:`receive`."""
        try:
            self.conn.send((op, *args))
        except OSError:
            pass

    def close(self, timeout: float = 10.0) -> None:
        """Stop the worker: the frames in flight received and dropped first (their replies, unread, filled the
        pipe, so the worker blocked sending one and never read "close": closing the can's window took the whole
        join below), then "close"; a worker still busy after ``timeout`` s (a hung kernel) is terminated."""
        deadline = time.perf_counter() + timeout
        if self.proc.is_alive():
            self.discard(deadline)
            try:
                self.conn.send(("close",))
            except (BrokenPipeError, OSError):
                pass
            self.proc.join(timeout=max(deadline - time.perf_counter(), 0.1))
            if self.proc.is_alive():
                self.proc.terminate()
                self.proc.join(timeout=2)
            if self.proc.is_alive():  # SIGTERM held off (a stopped process): SIGKILL
                self.proc.kill()
                self.proc.join()
        self.conn.close()

    def _recv(self, deadline: float = math.inf) -> dict | None:
        """The worker's next reply, or None once ``deadline`` (perf_counter s) has passed without one."""
        try:
            while not self.conn.poll(min(0.5, max(deadline - time.perf_counter(), 0.0))):
                if not self.proc.is_alive():
                    raise EOFError
                if time.perf_counter() >= deadline:
                    return None
            reply = self.conn.recv()
        except (EOFError, OSError):
            self.proc.join(timeout=1)
            raise RuntimeError(f"the simulation worker exited ({self.proc.exitcode})") from None
        if "fatal" in reply:
            raise RuntimeError(f"the simulation worker failed: {reply['fatal']}")
        return reply


def _start_clean(proc) -> None:
    """Start a spawned process without the caller's __main__: spawn re-runs the main script in the child, and a
    script without an ``if __name__ == "__main__"`` guard would open a second window there (and hang)."""
    main = sys.modules["__main__"]
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        proc.start()
    finally:
        sys.modules["__main__"] = main


def _serve(conn, cfg, threads, init: dict) -> None:
    """The worker's loop: a Simulation of ``cfg`` started from ``init``, stepped on request."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the window's: it closes the worker
    try:
        from crushfx.simulation import Simulation

        runtime.init("cpu", threads=threads)
        sim = Simulation(cfg)
        load(sim, init)
        sim.apply_acceleration(init["push"])
        if sim.solver.contact is not None:
            sim.solver.contact.invalidate()  # the state was set from outside
    except Exception as exc:  # noqa: BLE001 - reported to the window, which raises it
        conn.send({"fatal": f"{type(exc).__name__}: {exc}"})
        return
    idle_from = time.perf_counter()  # when the worker last finished a request
    try:
        while True:
            msg = conn.recv()
            if msg[0] == "close":
                break
            _handle(conn, sim, msg, idle_from)
            idle_from = time.perf_counter()
    except (EOFError, OSError):  # the window is gone (closed, or killed with its X server)
        pass
    sim.close()


def _handle(conn, sim, msg: tuple, idle_from: float) -> None:
    """One request: ``step`` a frame and answer with its state, ``tune`` (Tuning.apply), or ``reset``."""
    op = msg[0]
    if op == "step":
        _, n, push, pick = msg
        t_in = time.perf_counter()
        sim.apply_acceleration(push)
        sim.solver.set_pick(*pick)
        t0 = time.perf_counter()
        try:
            sim.step(n)
        except UnstableError as exc:
            conn.send({"error": str(exc)})
            return
        t1 = time.perf_counter()
        state = snapshot(sim)
        # ms: the steps; extra_ms: this frame's other work here (input, packing); idle_ms: waiting for the request
        conn.send({"ms": 1e3 * (t1 - t0), "state": state, "idle_ms": 1e3 * (t_in - idle_from),
                   "extra_ms": 1e3 * (t0 - t_in + time.perf_counter() - t1), "cpu": time.process_time()})
    elif op == "tune":
        tuning, live = msg[1], msg[2]
        tuning.apply(sim, live)
    elif op == "reset":
        sim.reset()
        sim.solver.set_pick(-1, (0.0, 0.0, 0.0))
