"""Implicit-DAE embedding: SUNDIALS IDA (scikit-sundae) on the generated residual form.

IDA integrates G(t, y, y') = 0 (NAME_residual) with the generated Jacobian
dG/dy + cj dG/dy' (NAME_residual_jac), both called in the compiled C through
ctypes; the algebraic rows are those flagged in NAME.json
(implicit_residual.algebraic), and IDA computes y'(0) itself
(calc_initcond='yp0', from y'(0) = 0).  The result must match the explicit
ODE y' = f(t, y) integrated by scipy (socs_compiler.simulate).
"""

from __future__ import annotations


import numpy as np
import pytest

from socs_compiler.runtime.build import c_compiler

from conftest import RUNTIME, LazySpecs

ida = pytest.importorskip("sksundae.ida", reason="scikit-sundae (SUNDIALS IDA) not installed")
pytestmark = [pytest.mark.skipif(c_compiler() is None, reason="no C compiler"),
              pytest.mark.usefixtures("shared_compile_cache")]

T_END = {"piston_dissipative": 20.0, "pendulum_cartesian": 5.0}


SPECS = LazySpecs(RUNTIME)  # a spec of each kind of generated code (conftest)


def integrate_with_ida(model, t, y0, p, rtol=1e-10, atol=1e-12):
    calls = {"res": 0, "jac": 0}

    def resfn(t, y, yp, res):
        calls["res"] += 1
        r, status = model.residual(t, y, yp, p, with_status=True)
        res[:] = r if not status else np.inf      # IDA retries a smaller step

    def jacfn(t, y, yp, res, cj, JJ):
        calls["jac"] += 1
        (dGdy, dGdyd), status = model.residual_jac(t, y, yp, p, with_status=True)
        JJ[:, :] = dGdy + cj * dGdyd

    flags = model.meta["implicit_residual"]["algebraic"]
    algebraic = [i for i, a in enumerate(flags) if a] or None
    solver = ida.IDA(resfn, jacfn=jacfn, algebraic_idx=algebraic, calc_initcond="yp0",
                     rtol=rtol, atol=atol, max_num_steps=200000)
    sol = solver.solve(t, y0, np.zeros_like(y0))
    return sol, calls


@pytest.mark.parametrize("name", RUNTIME)
def test_ida_matches_the_ode(name):
    model = SPECS[name].compile("c")
    assert model.backend == "c" and model.library.is_file()      # the generated C, via ctypes
    t_end = T_END.get(name, 5.0)
    # LSODA: Radau's Python steps took 100 times as long for the same reference
    ode = model.simulate(t_end, points=21, rtol=1e-10, atol=1e-12, method="LSODA")
    p = model.parameter_defaults
    sol, calls = integrate_with_ida(model, ode.t, ode.y[:, 0], p)
    assert sol.success, sol.message
    assert calls["jac"] > 0 and calls["res"] > 0                 # the generated Jacobian is used
    # IDA's consistent y'(0) is the explicit f(0, y0)
    np.testing.assert_allclose(sol.yp[0], model.rhs(0.0, ode.y[:, 0], p), rtol=1e-7, atol=1e-9)
    scale = np.maximum(1.0, np.max(np.abs(ode.y), axis=1))
    err = np.max(np.abs(sol.y.T - ode.y) / scale[:, None])
    assert err < 1e-6, f"{name}: IDA and the ODE differ by {err:.2e} (relative)"
    # on IDA's solution the residual vanishes and the invariants hold
    for k in range(0, ode.t.size, 5):
        np.testing.assert_allclose(model.residual(sol.t[k], sol.y[k], sol.yp[k], p), 0,
                                   atol=1e-6)
        if model.ninv:
            np.testing.assert_allclose(model.invariants(sol.t[k], sol.y[k], p), 0, atol=1e-7)


def test_residual_jacobian_is_the_derivative_of_the_residual():
    """dG/dy + cj dG/dy' against central differences, on the dissipative piston."""
    model = SPECS["piston_dissipative"].compile("c")
    p = model.parameter_defaults
    y = model.initial_state + np.array([0.1, 0.2, 0.3, -0.1])
    yd = model.rhs(0.0, y, p) + 0.05
    dGdy, dGdyd = model.residual_jac(0.3, y, yd, p)
    for j in range(model.ny):
        h = 1e-6 * max(1.0, abs(y[j]))
        e = np.zeros(model.ny)
        e[j] = h
        np.testing.assert_allclose(dGdy[:, j], (model.residual(0.3, y + e, yd, p)
                                                - model.residual(0.3, y - e, yd, p)) / (2 * h),
                                   rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(dGdyd[:, j], (model.residual(0.3, y, yd + e, p)
                                                 - model.residual(0.3, y, yd - e, p)) / (2 * h),
                                   rtol=1e-6, atol=1e-6)
