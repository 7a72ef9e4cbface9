"""The block-triangular solve of A z = b and of dz/dy (socs_compiler.block_solve).

The plan is checked on random sparse patterns (blocks of several sizes, couplings
between blocks) by running the generated code's algorithm on its index tables, in
Python, against numpy's dense solve; the generated C itself is compared with numpy
and sympy on every spec in test_codegen.py.
"""

import numpy as np
import pytest

from socs_compiler.analysis.block_solve import StructurallySingular, plan_block_solve


def _random_system(rng, nz, ny, density):
    """A structurally nonsingular pattern (a hidden permuted diagonal plus noise)."""
    perm = rng.permutation(nz)
    entries = {(i, int(perm[i])) for i in range(nz)}
    for i in range(nz):
        for j in range(nz):
            if rng.random() < density:
                entries.add((i, j))
    entries = sorted(entries)
    r_pattern = [sorted({int(c) for c in rng.choice(ny, size=min(ny, int(rng.integers(0, 3))), replace=False)})
                 for _ in range(nz)]
    return entries, r_pattern, {(i, int(perm[i])) for i in range(nz)}


def _run_tables(plan, a, b, R):
    """The generated C's algorithm (highest + dz_dy) on the plan."""
    nz = plan.nz
    z = np.zeros(nz)
    factors = []
    for blk in plan.blocks:
        m = blk.size
        M = np.zeros((m, m))
        for e, r, c in blk.diagonal:
            M[r, c] = a[e]
        w = np.array([b[i] - sum(a[e] * z[j] for e, j in blk.off[k])
                      for k, i in enumerate(blk.rows)])
        x = np.linalg.solve(M, w)
        for k, j in enumerate(blk.cols):
            z[j] = x[k]
        factors.append(M)
    dz = np.zeros(max(plan.ndz, 1))
    for (row, col), v in R.items():
        dz[plan.r_position(row, col)] = v
    for bi, blk in enumerate(plan.blocks):
        m, w = blk.size, blk.width
        pos = {c: i for i, c in enumerate(blk.columns)}
        for e, k, kb, kk in blk.couplings:          # the template's products
            src = plan.blocks[kb]
            for i, c in enumerate(src.columns):
                dz[blk.dz + k * w + pos[c]] -= a[e] * dz[src.dz + kk * src.width + i]
        block = dz[blk.dz:blk.dz + m * w].reshape(m, w)
        dz[blk.dz:blk.dz + m * w] = np.linalg.solve(factors[bi], block).ravel()
    return z, dz


@pytest.mark.parametrize("seed", range(12))
def test_tables_solve_a_and_dz_dy_like_a_dense_solve(seed):
    rng = np.random.default_rng(seed)
    nz, ny = int(rng.integers(1, 14)), int(rng.integers(1, 9))
    entries, r_pattern, matched = _random_system(rng, nz, ny, density=[0.05, 0.15, 0.3][seed % 3])
    plan = plan_block_solve(nz, ny, entries, r_pattern)
    # blocks partition the rows and the unknowns; off-block entries point backwards
    assert sorted(j for blk in plan.blocks for j in blk.cols) == list(range(nz))
    assert sorted(i for blk in plan.blocks for i in blk.rows) == list(range(nz))
    seen = set()
    for blk in plan.blocks:
        for row in blk.off:
            assert all(j in seen for _, j in row)
        seen.update(blk.cols)
    a = rng.uniform(0.5, 2.0, len(entries)) * rng.choice([-1, 1], len(entries))
    a += np.array([4.0 if e in matched else 0.0 for e in entries])   # well conditioned
    A = np.zeros((nz, nz))
    for (i, j), v in zip(entries, a):
        A[i, j] = v
    b = rng.normal(size=nz)
    R = {(i, c): rng.normal() for i in range(nz) for c in r_pattern[i]}
    Rd = np.zeros((nz, ny))
    for (i, c), v in R.items():
        Rd[i, c] = v
    assert np.linalg.cond(A) < 1e8
    z, dz = _run_tables(plan, a, b, R)
    assert np.allclose(z, np.linalg.solve(A, b), rtol=1e-9, atol=1e-9)
    X = np.linalg.solve(A, Rd)
    for j in range(nz):
        for c in range(ny):
            pos = plan.dz_position(j, c)
            if pos is None:
                assert X[j, c] == pytest.approx(0.0, abs=1e-9)      # structurally zero
            else:
                assert dz[pos] == pytest.approx(X[j, c], rel=1e-8, abs=1e-9)


def test_chain_like_pattern_has_blocks_of_one_unknown():
    # x'' rows (diagonal), then pairs coupled to their cell's x'' only: triangular
    entries = [(0, 0), (1, 1), (2, 0), (2, 3), (3, 0), (3, 2), (3, 3), (4, 1), (4, 5), (5, 1),
               (5, 4), (5, 5)]
    plan = plan_block_solve(6, 4, entries, [[0], [1], [0, 2], [2], [1, 3], [3]])
    assert [b.size for b in plan.blocks] == [1] * 6
    assert plan.nlu == 0 and plan.max_size == 1
    order = [b.cols[0] for b in plan.blocks]
    assert order.index(0) < order.index(3) < order.index(2)


def test_structurally_singular_pattern_is_refused():
    with pytest.raises(StructurallySingular, match="structurally singular"):
        plan_block_solve(2, 1, [(0, 0), (1, 0)], [[0], [0]])


def test_symbolic_solve_by_blocks_is_the_lu_solution():
    import sympy as sp
    from socs_compiler.analysis.block_solve import solve_by_blocks
    x, y, k = sp.symbols("x y k", positive=True)
    rng = np.random.default_rng(7)
    for _ in range(4):
        n = 6
        entries, _, matched = _random_system(rng, n, 1, 0.2)
        A = sp.zeros(n, n)
        for i, j in entries:
            A[i, j] = (x + 2 if (i, j) in matched else k * y) + int(rng.integers(1, 4))
        b = sp.Matrix([x ** i + y for i in range(n)])
        z = solve_by_blocks(sp.SparseMatrix(A), list(b))
        # the same rational functions: equal, exactly, at random rational points (cancel()
        # of u - v took most of a minute and proves no more in practice)
        for _ in range(3):
            point = {s: sp.Rational(int(rng.integers(1, 97)), int(rng.integers(1, 89)))
                     for s in (x, y, k)}
            An, bn = A.subs(point), b.subs(point)
            ref = An.LUsolve(bn)
            assert all(sp.cancel(u.subs(point) - r) == 0 for u, r in zip(z, ref))


def _plan_of(A):
    nz = A.shape[0]
    entries = sorted((i, j) for i in range(nz) for j in range(nz) if A[i, j] != 0)
    return plan_block_solve(nz, 0, entries, [[] for _ in range(nz)])


def test_closed_forms_solve_a_z_b_and_cancel_like_a_derivation_by_hand():
    import sympy as sp
    from socs_compiler.analysis.block_solve import closed_forms
    # the dissipative piston's A z = b (chain_1): x'' from its row, then U_c', then U'
    m, g, mu, al, nu, n0, r, k, ah = sp.symbols("m g mu alpha nu N0 R kappa a_h", positive=True)
    x = sp.Symbol("x", positive=True)
    v, U, Uc = sp.symbols("v U U_c", real=True)
    A = sp.Matrix([[al * m * x, 0, 0], [n0 * r * al * m * nu * v, 0, n0 * r * al * nu],
                   [m * v, 1, 1]])
    b = sp.Matrix([U - g * m * al * x - mu * al * x * v,
                   k * ah * x * (U * nu - Uc * al * n0 * r) - al * nu * n0 * r * m * g * v,
                   -m * g * v])
    closed = closed_forms(_plan_of(A), A, b, sp.symbols("z0:3"))
    assert sorted(closed) == [0, 1, 2]
    ref = A.LUsolve(b)
    assert all(sp.cancel(closed[j] - ref[j]) == 0 for j in range(3))
    # U' = -kappa A_h (T - T_c): the work terms of x'' and U_c' cancel, no division by x
    assert closed[1] == sp.expand(-k * ah * x * (U / (n0 * r * al) - Uc / nu))


def test_closed_forms_only_where_the_pivot_cannot_vanish_in_the_domain():
    import sympy as sp
    from socs_compiler.analysis.block_solve import closed_forms
    p = sp.Symbol("p", positive=True)
    u, w = sp.symbols("u w", real=True)       # no sign: u may vanish
    A = sp.Matrix([[u, 0, 0], [1, p, 0], [0, 1, 2]])
    b = sp.Matrix([1, w, w])
    closed = closed_forms(_plan_of(A), A, b, sp.symbols("z0:3"))
    # z0 needs a run-time test of u; z1 and z2 depend on it, so they are solved numerically too
    assert closed == {}
    A[0, 0] = p
    closed = closed_forms(_plan_of(A), A, b, sp.symbols("z0:3"))
    assert closed == {0: 1 / p, 1: w / p - 1 / p ** 2, 2: w / 2 - w / (2 * p) + 1 / (2 * p ** 2)}


def test_closed_forms_do_not_swell_along_a_chain_of_dependencies():
    import sympy as sp
    from socs_compiler.analysis.block_solve import CLOSED_GROWTH, CLOSED_SLACK, closed_forms
    # z_k = (1 + x) z_{k-1} + x: substituted and expanded, z_k is a polynomial of degree k
    x = sp.Symbol("x", positive=True)
    n = 12
    A = sp.zeros(n, n)
    for i in range(n):
        A[i, i] = 1
        if i:
            A[i, i - 1] = -(1 + x)
    b = sp.Matrix([x] * n)
    closed = closed_forms(_plan_of(A), A, b, sp.symbols(f"z0:{n}"))
    assert 0 < len(closed) < n and sorted(closed) == list(range(len(closed)))
    for j, form in closed.items():
        row = sp.count_ops(b[j]) + sum(sp.count_ops(A[j, l]) + 2 for l in range(j))
        assert sp.count_ops(form) <= CLOSED_GROWTH * row + CLOSED_SLACK
