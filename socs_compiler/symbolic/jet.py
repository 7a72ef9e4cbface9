"""Jet coordinates (t, q, q', q'', ...) as plain sympy symbols.

Trajectories are never represented as sympy Functions: every derivative
q^(k) is a symbol of its own and d/dt is the total derivative
D = d/dt + sum_j sum_k q_j^(k+1) d/dq_j^(k), which is what the paper's
equations (e.g. eq. glde) mean along a curve, and is far cheaper for sympy.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

TIME = sp.Symbol("t", real=True)


def expand_terms(expr: sp.Expr) -> sp.Expr:
    """Distribute products over sums, but keep log(T/T0) and (A*x)**g as written."""
    return sp.expand(expr, log=False, power_base=False, power_exp=False)


def derivative_name(name: str, order: int) -> str:
    if order <= 3:
        return name + "'" * order
    return f"{name}^({order})"


def variation_name(name: str) -> str:
    return "δ" + name


@dataclass(frozen=True)
class JetSpace:
    """Symbols of the coordinates and their derivatives, with assumptions.

    ``assumptions[i]`` holds the sympy assumptions of coordinate i itself
    (e.g. positive=True for a domain T > 0); its derivatives are only real.
    """

    names: tuple[str, ...]
    assumptions: tuple[tuple[tuple[str, bool], ...], ...]

    def _cache(self) -> dict:
        # per-instance memo (not a field: equality and hashing ignore it); building
        # symbols is the dominant cost of the jet on large systems
        try:
            return self.__dict__["_memo"]
        except KeyError:
            memo: dict = {"index": {n: i for i, n in enumerate(self.names)}, "symbol": {},
                          "variation": {}, "table": {}}
            object.__setattr__(self, "_memo", memo)
            return memo

    def __getstate__(self):
        # the memo is a cache, and derived tables may hold closures: not pickled, rebuilt
        return {k: v for k, v in self.__dict__.items() if k != "_memo"}

    def symbol(self, name: str, order: int = 0) -> sp.Symbol:
        memo = self._cache()["symbol"]
        key = (name, order)
        sym = memo.get(key)
        if sym is None:
            if order == 0:
                i = self._cache()["index"].get(name)
                if i is None:
                    raise ValueError(f"{name!r} is not a coordinate")
                sym = sp.Symbol(name, **dict(self.assumptions[i]))
            else:
                sym = sp.Symbol(derivative_name(name, order), real=True)
            memo[key] = sym
        return sym

    def index(self, name: str) -> int:
        """Position of a coordinate in ``names``."""
        return self._cache()["index"][name]

    def derived(self, key: str, build):
        """A table other modules derive from this jet space, built once by ``build()``
        and kept with the jet's own memos (e.g. cell_shapes.jet_elements)."""
        memo = self._cache()
        if key not in memo:
            memo[key] = build()
        return memo[key]

    def __contains__(self, name: str) -> bool:
        """Whether name is a coordinate (a dict lookup: ``names`` is long on a chain)."""
        return name in self._cache()["index"]

    def variation(self, name: str) -> sp.Symbol:
        memo = self._cache()["variation"]
        sym = memo.get(name)
        if sym is None:
            sym = memo[name] = sp.Symbol(variation_name(name), real=True)
        return sym

    def coordinates(self, order: int = 0) -> tuple[sp.Symbol, ...]:
        return tuple(self.symbol(n, order) for n in self.names)

    def variations(self) -> tuple[sp.Symbol, ...]:
        memo = self._cache()
        if "variations" not in memo:
            memo["variations"] = tuple(self.variation(n) for n in self.names)
        return memo["variations"]

    def _table(self, max_order: int) -> dict[sp.Symbol, tuple[str, int]]:
        tables = self._cache()["table"]
        table = tables.get(max_order)
        if table is None:
            table = tables[max_order] = {self.symbol(n, k): (n, k) for n in self.names
                                         for k in range(max_order + 1)}
        return table

    def split(self, sym: sp.Basic, max_order: int = 8) -> tuple[str, int] | None:
        """(coordinate name, order) of a jet symbol, None for anything else."""
        return self._table(max_order).get(sym)

    def orders(self, expr: sp.Expr, max_order: int = 8) -> dict[str, int]:
        """Highest derivative order of each coordinate occurring in expr."""
        table = self._table(max_order)
        out: dict[str, int] = {}
        for s in expr.free_symbols:
            hit = table.get(s)
            if hit is not None:
                n, k = hit
                out[n] = max(out.get(n, -1), k)
        return out

    def max_order(self, expr: sp.Expr) -> int:
        return max(self.orders(expr).values(), default=-1)

    def total_derivative(self, expr: sp.Expr, times: int = 1, partials=None) -> sp.Expr:
        """D^times expr, D = d/dt + sum q^(k+1) d/dq^(k) (along a trajectory).

        ``partials(expr, symbols)`` -> [d expr / d s for s in symbols] may stand in
        for sympy's diff (cell_shapes.CellPartials.partials: once per cell shape).
        """
        for _ in range(times):
            table = self._table(self.max_order(expr) + 1)
            syms = sorted(expr.free_symbols & table.keys(), key=sp.default_sort_key)
            if TIME in expr.free_symbols:
                syms.insert(0, TIME)
            ds = partials(expr, syms) if partials is not None else [sp.diff(expr, s) for s in syms]
            terms = []
            for s, d in zip(syms, ds):
                if s == TIME:
                    terms.append(d)
                else:
                    n, k = table[s]
                    terms.append(d * self.symbol(n, k + 1))
            expr = sp.Add(*terms)
        return expr
