"""Loops over cells in the generated C (socs_compiler.cell_loops).

Unit tests of the run detection on small expressions, then the chain of
benchmarks/chain.py compiled with and without loops: every function gives the
same numbers and statuses, and the rolled C stays about the size of one cell.
"""

import ctypes
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from socs_compiler.codegen.cell_loops import MIN_RUN, PEEL_MAX, find_runs, find_sequence_runs, fuse_runs
from socs_compiler.diagnostics import Source
from socs_compiler.driver import run
from socs_compiler.codegen.emit import emit
from socs_compiler.runtime.output import write_model

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import chain  # noqa: E402
from test_codegen import CC, CModel, compile_c, import_module  # noqa: E402

Y = sp.symbols("y0:40")
P = sp.symbols("p0:3")


def storage(s):
    if s in Y:
        return f"y[{Y.index(s)}]"
    if s in P:
        return f"p[{P.index(s)}]"
    raise KeyError(s)


def test_interleaved_runs_with_their_own_strides_and_boundaries():
    n = 8
    items = []
    for c in range(n):                       # dydt[2c] = y[2c+1]
        items.append(("d", 2 * c, Y[2 * c + 1]))
    for c in range(n):                       # dydt[2c+1] = p0*y[2c] + neighbour coupling
        left = Y[2 * c - 2] if c > 0 else 0
        right = Y[2 * c + 2] if c < n - 1 else 0
        items.append(("d", 2 * c + 1, P[0] * Y[2 * c] + P[1] * (left + right - 2 * Y[2 * c])))
    runs, rest = find_runs(items, storage)
    got = sorted((r.target, r.base, r.stride, r.count) for r in runs)
    assert got == [("d", 0, 2, n), ("d", 3, 2, n - 2)]
    # the two boundary cells (one neighbour each) stay unrolled
    assert sorted(items[k][1] for k in rest) == [1, 2 * n - 1]
    for r in runs:                           # the template at c is member c
        for c, k in enumerate(r.members):
            sub = {sl.symbol: Y[sl.base + sl.stride * c] for sl in r.slots}
            assert r.template.xreplace(sub) == items[k][2]


def test_runs_over_the_same_cells_share_one_loop_and_peel_the_end_cells():
    n = 8
    items = []
    for c in range(n):                       # dydt[2c] = y[2c+1] y[2c]
        items.append(("d", 2 * c, Y[2 * c + 1] * Y[2 * c]))
    for c in range(n):                       # dydt[2c+1] = p0/y[2c] + neighbour coupling
        left = Y[2 * c - 2] if c > 0 else 0
        right = Y[2 * c + 2] if c < n - 1 else 0
        items.append(("d", 2 * c + 1, P[0] / Y[2 * c] + P[1] * (left + right - 2 * Y[2 * c])))
    for c in range(n):                       # e[c] = 1/y[2c]: reads only the even elements
        items.append(("e", c, 1 / Y[2 * c]))
    runs, rest = find_runs(items, storage)
    loops, peeled = fuse_runs(runs)
    # one loop over the interior cells 1..n-2: the counts 8, 6 and 8 are aligned by the
    # reads y[2c] (shift 1 for the interior run); cells 0 and n-1 of the long runs peeled
    assert [lp.count for lp in loops] == [n - 2]
    assert sorted(items[k][:2] for k in peeled) == [("d", 0), ("d", 2 * n - 2), ("e", 0),
                                                     ("e", n - 1)]
    (loop,) = loops
    covered = sorted(k for r in loop.runs for k in r.members)
    assert sorted(covered + peeled + rest) == list(range(len(items)))
    # every rebased run at loop iteration c is the output of the same cell; the loop's
    # slots are shared: y[2c+2] (x of the cell) is one slot for all three runs
    for r in loop.runs:
        for c, k in enumerate(r.members):
            sub = {sl.symbol: Y[sl.base + sl.stride * c] for sl in loop.slots}
            assert r.template.xreplace(sub) == items[k][2]
            assert r.base + r.stride * c == items[k][1]
    assert len({(sl.array, sl.base, sl.stride) for sl in loop.slots}) == len(loop.slots)
    assert ("y", 2, 2) in {(sl.array, sl.base, sl.stride) for sl in loop.slots}


def test_a_constant_run_joins_the_loop_that_writes_the_same_array():
    # v[3c] = 1/y[2c], v[3c+1] = 1 (reads nothing), v[3c+2] = 2: one pass over v
    n = 8
    items = []
    for c in range(n):
        items += [("v", 3 * c, 1 / Y[2 * c]), ("v", 3 * c + 1, sp.Integer(1)),
                  ("v", 3 * c + 2, sp.Integer(2))]
    runs, rest = find_runs(items, storage)
    assert len(runs) == 3 and rest == []
    loops, peeled = fuse_runs(runs)
    assert [lp.count for lp in loops] == [n] and peeled == []
    (loop,) = loops
    assert sorted((r.base, r.stride) for r in loop.runs) == [(0, 3), (1, 3), (2, 3)]


def test_runs_that_would_lose_many_cells_are_not_fused():
    n = 4 + PEEL_MAX + 2
    items = [("d", c, Y[2 * c]) for c in range(n)]              # all n cells
    items += [("e", c, 2 * Y[2 * c]) for c in range(4)]          # the first 4 only
    runs, _ = find_runs(items, storage)
    loops, peeled = fuse_runs(runs)
    assert sorted(lp.count for lp in loops) == [4, n] and peeled == []


def test_no_run_when_the_expressions_differ_or_the_indices_are_not_affine():
    # y[c^2] is not affine in c; different parameters per cell are not a shift
    items = [("o", c, sp.sin(Y[c * c])) for c in range(6)]
    items += [("q", c, Y[c] * P[c % 3]) for c in range(6)]
    runs, rest = find_runs(items, storage)
    assert runs == [] and len(rest) == len(items)
    short = [("o", c, sp.exp(Y[c])) for c in range(MIN_RUN - 1)]
    assert find_runs(short, storage)[0] == []


def test_sequence_runs_keep_the_order_and_find_a_period():
    # z_c = y_c / a + z_{c-1}: a recurrence, in order, period 2 (two kinds per cell)
    seq = []
    for c in range(6):
        seq.append(sp.Tuple(Y[3 * c], Y[3 * c + 1]))
        seq.append(sp.Tuple(Y[3 * c + 2], Y[3 * c] * P[0]))
    seq.append(sp.Tuple(Y[39]))
    runs = find_sequence_runs(seq, storage)
    assert [(r.start, r.period, r.count) for r in runs] == [(0, 2, 6)]


# --------------------------------------------------------------------------
# the chain, rolled and unrolled
# --------------------------------------------------------------------------
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler")


def _build(n, roll, folder):
    comp = run(Source(f"chain_{n}.socs", chain.chain_spec(n)))
    gen = emit(comp.reduction, comp.source.text, roll_cells=roll)
    (out,) = write_model(gen, folder)
    name = f"chain_{n}"
    meta = json.loads(gen.text(f"{name}.json"))
    lib = ctypes.CDLL(str(compile_c(out, name)))
    return gen, CModel(lib, name, meta), import_module(out / f"{name}.py"), meta


@pytest.fixture(scope="module")
def chain6(tmp_path_factory):
    base = tmp_path_factory.mktemp("cells")
    return _build(6, True, base / "rolled"), _build(6, False, base / "unrolled")


@needs_cc
def test_rolled_chain_gives_the_numbers_of_the_unrolled(chain6):
    (gen_r, rolled, py, meta), (gen_u, unrolled, _, _) = chain6
    c_r, c_u = gen_r.text("chain_6.c"), gen_u.text("chain_6.c")
    assert c_r.count("for (int c_ = 0;") >= 10 and "for (int c_ = 0;" not in c_u
    assert len(c_r) < 0.8 * len(c_u)
    rng = np.random.default_rng(3)
    y0 = np.array(py.INITIAL_STATE)
    p = np.array(py.PARAMETER_DEFAULTS)
    nq, ny = meta["sizes"]["nq"], meta["sizes"]["ny"]
    for _ in range(5):
        y = y0 * (1 + 0.05 * rng.uniform(-1, 1, y0.size)) + 0.1 * rng.uniform(-1, 1, y0.size)
        for fn in ("rhs", "jac", "jac_sparse", "coordinates", "invariants", "outputs"):
            r1, r2 = getattr(rolled, fn)(0.0, y, p), getattr(unrolled, fn)(0.0, y, p)
            assert r1[0] == r2[0] == 0, fn
            for u, v in zip(r1[1:], r2[1:]):
                np.testing.assert_allclose(u, v, rtol=1e-13, atol=1e-13, err_msg=fn)
        np.testing.assert_allclose(rolled.rhs(0.0, y, p)[1], py.rhs(0.0, y), rtol=1e-12)
        yd = rng.normal(size=ny)
        s1, r1 = rolled.residual(0.0, y, yd, p)
        s2, r2 = unrolled.residual(0.0, y, yd, p)
        assert s1 == s2 == 0
        np.testing.assert_allclose(r1, r2, rtol=1e-13, atol=1e-13)
        for a, b in zip(rolled.residual_jac(0.0, y, yd, p)[1:],
                        unrolled.residual_jac(0.0, y, yd, p)[1:]):
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13)
        _, q, qd = rolled.coordinates(0.0, y, p)
        qdd = rng.normal(size=nq)
        s1, r1 = rolled.socs_residual(0.0, q, qd, qdd, p)
        s2, r2 = unrolled.socs_residual(0.0, q, qd, qdd, p)
        assert s1 == s2 == 0
        np.testing.assert_allclose(r1, r2, rtol=1e-12, atol=1e-12)
        for a, b in zip(rolled.socs_residual_jac(0.0, q, qd, qdd, p)[1:],
                        unrolled.socs_residual_jac(0.0, q, qd, qdd, p)[1:]):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    given = {"x_1": 15.0, "x_1'": 0.0, "T_1": 25.0, "T_c_1": 20.0}
    given.update({f"x_{k}": 14.0 + k for k in range(2, 7)})
    s1, ya = rolled.init(0.0, given, p, y0 * 1.01)
    s2, yb = unrolled.init(0.0, given, p, y0 * 1.01)
    assert s1 == s2
    np.testing.assert_allclose(ya, yb, rtol=1e-10, atol=1e-10)


@needs_cc
def test_rolled_chain_statuses_match(chain6):
    (_, rolled, py, _), (_, unrolled, _, _) = chain6
    y = np.array(py.INITIAL_STATE)
    p = np.array(py.PARAMETER_DEFAULTS)
    for k in (4, 8, 20):                     # a piston height of an interior cell, U, U_c
        bad = y.copy()
        bad[k] = -abs(bad[k]) - 1.0
        assert rolled.rhs(0.0, bad, p)[0] == unrolled.rhs(0.0, bad, p)[0] != 0
        assert rolled.jac_sparse(0.0, bad, p)[0] == unrolled.jac_sparse(0.0, bad, p)[0] != 0


@needs_cc
def test_vectorised_numpy_chain_gives_the_numbers_of_the_unrolled(chain6):
    # the numpy module computes a run of cells at once on slices (the fixture also
    # builds the C; only the numpy modules are compared here)
    (gen_r, _, py_r, meta), (gen_u, _, py_u, _) = chain6
    text_r, text_u = gen_r.text("chain_6.py"), gen_u.text("chain_6.py")
    assert text_r.count("_flat[") >= 20 and "_flat" not in text_u
    assert len(text_r) < 0.7 * len(text_u)
    # the sums over the cells (total energy, total entropy) add their terms on slices
    assert text_r.count("its terms for c_ = 0..") >= 3 and "its terms" not in text_u
    rng = np.random.default_rng(5)
    y0 = np.array(py_r.INITIAL_STATE)
    ny, nq = meta["sizes"]["ny"], meta["sizes"]["nq"]
    Y = y0[:, None] * (1 + 0.05 * rng.uniform(-1, 1, (ny, 4)))      # a batch of 4 states
    YD = rng.normal(size=(ny, 4))
    for fn, args in (("rhs", (Y,)), ("jac", (Y,)), ("jac_sparse", (Y,)), ("coordinates", (Y,)),
                     ("invariants", (Y,)), ("outputs", (Y,)), ("residual", (Y, YD)),
                     ("residual_jac", (Y, YD)), ("rhs", (y0,))):
        a, b = getattr(py_r, fn)(0.0, *args), getattr(py_u, fn)(0.0, *args)
        for u, v in zip(a if isinstance(a, tuple) else (a,), b if isinstance(b, tuple) else (b,)):
            np.testing.assert_allclose(u, v, rtol=1e-13, atol=1e-13, err_msg=fn)
    q, qd = py_r.coordinates(0.0, Y)
    qdd = rng.normal(size=(nq, 4))
    for fn in ("socs_residual", "socs_residual_jac"):
        a, b = getattr(py_r, fn)(0.0, q, qd, qdd), getattr(py_u, fn)(0.0, q, qd, qdd)
        for u, v in zip(a if isinstance(a, tuple) else (a,), b if isinstance(b, tuple) else (b,)):
            np.testing.assert_allclose(u, v, rtol=1e-12, atol=1e-12, err_msg=fn)
    D = [m._call("init", m._init_jac, m._domain, 0.0, [("y", Y, ny)], None, True)[0]
         for m in (py_r, py_u)]
    np.testing.assert_allclose(D[0], D[1], rtol=1e-13, atol=1e-13)
    # a state outside the domain in one cell flags that state of the batch only
    bad = Y.copy()
    bad[4, 2] = -abs(bad[4, 2]) - 1.0
    for m in (py_r, py_u):
        _, status = m.rhs(0.0, bad, with_status=True)
        assert list(status != 0) == [False, False, True, False]


def test_rolled_code_does_not_grow_with_the_chain():
    sizes = {}
    for n in (6, 12):
        comp = run(Source(f"chain_{n}.socs", chain.chain_spec(n)))
        gen = emit(comp.reduction, comp.source.text)
        c = gen.text(f"chain_{n}.c")
        # the index tables and a few unrolled boundary cells grow; the bodies do not
        body = "\n".join(line for line in c.splitlines() if "static const int" not in line
                         and not line.lstrip()[:1].isdigit())
        sizes[n] = len(body)
    assert sizes[12] < 1.3 * sizes[6], sizes
