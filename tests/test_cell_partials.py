"""cell_partials: derivatives through the memo of shapes equal sympy's, with hits on cells."""

import sympy as sp

from socs_compiler.cell_partials import CellPartials
from socs_compiler.expression_ir import Accessors

N = 6
Y = sp.symbols(f"y0:{2 * N}", positive=True)
Z = sp.symbols(f"z0:{N}", real=True)
K, M = sp.symbols("kappa m", positive=True)
T = sp.Symbol("t", real=True)


def _accessors(extra=None):
    table = {s: f"y[{i}]" for i, s in enumerate(Y)}
    table.update({s: f"z[{j}]" for j, s in enumerate(Z)})
    table.update({K: "p[0]", M: "p[1]", T: "t"})
    table.update(extra or {})
    return Accessors(table)


def _cell(c):
    """Cell c of a chain: reads its own x, U and its right neighbour's U."""
    x, u, un = Y[2 * c], Y[2 * c + 1], Y[(2 * c + 3) % (2 * N)]
    return K * (u - un) / x + M * Z[c] ** 2 * sp.log(u / x) + sp.sin(T) * sp.sqrt(x)


def test_partials_equal_sympy_and_cells_share_their_derivatives():
    partials = CellPartials(_accessors())
    for c in range(N):
        e = _cell(c)
        syms = sorted(e.free_symbols, key=sp.default_sort_key) + [Y[(2 * c + 5) % (2 * N)]]
        got = partials.partials(e, syms)
        for s, d in zip(syms, got):
            assert sp.expand(d - sp.diff(e, s)) == 0, (c, s)
        assert got[-1] == 0                  # a symbol that does not occur
    # the cells but the last have one shape (its neighbour U wraps around to index 1,
    # which is smaller than its own), and each of their 7 partials is taken once
    assert partials.misses == 2 * 7
    assert partials.hits == (N - 2) * 7


def test_the_result_does_not_depend_on_what_was_differentiated_before():
    e = _cell(3)
    syms = sorted(e.free_symbols, key=sp.default_sort_key)
    fresh = CellPartials(_accessors()).partials(e, syms)
    warm = CellPartials(_accessors())
    warm.partials(_cell(1), sorted(_cell(1).free_symbols, key=sp.default_sort_key))
    assert warm.partials(e, syms) == fresh          # structurally equal, not only equal
    assert warm.hits == len(syms)


def test_placeholders_keep_the_assumptions():
    # |w| differentiates to 1 for a positive w and to sign(w) for a real one: two
    # elements at the same place of their shapes must not share a derivative
    w_real = sp.Symbol("w", real=True)
    partials = CellPartials(_accessors({w_real: "y[20]"}))
    assert partials.partials(sp.Abs(Y[0]), [Y[0]]) == [1]
    assert partials.partials(sp.Abs(w_real), [w_real]) == [sp.sign(w_real)]


def test_parameters_and_symbols_without_storage_are_kept():
    free = sp.Symbol("free", real=True)
    partials = CellPartials(_accessors())
    e = K * free * Y[4] + M
    assert partials.partials(e, [K, free, M, Y[4]]) == [free * Y[4], K * Y[4], 1, K * free]
    # kappa is not renamed: the same shape with m in its place is another entry
    partials.partials(M * Y[2], [Y[2]])
    partials.partials(K * Y[2], [Y[2]])
    assert partials.hits == 0
