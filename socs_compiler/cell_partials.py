"""Partial derivatives of repeated cells, taken once per shape.

Used by the emit stage for every Jacobian it prints (R, dG/dy, dG/dy', the
socs Jacobians, dz/dy of the closed forms, the init Jacobian).  A chain of N
identical cells has N copies of each equation that differ only in which
elements of y, z, ... they read; sympy's ``diff`` on each copy repeats the same
work N times (at N = 1000 that was most of the stage).

An expression is brought to its *shape*: the k-th smallest element it reads of
each array (``y[12]``, ``y[14]``, ``z[3]`` ...) becomes the k-th placeholder of
that array, with the same assumptions; parameters (``p``) are kept.  The shape
is differentiated with respect to the placeholder of the symbol, memoised,
and the placeholders are mapped back.  Renaming symbols bijectively, with
their assumptions, commutes with differentiation, so the result is the
derivative itself whatever the hit rate; and it is computed the same way on a
hit and on a miss, so the output does not depend on the order of the calls or
on what was differentiated before.  Nothing is assumed about names or cells:
expressions that read the same arrays in the same pattern simply share an
entry.
"""

from __future__ import annotations

from typing import Callable, Iterable, Sequence

import sympy as sp

from .cell_loops import Elements


class CellPartials:
    """``partials(expr, symbols)``: d expr / d s for each s, through the memo of shapes.

    ``storage`` maps a symbol to its storage text (``'y[3]'``), or raises
    KeyError for symbols without one (those are kept, like the ``fixed`` arrays).
    """

    def __init__(self, storage: Callable[[sp.Symbol], str], fixed: Iterable[str] = ("p",)):
        self._elements = Elements(storage, fixed)
        self._memo: dict[tuple[sp.Expr, sp.Symbol], sp.Expr] = {}
        self.hits = 0
        self.misses = 0

    def partials(self, expr: sp.Expr, symbols: Sequence[sp.Symbol]) -> list[sp.Expr]:
        """[d expr / d s for s in symbols], each 0 where s does not occur."""
        free = expr.free_symbols
        if not any(s in free for s in symbols):
            return [sp.S.Zero] * len(symbols)
        shaped, forward = self._elements.shape(expr)
        inverse = {v: k for k, v in forward.items()}
        out = []
        for s in symbols:
            if s not in free:
                out.append(sp.S.Zero)
                continue
            key = (shaped, forward.get(s, s))
            d = self._memo.get(key)
            if d is None:
                self.misses += 1
                d = sp.diff(*key)
                self._memo[key] = d
            else:
                self.hits += 1
            out.append(d.xreplace(inverse) if inverse else d)
        return out
