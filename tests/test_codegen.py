"""Code generation (issue 4): the generated C and numpy agree with the symbolic
equations of motion, the Jacobians with finite differences, integrations with
the paper's closed forms; domain errors give statuses, never NaN; the output
is deterministic and equal to the committed goldens under generated/.

The C code is compiled with the system compiler (gcc) into a shared library
and loaded with ctypes.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.util
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from conftest import DETERMINED, RUNTIME, golden_differences, reduced
from socs_compiler.codegen.emit import emit
from socs_compiler.codegen.escape import c_identifier
from socs_compiler.codegen.generated import GeneratedModel
from socs_compiler.driver import run
from socs_compiler.runtime.output import write_model
from socs_compiler.symbolic.jet import TIME

ROOT = Path(__file__).resolve().parent.parent
SPECS = ROOT / "specs"
GENERATED = ROOT / "generated"
CC = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-fPIC", "-shared"]

needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler")
# one worker runs the module: its tests share the per-process builds (emit and gcc of each
# spec), and spread over two workers the module cost 180 s of CPU against 119 on one (issue 22)
pytestmark = pytest.mark.xdist_group("codegen")
DP = ctypes.POINTER(ctypes.c_double)


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------
def _ptr(a: np.ndarray):
    return a.ctypes.data_as(DP)


class CModel:
    """ctypes wrapper of a compiled model: each call returns (status, arrays)."""

    def __init__(self, lib: ctypes.CDLL, name: str, meta: dict):
        self.lib, self.name, self.meta = lib, name, meta
        s = meta["sizes"]
        self.ny, self.nq, self.np_, self.nout, self.ninv = s["ny"], s["nq"], s["np"], s["nout"], s["ninv"]
        self.nsocs = s["nsocs"]
        for fn, nargs in (("rhs", 4), ("jac", 4), ("jac_sparse", 4), ("jac_p", 4), ("coordinates", 5),
                          ("invariants", 4),
                          ("outputs", 4), ("residual", 5), ("residual_jac", 6),
                          ("socs_residual", 6), ("socs_residual_jac", 8)):
            f = getattr(lib, f"{name}_{fn}")
            f.restype = ctypes.c_int
            f.argtypes = [ctypes.c_double] + [DP] * (nargs - 1)
        f = getattr(lib, f"{name}_init")
        f.restype = ctypes.c_int
        f.argtypes = [ctypes.c_double, DP, ctypes.POINTER(ctypes.c_int), DP, DP]

    def _args(self, y, p):
        y = np.ascontiguousarray(y, dtype=float)
        p = np.ascontiguousarray(p, dtype=float)
        assert y.shape == (self.ny,) and p.shape == (self.np_,)
        return y, p

    def _call(self, fn, t, y, p, *sizes):
        y, p = self._args(y, p)
        outs = [np.full(n, np.nan) for n in sizes]
        status = getattr(self.lib, f"{self.name}_{fn}")(float(t), _ptr(y), _ptr(p),
                                                        *[_ptr(max(o, np.zeros(1), key=len))
                                                          for o in outs])
        return status, outs

    def rhs(self, t, y, p):
        s, (f,) = self._call("rhs", t, y, p, self.ny)
        return s, f

    def jac(self, t, y, p):
        s, (J,) = self._call("jac", t, y, p, self.ny * self.ny)
        return s, J.reshape(self.ny, self.ny)

    def jac_sparse(self, t, y, p):
        s, (v,) = self._call("jac_sparse", t, y, p, self.meta["jacobian_sparsity"]["nnz"])
        return s, v

    def jac_p(self, t, y, p):
        s, (J,) = self._call("jac_p", t, y, p, self.ny * self.np_)
        return s, J.reshape(self.ny, self.np_)

    def coordinates(self, t, y, p):
        s, (q, qd) = self._call("coordinates", t, y, p, self.nq, self.nq)
        return s, q, qd

    def invariants(self, t, y, p):
        s, (r,) = self._call("invariants", t, y, p, self.ninv)
        return s, r

    def outputs(self, t, y, p):
        s, (o,) = self._call("outputs", t, y, p, self.nout)
        return s, o

    def init(self, t, given: dict, p, guess):
        names = list(self.meta["names"]["coordinates"]) + list(self.meta["names"]["velocities"])
        target = np.zeros(2 * self.nq)
        mask = np.zeros(2 * self.nq, dtype=np.intc)
        for k, v in given.items():
            target[names.index(k)] = v
            mask[names.index(k)] = 1
        y = np.array(guess, dtype=float)
        p = np.ascontiguousarray(p, dtype=float)
        s = getattr(self.lib, f"{self.name}_init")(float(t), _ptr(target),
                                          mask.ctypes.data_as(ctypes.POINTER(ctypes.c_int)),
                                          _ptr(p), _ptr(y))
        return s, y

    def _raw(self, fn, t, inputs, sizes):
        inputs = [np.ascontiguousarray(a, dtype=float) for a in inputs]
        outs = [np.full(n, np.nan) for n in sizes]
        status = getattr(self.lib, f"{self.name}_{fn}")(float(t), *[_ptr(a) for a in inputs],
                                                        *[_ptr(o) for o in outs])
        return status, outs

    def residual(self, t, y, yd, p):
        s, (r,) = self._raw("residual", t, [y, yd, p], [self.ny])
        return s, r

    def residual_jac(self, t, y, yd, p):
        s, (a, b) = self._raw("residual_jac", t, [y, yd, p], [self.ny ** 2] * 2)
        return s, a.reshape(self.ny, self.ny), b.reshape(self.ny, self.ny)

    def socs_residual(self, t, q, qd, qdd, p):
        s, (r,) = self._raw("socs_residual", t, [q, qd, qdd, p], [self.nsocs])
        return s, r

    def socs_residual_jac(self, t, q, qd, qdd, p):
        s, outs = self._raw("socs_residual_jac", t, [q, qd, qdd, p], [self.nsocs * self.nq] * 3)
        return (s, *[o.reshape(self.nsocs, self.nq) for o in outs])


class Built:
    def __init__(self, name, comp, generated: GeneratedModel, folder: Path, c: CModel | None, py):
        self.name, self.comp, self.generated, self.folder, self.c, self.py = \
            name, comp, generated, folder, c, py
        self.eom = comp.reduction
        self.meta = json.loads(generated.text(f"{name}.json"))
        self.p = np.array(self.py.PARAMETER_DEFAULTS)

    def random_states(self, n: int, seed: int = 1) -> list[np.ndarray]:
        """Default initial state, perturbed (relative 5%, absolute 0.1), inside the domain."""
        rng = np.random.default_rng(seed)
        base = np.array(self.py.INITIAL_STATE)
        out = []
        while len(out) < n:
            y = base * (1 + 0.05 * rng.standard_normal(base.size)) + 0.1 * rng.standard_normal(base.size)
            if self.c is not None:
                if self.c.rhs(0.3, y, self.p)[0] != 0:
                    continue
            out.append(y)
        return out


def compile_c(folder: Path, name: str) -> Path:
    lib = folder / f"lib{name}.so"
    cmd = [CC, *CFLAGS, "-o", str(lib), str(folder / f"{name}.c"), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stdout}\n{proc.stderr}"
    assert not proc.stderr.strip(), proc.stderr
    return lib


def import_module(path: Path):
    spec = importlib.util.spec_from_file_location(f"generated_{path.stem}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_CACHE: dict[str, Built] = {}


@pytest.fixture(scope="session")
def outdir(tmp_path_factory):
    return tmp_path_factory.mktemp("codegen")


@functools.lru_cache(maxsize=None)
def emitted(name: str) -> GeneratedModel:
    """The generated code of specs/NAME.socs, once per process: the builds and the goldens
    test read the same (as tools/golden.py makes it: emit of driver.run of the spec)."""
    comp = reduced(name)
    assert comp.reduction is not None, "\n".join(d.render() for d in comp.diagnostics)
    return emit(comp.reduction, comp.source.text)


def build(name: str, outdir: Path) -> Built:
    if name not in _CACHE:
        comp = reduced(name)
        gen = emitted(name)
        (folder,) = write_model(gen, outdir)
        c = None
        if CC is not None:
            lib = ctypes.CDLL(str(compile_c(folder, name)))
            c = CModel(lib, name, json.loads(gen.text(f"{name}.json")))
        py = import_module(folder / f"{name}.py")
        _CACHE[name] = Built(name, comp, gen, folder, c, py)
    return _CACHE[name]


@pytest.fixture(params=DETERMINED)
def model(request, outdir) -> Built:
    return build(request.param, outdir)


def sympy_z(eom, t, y, p, prec=40):
    """z = A^{-1} b evaluated in high precision at (t, y, p)."""
    subs = {s: sp.Float(float(v), prec) for s, v in zip(eom.states, y)}
    subs.update({prm.symbol: sp.Float(float(v), prec) for prm, v in zip(eom.socs.parameters, p)})
    subs[TIME] = sp.Float(float(t), prec)
    A = sp.Matrix(eom.A).xreplace(subs).evalf(prec)
    b = sp.Matrix(eom.b).xreplace(subs).evalf(prec)
    z = A.LUsolve(b)
    subs.update({zj: z[j] for j, zj in enumerate(eom.highest)})
    return subs


def sympy_eval(expr, subs, prec=40):
    return float(sp.sympify(expr).xreplace(subs).evalf(prec))


def term_scale(expr, subs):
    """Sum of the absolute values of the terms of expr: the scale of its rounding error."""
    expr = sp.sympify(expr)
    terms = expr.args if isinstance(expr, sp.Add) else (expr,)
    return sum(abs(sympy_eval(a, subs)) for a in terms)


def assert_close(a, b, rtol, what="", scale=None):
    """|a - b| <= rtol * max(|b|, scale, 1e-3 max|b|), componentwise."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    top = max(1.0, float(np.max(np.abs(b)))) if b.size else 1.0
    floor = np.maximum(np.abs(b), 1e-3 * top)
    if scale is not None:
        floor = np.maximum(floor, np.asarray(scale, float))
    err = np.abs(a - b)
    ok = err <= rtol * floor
    assert ok.all(), f"{what}: max error {err.max():.3e}\n{a}\n{b}"


# --------------------------------------------------------------------------
# the set of specs
# --------------------------------------------------------------------------
def test_determined_specs_are_the_expected_ones():
    got = sorted(p.stem for p in SPECS.glob("*.socs") if reduced(p.stem).reduction is not None)
    assert got == DETERMINED


def _kind(name: str) -> tuple:
    """What shapes a spec's generated code: a numeric solve of A z = b (else closed forms),
    invariants, chain rows, coordinate domains (checks), a triangular A."""
    meta = json.loads((GENERATED / name / f"{name}.json").read_text())
    c = (GENERATED / name / f"{name}.c").read_text()
    return ("dz_dy" in c, meta["sizes"]["ninv"] > 0, "chain" in meta["implicit_residual"]["rows"],
            any(x["domain"] for x in meta["coordinates"]), meta["explicit_highest_derivatives"])


def test_the_runtime_specs_have_every_kind_of_generated_code():
    """conftest.RUNTIME (the specs that FMPy, IDA and the sanitizers run) has a spec of each
    kind among the determined ones: a new kind of spec must join it."""
    assert set(RUNTIME) <= set(DETERMINED)
    missing = {_kind(n) for n in DETERMINED} - {_kind(n) for n in RUNTIME}
    assert not missing, [n for n in DETERMINED if _kind(n) in missing]


# --------------------------------------------------------------------------
# C == numpy == sympy
# --------------------------------------------------------------------------
@needs_cc
def test_rhs_c_numpy_sympy_agree(model):
    eom = model.eom
    f = eom.state_derivatives()
    states = model.random_states(5)
    for y in states:
        s, fc = model.c.rhs(0.3, y, model.p)
        assert s == 0
        fp = model.py.rhs(0.3, y, model.p)
        subs = sympy_z(eom, 0.3, y, model.p)
        fs = [sympy_eval(e, subs) for e in f]
        assert_close(fc, fs, 1e-12, f"{model.name} C rhs vs sympy")
        assert_close(fp, fs, 1e-12, f"{model.name} numpy rhs vs sympy")
    # the batch gives the same as one state at a time
    Y = np.array(states).T
    FB = model.py.rhs(0.3, Y, model.p)
    assert FB.shape == Y.shape
    for k, y in enumerate(states):
        np.testing.assert_array_equal(FB[:, k], model.py.rhs(0.3, y, model.p))


@needs_cc
def test_coordinates_outputs_invariants_agree(model):
    eom = model.eom
    jet = eom.jet
    formulas = eom.coordinate_formulas()
    outputs = [(o["name"], o["expr"]) for o in model.meta["outputs"]]
    assert outputs[0][0] == "lagrangian_energy"
    assert [n for n, _ in outputs[1:]] == [n for n, _ in eom.outputs]
    for y in model.random_states(3, seed=2):
        s, q, qd = model.c.coordinates(0.3, y, model.p)
        assert s == 0
        qp, qdp = model.py.coordinates(0.3, y, model.p)
        subs = sympy_z(eom, 0.3, y, model.p)
        qs = [sympy_eval(formulas[n], subs) for n in jet.names]
        qds = [sympy_eval(jet.total_derivative(formulas[n]), subs) for n in jet.names]
        assert_close(q, qs, 1e-12, "C q")
        assert_close(qp, qs, 1e-12, "numpy q")
        assert_close(qd, qds, 1e-12, "C qd")
        assert_close(qdp, qds, 1e-12, "numpy qd")
        # outputs: the spec's expressions in q, q'
        phase = {jet.symbol(n, 0): sp.Float(v, 40) for n, v in zip(jet.names, qs)}
        phase.update({jet.symbol(n, 1): sp.Float(v, 40) for n, v in zip(jet.names, qds)})
        phase.update(subs)
        exprs = [eom.energy] + [e for _, e in eom.outputs]
        os_ = [sympy_eval(e, phase) for e in exprs]
        s, oc = model.c.outputs(0.3, y, model.p)
        assert s == 0
        assert_close(oc, os_, 1e-12, "C outputs")
        assert_close(model.py.outputs(0.3, y, model.p), os_, 1e-12, "numpy outputs")
        s, rc = model.c.invariants(0.3, y, model.p)
        assert s == 0
        rs = [sympy_eval(i.expr, subs) for i in eom.invariants]
        assert_close(rc, rs, 1e-12, "C invariants")
        assert_close(model.py.invariants(0.3, y, model.p), rs, 1e-12, "numpy invariants")


@needs_cc
def test_jacobian_central_differences(model):
    pattern = {tuple(x) for x in model.meta["jacobian_sparsity"]["nonzeros"]}
    for y in model.random_states(3, seed=3):
        s, J = model.c.jac(0.3, y, model.p)
        assert s == 0
        Jp = model.py.jac(0.3, y, model.p)
        assert_close(Jp, J, 1e-12, "numpy jac vs C jac")
        fd = np.empty_like(J)
        for i in range(y.size):
            h = 1e-5 * max(1.0, abs(y[i]))
            yp, ym = y.copy(), y.copy()
            yp[i] += h
            ym[i] -= h
            sp_, fp = model.c.rhs(0.3, yp, model.p)
            sm, fm = model.c.rhs(0.3, ym, model.p)
            assert sp_ == 0 and sm == 0
            fd[:, i] = (fp - fm) / (2 * h)
        scale = max(1.0, float(np.abs(J).max()))
        assert np.all(np.abs(J - fd) <= 1e-6 * scale), f"{model.name}\n{J}\n{fd}"
        # the sparsity pattern covers every nonzero
        for r, c in zip(*np.nonzero(J)):
            assert (r, c) in pattern, (model.name, r, c)


@needs_cc
def test_sparse_jacobian_is_the_dense_one_in_csc_order(model):
    from scipy.sparse import csc_matrix
    sparsity = model.meta["jacobian_sparsity"]
    ny, nnz = model.meta["sizes"]["ny"], sparsity["nnz"]
    indptr, indices = sparsity["csc_indptr"], sparsity["csc_indices"]
    assert sparsity["jac_sparse_order"] == "csc" and len(indices) == nnz == indptr[-1]
    # the CSC and CSR patterns are the same set as the list of nonzeros
    csc = {(r, c) for c in range(ny) for r in indices[indptr[c]:indptr[c + 1]]}
    csr = {(r, c) for r in range(ny)
           for c in sparsity["csr_indices"][sparsity["csr_indptr"][r]:sparsity["csr_indptr"][r + 1]]}
    assert csc == csr == {tuple(x) for x in sparsity["nonzeros"]}
    for c in range(ny):
        assert indices[indptr[c]:indptr[c + 1]] == sorted(indices[indptr[c]:indptr[c + 1]])
    assert list(model.py.JAC_CSC_INDPTR) == indptr and list(model.py.JAC_CSC_INDICES) == indices
    assert model.py.JAC_NNZ == nnz
    h = model.generated.text(f"{model.name}.h")
    assert f"#define {model.name}_JAC_NNZ {nnz}\n" in h
    assert f"#define {model.name}_JAC_CSC_COLPTR {{ {', '.join(map(str, indptr))} }}\n" in h
    assert f"#define {model.name}_JAC_CSC_ROWIND {{ {', '.join(map(str, indices))} }}\n" in h
    assert "jac_sparse" in model.meta["functions"]
    states = model.random_states(3, seed=12)
    for y in states:
        s, J = model.c.jac(0.3, y, model.p)
        s2, v = model.c.jac_sparse(0.3, y, model.p)
        assert s == s2 == 0
        S = csc_matrix((v, indices, indptr), shape=(ny, ny)).toarray()
        np.testing.assert_allclose(S, J, rtol=1e-13, atol=1e-13 * max(1.0, np.abs(J).max()))
        vp = model.py.jac_sparse(0.3, y, model.p)
        assert_close(vp, v, 1e-12, "numpy jac_sparse vs C")
    # batches: (nnz, N)
    V = model.py.jac_sparse(0.3, np.array(states).T, model.p)
    assert V.shape == (nnz, len(states))
    np.testing.assert_array_equal(V[:, 1], model.py.jac_sparse(0.3, states[1], model.p))


def _central(f, x, h0=1e-5):
    """Central differences of f (returning an array) at x: columns d f / d x_i."""
    cols = []
    for i in range(x.size):
        h = h0 * max(1.0, abs(x[i]))
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        cols.append((f(xp) - f(xm)) / (2 * h))
    return np.array(cols).T


def _assert_jac(J, fd, what):
    scale = max(1.0, float(np.abs(J).max()))
    assert np.all(np.abs(J - fd) <= 1e-6 * scale), f"{what}\n{J}\n{fd}"


@needs_cc
def test_implicit_residual(model):
    eom = model.eom
    rng = np.random.default_rng(4)
    for y in model.random_states(3, seed=4):
        # consistent y' (from rhs): G = 0
        s, f = model.c.rhs(0.3, y, model.p)
        s, G = model.c.residual(0.3, y, f, model.p)
        assert s == 0
        scale = max(1.0, float(np.abs(f).max()), float(np.abs(y).max()))
        assert np.abs(G).max() < 1e-11 * scale ** 2, G
        # any y': C == numpy == sympy, Jacobians == central differences
        yd = f + rng.standard_normal(f.size)
        s, G = model.c.residual(0.3, y, yd, model.p)
        Gp = model.py.residual(0.3, y, yd, model.p)
        subs = sympy_z(eom, 0.3, y, model.p)
        zval = {zj: sp.Float(float(yd[r]), 40) for r, zj in
                ((r, eom.state_derivatives()[r]) for r in range(y.size))
                if zj in eom.highest}
        Gs = []
        for r, e in enumerate(eom.state_derivatives()):
            if e in eom.highest:
                continue
            Gs.append((r, float(yd[r]) - sympy_eval(e, subs)))
        rows_z = [r for r, e in enumerate(eom.state_derivatives()) if e in eom.highest]
        Az = (sp.Matrix(eom.A) * sp.Matrix([zval[zj] for zj in eom.highest]) - sp.Matrix(eom.b))
        for i, r in enumerate(rows_z):
            Gs.append((r, sympy_eval(Az[i], subs)))
        Gs = [g for _, g in sorted(Gs)]
        assert_close(G, Gs, 1e-12, "C residual vs sympy")
        assert_close(Gp, Gs, 1e-12, "numpy residual vs sympy")
        s, dGdy, dGdyd = model.c.residual_jac(0.3, y, yd, model.p)
        assert s == 0
        pdy, pdyd = model.py.residual_jac(0.3, y, yd, model.p)
        assert_close(pdy, dGdy, 1e-12, "numpy dG/dy")
        assert_close(pdyd, dGdyd, 1e-12, "numpy dG/dyd")
        _assert_jac(dGdy, _central(lambda v: model.c.residual(0.3, v, yd, model.p)[1], y), "dG/dy")
        _assert_jac(dGdyd, _central(lambda v: model.c.residual(0.3, y, v, model.p)[1], yd), "dG/dyd")


@needs_cc
def test_socs_residual(model):
    eom = model.eom
    jet = eom.jet
    rng = np.random.default_rng(5)
    for y in model.random_states(3, seed=5):
        s, q, qd = model.c.coordinates(0.3, y, model.p)
        qdd = rng.standard_normal(q.size)
        s, r = model.c.socs_residual(0.3, q, qd, qdd, model.p)
        assert s == 0
        subs = {TIME: sp.Float(0.3, 40)}
        subs.update({prm.symbol: sp.Float(float(v), 40) for prm, v in zip(eom.socs.parameters, model.p)})
        for k, arr in enumerate((q, qd, qdd)):
            subs.update({jet.symbol(n, k): sp.Float(float(v), 40) for n, v in zip(jet.names, arr)})
        rs = [sympy_eval(e.residual, subs) for e in eom.socs_residual]
        scale = [term_scale(e.residual, subs) for e in eom.socs_residual]
        assert_close(r, rs, 1e-12, "C socs_residual vs sympy", scale)
        assert_close(model.py.socs_residual(0.3, q, qd, qdd, model.p), rs, 1e-12, "numpy socs",
                     scale)
        s, dq, dqd, dqdd = model.c.socs_residual_jac(0.3, q, qd, qdd, model.p)
        assert s == 0
        for got, py, fd, what in (
                (dq, None, _central(lambda v: model.c.socs_residual(0.3, v, qd, qdd, model.p)[1], q), "d/dq"),
                (dqd, None, _central(lambda v: model.c.socs_residual(0.3, q, v, qdd, model.p)[1], qd), "d/dqd"),
                (dqdd, None, _central(lambda v: model.c.socs_residual(0.3, q, qd, v, model.p)[1], qdd), "d/dqdd")):
            _assert_jac(got, fd, f"{model.name} socs {what}")
        for got, py in zip((dq, dqd, dqdd), model.py.socs_residual_jac(0.3, q, qd, qdd, model.p)):
            assert_close(py, got, 1e-12, "numpy socs jac")


@needs_cc
def test_socs_residual_vanishes_on_the_wagon_closed_form(outdir):
    m = build("wagon_isolated", outdir)
    prm = dict(zip(m.py.PARAMETER_NAMES, m.p))
    mass, mu, nu, T0, S0 = prm["m"], prm["mu"], prm["nu"], prm["T0"], prm["S0"]
    v0, Ti = 1.0, 1.0
    for t in (0.0, 0.7, 3.0):
        e1, e2 = math.exp(-mu * t / mass), math.exp(-2 * mu * t / mass)
        x, xd, xdd = v0 * mass / mu * (1 - e1), v0 * e1, -mu / mass * v0 * e1
        T = Ti + mass * v0 ** 2 / (2 * nu) * (1 - e2)
        Td = mass * v0 ** 2 / (2 * nu) * (2 * mu / mass) * e2
        Tdd = -mass * v0 ** 2 / (2 * nu) * (2 * mu / mass) ** 2 * e2
        S, Sd, Sdd = S0 + nu * math.log(T / T0), nu * Td / T, nu * (Tdd / T - Td ** 2 / T ** 2)
        vals = {"x": (x, xd, xdd), "T": (T, Td, Tdd), "S": (S, Sd, Sdd),
                "U": (nu * T, nu * Td, nu * Tdd)}
        q, qd, qdd = (np.array([vals[n][k] for n in m.py.COORDINATE_NAMES]) for k in range(3))
        s, r = m.c.socs_residual(t, q, qd, qdd, m.p)
        assert s == 0
        assert np.abs(r).max() < 1e-13, r


# --------------------------------------------------------------------------
# status codes
# --------------------------------------------------------------------------
OUTSIDE = {name: ("x", -1.0) for name in DETERMINED if name.startswith("piston")}
OUTSIDE.update({"wagon_isolated": ("U", -1.0), "wagon_bath": ("U", -1.0),
                "piston_chain": ("x_2", -1.0)})


@needs_cc
@pytest.mark.parametrize("name", sorted(OUTSIDE))
def test_state_outside_domain_is_an_error(name, outdir):
    m = build(name, outdir)
    state, value = OUTSIDE[name]
    y = np.array(m.py.INITIAL_STATE)
    y[m.meta["states"].index(next(s for s in m.meta["states"] if s["name"] == state))] = value
    assert m.c.residual(0.0, y, y, m.p)[0] == m.py.ERR_STATE_DOMAIN
    assert m.c.residual_jac(0.0, y, y, m.p)[0] == m.py.ERR_STATE_DOMAIN
    assert m.py.residual(0.0, y, y, m.p, with_status=True)[1] == m.py.ERR_STATE_DOMAIN
    for fn in ("rhs", "jac", "jac_sparse", "coordinates", "invariants", "outputs"):
        res = getattr(m.c, fn)(0.0, y, m.p)
        assert res[0] == m.py.ERR_STATE_DOMAIN, (fn, res)
        out, status = getattr(m.py, fn)(0.0, y, m.p, with_status=True)
        assert status == m.py.ERR_STATE_DOMAIN
        assert np.all(np.isnan(out if fn != "coordinates" else out[0]))
        with pytest.raises(m.py.ModelError):
            getattr(m.py, fn)(0.0, y, m.p)
    # in a batch only the bad column is flagged
    Y = np.array([m.py.INITIAL_STATE, y]).T
    F, status = m.py.rhs(0.0, Y, m.p, with_status=True)
    assert list(status) == [0, m.py.ERR_STATE_DOMAIN]
    assert np.all(np.isfinite(F[:, 0])) and np.all(np.isnan(F[:, 1]))


@needs_cc
def test_parameter_outside_domain_and_singular_A(outdir):
    m = build("piston_dissipative", outdir)
    p = m.p.copy()
    p[m.py.PARAMETER_NAMES.index("m")] = -1.0
    assert m.c.rhs(0.0, m.py.INITIAL_STATE, p)[0] == m.py.ERR_PARAMETER_DOMAIN
    assert m.py.rhs(0.0, m.py.INITIAL_STATE, p, with_status=True)[1] == m.py.ERR_PARAMETER_DOMAIN
    pend = build("pendulum_cartesian", outdir)
    y = np.zeros(pend.meta["sizes"]["ny"])          # the bob at the pivot: A = 0
    assert pend.c.rhs(0.0, y, pend.p)[0] == pend.py.ERR_SINGULAR
    assert pend.c.jac(0.0, y, pend.p)[0] == pend.py.ERR_SINGULAR
    assert pend.c.jac_sparse(0.0, y, pend.p)[0] == pend.py.ERR_SINGULAR
    assert pend.py.rhs(0.0, y, pend.p, with_status=True)[1] == pend.py.ERR_SINGULAR
    Y = np.array([pend.py.INITIAL_STATE, y]).T
    assert list(pend.py.rhs(0.0, Y, pend.p, with_status=True)[1]) == [0, pend.py.ERR_SINGULAR]


@needs_cc
def test_log_argument_is_checked(outdir):
    """S = S0 + nu log(U/(T0 nu)): with T0 < 0 (outside its domain, so its check is
    the parameter check) the log is never evaluated on a negative number."""
    m = build("wagon_isolated", outdir)
    c_text = m.generated.text("wagon_isolated.c")
    assert "return wagon_isolated_ERR_ARGUMENT;  /* argument of log must be > 0 */" in c_text
    p = m.p.copy()
    p[m.py.PARAMETER_NAMES.index("T0")] = -1.0
    s, o = m.c.outputs(0.0, m.py.INITIAL_STATE, p)
    assert s == m.py.ERR_PARAMETER_DOMAIN


# --------------------------------------------------------------------------
# integrations against closed forms
# --------------------------------------------------------------------------
def _integrate(m: Built, y0, t_span, t_eval=None, events=None, rtol=1e-11, atol=1e-12):
    from scipy.integrate import solve_ivp

    def f(t, y):
        s, d = m.c.rhs(t, y, m.p)
        assert s == 0, s
        return d

    # these closed-form checks are not stiff: DOP853 takes a twentieth of Radau's
    # evaluations at this tolerance (the Jacobian is checked on its own elsewhere)
    sol = solve_ivp(f, t_span, np.array(y0, float), method="DOP853", rtol=rtol,
                    atol=atol, t_eval=t_eval, events=events)
    assert sol.success, sol.message
    return sol


@needs_cc
def test_wagon_isolated_closed_form(outdir):
    m = build("wagon_isolated", outdir)
    prm = dict(zip(m.py.PARAMETER_NAMES, m.p))
    mass, mu, nu, T0, S0 = prm["m"], prm["mu"], prm["nu"], prm["T0"], prm["S0"]
    y0 = np.array(m.py.INITIAL_STATE)
    x0, v0 = y0[0], y0[1]
    Tinit = y0[2] / nu
    ts = np.linspace(0, 10, 41)
    sol = _integrate(m, y0, (0, 10), t_eval=ts)
    x_exact = x0 + v0 * mass / mu * (1 - np.exp(-mu * ts / mass))
    # eq. (tdt): nu T + m x'^2/2 is conserved, x' = v0 exp(-mu t/m)
    T_exact = Tinit + mass * v0 ** 2 / (2 * nu) * (1 - np.exp(-2 * mu * ts / mass))
    S_exact = S0 + nu * np.log(T_exact / T0)
    q, qd = m.py.coordinates(ts, sol.y, m.p)
    names = m.py.COORDINATE_NAMES
    for got, exact, what in ((q[names.index("x")], x_exact, "x"),
                             (q[names.index("T")], T_exact, "T"),
                             (q[names.index("S")], S_exact, "S")):
        err = np.abs(got - exact) / np.maximum(np.abs(exact), 1.0)
        assert err.max() < 1e-8, (what, err.max())


@needs_cc
def test_dissipative_piston_conserves_energy(outdir):
    m = build("piston_dissipative", outdir)
    ts = np.linspace(0, 20, 201)
    sol = _integrate(m, m.py.INITIAL_STATE, (0, 20), t_eval=ts)
    E = m.py.outputs(ts, sol.y, m.p)[m.py.OUTPUT_NAMES.index("energy")]
    assert np.max(np.abs(E - E[0])) / abs(E[0]) < 1e-8
    # the motion is not trivial: the piston moves and heat flows
    assert np.ptp(sol.y[0]) > 1.0


@needs_cc
def test_pendulum_small_amplitude_period(outdir):
    m = build("pendulum_cartesian", outdir)
    prm = dict(zip(m.py.PARAMETER_NAMES, m.p))
    T_lin = 2 * math.pi * math.sqrt(prm["l"] / prm["g"])

    def crossing(t, y):
        return y[0]
    crossing.direction = 0
    sol = _integrate(m, m.py.INITIAL_STATE, (0, 3.2 * T_lin), events=crossing)
    tc = sol.t_events[0]
    assert len(tc) >= 5
    period = 2 * np.mean(np.diff(tc))
    assert abs(period - T_lin) / T_lin < 1e-3
    # bounded drift of the rod constraint
    r = m.py.invariants(sol.t, sol.y, m.p)
    assert np.max(np.abs(r)) < 1e-6


# --------------------------------------------------------------------------
# the files themselves
# --------------------------------------------------------------------------
def test_numpy_module_imports_only_numpy(model):
    import ast as pyast
    tree = pyast.parse(model.generated.text(f"{model.name}.py"))
    imported = set()
    for node in pyast.walk(tree):
        if isinstance(node, pyast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, pyast.ImportFrom):
            imported.add((node.module or "").split(".")[0])
    assert imported == {"numpy"}


def test_c_has_no_globals_and_prefixed_symbols(model):
    c = model.generated.text(f"{model.name}.c")
    h = model.generated.text(f"{model.name}.h")
    includes = [line for line in c.splitlines() + h.splitlines() if line.startswith("#include")]
    assert includes == ["#include <math.h>", f'#include "{model.name}.h"']
    for line in c.splitlines():
        if line and not line[0].isspace() and "(" in line and not line.startswith(("/*", " *", "#")):
            assert line.startswith(("int " + model.name + "_", "static int " + model.name + "_",
                                    "static void " + model.name + "_", "static inline int " + model.name + "_",
                                    "static double " + model.name + "_")), line
    for tok in ("malloc", "printf", "errno"):
        assert tok not in c
    # reentrancy: no mutable static data, file- or function-scope; read-only index
    # tables (the block solve's) are `static const int NAME_..._[]`
    assert not re.search(r"^\s*static\s+(volatile\s+)?(double|int|char|float)\s+\**\w+\s*(=|;|\[)",
                         c, re.M)
    for name in re.findall(r"^\s*static\s+const\s+(?:double|int)\s+(\w+)\s*[=\[]", c, re.M):
        assert name.startswith(model.name + "_") and name.endswith("_"), name
    assert f"sympy {sp.__version__}" in h
    assert "socs-compiler" in h


_ABI_PROGRAM = r"""
#include <stdio.h>
#include "@N@.h"

static void names(const char *what, const char *const *v)
{
    printf("%s", what);
    for (; *v != 0; ++v)
        printf("|%s", *v);
    printf("\n");
}

static void ints(const char *what, const int *v, int n)
{
    int i;
    printf("%s", what);
    for (i = 0; i < n; ++i)
        printf("|%d", v[i]);
    printf("\n");
}

int main(void)
{
    static const char *const st[] = @N@_STATE_NAMES, *const co[] = @N@_COORDINATE_NAMES,
        *const ve[] = @N@_VELOCITY_NAMES, *const pa[] = @N@_PARAMETER_NAMES,
        *const ou[] = @N@_OUTPUT_NAMES, *const iv[] = @N@_INVARIANT_NAMES,
        *const so[] = @N@_SOCS_RESIDUAL_NAMES, *const da[] = @N@_DAE_VARIABLE_NAMES;
    const int dae_alg[] = @N@_DAE_ALGEBRAIC, dae_sizes[] = { @N@_NDAE, @N@_NDAE_ALG };
    const double pd[] = @N@_PARAMETER_DEFAULTS;
    const int colptr[] = @N@_JAC_CSC_COLPTR, rowind[] = @N@_JAC_CSC_ROWIND;
    const int status[] = { @N@_OK, @N@_ERR_STATE_DOMAIN, @N@_ERR_PARAMETER_DOMAIN,
                           @N@_ERR_ARGUMENT, @N@_ERR_SINGULAR, @N@_ERR_NONFINITE, @N@_ERR_INIT, @N@_ERR_WORKSPACE,
                           @N@_ERR_PROJECT };
    const int initwork[] = { @N@_INIT_NWORK, @N@_INIT_NIWORK, @N@_PROJECT_NWORK };
    const int index[] = { 0 @INDEX@ };
    int i;
    printf("sizes|%d|%d|%d|%d|%d|%d|%d|%d|%d\n", @N@_NY, @N@_NZ, @N@_NQ, @N@_NP, @N@_NOUT,
           @N@_NINV, @N@_NSOCS, @N@_DOF, @N@_JAC_NNZ);
    names("states", st);
    names("coordinates", co);
    names("velocities", ve);
    names("parameters", pa);
    names("outputs", ou);
    names("invariants", iv);
    names("socs_residual", so);
    names("dae_variables", da);
    ints("dae_algebraic", dae_alg, @N@_NDAE);
    ints("dae_sizes", dae_sizes, 2);
    printf("defaults");
    for (i = 0; i < @N@_NP; ++i)
        printf("|%.17g", pd[i]);
    printf("\n");
#if @N@_HAS_INITIAL_STATE
    {
        const double y0[] = @N@_INITIAL_STATE;
        printf("initial");
        for (i = 0; i < @N@_NY; ++i)
            printf("|%.17g", y0[i]);
        printf("\n");
    }
#endif
    ints("colptr", colptr, @N@_NY + 1);
    ints("rowind", rowind, @N@_JAC_NNZ);
    ints("status", status, 9);
    ints("initwork", initwork, 3);
    ints("index", index + 1, (int)(sizeof index / sizeof index[0]) - 1);
    return 0;
}
"""


@needs_cc
def test_header_abi_matches_the_metadata(model, tmp_path):
    """Every macro of NAME.h (sizes, names, defaults, initial state, CSC pattern,
    statuses, index macros) compiled into a C program equals the metadata; the
    header documents every exported function and records both versions."""
    from socs_compiler import __version__
    name, meta = model.name, model.meta
    names = meta["names"]
    kinds = [("Y", names["states"]), ("Z", names["highest_derivatives"]),
             ("P", names["parameters"]), ("Q", names["coordinates"]), ("OUT", names["outputs"])]
    idents = [f"{name}_{k}_{c_identifier(n)}" for k, ns in kinds for n in ns]
    src = tmp_path / "abi.c"
    src.write_text(_ABI_PROGRAM.replace("@INDEX@", "".join(f", {i}" for i in idents))
                   .replace("@N@", name), encoding="utf-8")
    exe = tmp_path / "abi"
    cmd = [CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I", str(model.folder),
           "-o", str(exe), str(src)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0 and not proc.stderr, proc.stderr
    out = subprocess.run([str(exe)], capture_output=True, check=True).stdout.decode("utf-8")
    rows = {line.split("|")[0]: line.split("|")[1:] for line in out.splitlines()}
    sz = meta["sizes"]
    assert [int(v) for v in rows["sizes"]] == [sz["ny"], sz["nz"], sz["nq"], sz["np"], sz["nout"],
                                               sz["ninv"], sz["nsocs"], meta["dof"],
                                               meta["jacobian_sparsity"]["nnz"]]
    for key in ("states", "coordinates", "velocities", "parameters", "outputs", "invariants",
                "socs_residual"):
        assert rows[key] == list(names[key]), key
    dae = meta["dae_residual"]
    assert rows["dae_variables"] == dae["variables"]
    assert [bool(int(v)) for v in rows["dae_algebraic"]] == dae["algebraic"]
    assert [int(v) for v in rows["dae_sizes"]] == [sz["ndae"], sum(dae["algebraic"])]
    assert [float(v) for v in rows["defaults"]] == [prm["default"] for prm in meta["parameters"]]
    if meta["initial_state"] is not None:
        assert [float(v) for v in rows["initial"]] == meta["initial_state"]
    else:
        assert "initial" not in rows
    assert [int(v) for v in rows["colptr"]] == meta["jacobian_sparsity"]["csc_indptr"]
    assert [int(v) for v in rows["rowind"]] == meta["jacobian_sparsity"]["csc_indices"]
    assert {n: int(v) for n, v in zip(["OK", "ERR_STATE_DOMAIN", "ERR_PARAMETER_DOMAIN",
                                       "ERR_ARGUMENT", "ERR_SINGULAR", "ERR_NONFINITE",
                                       "ERR_INIT", "ERR_WORKSPACE", "ERR_PROJECT"],
                                      rows["status"])} \
        == meta["status_codes"]
    assert [int(v) for v in rows["initwork"]] == [sz["init_nwork"], sz["init_niwork"],
                                                  sz["project_nwork"]]
    assert [int(v) for v in rows["index"]] == [i for _, ns in kinds for i in range(len(ns))]
    # documentation and versions
    h = model.generated.text(f"{name}.h")
    doc = h[:h.index("*/")]
    protos = re.findall(rf"^int ({name}_\w+)\(", h, re.M)
    assert len(protos) == len(meta["functions"]) == 22
    assert sorted(protos) == sorted(f"{name}_{f}" for f in meta["functions"])
    for fn in protos:
        assert f" *   {fn}(" in doc, fn
    stamp = f"generated by socs-compiler {__version__} (sympy {sp.__version__})"
    for ext in ("h", "c", "py"):
        assert stamp in model.generated.text(f"{name}.{ext}"), ext
    assert meta["compiler"] == {"name": "socs-compiler", "version": __version__,
                                "sympy_version": sp.__version__}


def test_names_become_identifiers():
    assert c_identifier("x") == "x"
    assert c_identifier("x'") == "x_dot"
    assert c_identifier("U_c''") == "U_c_ddot"
    assert c_identifier("x^(4)") == "x_d4"


def test_write_model_is_atomic(tmp_path):
    good = GeneratedModel("m", (("m.c", "int x;\n"),))
    write_model(good, tmp_path)
    assert (tmp_path / "m" / "m.c").read_text() == "int x;\n"
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    newer = GeneratedModel("m", (("m.c", "int y;\n"),))
    broken = GeneratedModel("n", (("no/such/dir.c", "x"),))
    with pytest.raises(OSError):
        write_model([newer, broken], tmp_path)
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
    assert (tmp_path / "m" / "m.c").read_text() == "int x;\n"
    write_model(newer, tmp_path)
    assert (tmp_path / "m" / "m.c").read_text() == "int y;\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m"]


@pytest.mark.slow
def test_goldens_are_up_to_date(tmp_path):
    sys.path.insert(0, str(ROOT / "tools"))
    from golden import COMMAND
    # the models golden_models() makes (DETERMINED is the determined specs: see
    # test_determined_specs_are_the_expected_ones), emitted once for this test and the builds
    write_model([emitted(n) for n in DETERMINED], tmp_path, manifest=False)
    problems = golden_differences(tmp_path)
    assert not problems, ("generated code differs from the goldens in generated/ "
                          f"({', '.join(problems)}); if the change is intended, "
                          f"refresh them with `{COMMAND}`")


# --------------------------------------------------------------------------
# a plain C program using a generated model, under the sanitizers
# --------------------------------------------------------------------------
DRIVER = r"""
#include <math.h>
#include <stdio.h>
#include "@N@.h"

#define NY @N@_NY
#define NQ @N@_NQ
#define NS (@N@_NSOCS > 0 ? @N@_NSOCS : 1)

static int step(double t, double h, double *y, const double *p)
{
    double k1[NY], k2[NY], k3[NY], k4[NY], w[NY];
    int i, s;
    if ((s = @N@_rhs(t, y, p, k1)) != 0) return s;
    for (i = 0; i < NY; ++i) w[i] = y[i] + 0.5 * h * k1[i];
    if ((s = @N@_rhs(t + 0.5 * h, w, p, k2)) != 0) return s;
    for (i = 0; i < NY; ++i) w[i] = y[i] + 0.5 * h * k2[i];
    if ((s = @N@_rhs(t + 0.5 * h, w, p, k3)) != 0) return s;
    for (i = 0; i < NY; ++i) w[i] = y[i] + h * k3[i];
    if ((s = @N@_rhs(t + h, w, p, k4)) != 0) return s;
    for (i = 0; i < NY; ++i) y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    return 0;
}

int main(void)
{
    double y[NY] = @N@_INITIAL_STATE;
    double p[] = @N@_PARAMETER_DEFAULTS;
    double J[NY * NY], J2[NY * NY], q[NQ], qd[NQ], qdd[NQ], f[NY];
    double r[@N@_NINV > 0 ? @N@_NINV : 1], out[@N@_NOUT], g[NY];
    double sr[NS], d1[NS * NQ], d2[NS * NQ], d3[NS * NQ], vs[@N@_JAC_NNZ];
    double fp[NY * (@N@_NP > 0 ? @N@_NP : 1)];
    const char *const names[] = @N@_STATE_NAMES;
    double given[2 * NQ], y0[NY];
    int mask[2 * NQ];
    int n, i, s = 0;
    /* init from every coordinate and velocity of the initial state, from a perturbed guess */
    s = @N@_coordinates(0.0, y, p, q, qd);
    for (i = 0; i < NQ; ++i) {
        given[i] = q[i];
        given[NQ + i] = qd[i];
        mask[i] = mask[NQ + i] = 1;
    }
    for (i = 0; i < NY; ++i)
        y0[i] = y[i] * 1.01 + 0.001;
    if (s == 0)
        s = @N@_init(0.0, given, mask, p, y0);
    for (i = 0; i < NY && s == 0; ++i)
        if (fabs(y0[i] - y[i]) > 1e-9 * (1.0 + fabs(y[i])))
            s = 100;
    for (n = 0; n < 100 && s == 0; ++n) {
        const double t = 0.01 * n;
        s = step(t, 0.01, y, p);
        if (s == 0) s = @N@_jac(t, y, p, J);
        if (s == 0) s = @N@_jac_sparse(t, y, p, vs);
        if (s == 0) s = @N@_jac_p(t, y, p, fp);
        if (s == 0) s = @N@_coordinates(t, y, p, q, qd);
        if (s == 0) s = @N@_invariants(t, y, p, r);
        if (s == 0) s = @N@_outputs(t, y, p, out);
        if (s == 0) s = @N@_rhs(t, y, p, f);
        if (s == 0) s = @N@_residual(t, y, f, p, g);
        if (s == 0) s = @N@_residual_jac(t, y, f, p, J, J2);
        for (i = 0; i < NQ; ++i) qdd[i] = 0.0;
        if (s == 0) s = @N@_socs_residual(t, q, qd, qdd, p, sr);
        if (s == 0) s = @N@_socs_residual_jac(t, q, qd, qdd, p, d1, d2, d3);
    }
    if (s != 0) {
        printf("status %d\n", s);
        return 1;
    }
    for (i = 0; names[i] != 0; ++i)
        printf("%s %.17g\n", names[i], y[i]);
    return 0;
}
"""


@needs_cc
@pytest.mark.parametrize("name", RUNTIME)       # a spec of each kind of generated code
def test_c_driver_under_sanitizers_matches_numpy(name, outdir, tmp_path):
    """Every function of the model, called by a C driver, runs clean under ASan, UBSan
    and LeakSanitizer, and its RK4 steps are the numpy module's."""
    model = build(name, outdir)
    src = tmp_path / "driver.c"
    src.write_text(DRIVER.replace("@N@", name))
    exe = tmp_path / "driver"
    # -O0: ASan and UBSan check as much as at -O1, and gcc builds piston_chain's
    # instrumented C in 4 s instead of 18 (the -O2 builds check the warnings)
    cmd = [CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-g", "-O0",
           "-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-I", str(model.folder),
           "-o", str(exe), str(src), str(model.folder / f"{name}.c"), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0 and "sanitize" in proc.stderr:
        pytest.skip("the compiler has no sanitizer runtime")
    assert proc.returncode == 0, proc.stderr
    run_ = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, ASAN_OPTIONS="detect_leaks=1"))
    assert run_.returncode == 0, run_.stdout + run_.stderr
    assert run_.stderr == ""
    lines = run_.stdout.split("\n")[:-1]
    assert [l.split(" ")[0] for l in lines] == list(model.py.STATE_NAMES)
    got = np.array([float(l.split(" ")[1]) for l in lines])
    # the same RK4 with the numpy module
    y = np.array(model.py.INITIAL_STATE)
    h = 0.01
    for n in range(100):
        t = h * n
        k1 = model.py.rhs(t, y)
        k2 = model.py.rhs(t + h / 2, y + h / 2 * k1)
        k3 = model.py.rhs(t + h / 2, y + h / 2 * k2)
        k4 = model.py.rhs(t + h, y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert_close(got, y, 1e-10, f"{name}: C driver vs numpy")


def test_compile_specs_writes_all_or_nothing(tmp_path):
    from socs_compiler.runtime.output import compile_specs
    good = [str(SPECS / "wagon_isolated.socs"), str(SPECS / "pendulum_cartesian.socs")]
    folders, comps = compile_specs(good, tmp_path / "out")
    assert [f.name for f in folders] == ["wagon_isolated", "pendulum_cartesian"]
    assert sorted(p.name for p in (tmp_path / "out" / "wagon_isolated").iterdir()) == \
        [".socs-manifest", "wagon_isolated.c", "wagon_isolated.h", "wagon_isolated.json",
         "wagon_isolated.py"]
    before = sorted(str(p) for p in (tmp_path / "out").rglob("*"))
    folders, comps = compile_specs(good + [str(SPECS / "wagon_bath_no_fourier.socs")],
                                   tmp_path / "out")
    assert folders == []
    assert not comps[-1].ok
    assert sorted(str(p) for p in (tmp_path / "out").rglob("*")) == before
    assert not (tmp_path / "missing").exists()
    compile_specs([str(SPECS / "wagon_bath_no_fourier.socs")], tmp_path / "missing")
    assert not (tmp_path / "missing").exists()


@needs_cc
def test_every_builtin_function(tmp_path):
    """A model using every function of the spec language compiles warning-free, and
    C, numpy and sympy agree on rhs, jac (incl. d sign/dx) and outputs."""
    from socs_compiler.frontend.builder import SOCSBuilder
    b = SOCSBuilder("funcs", "every built-in function")
    x = b.coordinate("x", "M", domain=(">", -1))
    m = b.parameter("m", 1, domain=(">", 0))
    xd = b.der(x)
    V = (sp.exp(x) + sp.sin(x) + sp.cos(x) + sp.tan(x) / 10 + sp.sinh(x) + sp.cosh(x)
         + sp.tanh(x) + sp.asin(x / 10) + sp.acos(x / 10) + sp.atan(x) + sp.asinh(x)
         + sp.acosh(x + 2) + sp.atanh(x / 10) + sp.atan2(x, 2) + sp.Abs(x) * x
         + sp.log(x + 3) + sp.sqrt(x + 4) + sp.pi * x + sp.E * x ** 2)
    b.lagrangian(m * xd ** 2 / 2 - V)
    b.output("s", sp.sign(x) + sp.Abs(xd) + x ** sp.Rational(1, 3))
    b.output("w", sp.asin(x / 10) + sp.acos(x / 10) + sp.acosh(x + 2) + sp.atanh(x / 10))
    b.initial("x", sp.Rational(1, 2))
    b.initial("x'", 1)
    comp = run(b.build())
    eom = comp.reduction
    # the row keeps its denominators (asin, acosh, atanh, 1/(1 + x^2)...): clearing them
    # multiplied it 25-fold (A became m times a polynomial of 8 square roots)
    assert sp.Matrix(eom.A) == sp.Matrix([[m]]) and sp.count_ops(eom.b[0]) < 150
    gen = emit(eom)
    (folder,) = write_model(gen, tmp_path)
    c = CModel(ctypes.CDLL(str(compile_c(folder, "funcs"))), "funcs",
               json.loads(gen.text("funcs.json")))
    py = import_module(folder / "funcs.py")
    p = np.array(py.PARAMETER_DEFAULTS)
    for y in (np.array([0.5, 1.0]), np.array([-0.3, -0.2])):
        s, f = c.rhs(0.0, y, p)
        assert s == 0
        subs = sympy_z(eom, 0.0, y, p)
        fs = [sympy_eval(e, subs) for e in eom.state_derivatives()]
        assert_close(f, fs, 1e-12, "C rhs")
        assert_close(py.rhs(0.0, y), fs, 1e-12, "numpy rhs")
        s, J = c.jac(0.0, y, p)
        _assert_jac(J, _central(lambda v: c.rhs(0.0, v, p)[1], y), "jac")
        assert_close(py.jac(0.0, y), J, 1e-12, "numpy jac")
        s, o = c.outputs(0.0, y, p)
        if y[0] > 0:
            assert s == 0
            assert_close(py.outputs(0.0, y), o, 1e-12, "outputs")
        else:       # x^(1/3) of a negative number is not real (as in sympy)
            assert s == py.ERR_ARGUMENT
            assert py.outputs(0.0, y, with_status=True)[1] == py.ERR_ARGUMENT
    # outside the domain of asin(x/10) (x = 20 is inside x > -1): an argument error
    s, _ = c.outputs(0.0, np.array([20.0, 0.0]), p)
    assert s == py.ERR_ARGUMENT
    assert py.outputs(0.0, np.array([20.0, 0.0]), with_status=True)[1] == py.ERR_ARGUMENT


# --------------------------------------------------------------------------
# more closed forms of the paper (issue 4, tests)
# --------------------------------------------------------------------------
def _rel(got, exact):
    return float(np.max(np.abs(np.asarray(got) - exact) / np.maximum(np.abs(exact), 1.0)))


@needs_cc
def test_wagon_bath_temperature(outdir):
    """eq. (tt): nu T' = mu x'^2 + kappa (T_b - T) with x' = v0 exp(-mu t/m)."""
    m = build("wagon_bath", outdir)
    prm = dict(zip(m.py.PARAMETER_NAMES, m.p))
    mass, mu, nu, kappa, Tb = prm["m"], prm["mu"], prm["nu"], prm["kappa"], prm["T_b"]
    y0 = np.array(m.py.INITIAL_STATE)
    v0, Ti = y0[1], y0[2] / nu
    ts = np.linspace(0, 15, 61)
    sol = _integrate(m, y0, (0, 15), t_eval=ts)
    a, c = kappa / nu, 2 * mu / mass
    T_exact = Tb + (Ti - Tb) * np.exp(-a * ts) + mu * v0 ** 2 / nu / (a - c) * (np.exp(-c * ts) - np.exp(-a * ts))
    q, _ = m.py.coordinates(ts, sol.y)
    assert _rel(q[m.py.COORDINATE_NAMES.index("T")], T_exact) < 1e-8


@needs_cc
def test_isothermal_piston_entropy_and_heat(outdir):
    """S(t) - S(0) = N0 R ln(x/x0) and E' = T0 S', i.e. E(t) - E(0) = T0 (S(t) - S(0))."""
    m = build("piston_isothermal", outdir)
    prm = dict(zip(m.py.PARAMETER_NAMES, m.p))
    ts = np.linspace(0, 20, 201)
    sol = _integrate(m, m.py.INITIAL_STATE, (0, 20), t_eval=ts)
    q, _ = m.py.coordinates(ts, sol.y)
    x = q[m.py.COORDINATE_NAMES.index("x")]
    S = q[m.py.COORDINATE_NAMES.index("S")]
    assert _rel(S - S[0], prm["N0"] * prm["R"] * np.log(x / x[0])) < 1e-8
    E = m.py.outputs(ts, sol.y)[m.py.OUTPUT_NAMES.index("energy")]
    assert _rel(E - E[0], prm["T0"] * (S - S[0])) < 1e-8
    assert np.ptp(x) > 0.1
    # the output heat_rate = T S' is E' (the rhs applied to E)
    out = m.py.outputs(ts, sol.y)
    heat = out[m.py.OUTPUT_NAMES.index("heat_rate")]
    dE = np.gradient(E, ts)
    assert np.max(np.abs(heat - dE)[2:-2]) < 1e-2 * max(1.0, np.max(np.abs(heat)))


@needs_cc
def test_adiabatic_piston_energy_and_linearised_period(outdir):
    m = build("piston_adiabatic", outdir)
    prm = dict(zip(m.py.PARAMETER_NAMES, m.p))
    gamma = (prm["alpha"] + 1) / prm["alpha"]
    xs = (prm["k"] * prm["A"] ** (1 - gamma) / (prm["m"] * prm["g"])) ** (1 / gamma)
    # the linearisation: eigenvalues of the generated Jacobian at the equilibrium
    s, J = m.c.jac(0.0, np.array([xs, 0.0]), m.p)
    assert s == 0
    omega = float(np.max(np.abs(np.linalg.eigvals(J).imag)))
    assert abs(omega ** 2 - gamma * prm["g"] / xs) < 1e-10
    period_lin = 2 * np.pi / omega

    def up(t, y):
        return y[1]
    up.direction = 1
    sol = _integrate(m, [xs * 1.001, 0.0], (0, 10.5 * period_lin), events=up)
    tc = sol.t_events[0]
    assert len(tc) >= 10
    assert abs(np.mean(np.diff(tc)) - period_lin) / period_lin < 1e-5
    # total energy over many periods, from the default (large) amplitude
    ts = np.linspace(0, 20 * period_lin, 400)
    sol = _integrate(m, m.py.INITIAL_STATE, (ts[0], ts[-1]), t_eval=ts)
    E = m.py.outputs(ts, sol.y)[m.py.OUTPUT_NAMES.index("energy")]
    assert np.max(np.abs(E - E[0])) / abs(E[0]) < 1e-8


@needs_cc
def test_dissipative_piston_rhs_is_the_papers_ode(outdir):
    """eqs. (enm), (Ec:ECF2) and (ce) at random states."""
    m = build("piston_dissipative", outdir)
    prm = dict(zip(m.py.PARAMETER_NAMES, m.p))
    g, mass, kappa, mu, nu = prm["g"], prm["m"], prm["kappa"], prm["mu"], prm["nu"]
    NR, alpha, a_h = prm["N0"] * prm["R"], prm["alpha"], prm["a_h"]
    for y in m.random_states(5, seed=7):
        x, xd, U, Uc = y
        T, Tc = U / (alpha * NR), Uc / nu
        s, f = m.c.rhs(0.0, y, m.p)
        assert s == 0
        xdd = (-mass * g + NR * T / x - mu * xd) / mass
        Td = kappa * a_h * x / (alpha * NR) * (Tc - T)
        Ud = alpha * NR * Td
        Ucd = -(mass * xdd * xd + mass * g * xd + Ud)
        assert_close(f, [xd, xdd, Ud, Ucd], 1e-12, "paper's ODE", scale=[1, 1, 1, abs(Ud) + abs(mass * g * xd) + abs(mass * xdd * xd)])


@needs_cc
def test_knife_edge_closed_form(outdir):
    m = build("knife_edge", outdir)
    y0 = np.array(m.py.INITIAL_STATE)
    x0, v0x, yy0, v0y, th0, w = y0
    v = v0x * np.cos(th0) + v0y * np.sin(th0)
    ts = np.linspace(0, 10, 51)
    sol = _integrate(m, y0, (0, 10), t_eval=ts)
    th = th0 + w * ts
    x = x0 + v / w * (np.sin(th) - np.sin(th0))
    yy = yy0 - v / w * (np.cos(th) - np.cos(th0))
    q, _ = m.py.coordinates(ts, sol.y)
    names = m.py.COORDINATE_NAMES
    assert _rel(q[names.index("x")], x) < 1e-8
    assert _rel(q[names.index("y")], yy) < 1e-8
    assert _rel(q[names.index("theta")], th) < 1e-8
    speed = m.py.outputs(ts, sol.y)[m.py.OUTPUT_NAMES.index("speed")]
    assert _rel(speed, v) < 1e-8


# --------------------------------------------------------------------------
# NAME_init: a consistent state from partial initial values
# --------------------------------------------------------------------------
@needs_cc
def test_init_dissipative_piston_from_the_papers_values(outdir):
    m = build("piston_dissipative", outdir)
    given = {"x": 15.0, "x'": 0.0, "T": 25.0, "T_c": 20.0}
    guess = [10.0, 1.0, 10.0, 3.0]
    s, y = m.c.init(0.0, given, m.p, guess)
    assert s == 0
    assert_close(y, [15.0, 0.0, 37.5, 10.0], 1e-12, "C init")
    assert_close(m.py.init(given, guess=guess), y, 1e-12, "numpy init")


@needs_cc
def test_init_pendulum_lands_on_the_constraint(outdir):
    m = build("pendulum_cartesian", outdir)
    l = dict(zip(m.py.PARAMETER_NAMES, m.p))["l"]
    given = {"x": l * math.sin(0.3), "x'": 0.5}
    s, y = m.c.init(0.0, given, m.p, [0.2, 0.0, -0.9, 0.0])
    assert s == 0
    assert abs(y[0] - given["x"]) < 1e-12 and abs(y[1] - 0.5) < 1e-12
    assert abs(y[2] + l * math.cos(0.3)) < 1e-12            # the branch of the guess
    assert np.abs(m.c.invariants(0.0, y, m.p)[1]).max() < 1e-12
    assert_close(m.py.init(given, guess=[0.2, 0.0, -0.9, 0.0]), y, 1e-10, "numpy init")
    # no state has x > l: a clear failure, not a wrong state
    s, _ = m.c.init(0.0, {"x": 2.0 * l}, m.p, [0.2, 0.0, -0.9, 0.0])
    assert s == m.py.ERR_INIT
    assert m.py.init({"x": 2.0 * l}, guess=[0.2, 0.0, -0.9, 0.0], with_status=True)[1] == m.py.ERR_INIT
    with pytest.raises(m.py.ModelError):
        m.py.init({"x": 2.0 * l}, guess=[0.2, 0.0, -0.9, 0.0])


@needs_cc
def test_init_through_a_velocity_of_an_algebraic_coordinate(outdir):
    """wagon: T' = U'/nu = mu x'^2/nu, so T' = 0.25 fixes x' = 1 (near the guess 0.8)."""
    m = build("wagon_isolated", outdir)
    given = {"x": 0.0, "T": 1.0, "T'": 0.25}
    s, y = m.c.init(0.0, given, m.p, [0.3, 0.8, 1.0])
    assert s == 0
    assert_close(y, [0.0, 1.0, 2.0], 1e-12, "C init")
    assert_close(m.py.init(given, guess=[0.3, 0.8, 1.0]), y, 1e-12, "numpy init")


# --------------------------------------------------------------------------
# chunked bodies (large systems): the same numbers as the unchunked code
# --------------------------------------------------------------------------
def _statement_counts(c_text: str) -> dict[str, int]:
    """Function -> number of statement lines of the generated expressions in its body."""
    counts: dict[str, int] = {}
    name = None
    stmt = re.compile(r"^    (const double tmp\d+ = |if \(!\(|w_\[\d+\] = |[A-Za-z]\w*\[\d+\] = )")
    for line in c_text.splitlines():
        m = re.match(r"^(?:static )?(?:inline )?(?:int|void|double) (\w+)\(", line)
        if m:
            name = m.group(1)
            counts[name] = 0
        elif name is not None and stmt.match(line):
            counts[name] += 1
    return counts


def test_default_chunking_bounds_every_golden_function(model):
    from socs_compiler.codegen.emit import CHUNK_STATEMENTS
    counts = _statement_counts(model.generated.text(f"{model.name}.c"))
    assert counts and max(counts.values()) <= CHUNK_STATEMENTS, \
        sorted(counts.items(), key=lambda kv: -kv[1])[:3]


def test_chunked_lines_split_and_share_temporaries():
    """Small chunks: helper sizes bounded, temporaries crossing chunks go to w_
    (slots reused once dead), guards return their status through the caller."""
    from socs_compiler.codegen.c_formatter import CFormatter
    from socs_compiler.codegen.expression_ir import Accessors, build_block
    x, y_, a = sp.symbols("x y a", positive=True)
    xs = sp.Symbol("x0", real=True)
    outs = [(f"o{k}", sp.sin(x + k) * sp.log(xs) + (x + y_) ** 2 * k) for k in range(12)]
    outs.append(("last", sp.sqrt(xs - 1) * (x + y_) ** 2))
    block = build_block(outs)
    acc = Accessors({x: "y[0]", y_: "y[1]", a: "p[0]", xs: "p[1]"})
    fmt = CFormatter(acc)
    flat = fmt.statement_lines(block, "out", "m_")
    assert fmt.chunked_lines(block, "out", "m_", "m_f_part", None) == ([], flat)
    assert fmt.chunked_lines(block, "out", "m_", "m_f_part", len(flat)) == ([], flat)
    helpers, body = fmt.chunked_lines(block, "out", "m_", "m_f_part", 4)
    n = len(block.assignments) + len(block.outputs)
    assert len(helpers) == -(-n // 4)
    for h in helpers:
        assert 1 <= len([l for l in h.splitlines() if l.startswith("    ") and "return m_OK" not in l]) <= 4
    assert body[0].startswith("    double w_[")
    nslots = int(re.match(r"    double w_\[(\d+)\]", body[0]).group(1))
    used = {int(k) for h in helpers for k in re.findall(r"w_\[(\d+)\]", h)}
    assert used == set(range(nslots))
    # the guards (log and sqrt of p[1]) return the status from the caller
    assert any("if (s_ != m_OK) return s_;" in l for l in body)
    assert all(l.count("m_f_part") == 1 for l in body[1:])
    # deterministic
    assert fmt.chunked_lines(block, "out", "m_", "m_f_part", 4) == (helpers, body)
    # the helpers are static int (with guards) or static void
    assert all(re.search(r"^static (int|void) m_f_part\d+\(", h, re.M) for h in helpers)


@needs_cc
@pytest.mark.parametrize("name", ["piston_dissipative", "pendulum_cartesian"])
def test_chunked_c_gives_the_numbers_of_the_unchunked(name, outdir, tmp_path):
    ref = build(name, outdir)
    gen = emit(ref.eom, ref.comp.source.text, chunk_statements=5)
    assert gen.text(f"{name}.h") == ref.generated.text(f"{name}.h")
    assert gen.text(f"{name}.py") == ref.generated.text(f"{name}.py")
    c_text = gen.text(f"{name}.c")
    counts = _statement_counts(c_text)
    # a diagonal block of A z = b is solved as a unit: a run of blocks longer than
    # the chunk size holds one block only (the pendulum's 2 x 2 block)
    solve = {f for f in counts if f.endswith("_highest") or "_solve_part" in f}
    assert max(v for f, v in counts.items() if f not in solve) <= 5
    for f in solve:
        body = c_text[c_text.index(f + "("):]
        body = body[:body.index("\n}\n")]
        assert counts[f] <= 5 or len(re.findall(r" from rows? ", body)) == 1, f
    # (only structural nonzeros are assigned: the pendulum has 16 chunks of <= 5)
    assert sum(1 for f in counts if "_part" in f) > 10
    # every helper is kept out of line (gcc would inline a static function called once)
    assert c_text.count(f"{name}_NOINLINE_\nstatic ") == sum(1 for f in counts if "_part" in f)
    (folder,) = write_model(gen, tmp_path)
    ch = CModel(ctypes.CDLL(str(compile_c(folder, name))), name, ref.meta)
    c = ref.c
    rng = np.random.default_rng(11)
    p = ref.p
    for y in ref.random_states(3, seed=11):
        yd = rng.standard_normal(y.size)
        for fn, args in (("rhs", ()), ("jac", ()), ("jac_sparse", ()), ("jac_p", ()),
                         ("coordinates", ()), ("invariants", ()),
                         ("outputs", ()), ("residual", (yd,)), ("residual_jac", (yd,))):
            a = getattr(c, fn)(0.3, y, *args, p) if args else getattr(c, fn)(0.3, y, p)
            b = getattr(ch, fn)(0.3, y, *args, p) if args else getattr(ch, fn)(0.3, y, p)
            assert a[0] == b[0] == 0, (fn, a[0], b[0])
            for u, v in zip(a[1:], b[1:]):
                np.testing.assert_allclose(v, u, rtol=1e-15, atol=0, err_msg=fn)
        s, q, qd = c.coordinates(0.3, y, p)
        qdd = rng.standard_normal(q.size)
        for fn in ("socs_residual", "socs_residual_jac"):
            a = getattr(c, fn)(0.3, q, qd, qdd, p)
            b = getattr(ch, fn)(0.3, q, qd, qdd, p)
            assert a[0] == b[0] == 0
            for u, v in zip(a[1:], b[1:]):
                np.testing.assert_allclose(v, u, rtol=1e-15, atol=0, err_msg=fn)
    # init from the coordinates of the default state, from a perturbed guess
    y0 = np.array(ref.py.INITIAL_STATE)
    s, q, qd = c.coordinates(0.0, y0, p)
    given = dict(zip(ref.meta["names"]["coordinates"], q))
    sa, ya = c.init(0.0, given, p, y0 * 1.01 + 0.001)
    sb, yb = ch.init(0.0, given, p, y0 * 1.01 + 0.001)
    assert sa == sb == 0
    np.testing.assert_allclose(yb, ya, rtol=1e-15, atol=0)
    # the same statuses outside the domain
    bad = np.zeros(ref.meta["sizes"]["ny"])
    assert c.rhs(0.0, bad, p)[0] != 0       # x = 0 outside x > 0, or the singular pendulum
    for fn in ("rhs", "jac", "jac_sparse", "jac_p", "coordinates", "outputs"):
        assert getattr(ch, fn)(0.0, bad, p)[0] == getattr(c, fn)(0.0, bad, p)[0]
    assert ch.jac_p(0.0, bad, p)[0] == c.jac(0.0, bad, p)[0]
    pbad = p.copy()
    pbad[ref.py.PARAMETER_NAMES.index("m")] = -1.0
    assert ch.rhs(0.0, ref.py.INITIAL_STATE, pbad)[0] == ref.py.ERR_PARAMETER_DOMAIN


# --------------------------------------------------------------------------
# several models in one program; other compilers
# --------------------------------------------------------------------------
_TWO_MODELS = r"""
#include <stdio.h>
#include "wagon_isolated.h"
#include "wagon_bath.h"

int main(void)
{
    double y1[wagon_isolated_NY] = wagon_isolated_INITIAL_STATE;
    double p1[] = wagon_isolated_PARAMETER_DEFAULTS;
    double y2[wagon_bath_NY] = wagon_bath_INITIAL_STATE;
    double p2[] = wagon_bath_PARAMETER_DEFAULTS;
    double f1[wagon_isolated_NY], f2[wagon_bath_NY];
    int i;
    if (wagon_isolated_rhs(0.0, y1, p1, f1) != wagon_isolated_OK
            || wagon_bath_rhs(0.0, y2, p2, f2) != wagon_bath_OK)
        return 1;
    for (i = 0; i < wagon_isolated_NY; ++i)
        printf("%.17g\n", f1[i]);
    for (i = 0; i < wagon_bath_NY; ++i)
        printf("%.17g\n", f2[i]);
    return 0;
}
"""


@needs_cc
def test_two_models_link_into_one_program(outdir, tmp_path):
    """Every external symbol of NAME.o starts with NAME_ (the C stays reentrant:
    no data symbols at all), so two models link together and both work."""
    models = [build(n, outdir) for n in ("wagon_isolated", "wagon_bath")]
    objs = []
    for m in models:
        obj = tmp_path / f"{m.name}.o"
        proc = subprocess.run([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O1",
                               "-c", "-o", str(obj), str(m.folder / f"{m.name}.c")],
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        objs.append(obj)
        nm = shutil.which("nm")
        if nm:
            syms = subprocess.run([nm, "-g", "--defined-only", str(obj)], capture_output=True,
                                  text=True, check=True).stdout.split("\n")
            syms = [line.split() for line in syms if line.strip()]
            assert syms and all(kind == "T" and sym.startswith(m.name + "_")
                                for _, kind, sym in syms), syms
            local = subprocess.run([nm, str(obj)], capture_output=True, text=True,
                                   check=True).stdout
            assert not re.search(r" [bBdD] ", local), local      # no data, no bss
    src = tmp_path / "main.c"
    src.write_text(_TWO_MODELS)
    exe = tmp_path / "two"
    proc = subprocess.run([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic",
                           *[f"-I{m.folder}" for m in models], "-o", str(exe), str(src),
                           *map(str, objs), "-lm"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    got = [float(v) for v in subprocess.run([str(exe)], capture_output=True, text=True,
                                            check=True).stdout.split()]
    want = np.concatenate([m.py.rhs(0.0, m.py.INITIAL_STATE) for m in models])
    assert_close(got, want, 1e-14, "two models in one program")


@pytest.mark.skipif(shutil.which("clang") is None, reason="clang is not installed")
def test_goldens_compile_with_clang(tmp_path):
    for folder in sorted(p for p in GENERATED.iterdir() if p.is_dir()):
        proc = subprocess.run(["clang", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic",
                               "-O1", "-c", "-o", str(tmp_path / "m.o"),
                               str(folder / f"{folder.name}.c")], capture_output=True, text=True)
        assert proc.returncode == 0 and not proc.stderr, (folder.name, proc.stderr)


@needs_cc
def test_init_work_with_caller_arrays_and_the_stack_limit(outdir, tmp_path, monkeypatch):
    """NAME_init_work with caller-provided arrays gives NAME_init's state; a model whose
    work arrays exceed the stack limit has NAME_init return ERR_WORKSPACE (no overflow)."""
    import socs_compiler.codegen.c_code as emit_module
    name = "pendulum_cartesian"
    ref = build(name, outdir)
    monkeypatch.setattr(emit_module, "INIT_STACK_DOUBLES", 0)
    gen = emit(ref.eom, ref.comp.source.text)
    assert f"#define {name}_INIT_NWORK {ref.meta['sizes']['init_nwork']}" in gen.text(f"{name}.h")
    (folder,) = write_model(gen, tmp_path)
    lib = ctypes.CDLL(str(compile_c(folder, name)))
    given = {"x": 0.6, "x'": 0.0}
    guess = np.array(ref.py.INITIAL_STATE) * 1.1
    s_ref, y_ref = ref.c.init(0.0, given, ref.p, guess)
    assert s_ref == 0
    names = list(ref.meta["names"]["coordinates"]) + ref.meta["velocities"]
    target = np.zeros(len(names))
    mask = np.zeros(len(names), dtype=np.intc)
    for k, v in given.items():
        target[names.index(k)] = v
        mask[names.index(k)] = 1
    IP = ctypes.POINTER(ctypes.c_int)
    y = guess.copy()
    s = getattr(lib, f"{name}_init")(ctypes.c_double(0.0), _ptr(target), mask.ctypes.data_as(IP),
                                      _ptr(ref.p), _ptr(y))
    assert s == ref.meta["status_codes"]["ERR_WORKSPACE"]
    work = np.full(ref.meta["sizes"]["init_nwork"], np.nan)
    iwork = np.zeros(ref.meta["sizes"]["init_niwork"], dtype=np.intc)
    f = getattr(lib, f"{name}_init_work")
    f.argtypes = [ctypes.c_double, DP, IP, DP, DP, DP, IP]
    y = guess.copy()
    assert f(0.0, _ptr(target), mask.ctypes.data_as(IP), _ptr(ref.p), _ptr(y), _ptr(work),
             iwork.ctypes.data_as(IP)) == 0
    assert np.array_equal(y, y_ref)


@needs_cc
@pytest.mark.parametrize("name", ["piston_dissipative", "pendulum_cartesian"])
def test_unchecked_build_gives_the_same_numbers_without_the_domain_checks(name, outdir, tmp_path):
    """-DNAME_UNCHECKED drops the domain checks and finiteness sweeps only: the same
    numbers inside the domain, no STATE_DOMAIN status outside it."""
    m = build(name, outdir)
    lib_path = tmp_path / f"lib{name}_unchecked.so"
    cmd = [CC, *CFLAGS, f"-D{name}_UNCHECKED", "-o", str(lib_path),
           str(m.folder / f"{name}.c"), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0 and not proc.stderr.strip(), proc.stderr
    fast = CModel(ctypes.CDLL(str(lib_path)), name, m.meta)
    for y in m.random_states(4):
        for fn in ("rhs", "jac", "jac_sparse", "outputs"):
            a, b = getattr(m.c, fn)(0.0, y, m.p), getattr(fast, fn)(0.0, y, m.p)
            assert a[0] == b[0] == 0
            assert np.array_equal(a[1], b[1]), fn
    if name == "piston_dissipative":                 # x > 0 is declared; y[0] = x
        bad = np.array(m.py.INITIAL_STATE, dtype=float)
        bad[0] = -abs(bad[0]) - 1.0
        domain = m.meta["status_codes"]["ERR_STATE_DOMAIN"]
        assert m.c.rhs(0.0, bad, m.p)[0] == domain
        assert fast.rhs(0.0, bad, m.p)[0] != domain


def test_domain_checks_leave_out_factors_already_checked_positive():
    """P = U/(alpha A x) > 0 is checked as U > 0 once alpha, A and x are; T = U/(alpha N0 R)
    > 0 is then implied, and V = A x > 0 too: no division is left in the state checks."""
    from socs_compiler.codegen.expression_ir import STATUS_STATE_DOMAIN
    from socs_compiler.codegen.functions import _domain_checks
    comp = reduced("piston_dissipative")
    eom = comp.reduction
    checks = [c for c in _domain_checks(eom) if c.status == STATUS_STATE_DOMAIN]
    sym = {str(s): s for s in eom.states}
    assert [(c.expr, c.relation) for c in checks] == [(sym["x"], ">"), (sym["U"], ">"),
                                                       (sym["U_c"], ">")]
    # on q itself nothing is reduced: every coordinate keeps its own check
    q_checks = [c for c in _domain_checks(eom, {n: sp.Symbol(n) for n in eom.jet.names})
                if c.status == STATUS_STATE_DOMAIN]
    assert len(q_checks) == len([c for c in eom.socs.coordinates if c.domain is not None])
