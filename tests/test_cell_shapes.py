"""cell_shapes: derivatives through the memo of shapes equal sympy's, with hits on cells."""

import sympy as sp

from socs_compiler.symbolic.cell_shapes import CellPartials, Elements, ShapeMemo, jet_elements
from socs_compiler.symbolic.jet import JetSpace
from socs_compiler.codegen.expression_ir import Accessors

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
    partials = CellPartials(Elements(_accessors()))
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
    fresh = CellPartials(Elements(_accessors())).partials(e, syms)
    warm = CellPartials(Elements(_accessors()))
    warm.partials(_cell(1), sorted(_cell(1).free_symbols, key=sp.default_sort_key))
    assert warm.partials(e, syms) == fresh          # structurally equal, not only equal
    assert warm.hits == len(syms)


def test_placeholders_keep_the_assumptions():
    # |w| differentiates to 1 for a positive w and to sign(w) for a real one: two
    # elements at the same place of their shapes must not share a derivative
    w_real = sp.Symbol("w", real=True)
    partials = CellPartials(Elements(_accessors({w_real: "y[20]"})))
    assert partials.partials(sp.Abs(Y[0]), [Y[0]]) == [1]
    assert partials.partials(sp.Abs(w_real), [w_real]) == [sp.sign(w_real)]


def test_parameters_and_symbols_without_storage_are_kept():
    free = sp.Symbol("free", real=True)
    partials = CellPartials(Elements(_accessors()))
    e = K * free * Y[4] + M
    assert partials.partials(e, [K, free, M, Y[4]]) == [free * Y[4], K * Y[4], 1, K * free]
    # kappa is not renamed: the same shape with m in its place is another entry
    partials.partials(M * Y[2], [Y[2]])
    partials.partials(K * Y[2], [Y[2]])
    assert partials.hits == 0


def test_shape_memo_computes_once_per_shape_and_maps_to_the_other_cells():
    memo = ShapeMemo(Elements(_accessors()))
    calls = []

    def f(e, s):
        calls.append(e)
        return sp.cancel(sp.together(e)), sp.solve(e, s)[0]

    for c in range(N - 1):
        x, u, un = Y[2 * c], Y[2 * c + 1], Y[2 * c + 3]
        e = K * (u - un) / x + M / u - 1
        got = memo.apply("f", f, e, un)
        assert sp.simplify(got[0] - sp.cancel(sp.together(e))) == 0
        assert sp.simplify(got[1] - sp.solve(e, un)[0]) == 0
        assert got[1].free_symbols <= {x, u, K, M}
    assert len(calls) == 1 and memo.hits == N - 2
    # the same shape solved for another of its elements is another entry
    e = K * (Y[1] - Y[3]) / Y[0] + M / Y[1] - 1
    memo.apply("f", f, e, Y[1])
    assert len(calls) == 2


def test_shape_memo_never_maps_a_result_that_names_other_elements():
    memo = ShapeMemo(Elements(_accessors()))
    calls = []

    def neighbour(e):          # not a function of e alone: reads an element e does not
        calls.append(e)
        (s,) = [s for s in e.free_symbols if s in Y]
        return e + Y[(Y.index(s) + 1) % len(Y)]

    assert memo.apply("g", neighbour, K * Y[0]) == K * Y[0] + Y[1]
    assert memo.apply("g", neighbour, K * Y[4]) == K * Y[4] + Y[5]
    assert len(calls) == 2 and memo.hits == 0


def test_jet_elements_give_the_cells_of_a_chain_one_shape():
    jet = JetSpace(("x_1", "x_2", "x_3", "U_1", "U_2", "U_3"),
                   tuple(((("positive", True),),) * 6))
    elements = jet_elements(jet)
    q, v = jet.symbol, lambda n: jet.symbol(n, 1)
    a = q("U_1") / q("x_1") * v("x_1") + jet.variation("x_1") * q("U_2")
    b = q("U_2") / q("x_2") * v("x_2") + jet.variation("x_2") * q("U_3")
    assert elements.shape(a)[0] == elements.shape(b)[0]
    assert elements.shape(a)[0] != elements.shape(a.xreplace({q("U_2"): q("x_3")}))[0]
