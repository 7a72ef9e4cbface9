"""NAME_init's sparse normal equations (socs_compiler.normal_equations): the tables on
small inputs, the envelope on random patterns, and the generated init on a chain."""

import sys
from pathlib import Path

import numpy as np
import pytest

from socs_compiler.codegen.normal_equations import (_envelope, normal_equations, run_length_code,
                                            run_length_decode)

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from test_cell_loops import _build  # noqa: E402  (chain N compiled, as there)
from test_codegen import CC  # noqa: E402

needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler")


def test_tables_give_the_chain_rule_through_the_highest_derivatives():
    # ny = 2 (y0, y1 = y0'), nq = 1, nz = 1 with z0 = f_1; no invariants.
    # D slots: dq0/dy0, dq0'/dy1, dq0'/dz0 (the layout dq/dy, dq'/dy, dq'/dz)
    ny, nq, nz = 2, 1, 1
    d_index = [0, nq * ny + 1, 2 * nq * ny + 0]
    # J in CSC: column 0 rows (1,), column 1 rows (0, 1): f_0 = y1, f_1 = z0(y0, y1)
    jac_csc = ([0, 1, 3], [1, 0, 1])
    ne = normal_equations(ny, nq, nz, 0, d_index, [(1, 0)], jac_csc)
    assert ne.neq == 2
    # row 0 (q0): dq0/dy0 only; row 1 (q0'): dq0'/dy1 + dq0'/dz0 * J[1, :]
    assert ne.g_col[ne.g_ptr[0]:ne.g_ptr[1]] == (0,)
    assert ne.g_col[ne.g_ptr[1]:ne.g_ptr[2]] == (0, 1)
    D = np.array([2.0, 3.0, 5.0])
    Jv = np.array([7.0, 1.0, 11.0])
    G = np.zeros((2, 2))
    for k in range(2):
        for e in range(ne.g_ptr[k], ne.g_ptr[k + 1]):
            G[k, ne.g_col[e]] = sum(D[ne.t_d[t]] * (1.0 if ne.t_j[t] < 0 else Jv[ne.t_j[t]])
                                    for t in range(ne.t_ptr[e], ne.t_ptr[e + 1]))
    np.testing.assert_array_equal(G, [[2.0, 0.0], [5.0 * 7.0, 3.0 + 5.0 * 11.0]])


@pytest.mark.parametrize("seed", range(20))
def test_the_cholesky_factor_stays_in_the_envelope(seed):
    rng = np.random.default_rng(seed)
    ny, rows = int(rng.integers(1, 30)), int(rng.integers(1, 40))
    g_ptr, g_col = [0], []
    G = np.zeros((rows, ny))
    for k in range(rows):
        cols = sorted(rng.choice(ny, size=int(rng.integers(1, min(ny, 4) + 1)), replace=False))
        g_col.extend(int(c) for c in cols)
        g_ptr.append(len(g_col))
        G[k, cols] = rng.normal(size=len(cols))
    pos, first, ptr = _envelope(ny, g_ptr, g_col)
    assert sorted(pos) == list(range(ny))
    assert all(0 <= first[a] <= a for a in range(ny))
    assert ptr[-1] == sum(a - first[a] + 1 for a in range(ny))
    N = G.T @ G + 1e-3 * np.eye(ny)
    # the pattern of N lies in the envelope (a zero there stays zero in exact arithmetic;
    # with rounding the dense factor can hold tiny values: compare to the scale)
    order = np.argsort(pos)
    P = N[np.ix_(order, order)]
    for a in range(ny):
        assert np.all(P[a, :first[a]] == 0.0)
    L = np.linalg.cholesky(P)
    for a in range(ny):
        assert np.all(np.abs(L[a, :first[a]]) <= 1e-12 * np.abs(L).max())


def test_a_chain_has_a_banded_envelope():
    # a chain's pattern couples each cell with its neighbours only: after the ordering
    # the envelope is a band, so the work is O(N)
    n = 50
    ny = 4 * n
    g_ptr, g_col = [0], []
    for i in range(n):            # rows like T_i(U_i), P_i(x_i, U_i), S_c_i(U_c_i), heat(U_c_i, U_c_i+1)
        for cols in ((2 * n + 2 * i,), (2 * i, 2 * n + 2 * i), (2 * n + 2 * i + 1,),
                     (2 * n + 2 * i + 1, 2 * n + 2 * ((i + 1) % n) + 1) if i + 1 < n else (),
                     (2 * i + 1,)):
            g_col.extend(sorted(cols))
            g_ptr.append(len(g_col))
    pos, first, ptr = _envelope(ny, g_ptr, g_col)
    assert ptr[-1] <= 4 * ny
    assert max(a - first[a] for a in range(ny)) <= 4


@pytest.mark.parametrize("seed", range(10))
def test_run_length_code_round_trips(seed):
    rng = np.random.default_rng(seed)
    parts = []
    for _ in range(int(rng.integers(0, 8))):
        kind = rng.integers(0, 3)
        if kind == 0:                     # noise
            parts.append(rng.integers(-9, 9, size=int(rng.integers(0, 20))).tolist())
        else:                             # blocks repeating with constant steps
            w, c = int(rng.integers(1, 12)), int(rng.integers(1, 30))
            base, step = rng.integers(-50, 50, size=w), rng.integers(-5, 5, size=w)
            parts.append([int(b + i * d) for i in range(c) for b, d in zip(base, step)])
    values = [v for p in parts for v in p]
    code = run_length_code(values)
    assert run_length_decode(code) == values
    structured = [4 * i + j for i in range(500) for j in (0, 1, 3)] + [7, -1, 7]
    assert run_length_decode(run_length_code(structured)) == structured
    assert len(run_length_code(structured)) < 20


@pytest.mark.slow
@needs_cc
def test_chain_init_is_sparse_and_agrees_with_numpy(tmp_path):
    gen8, small, _, meta_small = _build(8, True, tmp_path / "a")
    gen16, c, py, meta = _build(16, True, tmp_path / "b")
    text8, text16 = gen8.text("chain_8.c"), gen16.text("chain_16.c")
    # the work arrays grow linearly with the cells (they were O(NY^2): NY x NY matrices)
    w8, w16 = meta_small["sizes"]["init_nwork"], meta["sizes"]["init_nwork"]
    assert w16 < 2.2 * w8
    assert w16 < meta["sizes"]["ny"] ** 2
    # the tables are coded in a size that does not grow with the cells
    code8, code16 = (int(t.split("_INIT_CODE_[")[1].split("]")[0]) for t in (text8, text16))
    assert meta["sizes"]["init_niwork"] > 1.8 * meta_small["sizes"]["init_niwork"]
    assert code16 < 1.2 * code8 < meta_small["sizes"]["init_niwork"]
    y0 = np.array(py.INITIAL_STATE)
    p = np.array(py.PARAMETER_DEFAULTS)
    # heights, temperatures and velocities given away from the spec's state, a guess off
    # the solution by 5%: Newton must move every cell
    given = {f"x_{k}": 12.0 + 0.5 * k for k in range(1, 17)}
    given.update({f"T_{k}": 24.0 + 0.1 * k for k in range(1, 17)})
    given.update({f"T_c_{k}": 21.0 - 0.1 * k for k in range(1, 17)})
    given.update({f"x_{k}'": 0.01 * k for k in range(1, 17)})
    rng = np.random.default_rng(0)
    guess = y0 * (1 + 0.05 * rng.uniform(-1, 1, y0.size))
    s, y = c.init(0.0, given, p, guess)
    assert s == 0
    y_py = py.init(given, guess=guess)
    np.testing.assert_allclose(y, y_py, rtol=1e-10, atol=1e-10)
    _, q, qd = c.coordinates(0.0, y, p)
    names = meta["names"]["coordinates"]
    for k, v in given.items():
        got = qd[names.index(k[:-1])] if k.endswith("'") else q[names.index(k)]
        assert got == pytest.approx(v, rel=1e-12, abs=1e-12), k
