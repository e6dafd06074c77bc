"""Scene configuration: frozen dataclasses, TOML loading, ``--set`` overrides and validation.

Every key of a scene file is a field below; unknown keys, wrong types and out-of-range values raise
:class:`ConfigError` naming the dotted key. A key left out takes the default written here, so a dict
with a few keys is a complete config. Units are SI (m, kg, s, N/m).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
import tomllib
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

import numpy as np

from crushfx.errors import ConfigError


class Integrator(StrEnum):
    SYMPLECTIC_EULER = "symplectic_euler"
    VERLET = "verlet"  # position (Stoermer) Verlet, second order
    IMPLICIT_EULER = "implicit_euler"  # linearised backward Euler (Baraff-Witkin), matrix-free CG
    XPBD = "xpbd"  # extended position-based dynamics as small steps (Macklin 2016, 2019): fast, always stable


class WallType(StrEnum):
    PLANE = "plane"
    BOX = "box"
    PRESS = "press"


class WallResponse(StrEnum):
    PROJECT = "project"  # place on the wall, restitution on the normal part, Coulomb friction on the tangent
    REVERT = "revert"  # the seed's response: back to the previous position


class Model(StrEnum):
    SPRINGS = "springs"
    DIRECT = "direct"


class Remesh(StrEnum):
    """How a fracture changes the mesh (physics/fracture/remesh.py)."""

    SPLIT = "split"  # O'Brien-Hodgins: duplicate the node, cut the elements the plane crosses at new edge nodes
    SNAP = "snap"  # the crack follows the existing edges nearest the plane: no new elements, cheaper, jaggier


def _f(default, **limits):
    """A field with validation limits: gt, ge, lt, le (numbers), choices (strings), length (vectors); inf=True
    also takes +inf (TOML ``inf``). A field without a default is one a table must give (_build)."""
    if isinstance(default, list | tuple | dict):
        return field(default_factory=lambda: type(default)(default), metadata=limits)
    return field(default=default, metadata=limits)


Vec3 = tuple[float, float, float]


MAX_SUBSTEPS = 100_000  # solver steps per rendered frame, given (solver.substeps) or chosen (xpbd's dt = "auto")
# every number of a scene is at most this in magnitude (inf where a key allows it, a seed's 64 bits): past it,
# products and squares (a weld tolerance, a stable dt, float32 fields) overflow, and the error came from far
# downstream without the key
MAX_MAGNITUDE = 1e12
# a given solver.dt (s) or contact.thickness (m), and body.mass (kg), at least this: far below any scene, and
# before float32's underflow (a body.mass of 1e-300 was 0 in float32 and made the stable dt nan)
MIN_LENGTH_OR_TIME = 1e-12
MIN_MASS = 1e-12


@dataclass(frozen=True)
class SolverConfig:
    integrator: Integrator = Integrator.SYMPLECTIC_EULER
    dt: float | str = _f("auto")  # seconds, or "auto": safety * the explicit stability limit (README "solver.dt")
    substeps: int = _f(20, ge=1, le=MAX_SUBSTEPS)  # solver steps per rendered frame
    safety: float = _f(0.5, gt=0.0, le=1.0)  # fraction of the stable dt that "auto" takes
    precision: str = _f("f32", choices=("f32", "f64"))
    cg_iterations: int = _f(100, ge=1, le=10_000)  # implicit_euler: most conjugate-gradient iterations per step
    cg_tolerance: float = _f(1e-5, gt=0.0, lt=1.0)  # implicit_euler: stop at |r|_M^-1 <= tol |r0|_M^-1
    iterations: int = _f(1, ge=1, le=1000)  # xpbd: constraint passes per substep (1: small steps)
    # bit-identical runs across thread counts: order-independent reductions (implicit_euler's CG dot products
    # are summed in a fixed order, fracture's crack candidates are found serially); false: atomic float sums
    deterministic: bool = True


@dataclass(frozen=True)
class SpringConfig:
    stiffness: float = _f(2000.0, ge=0.0)  # N/m of an edge (ring-1) spring
    damping: float = _f(0.05, ge=0.0)  # N s/m along the spring
    bending_rings: int = _f(2, ge=1, le=6)  # springs to the 1st..n-th neighbour ring (seed 000)
    bending_scale: float = _f(1.0, ge=0.0)  # ring-r spring stiffness = stiffness * bending_scale**(r-1)
    dihedral_stiffness: float = _f(0.0, ge=0.0)  # xpbd: N m / rad of a dihedral hinge per interior edge (0: none)
    dihedral_damping: float = _f(0.0, ge=0.0)  # xpbd: N m s / rad, the hinges' dashpot
    max_strain: float = _f(0.5, gt=0.0, lt=1.0)  # strain limit: L stays within Lr (1 +- max_strain)
    strain_iterations: int = _f(4, ge=0, le=200)  # strain-limit relaxation sweeps per step (0: off)


@dataclass(frozen=True)
class PlasticityConfig:
    enabled: bool = False
    yield_strain: float = _f(0.02, gt=0.0, lt=0.9)
    hardening: float = _f(0.0, ge=0.0)  # yield grows by hardening * accumulated plastic strain
    # the bending springs (ring >= 2) yield at yield_strain * this: a fold changes their length by only
    # 1 - cos(angle / 2) (1.5 % at 20 degrees), so at the membrane's yield strain most folds would spring back
    bending_yield_scale: float = _f(1.0, gt=0.0, le=10.0)


@dataclass(frozen=True)
class FractureConfig:
    enabled: bool = False
    lam: float = _f(1e4, ge=0.0)  # Lame lambda (dilation), Pa*m (membrane)
    mu: float = _f(1e4, ge=0.0)  # Lame mu (rigidity)
    phi: float = _f(0.0, ge=0.0)  # viscous dilation
    psi: float = _f(0.0, ge=0.0)  # viscous rigidity
    # N, threshold on the separation tensor's largest eigenvalue; inf: the elements never crack (an elastic
    # membrane: no crack test is compiled, physics/fracture/phase.py)
    toughness: float = _f(10.0, gt=0.0, inf=True)
    remesh: Remesh = Remesh.SPLIT
    max_new_particles: int = _f(2000, ge=0, le=10_000_000)  # preallocated headroom; running out is an error
    max_new_triangles: int = _f(4000, ge=0, le=10_000_000)
    max_events_per_step: int = _f(8, ge=1, le=10_000)  # cracked nodes handled per step (the rest wait a step)
    snap_fraction: float = _f(0.25, ge=0.0, lt=0.5)  # split: an edge cut nearer an end than this snaps to it
    crack_color: Vec3 = _f((0.1, 0.85, 1.0))  # render colour of particles on a crack
    notch_from: Vec3 = _f((0.0, 0.0, 0.0))  # an initial cut from here to notch_to (m, equal: none), the
    notch_to: Vec3 = _f((0.0, 0.0, 0.0))  # nodes nearest the segment cracked at start along notch_normal
    notch_normal: Vec3 = _f((1.0, 0.0, 0.0))

    @property
    def cracks(self) -> bool:
        """False at toughness = inf: the elements never crack and no crack test is built."""
        return math.isfinite(self.toughness)


@dataclass(frozen=True)
class ContactConfig:
    """Self-contact of the body's surface (physics/contact/self_contact.py); off allocates nothing."""

    self_: bool = False  # TOML key "self": vertex-triangle and edge-edge contact of the surface with itself
    thickness: float | str = _f("auto")  # m: contact distance between surface primitives; "auto": 0.2 x the
    # median rest edge (stats()["contact_thickness"] prints it)
    friction: float = _f(0.3, ge=0.0)  # Coulomb coefficient between touching layers
    query_radius: float = _f(3.0, gt=1.0, le=20.0)  # candidate pairs within this many thicknesses are cached
    # (b_far = (query_radius - 1) / 2 thicknesses: at 2 the can detected 338 times in 30 frames, at 3 149 times)
    filter_rings: int = _f(0, ge=0, le=6)  # 0: primitives sharing a vertex never collide; n: also those whose
    # corners are within n rings (cheaper, but sharp folds can then pass through: the can's do at 1)
    max_pairs_per_vertex: int = _f(48, ge=1, le=10_000)  # candidate-list headroom; running out is an error

    @property
    def enabled(self) -> bool:
        return self.self_


@dataclass(frozen=True)
class BodyConfig:
    mesh: str = "can"  # a procedural name or a path to any mesh file meshio reads
    mass: float = _f(0.05, ge=MIN_MASS)  # kg, total
    mass_distribution: str = _f("uniform", choices=("uniform", "area"))
    position: Vec3 = _f((0.0, 0.0, 0.0))
    rotation: Vec3 = _f((0.0, 0.0, 0.0))  # XYZ Euler angles, degrees
    scale: float = _f(1.0, gt=0.0)  # procedural meshes: multiply coordinates
    size: float = _f(0.2, gt=0.0)  # loaded meshes with fit: largest extent in m
    fit: bool = True  # loaded meshes: scale and centre to size at position
    velocity: Vec3 = _f((0.0, 0.0, 0.0))  # initial velocity, m/s
    params: dict = _f({})  # procedural parameters, e.g. {n_around = 32}
    subdivide: int = _f(0, ge=0, le=6)  # Catmull-Clark iterations on the welded mesh at load time


@dataclass(frozen=True)
class WallConfig:
    type: WallType = WallType.PLANE
    point: Vec3 = _f((0.0, 0.0, 0.0))  # plane / press: a point on the plane at t = 0
    normal: Vec3 = _f((0.0, 1.0, 0.0))  # plane / press: points to the side the body lives on
    min: Vec3 = _f((-1.0, -1.0, -1.0))  # box: the body lives inside [min, max]
    max: Vec3 = _f((1.0, 1.0, 1.0))
    velocity: Vec3 = _f((0.0, 0.0, 0.0))  # press: m/s
    travel: float = _f(0.0, ge=0.0)  # press: distance before it stops (or retracts), m
    retract: bool = False  # press: move back to the start after the travel
    friction: float = _f(0.3, ge=0.0)  # Coulomb coefficient
    restitution: float = _f(0.0, ge=0.0, le=1.0)
    response: WallResponse = WallResponse.PROJECT
    size: float = _f(0.0, ge=0.0)  # plane / press: drawn half-extent, m (0: a default)


@dataclass(frozen=True)
class PinConfig:
    min: Vec3 = _f((0.0, 0.0, 0.0))  # particles whose initial position lies in [min, max] are pinned
    max: Vec3 = _f((0.0, 0.0, 0.0))
    velocity: Vec3 = _f((0.0, 0.0, 0.0))  # m/s, the pinned particles move at this velocity


@dataclass(frozen=True)
class ControlsConfig:
    acceleration: float = _f(20.0, ge=0.0)  # m/s^2 of a WASD push


@dataclass(frozen=True)
class RenderConfig:
    width: int = _f(960, ge=16, le=8192)
    height: int = _f(540, ge=16, le=8192)
    fps: int = _f(30, ge=1, le=240)  # video frame rate
    frames: int = _f(120, ge=1)  # default headless frame count
    camera_position: Vec3 = _f((0.35, 0.25, 0.45))
    camera_lookat: Vec3 = _f((0.0, 0.0, 0.0))
    fov: float = _f(45.0, gt=1.0, lt=179.0)
    background: Vec3 = _f((0.08, 0.09, 0.11))
    color: Vec3 = _f((0.75, 0.78, 0.82))  # body colour at zero plastic strain
    plastic_color_scale: float = _f(0.2, gt=0.0)  # plastic strain shown at full red
    show_walls: bool = True


class Clamp(StrEnum):
    """Direct model: f(x) in display = original + max_deviation * f(|r| / max_deviation) * r / |r|."""

    SQRT = "sqrt"  # x / sqrt(c + x^2) (seed 000)
    TANH = "tanh"  # tanh(x / sqrt(c)), same slope at 0 as sqrt
    SIN = "sin"  # sin(c x): the seed's "bobbing cube"


class DirectFilter(StrEnum):
    NONE = "none"  # show the whole residual
    ALONG = "along"  # show only its part along the current force direction, (r . d) d


@dataclass(frozen=True)
class DirectKey:
    # no defaults (a key without a direction turned the force down unasked): required in a scene or a dict too
    time: float = field(metadata={"ge": 0.0})  # s: from this time on the force points along direction
    direction: Vec3


@dataclass(frozen=True)
class DirectConfig:
    """``model = "direct"``: the seed's Approach 2, vertices moved directly (crushfx/direct)."""

    force: Vec3 = _f((0.0, -1.0, 0.0))  # force direction at t = 0 (normalised)
    strength: float = _f(0.05, ge=0.0)  # m/s: speed of the deformed buffer where the push weight is 1
    radius: float = _f(0.05, gt=0.0)  # m: radius of impact around the force axis through the centroid
    max_deviation: float = _f(0.02, gt=0.0)  # m: the display never leaves the original by more
    clamp: Clamp = Clamp.SQRT
    c: float = _f(1.0, gt=0.0)  # clamp parameter (dimensionless; x is |r| / max_deviation)
    bulge: float = _f(0.3, ge=0.0)  # sideways push per unit of push along the force
    noise: float = _f(0.3, ge=0.0)  # seeded random push per unit of push along the force
    noise_smoothing: int = _f(2, ge=0, le=50)  # 1-ring averaging passes of the noise vectors
    seed: int = _f(0, ge=0, le=2**63 - 1, any_size=True)  # any 64-bit seed (not held to MAX_MAGNITUDE)
    axes: Vec3 = _f((1.0, 1.0, 1.0))  # per-axis mask (0 or 1) of the displayed residual
    filter: DirectFilter = DirectFilter.NONE
    autostart: bool = True  # crush from the first frame (the window's left mouse toggles it)
    timeline: tuple[DirectKey, ...] = ()  # scripted direction changes, by ascending time


@dataclass(frozen=True)
class Config:
    gravity: Vec3 = _f((0.0, -9.81, 0.0))
    model: Model = Model.SPRINGS
    solver: SolverConfig = field(default_factory=SolverConfig)
    springs: SpringConfig = field(default_factory=SpringConfig)
    plasticity: PlasticityConfig = field(default_factory=PlasticityConfig)
    fracture: FractureConfig = field(default_factory=FractureConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    body: BodyConfig = field(default_factory=BodyConfig)
    walls: tuple[WallConfig, ...] = ()
    pins: tuple[PinConfig, ...] = ()
    controls: ControlsConfig = field(default_factory=ControlsConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    direct: DirectConfig = field(default_factory=DirectConfig)
    source: str = field(default="<dict>", compare=False)  # where it came from, for messages

    def to_dict(self) -> dict:
        """The config as plain TOML-style values (enums as strings, tuples as lists)."""
        return _to_plain(self)


# TOML key -> dataclass attribute where Python forbids the name.
_KEY_ALIASES = {"lambda": "lam", "self": "self_"}
_ATTR_ALIASES = {v: k for k, v in _KEY_ALIASES.items()}


def _to_plain(obj):
    if dataclasses.is_dataclass(obj):
        out = {}
        for f in dataclasses.fields(obj):
            if f.name == "source":
                continue
            out[_ATTR_ALIASES.get(f.name, f.name)] = _to_plain(getattr(obj, f.name))
        return out
    if isinstance(obj, Enum):
        return obj.value
    if isinstance(obj, tuple | list):
        return [_to_plain(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _to_plain(v) for k, v in obj.items()}
    return obj


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def _check_number(key: str, value, meta: dict, want_int: bool):
    # numbers.Real: Python's and numpy's numbers (np.int64, np.float32) alike; bools (numpy's too) are not numbers
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise ConfigError(f"{key}: expected {'an integer' if want_int else 'a number'}, got {value!r}")
    if isinstance(value, numbers.Integral) and abs(int(value)) > MAX_MAGNITUDE and not meta.get("any_size"):
        raise ConfigError(f"{key}: must be within +-{MAX_MAGNITUDE:g}, got {value!r}")  # before float() overflows
    if want_int and not (isinstance(value, numbers.Integral) or float(value).is_integer()):
        raise ConfigError(f"{key}: expected an integer, got {value!r}")
    value = int(value) if want_int else float(value)
    if not math.isfinite(value) and not (meta.get("inf") and value == math.inf):
        raise ConfigError(f"{key}: must be finite{' or inf' if meta.get('inf') else ''}, got {value!r}")
    if math.isfinite(value) and abs(value) > MAX_MAGNITUDE and not meta.get("any_size"):
        raise ConfigError(f"{key}: must be within +-{MAX_MAGNITUDE:g}, got {value!r}")
    for op, test, word in (("gt", lambda a, b: a > b, ">"), ("ge", lambda a, b: a >= b, ">="),
                           ("lt", lambda a, b: a < b, "<"), ("le", lambda a, b: a <= b, "<=")):
        if op in meta and not test(value, meta[op]):
            raise ConfigError(f"{key}: must be {word} {meta[op]}, got {value!r}")
    return value


def _convert(key: str, value, tp, meta: dict):
    """Convert a TOML value to the annotated type ``tp``, raising ConfigError naming ``key``."""
    origin = get_origin(tp)
    if tp is bool:
        if not isinstance(value, bool | np.bool_):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return bool(value)
    if tp is int or tp is float:
        return _check_number(key, value, meta, want_int=tp is int)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        if "choices" in meta and value not in meta["choices"]:
            raise ConfigError(f"{key}: must be one of {', '.join(meta['choices'])}; got {value!r}")
        return value
    if isinstance(tp, type) and issubclass(tp, Enum):
        valid = [m.value for m in tp]
        if not isinstance(value, str) or value not in valid:
            raise ConfigError(f"{key}: must be one of {', '.join(valid)}; got {value!r}")
        return tp(value)
    if tp == Vec3:
        if isinstance(value, np.ndarray) and value.ndim == 1:
            value = value.tolist()
        if not isinstance(value, list | tuple) or len(value) != 3:
            raise ConfigError(f"{key}: expected a list of 3 numbers, got {' '.join(repr(value).split())}")
        return tuple(_check_number(f"{key}[{i}]", v, {}, want_int=False) for i, v in enumerate(value))
    if tp is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a table, got {value!r}")
        return dict(value)
    if origin is tuple:  # tuple[WallConfig, ...]
        item_tp = get_args(tp)[0]
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list of tables, got {value!r}")
        return tuple(_convert(f"{key}[{i}]", v, item_tp, {}) for i, v in enumerate(value))
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, key)
    args = get_args(tp)
    if float in args and str in args:  # float | str: a number or one of the known words
        if isinstance(value, str):
            if value != "auto":
                raise ConfigError(f"{key}: expected a number or \"auto\", got {value!r}")
            return value
        return _check_number(key, value, {"ge": MIN_LENGTH_OR_TIME}, want_int=False)
    raise ConfigError(f"{key}: unsupported type {_type_name(tp)}")


def _build(cls, data, prefix: str = ""):
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix or 'config'}: expected a table, got {data!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "source"}
    kwargs = {}
    for raw_key, value in data.items():
        name = _KEY_ALIASES.get(raw_key, raw_key)
        key = f"{prefix}.{raw_key}" if prefix else raw_key
        if name not in fields or raw_key in _ATTR_ALIASES:  # "lam", "self_": Python's names, not the keys
            valid = ", ".join(sorted(_ATTR_ALIASES.get(n, n) for n in fields))
            raise ConfigError(f"unknown key {key!r} (valid keys here: {valid})")
        kwargs[name] = _convert(key, value, hints[name], dict(fields[name].metadata))
    missing = [_ATTR_ALIASES.get(n, n) for n, f in fields.items()
               if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING and n not in kwargs]
    if missing:  # a key whose default would be a silent guess (a timeline key's direction)
        raise ConfigError(f"{prefix or 'config'}: needs {' and '.join(missing)} (no default)")
    return cls(**kwargs)


def _set_dotted(data: dict, dotted: str, value) -> None:
    parts = dotted.split(".")
    node = data
    for i, part in enumerate(parts[:-1]):
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ConfigError(f"--set {dotted}: {'.'.join(parts[:i])} has no item {part}")
            node = node[int(part)]
            continue
        nxt = node.get(part)
        if nxt is None and parts[i + 1].isdigit():  # an item of a list the scene does not have
            whole = ".".join(parts[: i + 1])
            raise ConfigError(f"--set {dotted}: the scene has no {whole}, so no item {parts[i + 1]}; give the whole "
                              f"list: --set '{whole}=[{{...}}]'")
        if nxt is None:
            nxt = node[part] = {}
        if not isinstance(nxt, dict | list):
            raise ConfigError(f"--set {dotted}: {'.'.join(parts[: i + 1])} is not a table")
        node = nxt
    last = parts[-1]
    if isinstance(node, list):
        if not last.isdigit() or int(last) >= len(node):
            raise ConfigError(f"--set {dotted}: {'.'.join(parts[:-1])} has no item {last}")
        node[int(last)] = value
    else:
        node[last] = value


def parse_override(text: str) -> tuple[str, Any]:
    """Split ``KEY=VALUE``; VALUE is parsed as TOML, and taken as a string when it is not valid TOML."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not p for p in key.split(".")):
        raise ConfigError(f"--set {text!r}: empty key")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def _validate(cfg: Config) -> None:
    """Cross-field checks that a single field's limits cannot express."""
    for i, w in enumerate(cfg.walls):
        key = f"walls[{i}]"
        if w.type in (WallType.PLANE, WallType.PRESS) and math.hypot(*w.normal) < 1e-12:
            raise ConfigError(f"{key}.normal: must be a non-zero vector")
        if w.type is WallType.BOX and any(lo >= hi for lo, hi in zip(w.min, w.max, strict=True)):
            raise ConfigError(f"{key}: box min must be below max on every axis, got {w.min} and {w.max}")
        if w.type is not WallType.PRESS and math.hypot(*w.velocity) > 0:
            raise ConfigError(f"{key}.velocity: only a press moves (type = \"press\"); a {w.type.value} stands still")
        for name, given in (("travel", w.travel > 0), ("retract", w.retract)):
            if w.type is not WallType.PRESS and given:
                raise ConfigError(f"{key}.{name}: only a press travels (type = \"press\"); a {w.type.value} stands "
                                  "still")
        if w.type is WallType.PRESS and w.retract and w.travel == 0:
            raise ConfigError(f"{key}.retract: a press retracts after its travel; give travel > 0 (0 never stops)")
        if w.type is WallType.BOX and w.size > 0:
            raise ConfigError(f"{key}.size: the drawn size of a plane or press; a box is drawn at its min and max")
        if w.type is WallType.PRESS and w.travel > 0 and math.hypot(*w.velocity) == 0:
            raise ConfigError(f"{key}.velocity: a press with travel needs a non-zero velocity")
    for i, p in enumerate(cfg.pins):
        if any(lo > hi for lo, hi in zip(p.min, p.max, strict=True)):
            raise ConfigError(f"pins[{i}]: min must not exceed max")
    if not cfg.body.mesh:
        raise ConfigError("body.mesh: must name a procedural mesh or a file")
    _validate_direct(cfg.direct)
    for name in ("dihedral_stiffness", "dihedral_damping"):
        if getattr(cfg.springs, name) > 0 and cfg.solver.integrator is not Integrator.XPBD:
            raise ConfigError(f"springs.{name}: dihedral hinges are an xpbd constraint; set solver.integrator = "
                              "\"xpbd\" or leave it 0 (the n-ring springs bend the other integrators)")
    if cfg.springs.dihedral_damping > 0 and cfg.springs.dihedral_stiffness == 0:
        raise ConfigError("springs.dihedral_damping: the hinges' dashpot, and there are no hinges: give "
                          "springs.dihedral_stiffness > 0 too, or leave it 0")
    if math.dist(cfg.render.camera_position, cfg.render.camera_lookat) < 1e-9:  # no view direction
        raise ConfigError(f"render.camera_lookat: the camera looks at its own position "
                          f"{list(cfg.render.camera_lookat)}; it must look at another point")
    for key, rgb in (("render.color", cfg.render.color), ("render.background", cfg.render.background),
                     ("fracture.crack_color", cfg.fracture.crack_color)):
        if any(not 0.0 <= c <= 1.0 for c in rgb):
            raise ConfigError(f"{key}: components in [0, 1], got {list(rgb)}")
    if cfg.fracture.notch_from != cfg.fracture.notch_to and math.hypot(*cfg.fracture.notch_normal) < 1e-12:
        raise ConfigError("fracture.notch_normal: must be a non-zero vector")


def _validate_direct(d: DirectConfig) -> None:
    if math.hypot(*d.force) < 1e-12:
        raise ConfigError("direct.force: must be a non-zero vector")
    if any(a not in (0.0, 1.0) for a in d.axes) or not any(d.axes):
        raise ConfigError(f"direct.axes: a mask of 0s and 1s with at least one 1, got {list(d.axes)}")
    for i, k in enumerate(d.timeline):
        if math.hypot(*k.direction) < 1e-12:
            raise ConfigError(f"direct.timeline[{i}].direction: must be a non-zero vector")
        if i and k.time <= d.timeline[i - 1].time:
            raise ConfigError(f"direct.timeline[{i}].time: times must increase, got {k.time} after "
                              f"{d.timeline[i - 1].time}")


def load_config(source: str | Path | dict | Config | None = None, overrides: list[str] | None = None) -> Config:
    """Build a validated :class:`Config` from a TOML path, a dict with the same keys, or defaults.

    ``overrides`` are ``KEY=VALUE`` strings as given to ``--set``. Raises ConfigError naming the file or key.
    """
    if not isinstance(source, Config | dict | str | os.PathLike | None):
        raise ConfigError(f"load_config: expected a scene path, a dict of the TOML keys or None, got "
                          f"{type(source).__name__}")
    if isinstance(overrides, str) or not isinstance(overrides, list | tuple | None) or not all(
            isinstance(o, str) for o in overrides or ()):
        raise ConfigError("overrides: expected a list of 'KEY=VALUE' strings (as --set takes), got "
                          f"{overrides!r}")
    if isinstance(source, Config):
        data, name = source.to_dict(), source.source
    elif source is None:
        data, name = {}, "<defaults>"
    elif isinstance(source, dict):
        data, name = _deep_copy(source), "<dict>"
    else:
        path = Path(source)
        name = str(path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ConfigError(f"{path}: no such scene file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{path}: cannot read scene file ({exc.__class__.__name__})") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: invalid TOML: {exc}") from None
        mesh = data.get("body", {}).get("mesh") if isinstance(data.get("body"), dict) else None
        if isinstance(mesh, str) and ("/" in mesh or "." in mesh) and not Path(mesh).is_absolute():
            # A relative mesh path in a scene file is relative to the scene file, when it exists there.
            candidate = path.parent / mesh
            if candidate.exists():
                data["body"]["mesh"] = str(candidate)
    parsed = [parse_override(text) for text in overrides or []]
    _drop_replaced_params(data, any(key == "body.mesh" for key, _ in parsed))
    for key, value in parsed:
        _set_dotted(data, key, value)
    try:
        cfg = _build(Config, data)
    except ConfigError as exc:
        raise ConfigError(f"{name}: {exc}") from None
    try:
        _validate(cfg)
    except ConfigError as exc:
        raise ConfigError(f"{name}: {exc}") from None
    return dataclasses.replace(cfg, source=name)


def _drop_replaced_params(data: dict, mesh_replaced: bool) -> None:
    """``--set body.mesh=...`` replaces the scene's mesh: the file's ``body.params`` belonged to the mesh it replaced
    (a sphere's radius, a sheet's nx), so they go with it, before the overrides apply: a ``--set body.params`` or
    ``body.params.KEY`` (before or after the mesh) gives the new mesh's. (Dropped after them, a ``body.params.KEY``
    kept the replaced mesh's other keys: a barrel's n_around given to a sphere.)"""
    body = data.get("body")
    if mesh_replaced and isinstance(body, dict):
        body.pop("params", None)


def odd_size_problem(path, render) -> str | None:
    """Why ``render``'s frame size cannot go into the video ``path``, or None: H.264 in yuv420p (the .mp4 written
    here) halves the colour resolution, so both sides must be even (ffmpeg would otherwise resize the frames)."""
    if Path(path).suffix.lower() != ".mp4":
        return None
    for key, side in (("render.width", render.width), ("render.height", render.height)):
        if side % 2:
            return (f"{key}: {side} is odd; an .mp4 (H.264) needs even frame sizes: use {side - 1} or {side + 1} "
                    "(a .gif takes any)")
    return None


def _deep_copy(data):
    if isinstance(data, dict):
        return {k: _deep_copy(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [_deep_copy(v) for v in data]
    return data


def replace(cfg: Config, **sections) -> Config:
    """Return a copy of ``cfg`` with whole sections or nested fields replaced, e.g.
    ``replace(cfg, springs={"stiffness": 1e4})`` (validated like a loaded config)."""
    data = cfg.to_dict()
    for section, value in sections.items():
        if isinstance(value, dict) and isinstance(data.get(section), dict):
            data[section].update(value)
        else:
            data[section] = value
    return load_config(data)
