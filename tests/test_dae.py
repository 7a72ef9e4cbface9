"""The DAE form (issue 18, item 3): NAME_dae_residual, _dae_residual_jac, _dae_init.

Y = (y, w), w the entries of z that are no state's derivative (here the Lagrange
multipliers of the multibody specs in multiplier form); F keeps the rows of
A(t, y) z = b(t, y) as they are, so IDA sees the multipliers as algebraic
components.  Checked on two multibody specs (NW = 2) and on the dissipative
piston (NW = 0, where the DAE form is the implicit residual): F vanishes at
dae_init's (Y, Y') in C and numpy, dF/dY and dF/dY' are the central differences
of F, and IDA on the DAE form reproduces the ODE form's states and multipliers.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest
from conftest import LazySpecs

from socs_compiler.runtime.build import c_compiler

ida = pytest.importorskip("sksundae.ida", reason="scikit-sundae (SUNDIALS IDA) not installed")
pytestmark = [pytest.mark.skipif(c_compiler() is None, reason="no C compiler"),
              pytest.mark.usefixtures("shared_compile_cache"),
              pytest.mark.xdist_group("dae")]        # the module fixtures set up once

# spec -> NW (multipliers or algebraic coordinates in z); no spec of specs/ with an
# algebraic coordinate in z emits code (its velocity has no storage), so the NW > 0
# cases are mechanical
CASES = {"multibody/double_pendulum": 2, "multibody/car_axis": 2, "piston_dissipative": 0}
SPECS = LazySpecs(CASES)
T_END = {"multibody/double_pendulum": 1.0, "multibody/car_axis": 0.5, "piston_dissipative": 5.0}


@pytest.fixture(scope="module", params=sorted(CASES))
def models(request):
    spec = SPECS[request.param]
    return request.param, spec.compile("c"), spec.compile("numpy")


def _states(model, name, n=3):
    """The initial state and states along a short ODE trajectory."""
    res = model.simulate(T_END[name] / 10, points=n, rtol=1e-11, atol=1e-12)
    return res.t, res.y


def test_sizes_and_flags(models):
    name, c, _ = models
    meta = c.meta
    nw = CASES[name]
    dae = meta["dae_residual"]
    assert meta["sizes"]["ndae"] == c.ny + nw == len(dae["variables"])
    assert dae["algebraic"] == [False] * c.ny + [True] * nw
    assert dae["index"] == 1
    assert dae["variables"][:c.ny] == list(c.state_names)
    rows = dae["rows"]            # chain rows, then one per row of A z = b
    assert len(rows) == c.ny + nw
    assert sum(r == "chain" for r in rows) == c.ny + nw - c.nz
    assert len({r for r in rows if r.startswith("A z - b: ")}) == c.nz
    assert [r == "chain" for r in rows[:c.ny]] == \
        [r == "chain" for r in meta["implicit_residual"]["rows"]]
    w_names = [z for z in meta["highest_derivatives"] if z in dae["variables"][c.ny:]]
    assert w_names == dae["variables"][c.ny:]          # in z's order


def test_residual_vanishes_at_dae_init_and_c_agrees_with_numpy(models):
    name, c, py = models
    assert c.backend == "c" and py.backend == "numpy"
    p = c.parameter_defaults
    ts, ys = _states(c, name)
    for k in range(ys.shape[1]):
        t, y = ts[k], ys[:, k]
        Yc, Ydc = c.dae_init(t, y, p)
        Yn, Ydn = py.dae_init(t, y, p)
        np.testing.assert_allclose(Yc, Yn, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Ydc, Ydn, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Yc[:c.ny], y, rtol=0, atol=0)
        np.testing.assert_allclose(Ydc[:c.ny], c.rhs(t, y, p), rtol=1e-12, atol=1e-12)
        scale = 1.0 + np.max(np.abs(Yc)) + np.max(np.abs(Ydc))
        np.testing.assert_allclose(c.dae_residual(t, Yc, Ydc, p), 0, atol=1e-12 * scale)
        # away from the solution C and numpy agree too (F is not identically zero)
        Yo, Ydo = Yc + 0.01 * (1 + np.abs(Yc)), Ydc - 0.02 * (1 + np.abs(Ydc))
        Fc, Fn = c.dae_residual(t, Yo, Ydo, p), py.dae_residual(t, Yo, Ydo, p)
        assert np.max(np.abs(Fc)) > 1e-6
        np.testing.assert_allclose(Fc, Fn, rtol=1e-12, atol=1e-12 * scale)
        for a, b in zip(c.dae_residual_jac(t, Yo, Ydo, p), py.dae_residual_jac(t, Yo, Ydo, p)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * scale)
    if CASES[name] == 0:        # NW = 0: the DAE form is the implicit residual
        Y, Yd = c.dae_init(ts[0], ys[:, 0], p)
        Yd = Yd + 0.1
        np.testing.assert_array_equal(c.dae_residual(ts[0], Y, Yd, p),
                                      c.residual(ts[0], Y, Yd, p))


def test_jacobian_is_the_central_difference(models):
    name, c, py = models
    p = c.parameter_defaults
    ts, ys = _states(c, name)
    t = ts[-1]
    Y, Yd = c.dae_init(t, ys[:, -1], p)
    rng = np.random.default_rng(1)
    Yd = Yd + 0.05 * rng.standard_normal(Yd.size) * (1 + np.abs(Yd))      # off the solution
    for model in (c, py):
        dFdY, dFdYd = model.dae_residual_jac(t, Y, Yd, p)
        for which, (x, d) in enumerate(((Y, dFdY), (Yd, dFdYd))):
            for j in range(x.size):
                h = 1e-6 * max(1.0, abs(x[j]))
                e = np.zeros(x.size)
                e[j] = h
                args = [(Y + e, Yd), (Y - e, Yd)] if which == 0 else [(Y, Yd + e), (Y, Yd - e)]
                fd = (model.dae_residual(t, *args[0], p) - model.dae_residual(t, *args[1], p)) / (2 * h)
                np.testing.assert_allclose(d[:, j], fd, rtol=1e-6,
                                           atol=1e-6 * (1 + np.max(np.abs(d[:, j]))))
    # index 1: [dF/dY' on y's columns | dF/dY on w's] is nonsingular
    alg = np.array(c.meta["dae_residual"]["algebraic"])
    M = np.where(alg[None, :], dFdY, dFdYd)
    assert np.linalg.matrix_rank(M) == M.shape[0]


def _ida(model, t, Y0, Yd0, p, rtol=1e-10, atol=1e-12):
    calls = {"res": 0, "jac": 0}

    def resfn(t, y, yp, res):
        calls["res"] += 1
        r, status = model.dae_residual(t, y, yp, p, with_status=True)
        res[:] = r if not status else np.inf      # IDA retries a smaller step

    def jacfn(t, y, yp, res, cj, JJ):
        calls["jac"] += 1
        dFdY, dFdYd = model.dae_residual_jac(t, y, yp, p)
        JJ[:, :] = dFdY + cj * dFdYd

    flags = model.meta["dae_residual"]["algebraic"]
    algebraic = [i for i, a in enumerate(flags) if a] or None
    # 'yp0': IDA corrects the algebraic components of Y and the derivatives of the others
    solver = ida.IDA(resfn, jacfn=jacfn, algebraic_idx=algebraic, calc_initcond="yp0",
                     rtol=rtol, atol=atol, max_num_steps=200000)
    return solver.solve(t, Y0, Yd0), calls


def test_ida_on_the_dae_form_matches_the_ode(models):
    name, c, _ = models
    p = c.parameter_defaults
    ode = c.simulate(T_END[name], points=11, rtol=1e-11, atol=1e-12)
    Y0, Yd0 = c.dae_init(0.0, ode.y[:, 0], p)
    nw = CASES[name]
    sol, calls = _ida(c, ode.t, Y0, Yd0, p)
    assert sol.success, sol.message
    assert calls["jac"] > 0
    # dae_init's (Y, Y') is consistent: IDA's correction keeps it
    np.testing.assert_allclose(sol.y[0], Y0, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(sol.yp[0, :c.ny], Yd0[:c.ny], rtol=1e-7, atol=1e-9)
    scale = np.maximum(1.0, np.max(np.abs(ode.y), axis=1))
    err = np.max(np.abs(sol.y[:, :c.ny].T - ode.y) / scale[:, None])
    assert err < 1e-6, f"{name}: IDA on the DAE form and the ODE differ by {err:.2e}"
    if nw:
        # the multipliers: IDA's w against the solve of A z = b at the ODE's states
        w_ode = np.array([c.dae_init(t, y, p)[0][c.ny:] for t, y in zip(ode.t, ode.y.T)])
        wscale = np.maximum(1.0, np.max(np.abs(w_ode), axis=0))
        werr = np.max(np.abs(sol.y[:, c.ny:] - w_ode) / wscale)
        assert werr < 1e-6, f"{name}: the multipliers differ by {werr:.2e}"
    print(f"{name}: NDAE {c.meta['sizes']['ndae']}, states {err:.1e}, "
          f"{'w ' + format(werr, '.1e') if nw else 'no w'}, {calls['res']} res, {calls['jac']} jac")


@pytest.mark.parametrize("name", [n for n, nw in CASES.items() if nw])
def test_generated_c_of_the_dae_form_is_strict_c99(name, tmp_path):
    """The DAE functions of a model with multipliers under the project's flags."""
    cc = shutil.which("gcc") or c_compiler()
    spec = SPECS[name]
    for fname, text in spec.generated.files:     # (file name, text)
        (tmp_path / fname).write_text(text, encoding="utf-8")
    c_file = tmp_path / f"{spec.name}.c"
    assert f"int {spec.name}_dae_residual_jac(" in c_file.read_text()
    out = subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2",
                          "-c", str(c_file), "-o", str(tmp_path / "m.o")],
                         check=False, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
