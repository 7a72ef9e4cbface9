"""The scalable benchmark family (benchmarks/chain.py) and the sparse algebra behind it.

* chain_spec(1) is specs/piston_dissipative.socs with the names suffixed: the
  same equations of motion, symbolically;
* chain_spec(N) is determined with 4N degrees of freedom, and the total energy
  of the chain is conserved along its equations of motion;
* algebra.factor_list is sympy's factor_list (same factors, same order), and the
  sparse null space of variational.py is a fraction-free basis of ker V.
"""

from __future__ import annotations

import importlib.util
import random
from functools import reduce
from pathlib import Path

import pytest
import sympy as sp

from socs_compiler.symbolic.algebra import factor_list
from socs_compiler.diagnostics import Source
from socs_compiler.driver import run
from socs_compiler.analysis.variational import _clear_and_normalise, _content, _lcm, _pivot_score, null_space

REPO = Path(__file__).resolve().parent.parent


def _load_chain():
    spec = importlib.util.spec_from_file_location("chain", REPO / "benchmarks" / "chain.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


chain = _load_chain()


def compile_chain(n: int):
    comp = run(Source(f"chain_{n}.socs", chain.chain_spec(n)))
    assert comp.reduction is not None, "\n".join(d.render() for d in comp.diagnostics)
    assert not any(d.severity == "warning" for d in comp.diagnostics), \
        "\n".join(d.render() for d in comp.diagnostics)
    return comp


def highest_derivatives(eom) -> dict:
    z = eom.z_explicit if eom.z_explicit is not None else \
        sp.Matrix(eom.A).LUsolve(sp.Matrix(eom.b))
    return {zj: sp.cancel(v) for zj, v in zip(eom.highest, z)}


def test_usage():
    assert chain.main(["chain.py"]) == 2
    assert chain.main(["chain.py", "0"]) == 2
    with pytest.raises(ValueError):
        chain.chain_spec(0)


@pytest.mark.parametrize("n", [1, 2, 5])
def test_chain_is_determined_with_4n_degrees_of_freedom(n):
    comp = compile_chain(n)
    assert comp.structure.determined
    assert comp.structure.dof == 4 * n and comp.reduction.dof == 4 * n
    assert len(comp.model.coordinates) == 9 * n
    assert len(comp.reduction.states) == 4 * n
    assert comp.reduction.singular_locus == ()


def test_neighbouring_containers_are_coupled():
    comp = compile_chain(3)
    eqs = {e.label: e.residual for e in comp.model.kinematic}
    tc = {i: comp.model.jet.symbol(f"T_c_{i}") for i in (1, 2, 3)}
    assert {tc[1], tc[2], tc[3]} <= eqs["fourier_2"].free_symbols
    assert tc[3] not in eqs["fourier_1"].free_symbols
    assert {tc[1], tc[2], tc[3]} <= eqs["energy_2"].free_symbols


def test_chain_of_one_is_the_dissipative_piston():
    piston = run(str(REPO / "specs" / "piston_dissipative.socs"))
    one = compile_chain(1)
    p, c = piston.reduction, one.reduction
    rename = {}
    for name in c.jet.names:
        for k in range(4):
            rename[c.jet.symbol(name, k)] = p.jet.symbol(name[:-2], k)
    params = {q.name: q.symbol for q in piston.model.parameters}
    for q in one.model.parameters:               # same names and domains, so the same symbols
        assert q.symbol == params[q.name]

    def mapped(expr):
        return expr.xreplace(rename)

    assert [mapped(s) for s in c.states] == list(p.states)
    assert [mapped(z) for z in c.highest] == list(p.highest)
    zc, zp = highest_derivatives(c), highest_derivatives(p)
    for zj, value in zc.items():
        assert sp.cancel(mapped(value) - zp[mapped(zj)]) == 0
    formulas_p = {a.name: a.expr for a in p.algebraic}
    assert {a.name[:-2] for a in c.algebraic} == set(formulas_p)
    for a in c.algebraic:
        assert sp.simplify(sp.expand_log(mapped(a.expr) - formulas_p[a.name[:-2]], force=True)) == 0
    assert sp.expand(mapped(c.energy) - p.energy) == 0


def test_chain_of_three_conserves_the_total_energy():
    comp = compile_chain(3)
    eom = comp.reduction
    jet = eom.jet
    assert eom.dof == 12
    formulas = {jet.symbol(n): e for n, e in eom.coordinate_formulas().items()}
    energy = dict(eom.outputs)["energy"].xreplace(formulas)
    assert energy.free_symbols & set(eom.states)
    z = highest_derivatives(eom)
    rate = sum((sp.diff(energy, y) * dy for y, dy in zip(eom.states, eom.state_derivatives())),
               sp.S.Zero)
    assert sp.cancel(rate.xreplace(z)) == 0
    # the entropy is produced, not conserved: the chain is dissipative
    entropy = dict(eom.outputs)["entropy"].xreplace(formulas)
    production = sum((sp.diff(entropy, y) * dy for y, dy in zip(eom.states, eom.state_derivatives())),
                     sp.S.Zero)
    assert sp.cancel(production.xreplace(z)) != 0


# ---------------------------------------------------------------------------
# the algebra that makes long chains compile in about linear time
# ---------------------------------------------------------------------------
def _random_polynomials(seed: int, count: int):
    rng = random.Random(seed)
    xs = sp.symbols("a b c d e", positive=True) + sp.symbols("u v", real=True)
    atoms = list(xs) + [sp.log(xs[0] / xs[1])]

    def poly(nterms, maxdeg):
        total = sp.S.Zero
        for _ in range(nterms):
            term = sp.Rational(rng.randint(-5, 5), rng.choice([1, 1, 2, 3]))
            for a in rng.sample(atoms, rng.randint(1, 3)):
                term *= a ** rng.randint(0, maxdeg)
            total += term
        return total

    for _ in range(count):
        p = poly(rng.randint(1, 5), rng.choice([1, 1, 2]))
        if rng.random() < 0.5:
            p *= poly(rng.randint(1, 3), 1)
        if rng.random() < 0.3:
            p *= 6 * xs[2] ** 2
        yield sp.expand(p) if rng.random() < 0.7 else p


def test_factor_list_is_sympys():
    for p in _random_polynomials(7, 150):
        assert factor_list(p) == sp.factor_list(p), p


def test_factor_list_of_symbolic_exponents_where_sympy_cannot_sort():
    # found by tests/test_fuzz.py (specs/piston_adiabatic_energy.socs without V > 0):
    # sympy's factor_list raises "cannot determine truth value of Relational"
    V, P, k, alpha = sp.symbols("V P k alpha")
    expr = 3 * P * V ** ((alpha + 1) / alpha) * (P - k) ** 2
    with pytest.raises(TypeError):
        sp.factor_list(expr)
    coeff, got = factor_list(expr)
    assert sp.expand(coeff * sp.Mul(*[f ** j for f, j in got]) - expr) == 0
    assert (P - k, 2) in got and coeff == 3


def test_spec_whose_factors_sympy_cannot_sort_gets_a_diagnostic(tmp_path):
    from socs_compiler import cli
    text = (REPO / "specs" / "piston_adiabatic_energy.socs").read_text()
    path = tmp_path / "energy.socs"
    path.write_text(text.replace("    V > 0 ", "    V     "))
    assert cli.main(["check", "-q", str(path)]) == 1        # an error, not an internal error (3)


def test_factor_list_keeps_sympys_order_of_equal_looking_factors():
    # nu and exp(S_c/nu) have the same dense representation in their own generators;
    # sympy keeps them in the order of the product (piston_dissipative_physical's glde)
    nu, T = sp.symbols("nu T", positive=True)
    S, x = sp.Symbol("S_c", real=True), sp.Symbol("x", real=True)
    for p in (nu * sp.exp(S / nu) * T * (x + 1), nu * sp.exp(S / nu) * (x * T + 1),
              nu ** 2 * sp.exp(S / nu) * T * (x + 1), sp.log(T) * x * (nu + x * T),
              3 * nu ** 2 * sp.exp(S / nu) * (x * T + 1) / 2):
        p = sp.expand(p)
        assert factor_list(p) == sp.factor_list(p), p


def test_factor_list_on_the_chain_equations():
    comp = compile_chain(2)
    exprs = [e.residual for e in comp.structure.equations]
    exprs += [e.residual for e in comp.reduction.equations]
    for e in exprs:
        num = sp.fraction(sp.together(e))[0]
        assert factor_list(num) == sp.factor_list(num), num


def test_sparse_null_space_is_a_fraction_free_kernel_basis():
    rng = random.Random(3)
    syms = sp.symbols("p q r", positive=True) + (sp.Symbol("w", real=True),)
    for _ in range(25):
        rows, cols = rng.randint(1, 4), rng.randint(2, 6)
        V = sp.zeros(rows, cols)
        for i in range(rows):
            for j in rng.sample(range(cols), rng.randint(1, min(3, cols))):
                V[i, j] = rng.choice([1, -2, 3]) * rng.choice(syms + (sp.S.One,)) \
                    / rng.choice((sp.S.One, syms[0], syms[1]))
        if rng.random() < 0.3:
            V = V.col_join(2 * V[0, :])                  # a dependent row
        basis, rank, pivcols, dependent, pivots = null_space(V)
        assert rank == V.rank() and len(basis) == cols - rank
        assert len(dependent) == V.shape[0] - rank and len(pivcols) == rank
        for vec in basis:
            assert all(sp.fraction(sp.together(e))[1].is_number for e in vec)
            assert sp.simplify(V * sp.Matrix(vec)) == sp.zeros(V.shape[0], 1)
        if basis:
            assert sp.Matrix.hstack(*[sp.Matrix(v) for v in basis]).rank() == len(basis)


def test_monomial_lcm_and_gcd_are_sympys():
    rng = random.Random(5)
    syms = sp.symbols("a b c", positive=True) + (sp.Symbol("w", real=True), sp.Symbol("z"))

    def mono():
        e = sp.Integer(rng.choice([1, 2, 3, 4, 6, -1, -2]))
        for s in rng.sample(syms, rng.randint(0, 3)):
            e *= s ** rng.randint(1, 3)
        return e

    for _ in range(300):
        vals = [mono() if rng.random() < 0.6 else sp.expand(mono() + mono() + mono())
                for _ in range(rng.randint(1, 5))]
        vals = [v for v in vals if v != 0] or [sp.S.One]
        assert _lcm(vals) == reduce(sp.lcm, vals, sp.S.One), vals
        assert _content(vals) == reduce(sp.gcd, vals), vals


def _dense_null_space(V, prefer_free=None):
    """The dense Gauss-Jordan that the sparse one replaced (same pivot rule)."""
    r, n = V.shape
    M = [[sp.cancel(V[i, j]) for j in range(n)] for i in range(r)]
    row_ids, pivcols, pivots, top = list(range(r)), [], [], 0
    while top < r:
        best = None
        for i in range(top, r):
            for j in range(n):
                if j in pivcols or M[i][j] == 0:
                    continue
                bias = 1 if prefer_free is not None and prefer_free[j] else 0
                score = _pivot_score(M[i][j])
                key = (score[0], bias, score[1:], i, j)
                if best is None or key < best[0]:
                    best = (key, i, j)
        if best is None:
            break
        _, i, j = best
        M[top], M[i] = M[i], M[top]
        row_ids[top], row_ids[i] = row_ids[i], row_ids[top]
        p = M[top][j]
        M[top] = [sp.cancel(e / p) for e in M[top]]
        for k in range(r):
            if k != top and M[k][j] != 0:
                f = M[k][j]
                M[k] = [sp.cancel(a - f * b) for a, b in zip(M[k], M[top])]
        pivcols.append(j)
        pivots.append(p)
        top += 1
    basis = []
    for f in [j for j in range(n) if j not in pivcols]:
        vec = {f: sp.S.One}
        for row, pc in enumerate(pivcols):
            if M[row][f] != 0:
                vec[pc] = -M[row][f]
        vec, _ = _clear_and_normalise(vec)
        basis.append([vec.get(j, sp.S.Zero) for j in range(n)])
    return basis, top, pivcols, sorted(row_ids[top:]), pivots


def test_sparse_null_space_chooses_the_pivots_of_the_dense_one():
    rng = random.Random(11)
    syms = sp.symbols("p q", positive=True) + (sp.Symbol("w", real=True),)
    for _ in range(40):
        rows, cols = rng.randint(1, 5), rng.randint(2, 7)
        V = sp.zeros(rows, cols)
        for i in range(rows):
            for j in rng.sample(range(cols), rng.randint(1, min(3, cols))):
                V[i, j] = rng.choice([1, -1, 2]) * rng.choice(syms + (sp.S.One, sp.S.One))
        prefer = tuple(rng.random() < 0.3 for _ in range(cols))
        assert null_space(V, prefer) == _dense_null_space(V, prefer)


@pytest.mark.slow
def test_chain_of_twenty_through_reduction():
    comp = compile_chain(20)
    assert comp.reduction.dof == 80 and len(comp.reduction.algebraic) == 120


def test_a_sign_slip_in_one_cell_is_reported_for_that_cell_only():
    # the cells share their lint verdicts by shape: the slipped cell has another shape
    text = chain.chain_spec(6).replace("δP_4*V_4 + P_4*δV_4 = N0*R*δT_4",
                                       "δP_4*V_4 - P_4*δV_4 = N0*R*δT_4")
    comp = run(Source("chain_6.socs", text), until="variational")
    errors = [d for d in comp.diagnostics if d.severity == "error"]
    assert len(errors) == 1, "\n".join(d.render() for d in comp.diagnostics)
    assert "variational constraint gas_law_var_4 is not the linearisation" in errors[0].message
    assert errors[0].message.endswith(
        "linearising P_4*V_4 = N0*R*T_4 gives (V_4)*δP_4 + (-N0*R)*δT_4 + (P_4)*δV_4 = 0")
