"""Shapes of repeated cells: work done once per shape, not once per cell.

A chain of N identical cells has N copies of each equation that differ only in
which elements (of y, z, ... in the generated code; of q, q', ... in the
jet) they read.  sympy repeats the same work on every copy: differentiation,
cancel, factorisation, solving.  At N = 1000 that was most of the compile.

An expression is brought to its *shape*: the k-th smallest element it reads of
each array (``y[12]``, ``y[14]``, ``z[3]`` ...) becomes the k-th placeholder of
that array, with the same assumptions; the fixed arrays (parameters) and
symbols without storage are kept.  Two expressions have the same shape iff one
is the other with each array's k-th element moved to the other's k-th.
Renaming symbols bijectively, with their assumptions, commutes with every
computation done here (differentiation, cancel, factor_list, solving a linear
equation, the domain assumptions behind them), so results are found once per
shape and mapped to the other members:

* :class:`CellPartials` differentiates the shape itself and maps back, the same
  way on a hit and on a miss: the output does not depend on the order of the calls.
* :class:`ShapeMemo` computes a function on the first expression of a shape and
  maps its result to the others (for results that are not derivatives; a result
  that names an element its argument does not read is never mapped).

Nothing is assumed about names or about where the cells are: expressions that
read the same arrays in the same pattern simply share an entry.
"""

from __future__ import annotations

import re
from typing import Any, Callable, Iterable, Sequence

import sympy as sp

from .derivatives import partial_derivatives

_ELEMENT = re.compile(r"^([A-Za-z_]\w*)\[(\d+)\]$")


def parse_element(text: str) -> tuple[str, int] | None:
    """'y[12]' -> ('y', 12); anything else (a scalar such as 't') -> None."""
    m = _ELEMENT.match(text)
    return (m.group(1), int(m.group(2))) if m else None


class Elements:
    """The array elements an expression reads, per array, sorted by index.

    ``storage(symbol)`` is the symbol's text in the generated code (``'y[3]'``,
    ``'t'``), KeyError for a symbol without one; the arrays in ``fixed`` (the
    parameters) are the same in every cell and are never remapped.
    """

    def __init__(self, storage: Callable[[sp.Symbol], str], fixed: Iterable[str] = ("p",)):
        self.storage = storage
        self.fixed = frozenset(fixed)
        self.memo: dict[sp.Symbol, tuple[str, int] | None] = {}
        # per expression: the emit stage looks at the same expressions for the C loops,
        # the numpy runs and the partials (read only: callers never mutate the results)
        self._reads: dict[sp.Expr, dict[str, list[tuple[int, sp.Symbol]]]] = {}
        self._shapes: dict[sp.Expr, tuple[sp.Expr, dict[sp.Symbol, sp.Symbol]]] = {}

    def element(self, sym: sp.Symbol) -> tuple[str, int] | None:
        if sym not in self.memo:
            try:
                e = parse_element(self.storage(sym))
            except KeyError:
                e = None
            self.memo[sym] = None if e is None or e[0] in self.fixed else e
        return self.memo[sym]

    def reads(self, expr: sp.Expr) -> dict[str, list[tuple[int, sp.Symbol]]]:
        got = self._reads.get(expr)
        if got is not None:
            return got
        out: dict[str, list[tuple[int, sp.Symbol]]] = {}
        for s in expr.free_symbols:
            e = self.element(s)
            if e is not None:
                out.setdefault(e[0], []).append((e[1], s))
        for v in out.values():
            v.sort(key=lambda t: t[0])
        self._reads[expr] = out
        return out

    def shape(self, expr: sp.Expr, reads: dict | None = None
              ) -> tuple[sp.Expr, dict[sp.Symbol, sp.Symbol]]:
        """(expr with the k-th element it reads of each array renamed to that array's
        k-th placeholder, with the element's assumptions; symbol -> placeholder).
        Two expressions have the same shape iff one is the other with each array's
        k-th element moved to the other's k-th."""
        got = self._shapes.get(expr)
        if got is not None:
            return got
        forward = {}
        for arr, elements in (self.reads(expr) if reads is None else reads).items():
            for k, (_, s) in enumerate(elements):
                # '{' never occurs in a jet or storage name: no clash with kept symbols
                forward[s] = sp.Symbol(f"{arr}{{{k}}}", **s.assumptions0)
        got = self._shapes[expr] = (expr.xreplace(forward), forward)
        return got



class CellPartials:
    """``partials(expr, symbols)``: d expr / d s for each s, through the memo of shapes."""

    def __init__(self, elements: Elements):
        self._elements = elements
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
        keys = [(shaped, forward.get(s, s)) if s in free else None for s in symbols]
        missing = [k[1] for k in keys if k is not None and k not in self._memo]
        if missing:             # one conversion of the shape for all of its partials
            self.misses += len(missing)
            for s, d in zip(missing, partial_derivatives(shaped, missing)):
                self._memo[(shaped, s)] = d
        self.hits += sum(k is not None for k in keys) - len(missing)
        out = []
        for k in keys:
            if k is None:
                out.append(sp.S.Zero)
                continue
            d = self._memo[k]
            out.append(d.xreplace(inverse) if inverse else d)
        return out


class ShapeMemo:
    """``apply(name, f, expr, *symbols)`` = ``f(expr, *symbols)``, once per shape.

    The first expression of a shape is computed; an expression of the same
    shape (and the same placeholders for ``symbols``) gets that result with
    the first expression's elements replaced by its own.  ``f`` must be a
    function of its arguments and of the symbols' assumptions only; results
    are sympy objects, or tuples/lists of them, numbers, strings, None.
    """

    def __init__(self, elements: Elements):
        self._elements = elements
        self._memo: dict[tuple, tuple[Any, dict[sp.Symbol, sp.Symbol]] | None] = {}
        self.hits = 0
        self.misses = 0

    def apply(self, name: str, f: Callable, expr: sp.Expr, *symbols: sp.Symbol):
        shaped, forward = self._elements.shape(expr)
        key = (name, shaped) + tuple(forward.get(s, s) for s in symbols)
        entry = self._memo.get(key, False)
        if entry is False:
            self.misses += 1
            result = f(expr, *symbols)
            # map only results in the argument's own elements (and kept symbols)
            named = _symbols_of(result)
            safe = all(s in forward or self._elements.element(s) is None for s in named)
            self._memo[key] = (result, forward) if safe else None
            return result
        if entry is None:                   # not mappable: computed every time
            self.misses += 1
            return f(expr, *symbols)
        self.hits += 1
        result, first = entry
        back = {ph: s for s, ph in forward.items()}
        move = {s0: back[ph] for s0, ph in first.items() if back[ph] != s0}
        return _mapped(result, move) if move else result


def _symbols_of(result) -> set:
    if isinstance(result, sp.Basic):
        return result.free_symbols
    if isinstance(result, (tuple, list)):
        out: set = set()
        for r in result:
            out |= _symbols_of(r)
        return out
    return set()


def _mapped(result, move: dict):
    if isinstance(result, sp.Basic):
        return result.xreplace(move)
    if isinstance(result, tuple):
        return tuple(_mapped(r, move) for r in result)
    if isinstance(result, list):
        return [_mapped(r, move) for r in result]
    return result


def jet_elements(jet) -> Elements:
    """Elements of the jet: q^(k) of coordinate i is element i of array ``q<k>``,
    its variation element i of ``dq``; parameters and time are kept.  One per jet
    space, shared by the stages (its memo of elements is built once)."""
    return jet.derived("cell_shapes.elements", lambda: _new_jet_elements(jet))


def _new_jet_elements(jet) -> Elements:
    index = {n: i for i, n in enumerate(jet.names)}
    variation = {jet.variation(n): n for n in jet.names}

    def storage(sym: sp.Symbol) -> str:
        hit = jet.split(sym)
        if hit is not None:
            return f"q{hit[1]}[{index[hit[0]]}]"
        if sym in variation:
            return f"dq[{index[variation[sym]]}]"
        raise KeyError(sym)

    return Elements(storage, fixed=())
