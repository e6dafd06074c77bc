"""State checkpoints (``--save-state FILE.npz``, ``--checkpoint-every K``, ``--resume FILE.npz``) and the
interruption guard of a headless run.

A checkpoint holds everything a step reads that the scene file does not rebuild: every field of the body's
state (spring model: positions, previous positions, velocities, the velocity buffer, pins and pin velocities,
plastic rest lengths and plastic strain; direct model: both vertex buffers, deviation, centroid), the live
parameters the window can change (masses, per-spring stiffness, damping, push), time, step count (the
integrator's (re)start kick is ``steps == 0``) and the frame it shows. Press positions are functions of time,
dt follows from the arrays. A fracturing body also keeps a host topology (cracked triangles, split nodes,
cooldowns, element plasticity); that is not saved, so fracture scenes refuse ``--save-state`` and
``--resume`` with a ConfigError rather than resume wrongly.

Arrays keep their field dtype (float32 stays float32), so on the CPU a resumed run continues bit for bit.
The file is written to a temporary name in the same directory and renamed into place when complete.
"""

from __future__ import annotations

import json
import os
import signal
import tempfile
import weakref
from pathlib import Path

import numpy as np
import taichi as ti
from taichi.lang.field import Field
from taichi.lang.util import to_numpy_type

from crushfx.direct.simulation import DirectSimulation, unit_vector
from crushfx.errors import ConfigError
from crushfx.physics.contact.pieces import MAX_SLOTS
from crushfx.physics.fields import FieldReader, FieldWriter

FORMAT = 2  # 2: the config compared on resume holds render.fps

# The meta record's keys and their kinds (a hand-edited file is checked against these before anything is written)
_NUMBER, _VEC3 = (int, float), "vec3"
_META = {"frame": int, "config": str, "n_particles": int, "time": _NUMBER, "model": str, "steps": int}
_META_MODEL = {
    "springs": {"n_springs": int, "dt": _NUMBER, "damping": _NUMBER, "push": _VEC3, "gravity": _VEC3},
    "direct": {"next_key": int, "running": bool, "direction": _VEC3, "params": dict},
}
_META_CONTACT = {"detections": int, "stale": bool, "cell": _NUMBER}


def _fields(obj) -> dict:
    """{attribute name: Taichi field} of an object's state, each field once (aliases dropped)."""
    out, seen = {}, set()
    for name, value in vars(obj).items():
        if isinstance(value, Field) and id(value) not in seen:
            seen.add(id(value))
            out[name] = value
    return out


_READERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # simulation -> its FieldReader


def _reader(sim, fields: tuple) -> FieldReader:
    """One FieldReader per simulation (and field list): every later save of a run reuses its compiled kernel."""
    cached = _READERS.get(sim)
    if cached is None or tuple(map(id, cached.fields)) != tuple(map(id, fields)):
        cached = _READERS[sim] = FieldReader(fields)
    return cached


def _is_direct(sim) -> bool:
    return hasattr(sim, "deformed")


def _physics_config(cfg) -> str:
    """The config as JSON without the render section (a resumed run may render differently), but for render.fps:
    it sets a frame's simulated time (xpbd's and the direct model's step, the exports' frame times)."""
    data = cfg.to_dict()
    data["render"] = {"fps": data.get("render", {}).get("fps")}
    return json.dumps(data, sort_keys=True)


def _without_substeps(config: str) -> str:
    """A _physics_config JSON without solver.substeps (unchanged when it is not one)."""
    try:
        data = json.loads(config)
        data["solver"].pop("substeps", None)
    except (TypeError, ValueError, KeyError, AttributeError):
        return config
    return json.dumps(data, sort_keys=True)


def _differing_keys(saved: str, current: str, most: int = 3) -> str:
    """The dotted keys (at most ``most``, then "...") whose values differ between two _physics_config JSONs."""
    def flat(value, prefix=""):
        if isinstance(value, dict):
            return {k: v for key, item in value.items() for k, v in flat(item, f"{prefix}{key}.").items()}
        return {prefix[:-1]: value}

    try:
        a, b = flat(json.loads(saved)), flat(json.loads(current))
    except (TypeError, ValueError):
        return "the config"
    keys = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    return ", ".join(keys[:most]) + (", ..." if len(keys) > most else "") if keys else "the config"


def resumable(sim) -> bool:
    """Can this simulation's state be checkpointed (check_resumable does not refuse it)?"""
    try:
        check_resumable(sim)
    except ConfigError:
        return False
    return True


def check_resumable(sim) -> None:
    """Raise ConfigError when this simulation's state cannot be checkpointed faithfully."""
    solver = getattr(sim, "solver", None)
    _refuse(getattr(solver, "bending", None) is not None, getattr(solver, "fracture", None) is not None)


def _refuse(hinges: bool, fracture: bool) -> None:
    """ConfigError for a scene with xpbd's dihedral hinges or with fracture: their state is not all saved."""
    if hinges:
        raise ConfigError("--save-state/--resume: scenes with springs.dihedral_stiffness > 0 cannot be checkpointed "
                          "(the hinges' plastic rest angles are not saved)")
    if fracture:
        raise ConfigError("--save-state/--resume: fracture scenes cannot be checkpointed (the cracked topology "
                          "is not saved); run them without --save-state, --checkpoint-every and --resume")


def save_state(sim, path: str | Path, frame: int, outputs: dict | None = None) -> Path:
    """Write ``sim``'s state, showing video frame ``frame``, to ``path`` (.npz) atomically; returns the path.
    ``outputs``: {option: path} of the files its run writes (--out, --trace, --export), recorded so that a run
    resumed from it is refused writing over them (:func:`written_by_the_run`)."""
    check_resumable(sim)
    path = Path(path)
    if path.suffix.lower() != ".npz":
        raise ConfigError(f"--save-state {path}: must end in .npz")
    named = {f"state/{k}": f for k, f in _fields(sim.solver.state).items()}
    meta = {"format": FORMAT, "frame": int(frame), "config": _physics_config(sim.cfg),
            "n_particles": int(sim.n_particles), "time": float(sim.time),
            "outputs": {option: str(Path(p).resolve()) for option, p in (outputs or {}).items() if p is not None}}
    contact = getattr(getattr(sim, "solver", None), "contact", None)
    if contact is not None:  # the cached pairs and bounds: a resumed run detects when the uninterrupted one does
        named.update({f"contact/{k}": f for k, f in _fields(contact).items()})
        meta["contact"] = {"detections": contact.detections, "stale": contact.stale, "cell": contact.cell}
    arrays = dict(zip(named, _reader(sim, tuple(named.values())).read(), strict=True))
    if _is_direct(sim):
        meta.update(model="direct", steps=int(sim.n_steps), next_key=int(sim._next_key), running=bool(sim.running),
                    direction=sim.solver.direction.tolist(),
                    params={k: float(getattr(sim, k)) for k in DirectSimulation.CONTROLS})
    else:
        s = sim.solver
        meta.update(model="springs", steps=int(s.n_steps), n_springs=int(sim.arrays.n_springs), dt=float(s.dt),
                    damping=float(s.damping), push=s.push.tolist(), gravity=s.gravity.tolist())
        arrays["host/masses"] = np.asarray(sim.arrays.masses, np.float64)
        arrays["host/stiffness"] = np.asarray(s.stiffness, np.float64)
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".partial.npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; a checkpoint is an ordinary output file
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def written_by_the_run(meta: dict, outputs: dict) -> tuple[str, Path] | None:
    """(option, path) of ``outputs`` ({option: path}) that the run which saved ``meta``'s checkpoint wrote too (its
    video, trace or export folder) and that exists, else None: a resumed run writing there would replace the frames
    before it. The caller leaves out an export of files per frame, which a resumed run continues in the same
    folder (frame_00004.ply after frame_00003.ply)."""
    recorded = meta.get("outputs")  # older checkpoints have none; a hand edit may hold anything
    before = {p for p in recorded.values() if isinstance(p, str)} if isinstance(recorded, dict) else set()
    for option, path in outputs.items():
        if path is not None and str(Path(path).resolve()) in before and Path(path).exists():
            return option, Path(path)
    return None


def read_meta(path: str | Path) -> dict:
    with _open(path) as data:
        return _meta(path, data)


def _open(path):
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"--resume {path}: a folder, not a checkpoint")
    if not path.is_file():
        raise ConfigError(f"--resume {path}: no such checkpoint")
    try:
        return _Members(path, np.load(path, allow_pickle=False))
    except Exception as exc:  # a truncated or foreign file: zipfile, OSError, ValueError ...
        raise ConfigError(f"--resume {path}: not a CrushFX checkpoint ({type(exc).__name__})") from None


class _Members:
    """A checkpoint's arrays (np.load's NpzFile) whose reads fail in one line: a damaged member (a bad CRC, a
    truncated entry) raised zipfile's traceback from deep inside a check."""

    def __init__(self, path: Path, npz):
        self.path, self.npz, self.files = path, npz, npz.files

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.npz[name]
        except KeyError:
            raise
        except Exception as exc:  # zipfile.BadZipFile, zlib.error, EOFError, ValueError of a damaged entry
            raise ConfigError(f"--resume {self.path}: {name} is damaged ({type(exc).__name__}: {exc})") from None

    def __contains__(self, name: str) -> bool:
        return name in self.npz

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.npz.close()


def _meta(path, data) -> dict:
    try:
        meta = json.loads(bytes(data["meta"]).decode())
        if not isinstance(meta, dict) or "format" not in meta:
            raise ValueError
    except Exception:
        raise ConfigError(f"--resume {path}: not a CrushFX checkpoint (no readable meta record)") from None
    if meta["format"] != FORMAT:
        raise ConfigError(f"--resume {path}: written by another CrushFX version (checkpoint format "
                          f"{meta['format']!r}; this one reads {FORMAT}): run the scene again to make a new one")
    _check_meta(path, meta, _META)
    if meta["model"] not in _META_MODEL:
        raise ConfigError(f"--resume {path}: meta record: model must be one of {sorted(_META_MODEL)}")
    _check_meta(path, meta, _META_MODEL[meta["model"]])
    if meta["frame"] < 0 or meta["steps"] < 0:
        raise ConfigError(f"--resume {path}: meta record: frame and steps must be >= 0")
    if "contact" in meta:
        if not isinstance(meta["contact"], dict):
            raise ConfigError(f"--resume {path}: meta record: contact must be a table")
        _check_meta(path, meta["contact"], _META_CONTACT, "contact.")
        if meta["contact"]["cell"] <= 0 or meta["contact"]["detections"] < 0:
            raise ConfigError(f"--resume {path}: meta record: contact.cell must be > 0 and contact.detections >= 0")
    return meta


def _check_meta(path, record: dict, schema: dict, prefix: str = "") -> None:
    """ConfigError naming the first key of ``schema`` that ``record`` (a hand-edited file, say) lacks or holds with
    another type: a whole number, a finite number, a bool, a string, a table or three finite numbers."""
    for key, kind in schema.items():
        value = record.get(key)
        if kind == _VEC3:
            ok = isinstance(value, list) and len(value) == 3 and all(_finite(v) for v in value)
        elif kind is _NUMBER:
            ok = _finite(value)
        else:
            ok = isinstance(value, kind) and (kind is bool or not isinstance(value, bool))
        if not ok:
            what = "is missing" if key not in record else f"has a bad value {json.dumps(value)[:40]}"
            raise ConfigError(f"--resume {path}: meta record: {prefix}{key} {what}")


def _finite(value) -> bool:
    return isinstance(value, _NUMBER) and not isinstance(value, bool) and bool(np.isfinite(value))


def check_file(path: str | Path, cfg) -> dict:
    """What ``--resume`` checks with the scene's config alone, before the scene is built (a hand-edited or foreign
    checkpoint is refused at once, not after the scene's kernels compiled): the meta record, the model and config
    it was saved from, and its host values (the spring model's masses and stiffness against the meta record's own
    counts, the direct model's panel values, direction and timeline position). ConfigError naming the file;
    returns the meta record. :func:`load_state` checks it again, then against the built scene."""
    if cfg.model == "springs":  # what check_resumable refuses once built (xpbd makes hinges of dihedral springs)
        _refuse(cfg.solver.integrator == "xpbd" and cfg.springs.dihedral_stiffness > 0, cfg.fracture.enabled)
    with _open(path) as data:
        meta = _meta(path, data)
        _same_scene(path, meta, cfg, built=False)
        if meta["model"] == "springs":
            _springs_host(meta, data, path)
        else:
            _direct_host(cfg, meta, path)
    return meta


def _same_scene(path, meta: dict, cfg, built: bool = True) -> None:
    """ConfigError unless ``meta`` was saved from ``cfg``'s model and physics config. Before an xpbd scene with
    dt = "auto" is built (``built`` false) its solver.substeps is left out: the solver sets it when it is made."""
    model = str(cfg.model)
    if meta["model"] != model:
        raise ConfigError(f"--resume {path}: saved from a {meta['model']} model scene, this one is {model}")
    saved, current = meta["config"], _physics_config(cfg)
    if not built and cfg.solver.integrator == "xpbd" and cfg.solver.dt == "auto":
        saved, current = _without_substeps(saved), _without_substeps(current)
    if saved != current:
        keys = _differing_keys(saved, current)
        raise ConfigError(f"--resume {path}: saved from another scene or config ({keys} differ; resume with the "
                          "same scene and --set options: only render.* but render.fps may differ)")


def load_state(sim, path: str | Path) -> int:
    """Restore ``sim`` (built from the same scene) from ``path``; returns the video frame the state shows.
    Raises ConfigError naming the file when it is unreadable or belongs to another scene or config."""
    check_resumable(sim)
    with _open(path) as data:
        meta = _meta(path, data)
        model = "direct" if _is_direct(sim) else "springs"
        _same_scene(path, meta, sim.cfg)
        if meta["n_particles"] != sim.n_particles:
            raise ConfigError(f"--resume {path}: saved with {meta['n_particles']} particles, the scene has "
                              f"{sim.n_particles}")
        fields = _fields(sim.solver.state)
        arrays = _saved_arrays(data, "state", fields, f"--resume {path}: field")
        for name, field in fields.items():
            if arrays[name].dtype != to_numpy_type(field.dtype):
                raise ConfigError(f"--resume {path}: field {name} was saved as {arrays[name].dtype} (another "
                                  "precision)")
        if model == "springs" and meta["n_springs"] != sim.arrays.n_springs:
            raise ConfigError(f"--resume {path}: saved with {meta['n_springs']} springs, the scene has "
                              f"{sim.arrays.n_springs}")
        _check_state_values(path, arrays)
        host = _springs_host(meta, data, path) if model == "springs" else _direct_host(sim.cfg, meta, path)
        targets, values = list(fields.values()), list(arrays.values())
        contact = _saved_contact(sim, meta, data, path) if model == "springs" else None
        if contact is not None:
            _check_contact_values(path, sim.solver.contact, dict(zip(_fields(sim.solver.contact), contact[1],
                                                                     strict=True)))
            targets += contact[0]
            values += contact[1]
        FieldWriter(targets).write(values)  # everything checked first, then one launch and one compile
        if model == "direct":
            sim.time, sim.n_steps, sim._next_key = meta["time"], meta["steps"], meta["next_key"]
            sim.running = meta["running"]
            sim.solver.direction = host["direction"]
            for k, v in host["params"].items():
                setattr(sim, k, v)
            sim.refresh()
        else:
            _restore_springs(sim, meta, *host)
            if contact is not None:
                c, cc = meta["contact"], sim.solver.contact
                cc.detections, cc.stale, cc.cell = int(c["detections"]), bool(c["stale"]), float(c["cell"])
    return int(meta["frame"])


# state fields whose values a step relies on beyond being finite: (least, greatest), None for no bound
_STATE_RANGES = {"particle_pinned": (0, 1), "spring_rest_length": (0.0, None), "spring_plastic_strain": (0.0, None)}


def _check_state_values(path, arrays: dict) -> None:
    """ConfigError naming the first saved state field with a NaN or Inf, or a value out of its range (a pin flag
    other than 0 and 1, a negative rest length or plastic strain): a hand-edited state, refused before the step
    (a NaN position was reported as the scene going unstable, with a smaller dt to try)."""
    for name, a in arrays.items():
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise ConfigError(f"--resume {path}: field {name} holds NaN or Inf")
        low, high = _STATE_RANGES.get(name, (None, None))
        if (low is not None and np.any(a < low)) or (high is not None and np.any(a > high)):
            bounds = f"from {low} to {high}" if high is not None else f">= {low}"
            raise ConfigError(f"--resume {path}: field {name} must be {bounds}")


def _check_contact_values(path, contact, arrays: dict) -> None:
    """ConfigError unless self-contact's saved counts and the indices a step reads before its next detection (the
    cached and active pairs, the edges, the topological filter, the pieces' slots) lie within the scene's: an index
    out of range would read past a field."""
    def count(name, most):
        value = int(arrays[name])
        if not 0 <= value <= most:
            raise ConfigError(f"--resume {path}: contact field {name} must be from 0 to {most}, got {value}")
        return value

    n = count("n_live", contact.model.n_particles)
    n_tris, n_edges = count("n_tris", contact.model.n_triangles), count("n_edges", contact.edge_ends.shape[0])
    count("n_slots", MAX_SLOTS)
    starts = arrays["near_start"][:n + 1]
    if starts[0] != 0 or np.any(np.diff(starts) < 0) or starts[-1] > len(arrays["near_other"]):
        raise ConfigError(f"--resume {path}: contact field near_start is not a list of offsets")
    cap = contact.capacity
    rows = (("vt_pairs", count("n_vt", cap), (n, n_tris)), ("ee_pairs", count("n_ee", cap), (n_edges, n_edges)),
            ("vt_active", count("n_vt_active", cap), (n,) * 4), ("ee_active", count("n_ee_active", cap), (n,) * 4),
            ("edge_ends", n_edges, (n, n)), ("near_other", int(starts[-1]), (n,)), ("piece", n, (MAX_SLOTS,)),
            ("slot_group", MAX_SLOTS, (MAX_SLOTS,)))
    for name, used, bounds in rows:  # each row's columns below their bounds
        a = arrays[name][:used].reshape(used, len(bounds))
        if np.any(a < 0) or np.any(a >= np.array(bounds)):
            raise ConfigError(f"--resume {path}: contact field {name} holds an index out of range")


def _saved_arrays(data, prefix: str, fields: dict, what: str) -> dict:
    """The saved arrays ``prefix/<name>`` for ``fields``, each read from the archive once (every ``data[key]`` of
    an npz reads its member again); ConfigError "``what`` <name> is missing or has another shape"."""
    arrays = {}
    for name, field in fields.items():
        key = f"{prefix}/{name}"
        array = data[key] if key in data.files else None
        if array is None or array.shape != field.shape + _components(field):
            raise ConfigError(f"{what} {name} is missing or has another shape")
        arrays[name] = array
    return arrays


def _saved_contact(sim, meta: dict, data, path) -> tuple[list, list] | None:
    """Self-contact's fields and their saved arrays (None without self-contact)."""
    contact = sim.solver.contact
    if contact is None:
        return None
    if "contact" not in meta:
        raise ConfigError(f"--resume {path}: saved without self-contact state (another contact.self)")
    fields = _fields(contact)
    arrays = _saved_arrays(data, "contact", fields, f"--resume {path}: contact field")
    return list(fields.values()), list(arrays.values())


def _components(field) -> tuple:
    if isinstance(field, ti.MatrixField):
        return (field.n,) if field.m == 1 else (field.n, field.m)
    return ()


def _springs_host(meta: dict, data, path) -> tuple[np.ndarray, np.ndarray]:
    """The saved masses and stiffness, checked (with the meta's particles, springs, dt and damping) before anything
    is written."""
    what = f"--resume {path}:"
    host = []
    for key, n, low in (("host/masses", meta["n_particles"], "> 0"), ("host/stiffness", meta["n_springs"], ">= 0")):
        a = data[key] if key in data.files else None
        if a is None or a.shape != (n,) or a.dtype.kind != "f":
            raise ConfigError(f"{what} {key} is missing or is not ({n},) floats")
        if not (np.all(np.isfinite(a)) and np.all(a > 0 if low == "> 0" else a >= 0)):
            raise ConfigError(f"{what} {key} must be finite and {low}")
        host.append(a)
    if meta["dt"] <= 0 or meta["damping"] < 0:
        raise ConfigError(f"{what} meta record: dt must be > 0 and damping >= 0")
    return host[0], host[1]


def _direct_host(cfg, meta: dict, path) -> dict:
    """The direct model's saved direction, panel values and timeline position (against ``cfg``'s timeline),
    checked as its setters check them (ConfigError)."""
    _check_meta(path, meta["params"], dict.fromkeys(DirectSimulation.CONTROLS, _NUMBER), "params.")
    keys = len(cfg.direct.timeline)
    if not 0 <= meta["next_key"] <= keys:  # the next timeline key to apply: -1 indexed from the end
        raise ConfigError(f"--resume {path}: meta record: next_key must be from 0 to {keys} (the scene's timeline "
                          f"keys), got {meta['next_key']}")
    try:
        return {"direction": unit_vector(meta["direction"], "direction"),
                "params": DirectSimulation.checked_controls(meta["params"])}
    except ValueError as exc:
        raise ConfigError(f"--resume {path}: meta record: {exc}") from None


def _restore_springs(sim, meta: dict, masses: np.ndarray, stiffness: np.ndarray) -> None:
    s = sim.solver
    if not np.array_equal(masses, sim.arrays.masses):
        s.set_masses(masses)
    if not np.array_equal(stiffness, s.stiffness):
        s.set_stiffness(stiffness)
    if meta["damping"] != s.damping:
        s.set_damping(meta["damping"])
    s.set_gravity(meta["gravity"])
    s.set_push(meta["push"])
    s.dt = meta["dt"]
    s.time, s.n_steps = meta["time"], meta["steps"]


class StopRequest:
    """While active, SIGINT and SIGTERM ask the run to stop at the end of the current frame instead of killing it
    mid-step (so the video and trace end on a whole frame, and the checkpoint holds the next one); a second signal
    raises :class:`Interrupted` at once (its own exit code: 143 for SIGTERM), except after :meth:`hold` (the
    outputs being put in place: a signal then waits for them). ``signum`` is the first signal received, or None."""

    def __init__(self):
        self.signum = None
        self._old = {}
        self._hold = False

    def hold(self) -> None:
        """From now until it ends, every signal is only recorded (none raises): the outputs of the frames so far are
        being finished whole."""
        self._hold = True

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: leave signals alone
                pass
        return self

    def _handle(self, signum, _frame):
        if self.signum is None:
            self.signum = signum
        elif not self._hold:
            raise Interrupted(128 + int(signum), f"interrupted again by {signal.Signals(signum).name}: stopped at "
                              "once, without a checkpoint; the video, trace and exports hold the frames so far")

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def exit_code(self) -> int:
        """128 + the signal number, the shell's convention (130 for Ctrl-C, 143 for SIGTERM)."""
        return 128 + int(self.signum or signal.SIGINT)


class Interrupted(KeyboardInterrupt):
    """A headless run stopped by a signal after a whole frame: ``exit_code`` (128 + signal), ``message`` (one
    line: the frame reached and the checkpoint written, or why none was)."""

    def __init__(self, exit_code: int, message: str):
        super().__init__(message)
        self.exit_code, self.message = exit_code, message


def interrupted_at_the_end(stop: StopRequest, frames: int, state_path) -> Interrupted:
    """A signal while the outputs of a finished run were put in place (it waited for them): every output is whole."""
    saved = f"; the checkpoint of frame {frames} is in {state_path}" if state_path is not None else ""
    return Interrupted(stop.exit_code, f"interrupted by {signal.Signals(stop.signum).name} after the last frame: "
                                       f"every frame rendered and every output complete{saved}")


def interrupted(sim, stop: StopRequest, frame: int, state_path, out: Path, outputs: dict | None = None
                ) -> Interrupted:
    """Write the checkpoint of an interrupted run, the state of ``frame`` (the first it did not render), to
    ``save_state`` (else beside the video) and describe it (``outputs``: as :func:`save_state` records them)."""
    name = signal.Signals(stop.signum).name
    if not resumable(sim):
        return Interrupted(stop.exit_code, f"interrupted by {name} before frame {frame}; no checkpoint (fracture "
                                           "scenes cannot be resumed)")
    path = save_state(sim, Path(state_path) if state_path is not None else Path(out).with_suffix(".interrupted.npz"),
                      frame, outputs)
    return Interrupted(stop.exit_code, f"interrupted by {name} before frame {frame}; its state saved to {path} "
                                       f"(continue with --resume {path})")
