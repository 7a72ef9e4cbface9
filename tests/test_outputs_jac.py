"""NAME_jac_p_sparse, NAME_outputs_jac, NAME_coordinates_jac and the FMU's directional
derivatives.

jac_p_sparse scattered by its CSC pattern is jac_p exactly (C through the extension
and ctypes, numpy).  outputs_jac and coordinates_jac agree with central differences
of NAME_outputs and NAME_coordinates (relative 1e-6) on specs whose outputs are
functions of the state alone, read the highest derivatives (piston_two_gases: the
entropy production S_1' + S_2'; piston_chain, every z in closed form: the sum over
the cells) or the Lagrange multipliers (multibody/car_axis), C
and numpy to 1e-12.  The FMU's fmi2GetDirectionalDerivative agrees with central
differences of fmi2GetDerivatives and fmi2GetReal (states; parameters in
Initialization Mode), its ModelStructure lists every dependency the differences
see, and validate_fmu stays clean.
"""

from __future__ import annotations

import ctypes
import os

import numpy as np
import pytest
from conftest import SPECS_DIR

import socs_compiler
from socs_compiler.runtime.build import c_compiler

needs_cc = pytest.mark.skipif(c_compiler() is None, reason="no C compiler")
# the specs are compiled once per session (conftest.shared_compile_cache)
pytestmark = [pytest.mark.usefixtures("shared_compile_cache"),
              pytest.mark.xdist_group("outputs_jac")]        # the module fixtures set up once

# (spec, sizes, what its outputs read); piston_chain: every z_j closed, dz/dy and dz/dp
# from jac_sparse and jac_p_sparse (its entropy production reads the U_i')
CASES = [("piston_dissipative.socs", None, "y"), ("pendulum_cartesian.socs", None, "y"),
         ("piston_two_gases.socs", None, "z"), ("piston_chain.socs", {"N": 4}, "z"),
         ("multibody/car_axis.socs", None, "multipliers")]




@pytest.fixture(scope="module", params=CASES, ids=lambda c: c[0])
def case(request):
    name, sizes, reads = request.param
    return socs_compiler.load(os.path.join(SPECS_DIR, name), sizes), reads


def _states(m):
    """The spec's initial state and a perturbed one (1 %, signs kept: inside the domains)."""
    y0 = np.array(m.initial_state, dtype=float)
    rng = np.random.default_rng(11)
    return [y0, y0 * (1.0 + 0.01 * rng.standard_normal(y0.shape)) + 1e-3 * (y0 == 0)]


def _central(f, x, rel=1e-6):
    """Central differences of f (an array of values) in each entry of x."""
    cols = []
    for k in range(len(x)):
        h = rel * max(abs(x[k]), 1e-2)
        up, dn = x.copy(), x.copy()
        up[k] += h
        dn[k] -= h
        cols.append((np.asarray(f(up)) - np.asarray(f(dn))) / (2 * h))
    return np.stack(cols, axis=-1) if cols else np.zeros((len(f(x)), 0))


def _differences(m, y, p):
    """Central differences of outputs and coordinates in y and in p."""
    return {"dody": _central(lambda v: m.outputs(0.25, v, p), y),
            "dodp": _central(lambda v: m.outputs(0.25, y, v), p),
            "dcdy": _central(lambda v: np.concatenate(m.coordinates(0.25, v, p)), y),
            "dcdp": _central(lambda v: np.concatenate(m.coordinates(0.25, y, v)), p)}


def _rel(a, b):
    """max |a - b| relative to the largest entry of b (an empty or zero b: absolute)."""
    a, b = np.asarray(a), np.asarray(b)
    scale = max(np.abs(b).max(initial=0.0), 1e-12)
    return float(np.abs(a - b).max(initial=0.0)) / scale


def _scatter(values, indptr, indices, shape):
    out = np.zeros(shape)
    for col in range(shape[1]):
        for e in range(indptr[col], indptr[col + 1]):
            out[indices[e], col] = values[e]
    return out


@needs_cc
def test_jac_p_sparse_scatters_to_jac_p(case):
    spec, _ = case
    models = [spec.compile("c"), spec.compile("c", extension=False), spec.compile("numpy")]
    sp = spec.meta["jac_p_sparsity"]
    for m in models:
        assert m.jac_p_csc_indptr.tolist() == sp["csc_indptr"]
        for y in _states(m):
            values = m.jac_p_sparse(0.25, y)
            assert values.shape == (sp["nnz"],)
            dense = m.jac_p(0.25, y)
            assert np.array_equal(_scatter(values, sp["csc_indptr"], sp["csc_indices"],
                                           (m.ny, m.np)), dense)
            # the pattern holds every nonzero (and is not padded with structural zeros
            # of the chain rows)
            assert np.count_nonzero(dense) <= sp["nnz"] <= m.ny * m.np
            batch = m.jac_p_sparse(0.25, np.stack([y, y], axis=1))
            assert batch.shape == (sp["nnz"], 2) and np.array_equal(batch[:, 1], values)


@needs_cc
def test_outputs_and_coordinates_jac_against_finite_differences(case):
    spec, reads = case
    c, py = spec.compile("c"), spec.compile("numpy")
    p = c.parameter_defaults
    text = spec.generated.text(f"{spec.name}.c")
    # the case's outputs do read z (the products with dz/dy, dz/dp are tabled) or not
    assert (f"{spec.name}_OUTJ_DY_" in text) == (reads != "y")
    for y in _states(c):
        got = {}
        for m in (c, py):
            dody, dodp = m.outputs_jac(0.25, y, p)
            dcdy, dcdp = m.coordinates_jac(0.25, y, p)
            assert dody.shape == (m.nout, m.ny) and dodp.shape == (m.nout, m.np)
            assert dcdy.shape == (2 * m.nq, m.ny) and dcdp.shape == (2 * m.nq, m.np)
            fd = _differences(m, y, p)
            for key, value in (("dody", dody), ("dodp", dodp), ("dcdy", dcdy), ("dcdp", dcdp)):
                assert _rel(value, fd[key]) <= 1e-6, (m.backend, key, _rel(value, fd[key]))
            got[m.backend] = (dody, dodp, dcdy, dcdp)
        for a, b in zip(got["c"], got["numpy"]):
            assert _rel(a, b) <= 1e-12
        # the patterns of NAME.json hold every nonzero
        for key, mats in (("outputs_jacobian_sparsity", got["c"][:2]),
                          ("coordinates_jacobian_sparsity", got["c"][2:])):
            for part, mat in zip(("dy", "dp"), mats):
                csr = spec.meta[key][part]
                mask = np.zeros(mat.shape, dtype=bool)
                for r in range(mat.shape[0]):
                    mask[r, csr["csr_indices"][csr["csr_indptr"][r]:csr["csr_indptr"][r + 1]]] = True
                assert not mat[~mask].any(), (key, part)
    # batches, one state per column
    yb = np.stack(_states(c), axis=1)
    for m in (c, py):
        dody, dodp = m.outputs_jac(0.25, yb, p)
        assert dody.shape == (m.nout, m.ny, 2) and dodp.shape == (m.nout, m.np, 2)
        assert _rel(dody[:, :, 1], c.outputs_jac(0.25, yb[:, 1], p)[0]) <= 1e-12


@needs_cc
def test_statuses_outside_the_domain():
    spec = socs_compiler.load(os.path.join(SPECS_DIR, "piston_dissipative.socs"))
    y = np.array(spec.meta["initial_state"])
    bad = y.copy()
    bad[spec.meta["names"]["states"].index("x")] = -1.0
    for m in (spec.compile("c"), spec.compile("c", extension=False), spec.compile("numpy")):
        for fn in ("outputs_jac", "coordinates_jac", "jac_p_sparse"):
            got, status = getattr(m, fn)(0.0, bad, with_status=True)
            assert status == 1                      # ERR_STATE_DOMAIN, as outputs'
            assert all(np.isnan(g).all() for g in (got if isinstance(got, tuple) else (got,)))
            with pytest.raises(socs_compiler.ModelError):
                getattr(m, fn)(0.0, bad)
    h = spec.generated.text("piston_dissipative.h")
    for needle in ("piston_dissipative_outputs_jac(t, y, p, dody, dodp)",
                   "piston_dissipative_jac_p_sparse(t, y, p, values)",
                   "#define piston_dissipative_JAC_P_NNZ", "piston_dissipative_JAC_P_CSC_COLPTR"):
        assert needle in h


# --------------------------------------------------------------------------
# the FMU
# --------------------------------------------------------------------------
fmpy = pytest.importorskip("fmpy", reason="FMPy not installed")


def _instance(spec, tmp_path):
    from fmpy.fmi2 import FMU2Model

    from socs_compiler.runtime.fmu import build_fmu
    fmu = build_fmu(spec.generated, tmp_path / "fmu")
    md = fmpy.read_model_description(str(fmu))
    unzipped = fmpy.extract(str(fmu), unzipdir=str(tmp_path / "unzipped"))
    m = FMU2Model(guid=md.guid, unzipDirectory=unzipped,
                  modelIdentifier=md.modelExchange.modelIdentifier, instanceName="d")
    m.instantiate(loggingOn=True, callbacks=None)
    return fmu, md, m


def _dependencies(md, unknowns):
    """FMI index (1-based) of each unknown -> the indices it depends on."""
    return {u.variable.name: {md.modelVariables.index(d) + 1 for d in u.dependencies}
            for u in unknowns}


@needs_cc
@pytest.mark.parametrize("name", ["piston_two_gases", "piston_dissipative"])
def test_fmu_directional_derivatives(name, tmp_path):
    from fmpy.fmi1 import FMICallException
    from fmpy.validation import validate_fmu
    spec = socs_compiler.load(os.path.join(SPECS_DIR, f"{name}.socs"))
    fmu, md, m = _instance(spec, tmp_path)
    try:
        assert validate_fmu(str(fmu)) == []
        assert md.modelExchange.providesDirectionalDerivative
        vr = {v.name: v.valueReference for v in md.modelVariables}
        states = [vr[s] for s in spec.meta["names"]["states"]]
        ders = [vr[f"der({s})"] for s in spec.meta["names"]["states"]]
        outs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
        params = [vr[p["name"]] for p in spec.meta["parameters"]]
        unknowns = ders + outs
        ny = len(states)

        def directional(knowns):
            cols = []
            for j in range(len(knowns)):
                e = [0.0] * len(knowns)
                e[j] = 1.0
                cols.append(m.getDirectionalDerivative(unknowns, knowns, e))
            return np.array(cols).T

        # Initialization Mode: the parameters are knowns (initial="exact")
        m.setupExperiment(startTime=0.0)
        m.enterInitializationMode()
        p0 = np.array(m.getReal(params))
        got_p = directional(params)

        def values_at_p(p):
            m.setReal(params, list(p))
            return np.array(m.getReal(unknowns))

        fd_p = _central(values_at_p, p0)
        m.setReal(params, list(p0))
        assert _rel(got_p, fd_p) <= 1e-6, _rel(got_p, fd_p)
        m.exitInitializationMode()
        m.enterContinuousTimeMode()
        # Continuous-Time Mode: the states are the knowns, the parameters are not
        y0 = np.array(m.getReal(states))
        got_y = directional(states)

        def values_at_y(y):
            m.setContinuousStates((ctypes.c_double * ny)(*y), ny)
            dx = (ctypes.c_double * ny)()
            m.getDerivatives(dx, ny)
            return np.concatenate([list(dx), m.getReal(outs)])

        fd_y = _central(values_at_y, y0)
        m.setContinuousStates((ctypes.c_double * ny)(*y0), ny)
        assert _rel(got_y, fd_y) <= 1e-6, _rel(got_y, fd_y)
        with pytest.raises(FMICallException):
            m.getDirectionalDerivative(ders, [params[0]], [1.0])
        with pytest.raises(FMICallException):
            m.getDirectionalDerivative([params[0]], [states[0]], [1.0])
        # the ModelStructure: every dependency the differences see is listed
        index = {v.valueReference: md.modelVariables.index(v) + 1 for v in md.modelVariables}
        name_of = {v.valueReference: v.name for v in md.modelVariables}
        listed = _dependencies(md, md.derivatives) | _dependencies(md, md.outputs)
        initial = _dependencies(md, md.initialUnknowns)
        for r, u in enumerate(unknowns):
            seen = {index[states[j]] for j in range(ny) if abs(got_y[r, j]) > 0}
            assert seen <= listed[name_of[u]], name_of[u]
            if name_of[u] in initial:
                seen_p = {index[params[k]] for k in range(len(params)) if abs(got_p[r, k]) > 0}
                assert seen | seen_p <= initial[name_of[u]], name_of[u]
    finally:
        m.freeInstance()
