"""Two memos for Taichi 1.7's Python frontend, which turns each kernel's Python source into Taichi IR.

Taichi compiles a kernel for every set of fields it touches, so each scene's kernels, and every ``ti.func`` inlined
into them, go through the frontend again. Two parts of that frontend redo the same work each time:

- ``ASTTransformerContext.get_pos_info`` renders a source excerpt (file, line, the code and a ``^^^`` marker,
  wrapped to 80 columns by ``textwrap``) for *every* AST node visited, to attach to the IR in case an error names
  it. A ``ti.func`` inlined 50 times renders its excerpts 50 times. The excerpt depends only on the node's place in
  the source, so it is memoised by that place and the source lines it covers: the strings are the same.
- ``getsourcelines`` (``inspect``'s, which tokenizes the module to find the function's block) runs for every
  materialisation of a kernel or ``ti.func``. It is memoised by the identity of the code object of the function
  ``inspect`` would read (``inspect.unwrap``: a ``functools.wraps`` wrapper reads the function it wraps), so a
  function made again from the same ``def``, as the solver's per-scene kernels are, reads its source once. The
  cached lines are returned as a fresh list. Unlike Taichi's own path, which asks ``linecache`` whether the file
  changed, a source file edited while the process runs keeps the text first read for its functions (Taichi would
  pair the new text with the old line numbers); reloaded modules make new code objects and are read again.

Measured on can_crush, glass_pane and metal_ball built and stepped in one process, an empty kernel cache: the
frontend's time fell from 4.3-4.8 to 2.0-2.3 s (BENCHMARKS.md "The frontend's memos"). Nothing compiled changes: the
IR and the error messages are built from the same strings. Applied by :func:`install` once per process, only on
the Taichi versions it was written against (1.7.x) and only where those functions are still there; elsewhere it
does nothing.
"""

import inspect

import taichi as ti

_INSTALLED = False
ORIGINALS = {}  # what install() wrapped: "get_pos_info", "getsourcelines" (for tests/test_frontend_cache.py)
_SPANNING = ("For", "While", "FunctionDef", "If")  # nodes whose excerpt stops at their body's first line


def install() -> bool:
    """Memoise the two frontend functions (idempotent). Returns whether the memos are in place."""
    global _INSTALLED
    if _INSTALLED:
        return True
    try:
        from taichi.lang import kernel_impl
        from taichi.lang.ast import ast_transformer_utils as utils
    except ImportError:
        return False
    context = getattr(utils, "ASTTransformerContext", None)
    if ti.__version__[:2] != (1, 7) or context is None or not hasattr(context, "get_pos_info") \
            or not callable(getattr(kernel_impl, "getsourcelines", None)):
        return False
    ORIGINALS.update(get_pos_info=context.get_pos_info, getsourcelines=kernel_impl.getsourcelines)
    context.get_pos_info = _memoised_pos_info(context.get_pos_info)
    kernel_impl.getsourcelines = _memoised_source_lines(kernel_impl.getsourcelines)
    _INSTALLED = True
    return True


def _memoised_pos_info(render):
    """``render(ctx, node)`` memoised by everything the excerpt is made of: the file, the function's name and line
    offset, the indent, the node's kind and span, and the text of the source lines it shows."""
    memo = {}

    def get_pos_info(self, node):
        kind = node.__class__.__name__
        first, last = node.lineno, node.end_lineno
        shown = max(node.body[0].lineno - 1, first) if kind in _SPANNING and last != first else last
        key = (self.file, self.lineno_offset, self.func.func.__name__, self.indent, kind, first, last,
               node.col_offset, node.end_col_offset, *self.src[first - 1:max(shown, first)])
        text = memo.get(key)
        if text is None:
            text = memo[key] = render(self, node)
        return text

    return get_pos_info


def _memoised_source_lines(read):
    """``read(func)`` -> (lines, first line number), memoised by the identity of the code object of the function it
    reads (after ``inspect.unwrap``; uncached for objects without one); each call gets its own copy of the list."""
    memo = {}  # id(code) -> (code, lines, start): the code object is kept, so no other one takes its id

    def getsourcelines(obj):
        code = getattr(inspect.unwrap(obj), "__code__", None)
        if code is None:
            return read(obj)
        if id(code) not in memo:
            lines, start = read(obj)
            memo[id(code)] = (code, tuple(lines), start)
        _, lines, start = memo[id(code)]
        return list(lines), start

    return getsourcelines
