"""Per-stage tests on small inputs: jet, variational elimination, structure, reduction."""

from __future__ import annotations

import sympy as sp

from socs_compiler.symbolic.jet import TIME, JetSpace
from socs_compiler.analysis.structure import jacobian_determinant_factors, signature_matrix, system_jacobian
from socs_compiler.symbolic.algebra import cancel_nonvanishing, can_vanish
from socs_compiler.analysis.variational import euler_lagrange, null_space, rank_drop_locus

JET = JetSpace(("x", "y", "T"), ((("real", True),), (("real", True),),
                                 (("positive", True), ("real", True))))
x, y, T = (JET.symbol(n) for n in ("x", "y", "T"))
x1, y1, T1 = (JET.symbol(n, 1) for n in ("x", "y", "T"))
x2, y2 = JET.symbol("x", 2), JET.symbol("y", 2)
m, g, mu, nu = sp.symbols("m g mu nu", positive=True)


def test_total_derivative_chain_rule_and_explicit_time():
    assert JET.total_derivative(x * y) == x1 * y + x * y1
    assert JET.total_derivative(sp.sin(x) * TIME) == sp.cos(x) * x1 * TIME + sp.sin(x)
    assert JET.total_derivative(x1, 2) == JET.symbol("x", 3)
    assert JET.orders(x2 * y + T1) == {"x": 2, "y": 0, "T": 1}


def test_positive_domain_is_a_sympy_assumption():
    assert T.is_positive and not can_vanish(T) and can_vanish(x1)
    assert not can_vanish(nu * T ** 2) and can_vanish(x - 1)


def test_euler_lagrange_of_a_particle_in_gravity():
    L = m * (x1 ** 2 + y1 ** 2) / 2 - m * g * y
    assert euler_lagrange(L, JET) == (m * x2, m * y2 + m * g, 0)


def test_null_space_fraction_free_and_pivots_on_constants():
    # the wagon's C_V (paper eq. vc) in columns (x, T, S, U), written with S replaced by y
    mu_x1 = mu * x1
    V = sp.Matrix([[0, -nu, 0, 1], [0, -nu / T, 1, 0], [mu_x1, 0, 0, -1]])
    basis, rank, pivcols, dependent, pivots = null_space(V, (True, False, False, False))
    assert rank == 3 and pivcols.count(0) == 0 and dependent == []
    (vec,) = basis
    for e in vec:
        assert sp.fraction(sp.together(e))[1] == 1          # no denominators, e.g. no 1/(mu x')
    assert sp.simplify(sp.Matrix(V) * sp.Matrix(vec)) == sp.zeros(3, 1)
    assert rank_drop_locus(V, rank, pivots) == ()


def test_null_space_reports_dependent_rows_and_rank_drop():
    V = sp.Matrix([[x1, 0], [2 * x1, 0]])
    basis, rank, pivcols, dependent, pivots = null_space(V)
    assert rank == 1 and dependent == [1] and basis == [[0, 1]]
    assert rank_drop_locus(V, rank, pivots) == (x1,)


def test_cancel_nonvanishing_keeps_factors_that_can_vanish():
    body, removed = cancel_nonvanishing(nu * T * (m * x2 + mu * x1))
    assert body == m * x2 + mu * x1 and set(removed) == {nu, T}
    body, removed = cancel_nonvanishing(x1 * (m * x2 + g))
    assert sp.expand(body - x1 * (m * x2 + g)) == 0


def test_signature_matrix_and_pryce_jacobian_of_the_socs_pendulum():
    f1 = m * (x * y2 - y * x2 + g * x)
    f2 = x ** 2 + y ** 2 - 1
    sigma = signature_matrix([f1, f2], ("x", "y"), JET)
    assert sigma == ((2, 2), (0, 0))
    J = system_jacobian([f1, f2], ("x", "y"), JET, sigma, (0, 2), (2, 2))
    assert J == sp.Matrix([[-m * y, m * x], [2 * x, 2 * y]])
    det_factors, zero = jacobian_determinant_factors(sp.Matrix(J))
    assert not zero and set(det_factors) == {m, x ** 2 + y ** 2}     # det = -2 m (x^2 + y^2)


def test_identically_singular_jacobian_detected():
    J = sp.Matrix([[x, y], [2 * x, 2 * y]])
    _, zero = jacobian_determinant_factors(J)
    assert zero


def test_the_driver_raises_the_collector_thresholds_only_while_it_compiles():
    import gc

    from conftest import SPECS_DIR
    from socs_compiler import driver
    seen = []
    real = driver.analyse_structure

    def spy(*args):
        seen.append(gc.get_threshold())
        return real(*args)

    old = gc.get_threshold()
    try:
        gc.set_threshold(500, 7, 9)
        driver.analyse_structure = spy
        comp = driver.run(str(SPECS_DIR / "wagon_isolated.socs"))
        assert comp.ok and seen == [(100_000, 50, 100)]
        assert gc.get_threshold() == (500, 7, 9)
    finally:
        driver.analyse_structure = real
        gc.set_threshold(*old)
