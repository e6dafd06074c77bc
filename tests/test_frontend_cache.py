"""crushfx/frontend_cache.py: the memoised parts of Taichi's frontend give what Taichi's own functions give."""

import taichi as ti
from taichi.lang import kernel_impl
from taichi.lang.ast import ast_transformer_utils

import crushfx
from crushfx import frontend_cache


def test_memos_are_installed_with_taichi():
    assert frontend_cache.install()  # crushfx.init (the session's fixture) already did; idempotent
    assert set(frontend_cache.ORIGINALS) == {"get_pos_info", "getsourcelines"}
    assert ast_transformer_utils.ASTTransformerContext.get_pos_info is not frontend_cache.ORIGINALS["get_pos_info"]


def test_memoised_excerpts_and_sources_equal_taichis_own_for_every_node_of_a_scene(monkeypatch):
    """Every excerpt and source read while the kernels of a scene with fracture, self-contact, walls and pins compile
    (their ti.funcs inlined many times) is compared with what Taichi's unmemoised function gives for it."""
    memo_pos = ast_transformer_utils.ASTTransformerContext.get_pos_info
    own_pos = frontend_cache.ORIGINALS["get_pos_info"]
    memo_src, own_src = kernel_impl.getsourcelines, frontend_cache.ORIGINALS["getsourcelines"]
    seen = {"pos": 0, "src": 0, "repeated": 0}
    texts = set()

    def both_pos(self, node):
        text = memo_pos(self, node)
        assert text == own_pos(self, node)
        seen["pos"] += 1
        seen["repeated"] += text in texts
        texts.add(text)
        return text

    def both_src(obj):
        got = memo_src(obj)
        assert got == own_src(obj)
        seen["src"] += 1
        return got

    monkeypatch.setattr(ast_transformer_utils.ASTTransformerContext, "get_pos_info", both_pos)
    monkeypatch.setattr(kernel_impl, "getsourcelines", both_src)
    cfg = crushfx.load_config("configs/glass_pane.toml", ["body.params.nx=7", "body.params.nz=7",
                                                          'walls=[{type = "plane", point = [0, -0.05, 0]}]'])
    with crushfx.Simulation(cfg) as sim:
        sim.step_frame()
        assert sim.stats()["finite"]
    assert seen["pos"] > 10_000 and seen["src"] > 50
    assert seen["repeated"] > seen["pos"] / 2  # what the memo saves: most excerpts are rendered again


def test_a_kernel_error_still_names_its_file_line_and_code():
    """A compile error's message comes from the excerpts: the same file, line and marked code, the second time
    (memoised) as the first."""
    @ti.kernel
    def broken() -> ti.i32:
        total = 0
        for _ in range(3):
            total += undefined_name_here  # noqa: F821
        return total

    messages = []
    for _ in range(2):  # a failed compile stores nothing: the second call runs the frontend again, from the memos
        try:
            broken()
        except Exception as err:  # Taichi's own TaichiNameError
            messages.append(str(err))
    source = open(__file__).read().splitlines()
    line = 1 + next(i for i, text in enumerate(source) if text.strip().startswith("total += undefined_name_here"))
    assert len(messages) == 2 and messages[0] == messages[1]
    assert f'File "{__file__}", line {line}, in broken' in messages[0]
    assert "total += undefined_name_here" in messages[0] and "^^^^" in messages[0]
