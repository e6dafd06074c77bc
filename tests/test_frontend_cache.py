"""crushfx/frontend_cache.py: the memoised parts of Taichi's frontend give what Taichi's own functions give."""

import ast
import functools
import importlib.util
import itertools
import types

import taichi as ti
from taichi.lang import kernel_impl
from taichi.lang.ast import ast_transformer_utils

import crushfx
from crushfx import frontend_cache


def test_memos_are_installed_with_taichi():
    assert frontend_cache.install()  # crushfx.init (the session's fixture) already did; idempotent
    assert set(frontend_cache.ORIGINALS) == {"get_pos_info", "getsourcelines"}
    assert ast_transformer_utils.ASTTransformerContext.get_pos_info is not frontend_cache.ORIGINALS["get_pos_info"]
    assert kernel_impl.getsourcelines is not frontend_cache.ORIGINALS["getsourcelines"]


def _counting(function, counter: list):
    def counted(*args):
        counter[0] += 1
        return function(*args)
    return counted


def test_memoised_excerpts_and_sources_equal_taichis_own_for_every_node_of_a_scene(monkeypatch):
    """While the kernels of a scene with fracture, self-contact, walls and pins compile (their ti.funcs inlined many
    times), every excerpt and source read goes through fresh memos and is compared with what Taichi's own function
    gives; most of them must come from the memo (Taichi's renderer not called)."""
    own_pos, own_src = frontend_cache.ORIGINALS["get_pos_info"], frontend_cache.ORIGINALS["getsourcelines"]
    renders, reads = [0], [0]
    memo_pos = frontend_cache._memoised_pos_info(_counting(own_pos, renders))
    memo_src = frontend_cache._memoised_source_lines(_counting(own_src, reads))
    calls = {"pos": 0, "src": 0}

    def both_pos(self, node):
        calls["pos"] += 1
        text = memo_pos(self, node)
        assert text == own_pos(self, node)
        return text

    def both_src(obj):
        calls["src"] += 1
        got = memo_src(obj)
        assert got == own_src(obj)
        return got

    monkeypatch.setattr(ast_transformer_utils.ASTTransformerContext, "get_pos_info", both_pos)
    monkeypatch.setattr(kernel_impl, "getsourcelines", both_src)
    cfg = crushfx.load_config("configs/glass_pane.toml", ["body.params.nx=7", "body.params.nz=7",
                                                          'walls=[{type = "plane", point = [0, -0.05, 0]}]'])
    with crushfx.Simulation(cfg) as sim:
        sim.step_frame()
        assert sim.stats()["finite"]
    assert calls["pos"] > 10_000 and calls["src"] > 50
    assert renders[0] < calls["pos"] / 4 and reads[0] < calls["src"] / 2  # the memos answered the rest


BASE = ("def f(a, b):\n    x = a + b\n    for i in range(3):\n        x += i\n"
        "    if x > 0:\n        x = -x\n    return x\n")
SOURCES = (  # the same function with one thing changed at a time: a column, a line's text, where a body starts
    BASE,
    BASE.replace("a + b", "a +  b"),
    BASE.replace("range(3):\n", "range(3):\n\n"),
    BASE.replace("x", "y"),
    "def f(a, b):\n    x = (a +\n         b)\n    while x > 0:  # a loop\n        x -= 1\n    return x\n",
)


def test_excerpt_memo_keys_on_everything_an_excerpt_shows():
    """One memo, shared by every variant of source, file, line offset, function name and indent: each excerpt it
    gives equals Taichi's own rendering of that node in that context (a key missing any of them fails)."""
    own = frontend_cache.ORIGINALS["get_pos_info"]
    renders = [0]
    memo = frontend_cache._memoised_pos_info(_counting(own, renders))
    checked = 0
    for source, file, offset, name, indent in itertools.product(SOURCES, ("a.py", "b.py"), (0, 7), ("f", "g"),
                                                                (0, 4)):
        ctx = types.SimpleNamespace(file=file, lineno_offset=offset, indent=indent, src=source.splitlines(),
                                    func=types.SimpleNamespace(func=types.SimpleNamespace(__name__=name)))
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, (ast.stmt, ast.expr)):
                assert memo(ctx, node) == own(ctx, node), (source, file, offset, name, indent, ast.dump(node))
                checked += 1
    assert checked > 500 and renders[0] < checked  # the shared parts (the same line in two variants) were reused


def _decorated(function):
    @functools.wraps(function)
    def wrapper(*args):
        return function(*args)
    return wrapper


@_decorated
def _plus_one(x):
    return x + 1


@_decorated
def _times_two(x):
    return x * 2


def test_source_memo_reads_each_function_of_a_shared_wrapper_or_an_equal_code_object(tmp_path):
    """Two ``functools.wraps`` wrappers share one code object but read their own functions (inspect unwraps), and
    two identical functions in two files (equal code objects) each read their own file."""
    own = frontend_cache.ORIGINALS["getsourcelines"]
    memo = frontend_cache._memoised_source_lines(own)
    assert _plus_one.__code__ is _times_two.__code__
    for function in (_plus_one, _times_two, _plus_one):
        assert memo(function) == own(function)
    assert "x + 1" in "".join(memo(_plus_one)[0]) and "x * 2" in "".join(memo(_times_two)[0])
    functions = []
    for name, comment in (("first", "# one"), ("second", "# two")):
        path = tmp_path / f"{name}.py"
        path.write_text(f"def same(x):\n    return x  {comment}\n")  # a comment changes no code object
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        functions.append(module.same)
    assert functions[0].__code__ == functions[1].__code__  # equal by value, not the same object
    for function in functions:
        assert memo(function) == own(function)
    assert memo(functions[0])[0] is not memo(functions[0])[0]  # a fresh list each call


def test_a_kernel_error_still_names_its_file_line_and_code():
    """A compile error's message is built from the excerpts: it names the file, the line and the marked code, the
    second time (a failed compile is not kept: the frontend runs again, through the memo) as the first."""
    @ti.kernel
    def broken() -> ti.i32:
        total = 0
        for _ in range(3):
            total += undefined_name_here  # noqa: F821
        return total

    messages = []
    for _ in range(2):
        try:
            broken()
        except Exception as err:  # Taichi's own TaichiNameError
            messages.append(str(err))
    source = open(__file__).read().splitlines()
    line = 1 + next(i for i, text in enumerate(source) if text.strip().startswith("total += undefined_name_here"))
    assert len(messages) == 2 and messages[0] == messages[1]
    assert f'File "{__file__}", line {line}, in broken' in messages[0]
    assert "total += undefined_name_here" in messages[0] and "^^^^" in messages[0]
