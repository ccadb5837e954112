"""A cheaper Python front end for Taichi 1.7's kernels: the source positions it formats, memoised.

Taichi 1.7's AST transformer formats, for *every* AST node it visits, the message that would locate an
error there (``ASTTransformerContext.get_pos_info``: the file, the line and a ``^^^`` marker under the
node, wrapped by ``textwrap`` to 80 columns), and hands it to the IR as the node's debug info. A
``ti.func`` is transformed again at each of its call sites, so the same few hundred positions of
``emtaichi/mechanics/lattice.py`` are formatted tens of thousands of times: the lattice's step kernel
spent 5.1 s of its 11.0 s front end there (cProfile, one process; ``docs/hard_cases.md``, "compile
cost"), in every process, the offline cache notwithstanding.

:func:`install` memoises that method on everything the message depends on (the file, the function,
the node's position and the text of its source lines), so every message is the one Taichi formats,
character for character: the kernels' IR, and so their offline-cache keys, are unchanged (a kernel
cached without it loads with it; ``tests/test_compile_cost.py``). It changes nothing on a Taichi
without that method, and nothing when called twice. The run context installs it when it initialises
Taichi.
"""

from __future__ import annotations

import functools
import logging

__all__ = ["install", "installed"]

log = logging.getLogger(__name__)

#: most messages kept (a few kB each): every position of the package's kernels fits many times over
_MAX_MESSAGES = 1 << 16


def _key(ctx, node) -> tuple:
    """Everything ``get_pos_info(node)`` reads: the file, the line offset and indent of the source,
    the function's name, the node's type and position, its first body line (a block's message stops
    there), and the text of the source lines it spans."""
    first_body = getattr(node, "body", None)
    body_line = first_body[0].lineno if isinstance(first_body, list) and first_body else None
    end = node.end_lineno if node.end_lineno is not None else node.lineno
    return (ctx.file, ctx.lineno_offset, ctx.indent, ctx.func.func.__name__, type(node).__name__,
            node.lineno, end, node.col_offset, node.end_col_offset, body_line,
            tuple(ctx.src[node.lineno - 1:end]))


def installed() -> bool:
    """Whether the memoised ``get_pos_info`` is in place."""
    try:
        from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext
    except ImportError:   # pragma: no cover - another Taichi
        return False
    return getattr(ASTTransformerContext.get_pos_info, "_emtaichi_memo", False)


def install() -> bool:
    """Memoise Taichi's ``ASTTransformerContext.get_pos_info`` (see the module docstring); returns
    whether it is installed (False on a Taichi without it)."""
    try:
        from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext
    except ImportError:   # pragma: no cover - another Taichi
        return False
    original = getattr(ASTTransformerContext, "get_pos_info", None)
    if original is None:   # pragma: no cover - another Taichi
        return False
    if getattr(original, "_emtaichi_memo", False):
        return True
    memo: dict = {}

    @functools.wraps(original)
    def get_pos_info(ctx, node):
        try:
            key = _key(ctx, node)
        except (AttributeError, TypeError):   # a context or node unlike 1.7's: Taichi's own path
            return original(ctx, node)
        msg = memo.get(key)
        if msg is None:
            msg = original(ctx, node)
            if len(memo) >= _MAX_MESSAGES:
                memo.clear()
            memo[key] = msg
        return msg

    get_pos_info._emtaichi_memo = True
    get_pos_info._emtaichi_original = original
    ASTTransformerContext.get_pos_info = get_pos_info
    log.debug("Taichi's source-position messages memoised (its front end's largest cost)")
    return True
