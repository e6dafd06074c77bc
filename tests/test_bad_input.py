"""Issue 7: hostile input ends as a valid simulation or one clear error (ConfigError / MeshError, exit code 2 with
one stderr line) -- never a traceback, a hang, a Taichi crash or an out-of-bounds index.

Property-based (hypothesis, bounded example counts so the file stays about a minute) for the config loader,
``--set`` values, the CLI's argument vector and arrays given to ``Simulation.from_mesh``; hand-written cases for
the named mesh defects, through ``from_mesh`` and through ``body.mesh`` files."""

import contextlib
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import crushfx
from crushfx.cli import main
from crushfx.config import Config, load_config

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
SLOW = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

KEYS = ["gravity", "model", "solver.integrator", "solver.dt", "solver.substeps", "solver.safety", "solver.precision",
        "solver.deterministic", "springs.stiffness", "springs.damping", "springs.bending_rings", "springs.max_strain",
        "plasticity.enabled", "plasticity.yield_strain", "fracture.enabled", "fracture.lambda", "fracture.toughness",
        "fracture.max_new_particles", "body.mesh", "body.mass", "body.params", "body.subdivide", "body.position",
        "walls", "pins", "render.width", "render.fps", "direct.force", "direct.timeline", "bogus", "springs.bogus"]
SCALARS = st.one_of(st.integers(-10**12, 10**12), st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
                    st.text(max_size=8), st.sampled_from(["auto", "can", "sphere", "implicit_euler", "f64", "box"]))
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.sampled_from(["type", "min", "max",
                                                                                        "normal", "n", "x"]),
                                                                       inner, max_size=3)), max_leaves=6)


@contextlib.contextmanager
def _quiet():
    """The builder warns when it drops degenerate triangles: expected here."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def nest(dotted: str, value) -> dict:
    head, _, rest = dotted.partition(".")
    return {head: nest(rest, value) if rest else value}


@FAST
@given(st.lists(st.tuples(st.sampled_from(KEYS), VALUES), max_size=4))
def test_config_loader_returns_a_config_or_one_config_error(pairs):
    data: dict = {}
    for key, value in pairs:
        section = nest(key, value)
        top = next(iter(section))
        if isinstance(data.get(top), dict) and isinstance(section[top], dict):
            data[top].update(section[top])
        else:
            data.update(section)
    try:
        cfg = load_config(data)
    except crushfx.ConfigError as exc:
        assert "\n" not in str(exc) and str(exc)
        return
    assert isinstance(cfg, Config)
    assert all(math.isfinite(g) for g in cfg.gravity) and cfg.body.mass > 0  # accepted means valid


@FAST
@given(st.sampled_from(KEYS + ["walls.0.type", "pins.3.min", "solver..dt", "", "=", "a.b.c.d"]),
       st.one_of(st.text(max_size=12), st.sampled_from(["nan", "inf", "-inf", "[1,2]", "{x=1}", "1e999", "'s'",
                                                         "[[1]]", "true", "0x10", "1_000"])))
def test_set_override_returns_a_config_or_one_config_error(key, raw):
    try:
        cfg = load_config("configs/can_crush.toml", [f"{key}={raw}"])
    except crushfx.ConfigError as exc:
        assert "\n" not in str(exc)
        return
    assert isinstance(cfg, Config)


@pytest.mark.parametrize("text", ["gravity = [0, 0", "[solver]\ndt = 1e-4\n[solver]\n", "\x00\xff", "a = 1\na = 2",
                                  "[[walls]]\ntype = 3", "walls = 1", "body = 'can'", "solver = []"])
def test_broken_scene_files_are_one_config_error(tmp_path, text):
    path = tmp_path / "bad.toml"
    path.write_bytes(text.encode("utf-8", "surrogateescape") if isinstance(text, str) else text)
    with pytest.raises(crushfx.ConfigError) as err:
        load_config(path)
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)


OPTIONS = st.lists(st.one_of(
    st.sampled_from(["--headless", "--frames", "--out", "--set", "--export", "--arch", "--threads", "--resume",
                     "--checkpoint-every", "--save-state", "--export-format", "--bogus", "-x", "configs/nope.toml"]),
    st.sampled_from(["0", "-1", "1e3", "abc", "x.mp4", "x.avi", "gpu", "springs.stiffness=-1", "solver.dt=0",
                     "body.mesh=missing.obj", "body.params={n_around = 0}", "ply", "nan"])), max_size=5)


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


@SLOW
@given(OPTIONS)
def test_cli_argument_fuzz_exits_0_or_2_with_one_line(capsys, fuzz_dir, argv):
    """Random argument vectors after a scene: every refusal is exit 2 with one stderr line; nothing raises. It runs
    in the test's own temporary folder, so relative outputs (``--export 1e3``, ``--out x.mp4``) land there."""
    scene = Path(__file__).resolve().parents[1] / "configs" / "can_crush.toml"
    with contextlib.chdir(fuzz_dir):
        code = main([str(scene), "--no-progress", "--frames", "1", "--out", "fuzz.mp4", "--set", "render.width=64",
                     "--set", "render.height=48", "--headless", *argv])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip() and not ln.startswith("[Taichi]")]
    assert code in (0, 2), err
    if code == 2:
        assert len(err) == 1 and err[0].startswith("error: "), err


# -- hostile meshes ----------------------------------------------------------------------------------------------
def finite_or_mesh_error(make_sim, steps: int = 20, **mesh):
    """Build from arrays and step: either MeshError (one line) or a simulation whose state stays finite."""
    try:
        sim = make_sim({"solver": {"dt": "auto"}, "gravity": [0, -9.81, 0]}, **mesh)
    except crushfx.MeshError as exc:
        assert "\n" not in str(exc) and str(exc)
        return None
    sim.step(steps)
    assert np.all(np.isfinite(sim.positions()))
    return sim


COORD = st.floats(-1e3, 1e3, allow_nan=False) | st.sampled_from([math.nan, math.inf, -math.inf, 1e300, 0.0])
INDEX = st.integers(-5, 12) | st.sampled_from([2**31, 2**40, -2**40, 2**62])


@FAST
@given(st.lists(st.tuples(COORD, COORD, COORD), min_size=0, max_size=8),
       st.lists(st.tuples(INDEX, INDEX, INDEX), min_size=0, max_size=8))
def test_from_mesh_random_arrays(make_sim, vertices, triangles):
    v = np.array(vertices, dtype=np.float64).reshape(-1, 3)
    t = np.array(triangles, dtype=np.int64).reshape(-1, 3)
    with _quiet():
        finite_or_mesh_error(make_sim, vertices=v, triangles=t)


@pytest.mark.parametrize("edges", [np.array([[0, 2**40]]), np.array([[0.5, 1.0]]), np.array([[0, 0]]),
                                   np.array([[-1, 1]]), np.zeros((2, 3), int), np.array([["a", "b"]])])
def test_from_mesh_bad_edges_are_mesh_errors(make_sim, edges):
    with pytest.raises(crushfx.MeshError):
        make_sim({}, vertices=np.eye(3), edges=edges)


@pytest.mark.parametrize("edges", [[[0, 1], [1, 2], [1, 0]], [[2, 1], [0, 1], [2, 1]]])
def test_from_mesh_duplicate_edges_are_refused_naming_the_pair(make_sim, edges):
    """A pair given twice (in either order) would be two parallel springs, twice the stiffness, unnoticed."""
    with pytest.raises(crushfx.MeshError, match=r"the pair \[\d, \d\] is given twice \(rows 0 and 2\)"):
        make_sim({}, vertices=np.eye(3), edges=np.array(edges))


@pytest.mark.parametrize("triangles", [[[0, 1, 2**70]], [[0.5, 1, 2]], [["a", "b", "c"]], [[0, 1]], [[[0, 1, 2]]]])
def test_from_mesh_unconvertible_triangles_are_mesh_errors(make_sim, triangles):
    with pytest.raises(crushfx.MeshError):
        make_sim({}, vertices=np.eye(3), triangles=np.array(triangles, dtype=object))


TRI = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]])
QUAD = np.array([[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0], [0, 0.1, 0]], float)
NAMED = {
    "single triangle": (TRI, [[0, 1, 2]]),
    "zero-area only": (np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float), [[0, 1, 2]]),
    "duplicate triangles": (QUAD, [[0, 1, 2], [0, 1, 2], [2, 1, 0], [0, 2, 3]]),
    "repeated index": (QUAD, [[0, 0, 1], [0, 1, 2]]),
    "non-manifold fin": (np.vstack([QUAD, [[0.05, 0.05, 0.1], [0.05, -0.05, 0.1]]]),
                         [[0, 1, 2], [0, 2, 3], [0, 2, 4], [0, 2, 5]]),
    "disconnected parts": (np.vstack([TRI, TRI + 1.0]), [[0, 1, 2], [3, 4, 5]]),
    "unused vertices": (np.vstack([TRI, np.full((5, 3), 7.0)]), [[0, 1, 2]]),
    "all points coincide": (np.zeros((3, 3)), [[0, 1, 2]]),
}


@pytest.mark.parametrize("name", NAMED)
def test_named_mesh_defects_from_arrays(make_sim, name):
    v, t = NAMED[name]
    with _quiet():
        sim = finite_or_mesh_error(make_sim, vertices=v, triangles=np.array(t))
    if name in ("zero-area only", "all points coincide"):
        assert sim is None  # nothing to make springs from: refused
    else:
        assert sim is not None and sim.stats()["springs"] > 0


def write_obj(path, v, t) -> None:
    lines = [f"v {a} {b} {c}" for a, b, c in v] + [f"f {' '.join(str(i + 1) for i in tri)}" for tri in t]
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("name", [*NAMED, "index past the end", "negative index", "nan coordinate", "empty"])
def test_named_mesh_defects_through_body_mesh_and_the_cli(tmp_path, capsys, name):
    path = tmp_path / "m.obj"
    if name == "index past the end":
        write_obj(path, TRI, [[0, 1, 99]])
    elif name == "negative index":
        write_obj(path, TRI, [[0, 1, -9]])
    elif name == "nan coordinate":
        write_obj(path, [[0, 0, 0], [1, 0, 0], ["nan", 1, 0]], [[0, 1, 2]])
    elif name == "empty":
        path.write_text("")
    else:
        write_obj(path, *NAMED[name])
    code = main(["configs/bouncy.toml", "--headless", "--frames", "2", "--out", str(tmp_path / "o.gif"),
                 "--no-progress", "--set", f"body.mesh={path}", "--set", "render.width=64",
                 "--set", "render.height=48"])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip() and not ln.startswith("[Taichi]")]
    assert code in (0, 2), err
    if code == 2:  # naming the file (a mesh of degenerate triangles only was "mesh: no usable triangles")
        assert len(err) == 1 and err[0].startswith("error: ") and str(path) in err[0], err
    else:
        assert (tmp_path / "o.gif").exists()


@pytest.mark.parametrize("params", [{"n": 0}, {"n": 1}, {"n": 3000}, {"n": 10**7}])
def test_primitive_vertex_requests_out_of_range_fail_up_front(make_sim, params):
    with pytest.raises(crushfx.MeshError):
        make_sim({"body": {"mesh": "cube", "params": params}})


def test_subdivisions_past_the_vertex_cap_fail_up_front():
    """body.subdivide is counted before it subdivides: 6 iterations of the default can (7,864,322 vertices, 12 s
    of work before) are refused naming the key, like a primitive's request past MAX_VERTICES."""
    import time

    from crushfx.builder import load_surface

    cfg = load_config("configs/can_crush.toml", ["body.subdivide=6"])
    t0 = time.perf_counter()
    with pytest.raises(crushfx.MeshError, match=r"configs/can_crush.toml: body.subdivide: 6 subdivisions of this "
                                                 r"mesh make 7,864,322 vertices, more than MAX_VERTICES=5,000,000"):
        load_surface(cfg)
    assert time.perf_counter() - t0 < 2.0
    assert len(load_surface(load_config("configs/can_crush.toml", ["body.subdivide=1"]))[0]) == 7682


@pytest.mark.parametrize("overrides, message", [
    (["body.params={radius = -1.0}"], "configs/bouncy.toml: body.params: primitive 'sphere': parameter 'radius' "
                                      "must be > 0"),
    (["body.params={foo = 1}"], "configs/bouncy.toml: body.params: primitive 'sphere': unknown parameter 'foo'"),
    (["body.mesh=teapot"], "configs/bouncy.toml: body.mesh: 'teapot' is neither a procedural mesh"),
])
def test_body_errors_name_the_scene_and_the_key(capsys, overrides, message):
    """As a config error does (a configuration audit: they named neither)."""
    args = ["configs/bouncy.toml", "--headless", "--no-progress", "--frames", "1"]
    assert main([*args, *(a for o in overrides for a in ("--set", o))]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip() and not ln.startswith("[Taichi]")]
    assert len(err) == 1 and message in err[0], err


def test_a_blow_up_without_a_finite_stable_dt_suggests_no_dt(make_sim):
    """Springs of stiffness 0 have no explicit stable dt (inf): the unstable message said "try --set
    solver.dt=inf", a value that is refused."""
    sim = make_sim({"gravity": [0, 0, 0], "springs": {"stiffness": 0.0, "damping": 0.0, "strain_iterations": 0},
                    "body": {"mesh": "sphere", "velocity": [1e9, 0, 0]}, "solver": {"dt": 1.0, "substeps": 1}})
    with pytest.raises(crushfx.UnstableError) as err:
        sim.step(1)
    assert "no finite explicit stable dt" in str(err.value) and "solver.dt=inf" not in str(err.value)


def test_sphere_request_beyond_memory_fails_up_front(make_sim):
    """A request that cannot fit this machine's memory is refused before anything big is allocated."""
    with pytest.raises((crushfx.MeshError, crushfx.ConfigError)) as err:
        make_sim({"body": {"mesh": "sphere", "params": {"n_lon": 3000, "n_lat": 1600}},
                  "springs": {"bending_rings": 6}})
    assert "memory" in str(err.value) or "MAX_VERTICES" in str(err.value)


def test_fracture_headroom_beyond_memory_fails_up_front(make_sim):
    with pytest.raises(crushfx.ConfigError) as err:
        make_sim({"fracture": {"enabled": True, "max_new_particles": 10_000_000, "max_new_triangles": 10_000_000},
                  "springs": {"bending_rings": 6}, "body": {"mesh": "sphere"}})
    assert "memory" in str(err.value)


@pytest.mark.parametrize("name, minimum, value", [("CRUSHFX_THREADS", 1, "abc"), ("CRUSHFX_THREADS", 1, "0"),
                                                   ("CRUSHFX_WINDOW_PIPELINE", 0, "two"),
                                                   ("CRUSHFX_WINDOW_PIPELINE", 0, "-1")])
def test_environment_variables_are_checked_like_keys(monkeypatch, name, minimum, value):
    """A bad CRUSHFX_* variable is one ConfigError naming it (it was a ValueError traceback); unset is the default."""
    from crushfx import runtime
    from crushfx.errors import ConfigError

    monkeypatch.setenv(name, value)
    with pytest.raises(ConfigError, match=f"^{name}: must be an integer >= {minimum}, got '{value}'$"):
        runtime.env_int(name, minimum)
    monkeypatch.delenv(name)
    assert runtime.env_int(name, minimum, 7) == 7


@pytest.mark.parametrize("name, value, message", [
    ("CRUSHFX_THREADS", "many", "CRUSHFX_THREADS: must be an integer from 1 to 256, got 'many'"),
    ("CRUSHFX_THREADS", "100000", "CRUSHFX_THREADS: must be an integer from 1 to 256, got '100000'"),
    ("TI_CFG_OPTIMIZATION", "yes", "TI_CFG_OPTIMIZATION: must be 0 or 1, got 'yes'"),
])
def test_bad_variable_through_the_cli_is_one_line_and_exit_2(tmp_path, name, value, message):
    import os
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "main.py", "configs/bouncy.toml", "--headless", "--frames", "1", "--out",
                           str(tmp_path / "a.gif")], cwd=os.path.dirname(os.path.dirname(__file__)),
                          env={**os.environ, name: value}, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2
    errors = [line for line in done.stderr.splitlines() if not line.startswith("[Taichi]")]
    assert errors == [f"error: {message}"]
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("value, expected", [("", None), (" ", None), ("0", False), ("1", True)])
def test_cfg_passes_variable_is_read_and_handed_to_workers(monkeypatch, value, expected):
    """TI_CFG_OPTIMIZATION: unset or empty leaves the choice to CrushFX (off on the CPU), 0 and 1 are obeyed and
    carried to wedge workers (runtime.compile_env, in every job: a Ray task does not inherit the driver's
    environment); other values are refused above."""
    from crushfx import runtime
    from crushfx.wedge import engines

    monkeypatch.setenv("TI_CFG_OPTIMIZATION", value)
    assert runtime.cfg_passes_env() is expected
    carried = runtime.compile_env()
    assert carried == ({} if expected is None else {"TI_CFG_OPTIMIZATION": value})
    monkeypatch.delenv("TI_CFG_OPTIMIZATION")
    assert engines._env(1, carried).get("TI_CFG_OPTIMIZATION") == (None if expected is None else value)


@pytest.mark.parametrize("argv", [
    ["startup", "--cfg-passes", "sometimes"], ["startup", "--scenes", "no_such_scene"], ["startup", "--repeats", "0"],
    ["headless", "--scenes", "no_such_scene"], ["realtime", "--scenes", "configs/no_such_scene.toml"],
    ["throughput", "--threads", "two"], ["accuracy", "--no-such-option"], ["no-such-bench"],
    ["backend", "--scenes", "no_such_scene"], ["backend", "--steps", "0"], ["backend", "--arch", "tpu"],
    ["backend", "--scenes", "direct_barrel"],
    # found by a user audit: a traceback from the child processes, a table of NaN, a bad thread count accepted
    ["throughput", "--sizes", "abc"], ["headless", "--frames", "0"], ["determinism", "--threads", "0"],
    ["contact", "--repeats", "0"], ["realtime", "--seconds", "nan"], ["stability", "--steps", "-1"],
    ["fracture", "--frames", "x"], ["drift", "--drag", "0"],
    # a second audit: a traceback, a crash on an empty list, a window scene refused only after the whole sweep
    ["throughput", "--integrators", "nope"], ["headless", "--scenes", ","], ["startup", "--scenes", ","],
    ["backend", "--scenes", ","], ["realtime", "--window", "nope"], ["realtime", "--integrators", ","],
    *([name, "--no-such-option"] for name in ("fracture", "determinism", "contact", "headless", "realtime", "backend")),
])
def test_bench_bad_arguments_are_one_line_and_exit_2(capsys, argv):
    """Every bench subcommand: a bad option or value prints one line naming it (no usage dump, no traceback) and
    exits 2, before anything is run or written."""
    from crushfx.bench.__main__ import main as bench_main

    with pytest.raises(SystemExit) as exit_info:
        bench_main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 2 and len(err) == 1, err
    assert argv[-1] in err[0] or argv[-2] in err[0], err
    assert "_child" not in err[0], err  # the internal command is not offered


def test_bench_help_shows_each_command_its_own_options(capsys):
    """`bench --help` lists the public commands (not the internal _child) and each command's help its own options
    (every one listed the options of all: --scenes "accuracy: ..." under throughput)."""
    from crushfx.bench.__main__ import main as bench_main

    def help_of(*argv):
        with pytest.raises(SystemExit) as exit_info:
            bench_main([*argv, "--help"])
        assert exit_info.value.code == 0
        return capsys.readouterr().out

    assert "_child" not in help_of() and "throughput" in help_of()
    options = {"accuracy": {"--scenes", "--threads"}, "stability": {"--steps", "--bisect", "--threads"},
               "throughput": {"--sizes", "--grid", "--seconds", "--repeats", "--integrators"}}
    every = set().union(*options.values())
    for command, own in options.items():
        text = help_of(command)
        assert all(o in text for o in own) and not any(o in text for o in every - own), (command, text)
    assert all(o in help_of("all") for o in every)


def test_bench_errors_of_the_run_are_one_line_and_exit_2(capsys, tmp_path, monkeypatch):
    """A value the run itself refuses (an unknown accuracy scene, a thread count past 256) is one line, exit 2 (a
    traceback and exit 1 before), before anything runs (an unknown scene after a known one was refused once the known
    one's run was done); the bench finds its scenes from any folder (configs/ paths were relative to the current
    folder: 'no such scene file')."""
    from crushfx.bench.__main__ import main as bench_main
    from crushfx.bench.determinism import CASES

    monkeypatch.chdir(tmp_path)
    assert all(path.is_file() for path, _, _ in CASES.values())
    for argv, needle in ((["accuracy", "--scenes", "foo"], "unknown scene 'foo'"),
                         (["accuracy", "--scenes", "oscillator,foo"], "unknown scene 'foo'"),
                         (["contact", "--threads", "100000"], "--threads: must be"),
                         (["drift", "--threads", "100000"], "--threads: must be")):
        try:
            code = bench_main(argv)
        except SystemExit as exc:  # refused by the parser
            code = exc.code
        assert code == 2
        out, err = capsys.readouterr()
        err = err.strip().splitlines()
        assert len(err) == 1 and needle in err[0] and not out, (out, err)


def test_bench_scenes_are_names_or_files(capsys):
    """--scenes takes configs/ names and scene files alike (headless, realtime, startup); anything else is one line,
    exit 2. The gallery's scene arguments the same."""
    from crushfx.bench.common import CONFIGS, scene_files
    from crushfx.errors import OneLineParser
    from crushfx.gallery import main as gallery_main

    p = OneLineParser(prog="bench")
    got = scene_files(p, "can_crush, configs/bouncy.toml,")
    assert got == [CONFIGS / "can_crush.toml", Path("configs/bouncy.toml")]
    with pytest.raises(SystemExit) as exit_info:
        scene_files(p, str(Path(__file__)), configs_only=True)  # a file, but not a scene of configs/
    assert exit_info.value.code == 2 and len(capsys.readouterr().err.strip().splitlines()) == 1
    with pytest.raises(SystemExit) as exit_info:
        gallery_main(["configs/no_such_scene.toml"])
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 2 and len(err) == 1 and "no_such_scene" in err[0], err


@pytest.mark.parametrize("argv, needle", [
    (["--frames", "0"], "--frames: must be >= 1, got 0"), (["--frames", "-3"], "--frames: must be >= 1, got -3"),
    (["--out", "/proc/crushfx_gallery"], "--out /proc/crushfx_gallery"), (["--out", "{file}"], "is a file"),
    (["--width", "3"], "render.width"),
    (["--closeup", "--gif", "--width", "200"], "it takes no scenes, --gif, --width"),  # they were ignored, exit 0
])
def test_gallery_bad_arguments_are_one_line_and_exit_2(tmp_path, capsys, argv, needle):
    """The gallery's options: a frame count under 1 (0 fell back to render.frames, -3 failed in numpy), an --out
    that is a file or a place nothing can be written (tracebacks before), a bad size: one line, exit 2."""
    from crushfx.gallery import main as gallery_main

    (tmp_path / "f.toml").write_text("")
    argv = [a.format(file=tmp_path / "f.toml") for a in argv]
    with pytest.raises(SystemExit) as exit_info:
        gallery_main(["configs/bouncy.toml", *argv] + ([] if "--out" in argv else ["--out", str(tmp_path / "g")]))
    err = capsys.readouterr().err.strip().splitlines()
    err = [ln for ln in err if not ln.startswith("[Taichi]")]
    assert exit_info.value.code == 2 and len(err) == 1 and needle in err[0], err


def test_a_missing_relative_mesh_says_where_it_was_looked_for(tmp_path, capsys, monkeypatch):
    """A scene's relative body.mesh is looked for beside the scene, then in the current folder: when it is in
    neither, the one line names the scene, the key and both places."""
    from crushfx.cli import main

    (tmp_path / "scenes").mkdir()
    scene = tmp_path / "scenes" / "s.toml"
    scene.write_text('[body]\nmesh = "parts/x.obj"\n')
    monkeypatch.chdir(tmp_path)
    assert main([str(scene), "--headless", "--no-progress", "--frames", "1", "--out", str(tmp_path / "o.gif")]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and f"{scene}: body.mesh parts/x.obj: mesh file not found" in err[0], err
    assert str(tmp_path / "scenes" / "parts" / "x.obj") in err[0] and str(tmp_path / "parts" / "x.obj") in err[0]
    # a --set body.mesh=... is looked for in the current folder, then beside the scene: where it is, it loads
    (tmp_path / "scenes" / "parts").mkdir()
    (tmp_path / "scenes" / "parts" / "x.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    scene.write_text('[body]\nmesh = "cube"\n')
    assert main([str(scene), "--set", "body.mesh=parts/x.obj", "--headless", "--no-progress", "--frames", "1",
                 "--set", "render.width=64", "--set", "render.height=48", "--out", str(tmp_path / "o.gif")]) == 0
