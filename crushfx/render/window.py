"""The interactive sandbox: a GGUI window where a person pushes, drags and tunes a soft body live.

Input becomes an acceleration and a pick force here (crushfx.render.input); the solver knows nothing of keys.
Drawing goes through the same SceneView, camera and lights as the offscreen recorder. The window's frame rate
and the simulation's step are decoupled: each drawn frame runs ``substeps`` solver steps of ``dt``.

Keys: W A S D push along the camera's ground axes, Q / E down / up; right-drag orbits, Z / X zoom in / out
(GGUI 1.7 reports no mouse-wheel events to Python), arrow keys move the camera, F makes it follow the body;
left-click picks the particle under the mouse and dragging pulls it with a spring; Space pauses, N steps one frame
while paused, R resets, P saves a PNG to recordings/, Esc quits.

Spring scenes on the CPU step on a worker process two frames ahead of the drawing (crushfx.render.pipeline), so a
frame costs max(simulate, draw) rather than their sum; ``self.sim`` is then the mirror the worker's state is
written into each frame, which the view, panel, picking and trace read.
"""

import math
import signal
import sys
import time
from datetime import datetime
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import taichi as ti

from crushfx import runtime
from crushfx.config import Model
from crushfx.errors import ConfigError, MeshError, UnstableError
from crushfx.export.base import into_place
from crushfx.physics import diagnostics
from crushfx.physics.fields import FieldGroup
from crushfx.physics.forces import kinetic_energy
from crushfx.render import input as inp
from crushfx.render import pipeline
from crushfx.render.camera import light_scene, make_camera
from crushfx.render.panel import LIVE, REBUILD_NOW, REBUILD_ON_RESET, Panel, Readout, Tuning, pick_spring
from crushfx.render.recorder import ImguiIni, SessionClock, VideoWriter, frame_from_window, steady_heap
from crushfx.render.view import SceneView

RECORDINGS = Path(__file__).resolve().parents[2] / "recordings"
PUSH_KEYS = "wasdqe"
ORBIT_YAW = math.pi  # radians of yaw for a drag across the whole window width
ORBIT_PITCH = 0.5 * math.pi  # radians of pitch for a drag across the whole height
MOVE_SPEED = 0.5  # arrow keys: camera distances per second
ZOOM_RATE = 1.0  # Z / X: e-folds of distance per second
SMOOTH = 0.1  # weight of the newest frame in the panel's moving averages
NONFINITE = "non-finite state: R resets (lower stiffness or dt)"  # the panel's message on a blow-up
FOLLOW_LIMIT = 1e3  # F: the longest move of the body's centre in one frame that the camera follows, in body sizes
WARMUP = 10  # frames left out of the summary's figures (kernel compilation)


def run_interactive(sim, scene_path, record=None, trace=None, max_frames: int | None = None,
                    start_frame: int = 0) -> None:
    """Open the window on ``sim`` and run until Esc, the window is closed, or ``max_frames`` frames are drawn.
    ``record``: an .mp4/.gif of what is shown; ``trace``: a JSON line per simulated frame, numbered as the headless
    trace is (``start_frame``: the frame ``sim`` holds, a resumed checkpoint's; R goes back to 0). Prints one summary
    line (fps, sim and draw ms per frame) to stderr at the end. SIGINT and SIGTERM close the window after the frame
    being drawn, the recording and the trace put in place, and raise checkpoint.Interrupted (exit 130 / 143); a
    second signal raises KeyboardInterrupt at once (the outputs are still put in place)."""
    from crushfx.checkpoint import Interrupted, StopRequest

    app = Sandbox(sim, Path(scene_path), record=record, trace=trace, start_frame=start_frame)
    stop = StopRequest()
    try:
        with stop:
            app.run(max_frames, stop)
    finally:
        app.close()
    print(app.summary(), file=sys.stderr)
    if stop.requested:
        raise Interrupted(stop.exit_code, f"interrupted by {signal.Signals(stop.signum).name}: the window closed "
                                          "after a whole frame")


class Sandbox:
    """One interactive session: window, camera, panel, the simulation (replaced on rebuilds) and its view."""

    def __init__(self, sim, scene_path: Path, record=None, trace=None, start_frame: int = 0):
        from crushfx.headless import TraceWriter

        self.sim = sim
        self.base_cfg = sim.cfg
        self.scene_path = scene_path
        render = sim.cfg.render
        steady_heap()  # GGUI's dropped meshes (see recorder.steady_heap)
        self.imgui_ini = ImguiIni(window=True)  # the panel is placed every frame: its saved layout is not needed
        self.window = ti.ui.Window(f"CrushFX: {scene_path.stem}", (render.width, render.height), vsync=False)
        self.canvas = self.window.get_canvas()
        self.scene = self.window.get_scene()
        self.gui = self.window.get_gui()
        self.ti_camera = make_camera(render)
        self.camera = inp.OrbitCamera.from_render(render)
        self.view = SceneView(sim, render)
        self.tuning = Tuning.from_config(sim.cfg)
        self.panel = self._make_panel()
        g = self.fields = FieldGroup()
        self.pick_line = g.vector(3, ti.f32, 2)
        g.finalize()
        self.writer = VideoWriter(record, render.fps, stream=True) if record else None  # a session has no end
        self.session_clock = SessionClock(render.fps)  # the recording follows the wall clock, as the window did
        self.tracer = TraceWriter(trace) if trace else None
        self.paused = False
        self.step_once = False
        self.quit = False
        self.screenshot = False
        # the panel's reset button and integrator switch: done at the next frame's start (as R is), not while the
        # panel is drawn, after the frame's step and before its trace row
        self.reset_asked = self.rebuild_asked = False
        self.message = ""
        self.alert = False  # the message is an error
        self.pick = -1  # picked particle, -1 none
        self.pick_depth = 0.0  # m along the ray at the moment of the pick
        self.pick_ray = None  # (origin, direction) of the current mouse ray while picking
        self.orbit_from = None  # cursor where the current right-drag was last seen
        self.follow_com = None  # F: the body's centre of mass the camera last followed to (None: not following)
        self.frames = 0  # drawn
        self.sim_frames = 0  # stepped in this session (the direct model's paused crush too)
        # the frame the shown state is at: frames simulated since t = 0 (the trace's "frame", as headless numbers it:
        # frame k is the state after k frames; a resumed checkpoint's frame counts, R goes back to 0)
        self.frame = start_frame
        self.readout = Readout(backend=runtime.backend())
        self.sim_ms: list[float] = []
        self.avg_frame_s: float | None = None  # the panel's moving averages (_update_readout)
        self.avg_steps = 0.0
        self.draw_ms: list[float] = []
        self.frame_end: list[float] = []  # perf_counter at the end of each drawn frame
        self.owns_sim = False
        self.split: dict[str, float] = {}
        self.pick_args = (-1, (0.0, 0.0, 0.0), 0.0, 0.0)  # what set_pick was last given (sent to the worker)
        self.shown = None  # the worker's frame now in the mirror: what it was submitted with (push, pick, paused)
        self.worker = pipeline.SimWorker(sim) if pipeline.problem(sim) is None else None
        self.start = time.perf_counter()
        self._measure_body()

    @property
    def direct(self) -> bool:
        """True for the direct-deformation model (seed 000 approach 2): its own panel and mouse mapping."""
        return getattr(self.sim.cfg, "model", None) is Model.DIRECT

    def _make_panel(self) -> Panel:
        if self.direct:
            from crushfx.direct.controls import DirectPanel

            return DirectPanel(self.sim)
        solver = self.sim.solver
        return Panel(self.sim.cfg, solver.plasticity is not None, solver.strain_limit is not None)

    def _measure_body(self) -> None:
        x = self.sim.arrays.positions
        self.extent = float(np.linalg.norm(x.max(axis=0) - x.min(axis=0))) or 1.0
        springs = self.sim.arrays.springs
        ring1 = self.sim.arrays.spring_ring <= 1
        edge = np.linalg.norm(x[springs[ring1, 0]] - x[springs[ring1, 1]], axis=1) if ring1.any() else None
        # A click picks within about one edge of the ray (or 3 % of the body when it has no springs).
        self.pick_radius = float(np.mean(edge)) if edge is not None and len(edge) else 0.03 * self.extent

    # -- the loop --------------------------------------------------------------------------------------------
    def run(self, max_frames: int | None = None, stop=None) -> None:
        last = None
        while self.window.running and not self.quit and not (stop is not None and stop.requested):
            now = time.perf_counter()
            self.split = {}  # this frame's parts, s (the trace gives them in ms)
            frame_s = now - last if last is not None else 0.0  # this frame's wall interval (the readout's)
            wall_dt, last = min(frame_s, 0.1), now  # the camera's step: a stalled frame moves it at most 0.1 s
            self._events()
            if self.quit:
                break
            self._camera_input(wall_dt)
            self.sim.apply_acceleration(inp.push_acceleration(
                {k for k in PUSH_KEYS if self.window.is_pressed(k)}, self.camera.position, self.camera.lookat,
                self.tuning.acceleration, self.camera.up))
            self._pick_input()
            t1 = time.perf_counter()
            # worker: frame k + 1 simulates there while frame k is drawn; else simulate frame k here
            sim_ms = self._exchange() if self.worker is not None else self._simulate()
            if sim_ms is not None:  # a frame that moved the body (a paused one reads no positions)
                self._follow()
            t2 = time.perf_counter()
            draw_ms = self._draw()
            t3 = time.perf_counter()
            stats = self._stats()
            self.split.update(input_ms=t1 - now, step_ms=t2 - t1, stats_ms=time.perf_counter() - t3)
            if sim_ms is not None and self.tracer is not None:
                self._trace(sim_ms, draw_ms, stats)
            self._update_readout(sim_ms, draw_ms, frame_s, stats)
            self.frames += 1
            self.frame_end.append(time.perf_counter())
            if max_frames is not None and self.frames >= max_frames:
                break

    def _events(self) -> None:
        if self.rebuild_asked:  # the frames on the worker are carried into the new simulation (not drawn)
            self.rebuild_asked = False
            self._rebuild(carry_state=True)
        if self.reset_asked:
            self.reset_asked = False
            self._reset()
        for e in self.window.get_events(ti.ui.PRESS):
            key = e.key
            if key == ti.ui.ESCAPE:
                self.quit = True
            elif key == ti.ui.SPACE:
                self.paused = not self.paused
            elif key in ("n", "N"):
                self.step_once = self.paused
            elif key in ("r", "R"):
                self._reset()
            elif key in ("p", "P"):
                self.screenshot = True
            elif key in ("f", "F"):
                self.follow_com = None if self.follow_com is not None else self.sim.center_of_mass()
            elif self.direct and key in (ti.ui.LMB, ti.ui.RMB):
                if not self._on_panel(self.window.get_cursor_pos()):  # seed 000's mouse
                    if key == ti.ui.RMB:
                        self._reset()  # right: the crush back to its start, as R
                    else:
                        self.sim.toggle()  # left: start or pause the crush
            elif key == ti.ui.LMB:
                self._start_pick()

    def _camera_input(self, wall_dt: float) -> None:
        w = self.window
        cursor = w.get_cursor_pos()
        if w.is_pressed(ti.ui.RMB) and not self.direct:
            if self.orbit_from is not None:
                du, dv = cursor[0] - self.orbit_from[0], cursor[1] - self.orbit_from[1]
                self.camera.orbit(-du * ORBIT_YAW, -dv * ORBIT_PITCH)  # grab the scene and turn it
            self.orbit_from = cursor
        else:
            self.orbit_from = None
        step = MOVE_SPEED * self.camera.distance * wall_dt
        fwd = step * (w.is_pressed(ti.ui.UP) - w.is_pressed(ti.ui.DOWN))
        right = step * (w.is_pressed(ti.ui.RIGHT) - w.is_pressed(ti.ui.LEFT))
        if fwd or right:
            self.camera.move(fwd, right)
        zoom = w.is_pressed("x") - w.is_pressed("z")
        if zoom:
            self.camera.zoom(math.exp(ZOOM_RATE * zoom * wall_dt))

    def _follow(self) -> None:
        """F: the camera moves with the body (input.follow); a frame's move past FOLLOW_LIMIT body sizes is a
        diverged state's, not followed."""
        if self.follow_com is not None:
            self.follow_com = inp.follow(self.camera, self.sim.center_of_mass(), self.follow_com, self.pick >= 0,
                                         FOLLOW_LIMIT * self.extent)

    # -- picking ---------------------------------------------------------------------------------------------
    def _on_panel(self, cursor) -> bool:
        """The cursor is on the panel, which GGUI keeps at its first size in pixels when the window is resized."""
        render = self.sim.cfg.render
        return self.panel.contains(cursor, self.window.get_window_shape(), (render.width, render.height))

    def _start_pick(self) -> None:
        cursor = self.window.get_cursor_pos()
        if self._on_panel(cursor):
            return
        origin, d = self.camera.ray(cursor, self.window.get_window_shape())
        x = self.sim.positions()
        k = inp.nearest_on_ray(x, origin, d, self.pick_radius, layer=0.25 * self.extent)
        if k >= 0:
            self.pick = k
            self.pick_depth = float(np.dot(x[k] - origin, d))

    def _pick_input(self) -> None:
        solver = self.sim.solver
        if self.pick >= 0 and not self.window.is_pressed(ti.ui.LMB):
            self.pick, self.pick_ray = -1, None
            self._set_pick(solver, -1, (0.0, 0.0, 0.0))
        if self.pick < 0:
            return
        origin, d = self.camera.ray(self.window.get_cursor_pos(), self.window.get_window_shape())
        self.pick_ray = (origin, d)
        k, c = pick_spring(float(self.sim.arrays.masses.sum()), float(self.sim.arrays.masses[self.pick]),
                           self.sim.dt, self.tuning.drag_hz)
        self._set_pick(solver, self.pick, inp.point_on_ray(origin, d, self.pick_depth), k, c)

    def _set_pick(self, solver, index: int, target, stiffness: float = 0.0, damping: float = 0.0) -> None:
        self.pick_args = (int(index), tuple(map(float, target)), float(stiffness), float(damping))
        solver.set_pick(*self.pick_args)

    # -- simulate, draw, record ------------------------------------------------------------------------------
    def _simulate(self) -> float | None:
        """Run one frame of substeps unless paused; returns its wall time in ms, None when nothing ran."""
        if self.paused and not self.step_once:
            return None
        self.step_once = False
        crushing = getattr(self.sim, "running", True)  # the direct model's crush, paused by its left button
        t0 = time.perf_counter()
        try:
            self.sim.step(self.tuning.substeps)  # paused, the direct model only redraws with the panel's clamp
        except UnstableError as exc:
            self._unstable(exc)
            return None
        ti.sync()
        self.sim_frames += 1  # stepped (the recording starts after the first: the kernels have compiled)
        if not crushing:  # time stood still: no frame of the state (the trace's frame k stays k frames from t = 0)
            return None
        self.frame += 1
        return 1e3 * (time.perf_counter() - t0)

    def _unstable(self, exc) -> None:
        """Pause on a non-finite state and say so, in the panel and once on stderr."""
        if not (self.paused and self.message == NONFINITE):
            print(f"unstable: {exc}", file=sys.stderr)
        self.paused = True
        self.message, self.alert = NONFINITE, True

    def _submit(self) -> None:
        """Start the next frame on the worker unless paused, with the push and pick just set on the mirror."""
        if self.paused and not self.step_once:
            return
        self.step_once = False
        meta = {"push": self.sim.solver.push.copy(), "pick": self.pick, "pick_ray": self.pick_ray,
                "paused": self.paused, "substeps": self.tuning.substeps}
        self.worker.submit(self.tuning.substeps, meta["push"], self.pick_args, meta)

    def _exchange(self) -> float | None:
        """Take the worker's oldest frame k, queue frame k + DEPTH (before the mirror is written, so the worker
        does not wait), then write frame k into the mirror; frame k's simulation ms, None when none came."""
        running = not self.paused or self.step_once
        try:  # keep DEPTH frames in flight while running; drain them while paused
            got = self.worker.receive() if len(self.worker.pending) >= (pipeline.DEPTH if running else 1) else None
            self._submit()
        except UnstableError as exc:  # the frame in flight behind it fails too: said once
            self._unstable(exc)
            return None
        except RuntimeError as exc:  # the worker died or could not start: go on in this process from the mirror
            print(f"{exc}; simulating in the window's process", file=sys.stderr)
            self.worker.close()
            self.worker = None
            if self.sim.solver.contact is not None:
                self.sim.solver.contact.invalidate()
            return self._simulate()
        if got is None:
            return None
        reply, self.shown = got
        self.shown = {**self.shown, "idle_ms": reply["idle_ms"], "extra_ms": reply["extra_ms"], "cpu": reply["cpu"]}
        pipeline.load(self.sim, reply["state"])
        self.sim_frames += 1
        self.frame += 1
        return reply["ms"]

    def _collect(self) -> None:
        """The worker's frame in flight into the mirror (before a rebuild carries the mirror's state on): one more
        frame of the state, though not drawn (no trace row)."""
        try:
            if self.worker.collect(self.sim) is not None:
                self.frame += 1
        except (UnstableError, RuntimeError):  # a dead worker is replaced by the rebuild anyway
            pass

    def _draw(self) -> float:
        t0 = time.perf_counter()
        render = self.sim.cfg.render
        self.view.update()
        t1 = time.perf_counter()
        self.canvas.set_background_color(tuple(render.background))
        self.camera.apply(self.ti_camera)
        self.scene.set_camera(self.ti_camera)
        light_scene(self.scene, render, self.camera.position, self.camera.lookat)
        self.view.draw(self.scene)
        if self.pick >= 0 and self.pick_ray is not None:
            target = inp.point_on_ray(*self.pick_ray, self.pick_depth)
            self.pick_line.from_numpy(np.array([self.sim.positions()[self.pick], target], np.float32))
            self.scene.lines(self.pick_line, width=2.0, color=(1.0, 0.85, 0.2))
        self.canvas.scene(self.scene)
        t2 = time.perf_counter()
        changed, clicked = self.panel.draw(self.gui, self.tuning, self.readout)
        self._apply(changed, clicked)
        t3 = time.perf_counter()
        # recorded from the first simulated frame on (not the seconds the kernels compile), at the wall clock's pace
        recording = self.writer is not None and self.sim_frames > 0
        copies = self.session_clock.copies(time.perf_counter()) if recording else 0
        if copies or self.screenshot:
            image = frame_from_window(self.window)
            if copies:
                self.writer.append(image, copies)
            if self.screenshot:
                self._save_png(image)
        t4 = time.perf_counter()
        self.window.show()  # lavapipe rasterizes the frame here and show() waits for it (vkQueueWaitIdle)
        t5 = time.perf_counter()
        self.split.update(view_ms=t1 - t0, scene_ms=t2 - t1, panel_ms=t3 - t2, show_ms=t5 - t4)
        return 1e3 * (t5 - t0)

    def _apply(self, changed: set, clicked: set) -> None:
        live = changed & set(LIVE)
        if live:
            self.tuning.apply(self.sim, live)
            if self.worker is not None:
                self.worker.call("tune", self.tuning, live)
        if changed & set(REBUILD_NOW):  # at the next frame's start (here, the frame's row mixed two frames)
            self.rebuild_asked = True
        if "reset" in clicked:  # at the next frame's start (here, the frame's row read 0 with the old ms)
            self.reset_asked = True
        if "pause" in clicked:
            self.paused = not self.paused

    def _save_png(self, image: np.ndarray) -> None:
        self.screenshot = False
        RECORDINGS.mkdir(parents=True, exist_ok=True)
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        path = RECORDINGS / f"{self.scene_path.stem}_{stamp}_{self.frames:05d}.png"
        with into_place(path) as tmp:
            imageio.imwrite(tmp, image)
        self.message, self.alert = f"saved {path}", False  # the folder too: recordings/ of the project

    def _stats(self) -> dict:
        """What the panel and the trace show of ``sim.stats()``: two kernels instead of its one summary of four
        reductions (on the can's 12,192 springs, two runs: 0.35-0.39 against 0.42-0.51 ms per call; the four
        kernels stats() ran before took 0.65 ms; its contact, memory and dt read-outs cost more again)."""
        if self.direct:
            return self.sim.stats()
        model, state, solver = self.sim.solver.model, self.sim.solver.state, self.sim.solver
        plastic = int(diagnostics.spring_strain_stats(model, state)[2]) if self.sim.arrays.n_springs else 0
        fractures = solver.fracture.fractures if solver.fracture is not None else 0
        return {"time": self.sim.time, "kinetic_energy": float(kinetic_energy(model, state)),
                "plastic_springs": plastic, "fractures": fractures, "backend": self.readout.backend}

    def _trace(self, sim_ms: float, draw_ms: float, stats: dict) -> None:
        pick, ray, paused = self.pick, self.pick_ray, self.paused
        extra = {"sim_ms": round(sim_ms, 3), "draw_ms": round(draw_ms, 3),
                 "wall": round(time.perf_counter() - self.start, 4), "substeps": self.tuning.substeps,
                 "cpu": round(time.process_time(), 4)}  # this process's CPU seconds (lavapipe's threads too)
        if self.worker is not None:  # the frame in the mirror was stepped with what it was submitted with
            pick, ray, paused = self.shown["pick"], self.shown["pick_ray"], self.shown["paused"]
            extra.update(accel=self.shown["push"].tolist(), wait_ms=round(self.worker.wait_ms, 3),
                         substeps=self.shown["substeps"],  # the slider's value then, not now (frames in flight)
                         worker_cpu=round(self.shown["cpu"], 4),
                         worker_idle_ms=round(self.shown["idle_ms"], 3),
                         worker_extra_ms=round(self.shown["extra_ms"], 3))
        extra["paused"] = paused  # True on a frame stepped with N while paused
        extra.update(lookat=self.camera.lookat.tolist(), follow=self.follow_com is not None)
        # this frame in the window: input, step (the worker: waiting for it and loading the mirror; else the
        # simulation), view update, scene set-up, panel, show (rasterize + present), stats; ms
        extra["split"] = {k: round(1e3 * v, 3) for k, v in self.split.items()}
        if pick >= 0 and ray is not None:
            origin, d = ray
            extra.update(pick=pick, pick_x=self.sim.positions()[pick].tolist(),
                         ray_origin=origin.tolist(), ray_direction=d.tolist())
        self.tracer.write(self.frame, self.sim, extra, stats)

    def _update_readout(self, sim_ms: float | None, draw_ms: float, frame_s: float, s: dict) -> None:
        """The panel's figures: moving averages of the frame interval (fps is its inverse: an average of 1 / dt
        over frames of 17 and 500 ms read 29 fps where 4 were drawn), of the steps and of the simulated time a
        frame ran (steps/s and the real-time factor divide them by it; a paused frame keeps the factor)."""
        r = self.readout
        if sim_ms is not None:
            self.sim_ms.append(sim_ms)
        self.draw_ms.append(draw_ms)
        ran = sim_ms is not None
        if frame_s > 0:  # frame 0 has no interval yet
            old = self.avg_frame_s
            self.avg_frame_s = frame_s if old is None else (1 - SMOOTH) * old + SMOOTH * frame_s
        fps = 1.0 / self.avg_frame_s if self.avg_frame_s else 0.0
        r.fps = fps
        # the shown frame's substeps: with the worker, the slider's value when it was submitted (frames in flight)
        steps = self.shown["substeps"] if self.worker is not None and self.shown else self.tuning.substeps
        self.avg_steps = (1 - SMOOTH) * self.avg_steps + SMOOTH * (steps if ran else 0)
        r.steps_per_s = self.avg_steps * fps
        real = steps * self.sim.dt * fps if ran else r.real_time
        r.real_time = (1 - SMOOTH) * r.real_time + SMOOTH * real
        r.sim_ms = (1 - SMOOTH) * r.sim_ms + SMOOTH * (sim_ms or 0.0) if ran else r.sim_ms
        r.draw_ms = (1 - SMOOTH) * r.draw_ms + SMOOTH * draw_ms
        r.time, r.kinetic_energy = s["time"], s["kinetic_energy"]
        r.plastic_springs, r.fractures = s["plastic_springs"], s["fractures"]
        r.paused, r.message, r.alert = self.paused, self.message, self.alert

    # -- reset and rebuild -----------------------------------------------------------------------------------
    def _reset(self) -> None:
        self.pick, self.pick_ray = -1, None
        self.message = ""
        if self.worker is not None:
            self.worker.discard()  # the frame in flight started from the state being reset
        if any(getattr(self.tuning, n) != getattr(self.sim.cfg.springs, n) for n in REBUILD_ON_RESET):
            self._rebuild(carry_state=False)
            return
        self.sim.reset()
        self.frame = 0  # back to the scene's start (a rebuild without the state: _rebuild)
        self._set_pick(self.sim.solver, -1, (0.0, 0.0, 0.0))
        if self.worker is not None:
            self.worker.call("reset")

    def _rebuild(self, carry_state: bool) -> None:
        """A new Simulation from the scene with the tuned values written in; with ``carry_state`` it continues
        from the current positions, velocities, rest lengths and time (an integrator switch)."""
        from crushfx.simulation import Simulation

        old = self.sim
        try:
            new = Simulation(self.tuning.config(self.base_cfg))
        except (ConfigError, MeshError) as exc:
            self.message, self.alert = f"cannot rebuild: {exc}", True
            return
        if self.worker is not None:
            while carry_state and self.worker.pending:
                self._collect()  # the frames in flight land in the old mirror, so the new one carries them on
            self.worker.close()
            self.worker = None
        if carry_state and new.n_particles == old.n_particles:
            _carry_state(old, new)
        else:  # the new simulation starts from the scene's start
            self.frame = 0
        self.view.destroy()
        old.close()  # close() is idempotent, so the caller closing the original again is harmless
        self.sim, self.owns_sim = new, True
        self.view = SceneView(new, new.cfg.render)
        self.panel = self._make_panel()
        self.pick, self.pick_ray = -1, None
        self.pick_args = (-1, (0.0, 0.0, 0.0), 0.0, 0.0)
        self.worker = pipeline.SimWorker(new) if pipeline.problem(new) is None else None
        self._measure_body()
        self.message, self.alert = f"rebuilt: {new.arrays.n_springs} springs, {new.cfg.solver.integrator.value}", False

    def close(self) -> None:
        """The recording and the trace put in place (or, if that fails, removed: nothing partial), then the worker,
        the window and the fields freed whatever happened."""
        from crushfx.headless import finish_outputs

        try:
            if self.worker is not None:
                self.worker.close()
                self.worker = None
        finally:
            try:
                path = finish_outputs(self.writer, None, self.tracer)
                if path is not None:
                    print(f"recorded {self.writer.frames} frames to {path}", file=sys.stderr)
            finally:
                self.view.destroy()
                self.fields.destroy()
                self.window.destroy()
                self.imgui_ini.restore()
                if self.owns_sim:  # a rebuilt simulation is ours; the one we were given is the caller's
                    self.sim.close()

    def summary(self) -> str:
        """One line: frames, fps over the frames after the first WARMUP (Taichi compiles kernels on first use),
        and the median sim and draw ms per frame."""
        sim = float(np.median(self.sim_ms[WARMUP:] or self.sim_ms or [0.0]))
        draw = float(np.median(self.draw_ms[WARMUP:] or self.draw_ms or [0.0]))
        t = self.frame_end
        fps = f"{(len(t) - 1 - WARMUP) / (t[-1] - t[WARMUP]):.1f}" if len(t) > WARMUP + 1 else "n/a"
        return (f"interactive: {self.frames} frames, {fps} fps after the first {WARMUP}; per frame (median): "
                f"sim {sim:.1f} ms, draw {draw:.1f} ms; {self.tuning.substeps} steps a frame at the end")


def _carry_state(old, new) -> None:
    """Copy the dynamic state (fields present in both) from one simulation to another built on the same body."""
    for name in pipeline.STATE:  # the fields the worker sends each frame
        src, dst = getattr(old.solver.state, name, None), getattr(new.solver.state, name, None)
        if src is not None and dst is not None and src.shape == dst.shape:
            dst.from_numpy(src.to_numpy())
    new.solver.time = old.solver.time
    new.solver.n_steps = old.solver.n_steps
    if new.solver.contact is not None:  # its build may have detected at the rest pose (solver.xpbd_substeps)
        new.solver.contact.invalidate()
