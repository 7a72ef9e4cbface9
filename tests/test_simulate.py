"""``socs simulate``: CSV against closed forms, usage errors, backends, plots, docs commands."""

from __future__ import annotations

import csv
import importlib.util
import io
import os
import re
import shlex
import sys

import numpy as np
import pytest

from socs_compiler.runtime.build import c_compiler
from socs_compiler.cli import main
from socs_compiler.cli.simulate import _Progress

from conftest import REPO, SPECS_DIR

# the specs are compiled once per session (conftest.shared_compile_cache)
pytestmark = pytest.mark.usefixtures("shared_compile_cache")

needs_cc = pytest.mark.skipif(c_compiler() is None, reason="no C compiler")
WAGON = str(SPECS_DIR / "wagon_isolated.socs")
PISTON = str(SPECS_DIR / "piston_dissipative.socs")




def socs(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return code, out, err


def read_csv(text):
    rows = list(csv.reader(io.StringIO(text)))
    header, data = rows[0], np.array([[float(v) for v in r] for r in rows[1:]])
    return header, {h: data[:, i] for i, h in enumerate(header)}


# --------------------------------------------------------------------------
# CSV
# --------------------------------------------------------------------------
@pytest.mark.parametrize("backend", [pytest.param("c", marks=needs_cc), "numpy"])
def test_wagon_csv_matches_the_closed_form(capsys, tmp_path, backend):
    """m x'' = -mu x': x = x0 + v0 m/mu (1 - exp(-mu t/m)) (paper Sec. 2.1.1)."""
    out_csv = tmp_path / "wagon.csv"
    code, out, err = socs(capsys, "simulate", WAGON, "--t-end", 8, "--points", 81,
                          "--set", "mu=0.4", "--set", "m=2", "--init", "x=1", "--init", "x'=3",
                          "--csv", out_csv, "--backend", backend)
    assert code == 0, err
    header, col = read_csv(out_csv.read_text())
    assert header == ["t", "x", "T", "S", "U", "x'", "T'", "S'", "U'", "lagrangian_energy",
                      "energy", "entropy", "mechanical_energy", "friction_power"]
    t = col["t"]
    assert t.size == 81 and t[0] == 0.0 and t[-1] == 8.0
    m, mu, x0, v0 = 2.0, 0.4, 1.0, 3.0
    np.testing.assert_allclose(col["x"], x0 + v0 * m / mu * (1 - np.exp(-mu * t / m)),
                               rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(col["x'"], v0 * np.exp(-mu * t / m), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(col["energy"], col["energy"][0], rtol=1e-8)
    # T(0) = 1 from the spec; the friction heats the wagon: U = U0 + m v0^2/2 (1 - e^{-2 mu t/m})
    U = 2 * 1.0 + m * v0 ** 2 / 2 * (1 - np.exp(-2 * mu * t / m))
    np.testing.assert_allclose(col["U"], U, rtol=1e-7)
    assert f"{backend} backend" in out
    assert "final state at t = 8" in out and "energy balance" in out
    assert f"wrote {out_csv} (81 rows)" in out


def test_csv_to_stdout_puts_the_summary_on_stderr(capsys):
    code, out, err = socs(capsys, "simulate", WAGON, "--t-end", 1, "--points", 3, "--csv", "-")
    assert code == 0
    header, col = read_csv(out)
    assert header[0] == "t" and col["t"].tolist() == [0.0, 0.5, 1.0]
    assert "final state" in err and "final state" not in out


@needs_cc
def test_backends_agree(capsys, tmp_path):
    cols = []
    for backend in ("c", "numpy"):
        f = tmp_path / f"{backend}.csv"
        code, _, err = socs(capsys, "simulate", PISTON, "--t-end", 10, "--points", 21,
                            "--csv", f, "--backend", backend, "--method", "LSODA", "-q")
        assert code == 0, err
        cols.append(read_csv(f.read_text()))
    (h1, a), (h2, b) = cols
    assert h1 == h2
    for k in h1:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-9, atol=1e-9, err_msg=k)


def test_second_law_summary(capsys):
    code, out, _ = socs(capsys, "simulate", SPECS_DIR / "wagon_bath.socs", "--t-end", 5)
    assert code == 0
    # wagon_bath is a hand-written triple: its entropy_production is the spec's formula
    assert re.search(r"second law: min entropy_production \(the spec's own formula: the "
                     r"compiler did not derive it\) = \S+ at t = \S+; never negative", out)
    assert "energy balance: max|E(t) - E(0) - int heat_rate dt|" in out


def test_the_summary_of_a_long_chain_lists_its_ends(capsys, tmp_path):
    """A chain of 20 cells (180 coordinates): the first 20 and last 10 rows, the long
    lines elided; --full-summary and the CSV have every value."""
    chain = SPECS_DIR / "piston_chain.socs"
    # LSODA: the numpy module under Radau's Python steps took most of this test
    args = ("simulate", chain, "--size", "N=20", "--t-end", 1, "--backend", "numpy",
            "--method", "LSODA")
    code, out, _ = socs(capsys, *args, "--csv", tmp_path / "run.csv")
    assert code == 0
    rows = [line for line in out.splitlines() if line.startswith("  ")]
    assert len(rows) == 31 and "(150 coordinates more: --csv FILE or --full-summary" in rows[20]
    assert rows[0].split()[0] == "x_1" and rows[-1].split()[0] == "U_c_20"
    state = next(line for line in out.splitlines() if line.startswith("initial state:"))
    assert "... (48 more) ..." in state and state.count(" = ") == 32     # 80 states
    code, full, _ = socs(capsys, *args, "--full-summary")
    assert code == 0 and "more" not in full
    full_rows = [line for line in full.splitlines() if line.startswith("  ")]
    assert len(full_rows) == 180 and full_rows[:20] == rows[:20] and full_rows[-10:] == rows[-10:]
    header, _ = read_csv((tmp_path / "run.csv").read_text())
    assert len(header) > 1 + 2 * 180 and "U_c_11" in header and "x_11'" in header


def test_quiet_prints_nothing(capsys):
    code, out, err = socs(capsys, "simulate", WAGON, "--t-end", 1, "-q")
    assert code == 0 and out == "" and err == ""


# --------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------
@pytest.mark.parametrize("argv, code, message", [
    (["--set", "muu=1"], 1, "wagon_isolated has no parameter 'muu'; did you mean 'mu'?"),
    (["--init", "Tt=1"], 1, "no coordinate or velocity 'Tt'; did you mean 'T'?"),
    (["--set", "x=1"], 1, "'x' is a coordinate or velocity: give it with --init"),
    (["--init", "nu=1"], 1, "'nu' is a parameter: give it with --set"),
    (["--set", "mu"], 2, "--set 'mu': expected NAME=VALUE"),
    (["--set", "mu=fast"], 2, "'fast' is not a number"),
    (["--init", "T=-1"], 1, "T = -1 is outside its domain T > 0"),
    (["--init", "T=2", "--init", "U=1"], 1, "no state matches the initial values T=2, U=1"),
    (["--set", "mu=-1"], 1, "a parameter is outside its declared domain"),
    (["--rtol", "0"], 1, "rtol and atol must be positive"),
])
def test_usage_errors(capsys, argv, code, message):
    got, out, err = socs(capsys, "simulate", WAGON, "--t-end", 1, *argv)
    assert got == code, err
    assert message in err and err.startswith("socs: error: ")
    assert out == ""


def test_fractions_are_numbers(capsys, tmp_path):
    f = tmp_path / "w.csv"
    code, _, err = socs(capsys, "simulate", WAGON, "--t-end", 1, "--set", "mu=1/4", "--csv", f)
    assert code == 0, err
    _, col = read_csv(f.read_text())
    np.testing.assert_allclose(col["x'"][-1], np.exp(-0.25), rtol=1e-7)


def test_missing_t_end_and_bad_backend_are_usage_errors(capsys):
    assert socs(capsys, "simulate", WAGON)[0] == 2
    assert socs(capsys, "simulate", WAGON, "--t-end", 1, "--backend", "fortran")[0] == 2


def test_spec_errors(capsys, tmp_path):
    code, out, err = socs(capsys, "simulate", SPECS_DIR / "wagon_bath_no_fourier.socs",
                          "--t-end", 1)
    assert code == 1 and "under-determined" in err and "cannot simulate (1 error)" in err
    code, _, err = socs(capsys, "simulate", tmp_path / "missing.socs", "--t-end", 1)
    assert code == 1 and "no such file" in err


@needs_cc
def test_bad_socs_cflags_is_an_error_not_a_fallback(capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("SOCS_CFLAGS", "-O0 '-DX=1")
    code, out, err = socs(capsys, "simulate", WAGON, "--t-end", 1, "--csv", tmp_path / "r.csv")
    assert code == 1 and "SOCS_CFLAGS=" in err and "is not a list of compiler flags" in err
    assert "Traceback" not in err and "ctypes" not in err and not (tmp_path / "r.csv").exists()


def test_unwritable_csv(capsys, tmp_path):
    code, _, err = socs(capsys, "simulate", WAGON, "--t-end", 1,
                        "--csv", tmp_path / "no" / "such" / "dir.csv")
    assert code == 1 and "cannot write" in err


# --------------------------------------------------------------------------
# progress and plots
# --------------------------------------------------------------------------
def test_no_progress_output_when_not_a_tty(capsys):
    code, out, err = socs(capsys, "simulate", PISTON, "--t-end", 5, "-q")
    assert code == 0 and err == "" and "\r" not in out


def test_progress_bar_only_after_a_delay():
    stream = io.StringIO()
    p = _Progress("m", 0.0, 10.0, stream, delay=3600)
    p(5.0)
    p.close()
    assert stream.getvalue() == ""
    p = _Progress("m", 0.0, 10.0, stream, delay=0.0)
    p(5.0)
    assert "50%" in stream.getvalue() and stream.getvalue().startswith("\r")
    p.close()
    assert stream.getvalue().endswith("\r")


def test_plot_one_file_and_panels(capsys, tmp_path):
    pytest.importorskip("matplotlib")
    one = tmp_path / "all.png"
    code, out, err = socs(capsys, "simulate", PISTON, "--t-end", 5, "--plot", one)
    assert code == 0, err
    assert one.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    code, out, err = socs(capsys, "simulate", PISTON, "--t-end", 5,
                          "--plot", tmp_path / "p_{panel}.png")
    assert code == 0, err
    assert (tmp_path / "p_temperatures.png").is_file() and (tmp_path / "p_entropies.png").is_file()
    # a mechanical system: coordinates only
    code, out, err = socs(capsys, "simulate", SPECS_DIR / "pendulum_cartesian.socs",
                          "--t-end", 1, "--plot", tmp_path / "q_{panel}.png")
    assert code == 0, err
    assert (tmp_path / "q_coordinates.png").is_file()
    assert not (tmp_path / "q_entropies.png").exists()


def test_panels_follow_the_paper():
    """Figure G3: x, T, T_c; Figure G4: S, S_c and the total S + S_c (red)."""
    import socs_compiler
    from socs_compiler.runtime.plot import panels
    r = socs_compiler.load(PISTON).simulate(1, points=5)
    (k1, _, c1), (k2, _, c2) = panels(r)
    assert k1 == "temperatures" and [c[0] for c in c1] == ["x", "T", "T_c"]
    assert k2 == "entropies" and [c[0] for c in c2] == ["S", "S_c", "entropy"]
    assert c2[2][3] == "tab:red"


def test_plot_without_matplotlib(capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    code, out, err = socs(capsys, "simulate", WAGON, "--t-end", 1, "--plot", tmp_path / "w.png")
    assert code == 1 and "plotting needs matplotlib" in err and "[plot]" in err


@pytest.mark.slow
def test_the_commands_of_docs_simulate_md_run(capsys, tmp_path, monkeypatch):
    """Every `socs simulate` / `socs compile` line of docs/simulate.md runs, its files written
    to tmp_path."""
    pytest.importorskip("matplotlib")
    text = (REPO / "docs" / "simulate.md").read_text()
    commands = [line.strip() for line in re.findall(r"^\s*socs (?:simulate|compile) .*$", text,
                                                     re.M)]
    assert len(commands) >= 6
    if c_compiler() is None or importlib.util.find_spec("fmpy") is None:
        commands = [c for c in commands if "--target fmu" not in c]
    monkeypatch.chdir(REPO)
    for command in commands:
        argv = shlex.split(command)[1:]
        argv = [str(tmp_path) if a == "out" else
                a.replace("docs/", f"{tmp_path}{os.sep}").replace("out/", f"{tmp_path}{os.sep}")
                for a in argv]
        code, out, err = socs(capsys, *argv)
        expect = 1 if "muu" in command else 0             # the did-you-mean example
        assert code == expect, f"{command}\n{err}"
    assert (tmp_path / "piston_dissipative_temperatures.png").is_file()
    assert (tmp_path / "piston_dissipative_entropies.png").is_file()
    assert (tmp_path / "wagon.csv").is_file()


# --------------------------------------------------------------------------
# the integrators' call path (docs/simulate.md, "Python call path")
# --------------------------------------------------------------------------
def _model(name="wagon_bath", backend=None):
    import socs_compiler
    return socs_compiler.load(SPECS_DIR / f"{name}.socs").compile(backend)


FREE_FALL = """\
system drop "a free particle on the half line x > 0"
coordinates M:
    x > 0               "position"
parameters:
    m > 0 = 1           "mass"
lagrangian:
    L = m*x'^2/2
initial:
    x = 1
    x' = -1
"""


@pytest.mark.parametrize("backend", [pytest.param("c", marks=needs_cc), "numpy"])
def test_lsoda_leaving_the_domain_is_a_simulation_error(backend):
    """LSODA takes NaN derivatives without rejecting the step: the result stops before the
    first NaN output point, with the time the domain was left."""
    import socs_compiler
    from socs_compiler.runtime.errors import SimulationError
    m = socs_compiler.load(FREE_FALL).compile(backend)
    with pytest.raises(SimulationError, match=r"stopped before t = 2 .*left the model's domain "
                                              r"near t = 1(\.\d*)? \(ERR_STATE_DOMAIN\)") as exc:
        m.simulate(2, method="LSODA")
    part = exc.value.result
    assert part is not None and 0.5 < part.t[-1] <= 1.0
    np.testing.assert_allclose(part["x"], 1 - part.t, atol=1e-9)


def test_lsoda_failure_keeps_the_points_it_reached(monkeypatch):
    from socs_compiler.runtime import simulate as S
    m = _model("piston_dissipative")
    full = m.simulate(20, method="LSODA", points=41)
    monkeypatch.setattr(S, "_LSODA_MXSTEP", 25)             # too little work per output interval
    with pytest.raises(S.SimulationError, match="LSODA: Excess work") as exc:
        m.simulate(20, method="LSODA", points=41)
    part = exc.value.result
    k = part.t.size
    assert 1 <= k < 41
    np.testing.assert_allclose(part.y, full.y[:, :k], rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("name", ["wagon_bath", "pendulum_cartesian"])
@pytest.mark.parametrize("method, kind", [("LSODA", "banded"), ("BDF", "sparse"),
                                          ("Radau", "sparse")])
def test_every_jacobian_layout_gives_the_dense_results(monkeypatch, name, method, kind):
    """The sparse and banded layouts (and a reordered state) change only the rounding of the
    integrators' linear algebra; wagon_bath has a supply output (the extended state)."""
    from socs_compiler.runtime import simulate as S
    m = _model(name)
    dense = m.simulate(5, method=method, points=11)
    assert dense.stats["jacobian"] == "dense"
    real = S.jacobian_layout

    def forced(model, method):
        if kind == "sparse":
            return S.JacobianLayout("sparse")
        rows, cols = S._pattern(model)
        pos = np.arange(model.ny)[::-1].copy()              # any order: here reversed
        r, c = pos[rows], pos[cols]
        return S.JacobianLayout("banded", pos, int(max(0, (r - c).max())),
                                int(max(0, (c - r).max())))
    monkeypatch.setattr(S, "jacobian_layout", forced)
    other = m.simulate(5, method=method, points=11)
    monkeypatch.setattr(S, "jacobian_layout", real)
    assert other.stats["jacobian"] == kind + (" (reordered)" if kind == "banded" else "")
    np.testing.assert_allclose(other.y, dense.y, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(other.out, dense.out, rtol=1e-12, atol=1e-12)
    if dense.supply_integral is not None:
        np.testing.assert_allclose(other.supply_integral, dense.supply_integral, rtol=1e-12,
                                   atol=1e-12)
        assert other.summary().energy_error == pytest.approx(dense.summary().energy_error,
                                                             rel=1e-6, abs=1e-12)


def _fake_model(rows, cols, ny):
    """A stand-in with the Jacobian pattern (rows, cols) for jacobian_layout."""
    import types
    order = np.lexsort((rows, cols))
    rows, cols = np.asarray(rows)[order], np.asarray(cols)[order]
    indptr = np.searchsorted(cols, np.arange(ny + 1))
    return types.SimpleNamespace(ny=ny, jac_nnz=rows.size, jac_csc_indices=rows.astype(np.int32),
                                 jac_csc_indptr=indptr.astype(np.int32),
                                 meta={"functions": ["rhs", "jac", "jac_sparse"]})


def test_jacobian_layout_finds_a_band_under_a_permutation():
    from socs_compiler.runtime.simulate import SPARSE_JACOBIAN_MIN_NY, jacobian_layout
    ny = 200
    rng = np.random.default_rng(3)
    perm = rng.permutation(ny)                             # a tridiagonal matrix, shuffled
    i = np.concatenate([np.arange(ny), np.arange(ny - 1), np.arange(1, ny)])
    j = np.concatenate([np.arange(ny), np.arange(1, ny), np.arange(ny - 1)])
    m = _fake_model(perm[i], perm[j], ny)
    lay = jacobian_layout(m, "LSODA")
    assert lay.kind == "banded" and lay.pos is not None
    rows, cols = lay.pos[perm[i]], lay.pos[perm[j]]
    assert lay.lower + lay.upper <= 4 and np.all(np.abs(rows - cols) <= max(lay.lower, lay.upper))
    assert sorted(lay.pos) == list(range(ny))
    assert jacobian_layout(m, "BDF").kind == "sparse" and jacobian_layout(m, "Radau").pos is None
    full = _fake_model(*np.divmod(np.arange(ny * ny), ny), ny)
    assert jacobian_layout(full, "LSODA").kind == "dense"
    assert jacobian_layout(full, "BDF").kind == "dense"
    k = SPARSE_JACOBIAN_MIN_NY - 1
    assert jacobian_layout(_fake_model(np.arange(k), np.arange(k), k), "BDF").kind == "dense"


def test_row_space_decides_as_the_svd_rank():
    """_RowSpace.add against the test it replaces (the SVD rank of the rows taken and the
    row, against the rank so far), on dependent, independent and nearly dependent rows;
    the borderline rows (remainders 1e-7, 1e-6) come last: once one is taken, the SVD's
    relative threshold can drop it again as rows are added, and the old test then turned
    down independent rows."""
    from socs_compiler.runtime.initial_state import _RowSpace, _rank
    rng = np.random.default_rng(4)
    n = 30
    base = rng.standard_normal((12, n))
    candidates = list(base[:6])
    candidates += [base[0] + 2 * base[1], 3 * base[2], np.zeros(n)]          # dependent
    candidates += [base[0] + 1e-12 * base[7], base[1] + 1e-3 * base[11]]     # near, and not
    candidates += list(base[6:9]) + list(rng.standard_normal((12, n)))
    candidates += [base[0] + 1e-7 * base[9], base[1] + 1e-6 * base[10]]      # borderline
    for first in (0, 3):
        space = _RowSpace(candidates[:first], n)
        taken = list(candidates[:first])
        rank = _rank(taken)
        for row in candidates[first:]:
            r = _rank(taken + [row])
            assert space.add(row) == (r > rank)
            if r > rank:
                taken.append(row)
                rank = r
            assert space.rank == rank
    assert space.rank >= 22


def test_sparse_row_space_decides_as_the_dense_one():
    """_SparseRowSpace (groups of rows connected through their columns) against _RowSpace on
    rows in disjoint blocks of columns, dependent rows inside a block, rows joining blocks
    (candidates given up front, and not), and zero rows."""
    from socs_compiler.runtime.initial_state import _RowSpace, _SparseRowSpace
    rng = np.random.default_rng(7)
    n, blocks = 40, [(0, 6), (6, 9), (9, 20), (20, 31), (31, 40)]

    def block_row(b):
        r = np.zeros(n)
        lo, hi = blocks[b]
        cols = rng.choice(np.arange(lo, hi), size=min(3, hi - lo), replace=False)
        r[cols] = rng.standard_normal(cols.size)
        return r
    rows = [block_row(b % 5) for b in range(14)]
    rows += [rows[0] + 2 * rows[5], 3 * rows[2], np.zeros(n)]            # dependent
    joined = rows[1] + rows[3]                                            # two blocks
    rows += [joined, joined + 1e-3 * block_row(4), block_row(1) + block_row(2)]
    rows += [block_row(b) for b in range(5) for _ in range(3)]
    for first, candidates in ((0, rows), (4, rows[:10]), (6, ())):
        dense, sparse = _RowSpace(rows[:first], n), _SparseRowSpace(rows[:first], n, candidates)
        assert sparse.rank == dense.rank
        for row in rows[first:]:
            assert sparse.adds(row) == dense.adds(row)
            assert sparse.add(row) == dense.add(row)
            assert sparse.rank == dense.rank
    assert dense.rank >= 25


@pytest.mark.parametrize("name", ["pendulum_cartesian", "piston_dissipative", "knife_edge",
                                  "piston_two_gases", "chain_5"])
def test_grouped_value_jacobian_equals_the_column_by_column_one(name):
    """simulate's d(q, q', r)/dy by differences of grouped columns (the pattern from the
    metadata) against one column at a time, at the spec's state and at a state next to it."""
    import socs_compiler
    from socs_compiler.diagnostics import Source
    from socs_compiler.runtime.initial_state import _value_jacobian
    if name.startswith("chain_"):
        sys.path.insert(0, str(REPO / "benchmarks"))
        import chain
        spec = socs_compiler.load(Source(f"{name}.socs", chain.chain_spec(int(name[6:]))))
    else:
        spec = socs_compiler.load(SPECS_DIR / f"{name}.socs")
    m = spec.compile("numpy")
    assert m.meta["value_jacobian_sparsity"] is not None
    y = np.array(m.initial_state if m.initial_state is not None else np.ones(m.ny))
    for state in (y, np.where(np.abs(y) > 0, y, 1.0) * (1 + 1e-9)):
        a = _value_jacobian(m, 0.0, state, m.parameter_defaults)
        b = _value_jacobian(m, 0.0, state, m.parameter_defaults, grouped=False)
        if a is None or b is None:
            assert a is None and b is None
            continue
        A, B = a.matrix.toarray(), b.matrix.toarray()
        # off the pattern, one column at a time finds rounding only (a value computed
        # through a common subexpression that reads y_j and cancels it)
        tol = 1e-7 * max(1.0, np.abs(B).max())
        assert np.all(np.abs(B[A == 0]) <= tol)
        np.testing.assert_allclose(A, B, rtol=1e-5, atol=tol)
    pattern = m.meta["value_jacobian_sparsity"]
    from socs_compiler.runtime.initial_state import _column_groups
    group = _column_groups(np.asarray(pattern["csr_indptr"]), np.asarray(pattern["csr_indices"]),
                           tuple(pattern["shape"]))
    if name == "chain_5":
        assert group.max() + 1 < m.ny             # fewer shifted states than columns
    for i in range(pattern["shape"][0]):           # no row has two columns of one group
        cols = pattern["csr_indices"][pattern["csr_indptr"][i]:pattern["csr_indptr"][i + 1]]
        assert len(set(group[cols].tolist())) == len(cols)
