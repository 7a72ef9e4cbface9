"""NAME_jac_p (df/dp) in C and numpy, and the header's ABI version and status table.

For shipped specs (the ODE form with closed-form and numerically solved highest
derivatives, a chain of cells, a multibody spec in multiplier form): the C and
numpy df/dp agree to 1e-12 and both agree with central differences of the rhs
in p to 1e-6, at the spec's initial state and at a perturbed one.
"""

from __future__ import annotations

import os
import re
import subprocess

import numpy as np
import pytest

import socs_compiler
from socs_compiler.runtime.build import c_compiler

from conftest import SPECS_DIR

# the specs are compiled once per session (conftest.shared_compile_cache)
pytestmark = [pytest.mark.usefixtures("shared_compile_cache"),
              pytest.mark.xdist_group("jac_p")]        # the module fixtures set up once

CC = c_compiler()
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler")

# (spec, sizes): multibody/double_pendulum is in multiplier form (z holds the multipliers)
CASES = [("piston_dissipative.socs", None), ("pendulum_cartesian.socs", None),
         ("wagon_bath.socs", None), ("thermodynamic/piston_dissipative_bath.socs", None),
         ("piston_chain.socs", {"N": 12}), ("multibody/double_pendulum.socs", None)]




@pytest.fixture(scope="module", params=CASES, ids=lambda c: c[0] + ("" if c[1] is None else
                                                                      f"[N={c[1]['N']}]"))
def spec(request):
    name, sizes = request.param
    return socs_compiler.load(os.path.join(SPECS_DIR, name), sizes)


def _states(m):
    """The spec's initial state and a perturbed one (1 %, signs kept: inside the domains)."""
    y0 = np.array(m.initial_state, dtype=float)
    rng = np.random.default_rng(7)
    return [y0, y0 * (1.0 + 0.01 * rng.standard_normal(y0.shape)) + 1e-3 * (y0 == 0)]


def _central_p(m, t, y, p):
    """Central differences of rhs in each parameter, relative step 1e-5."""
    fd = np.empty((m.ny, m.np))
    for k in range(m.np):
        h = 1e-5 * max(abs(p[k]), 1e-3)
        up, dn = p.copy(), p.copy()
        up[k] += h
        dn[k] -= h
        fd[:, k] = (m.rhs(t, y, up) - m.rhs(t, y, dn)) / (2 * h)
    return fd


def _rel(a, b):
    """max |a - b| over the entries, relative to max |b| of the same column (the
    columns of one parameter share its scale); a column of zeros relative to the
    largest entry of the matrix."""
    a, b = np.asarray(a), np.asarray(b)
    scale = np.abs(b).max(axis=0) if b.size else np.zeros(0)
    floor = max(np.abs(b).max(initial=0.0), 1e-300)
    return float(np.max(np.abs(a - b) / np.maximum(scale, 1e-6 * floor), initial=0.0))


@needs_cc
def test_jac_p_c_numpy_and_finite_differences(spec):
    c, py = spec.compile("c"), spec.compile("numpy")
    p = c.parameter_defaults
    assert "jac_p" in spec.meta["functions"]
    for y in _states(c):
        jc, jn = c.jac_p(0.25, y, p), py.jac_p(0.25, y, p)
        assert jc.shape == jn.shape == (c.ny, c.np)
        assert _rel(jc, jn) <= 1e-12, _rel(jc, jn)
        fd = _central_p(c, 0.25, y, p)
        assert _rel(jc, fd) <= 1e-6, _rel(jc, fd)
        assert _rel(jn, fd) <= 1e-6, _rel(jn, fd)
        # the chain rows u^(k)' = u^(k+1) do not depend on p
        chain = [r for r, kind in enumerate(spec.meta["implicit_residual"]["rows"])
                 if kind == "chain"]
        assert chain and not jc[chain].any() and not jn[chain].any()
        # batches: one state per column, as every function takes them
        yb = np.stack([y, y], axis=1)
        for m in (c, py):
            jb = m.jac_p(0.25, yb, p)
            assert jb.shape == (c.ny, c.np, 2)
            assert _rel(jb[:, :, 1], jc) <= 1e-12


@needs_cc
def test_jac_p_through_ctypes_and_statuses(tmp_path):
    """The ctypes binding, and the status of a state outside its domain (as jac's)."""
    spec = socs_compiler.load(os.path.join(SPECS_DIR, "piston_dissipative.socs"))
    m, py = spec.compile("c", extension=False), spec.compile("numpy")
    y = np.array(m.initial_state)
    assert _rel(m.jac_p(0.0, y), py.jac_p(0.0, y)) <= 1e-12
    x = m.state_names.index("x")
    bad = y.copy()
    bad[x] = -1.0
    for model in (m, py):
        got, status = model.jac_p(0.0, bad, with_status=True)
        assert status == model.jac(0.0, bad, with_status=True)[1] == 1     # ERR_STATE_DOMAIN
        assert np.isnan(got).all()
        with pytest.raises(socs_compiler.ModelError):
            model.jac_p(0.0, bad)
    assert spec.meta["abi_version"] == 1
    assert spec.meta["status_kinds"]["ERR_STATE_DOMAIN"] == "recoverable"
    assert spec.meta["status_kinds"]["ERR_PARAMETER_DOMAIN"] == "fatal"


_PROGRAM = r"""
#include <stdio.h>
#include "@N@.h"

#if @N@_ABI_VERSION != 1
#error "unexpected ABI version"
#endif

int main(void)
{
    const double y[] = @N@_INITIAL_STATE, p[] = @N@_PARAMETER_DEFAULTS;
    double dfdp[@N@_NY * @N@_NP];
    const int status = @N@_jac_p(0.0, y, p, dfdp);
    printf("%d %d %.17g\n", @N@_ABI_VERSION, status, dfdp[@ROW@ * @N@_NP + @COL@]);
    return status == @N@_OK ? 0 : 1;
}
"""


@needs_cc
def test_header_abi_version_and_a_strict_c99_program(tmp_path):
    spec = socs_compiler.load(os.path.join(SPECS_DIR, "pendulum_cartesian.socs"))
    name = spec.name
    h = spec.generated.text(f"{name}.h")
    assert re.search(rf"^#define {name}_ABI_VERSION 1$", h, re.M)
    doc = h[:h.index("*/")]
    for needle in (f"{name}_jac_p(t, y, p, dfdp)", "-ffast-math", "recoverable", "fatal",
                   f"{name}_ABI_VERSION"):
        assert needle in doc, needle
    assert re.search(rf"^int {name}_jac_p\(double t, const double \*y, const double \*p, "
                     r"double \*dfdp\);$", h, re.M)
    for fname in ("h", "c"):
        (tmp_path / f"{name}.{fname}").write_text(spec.generated.text(f"{name}.{fname}"))
    py = spec.compile("numpy")
    want = py.jac_p(0.0, py.initial_state)
    row, col = np.unravel_index(np.argmax(np.abs(want)), want.shape)
    src = tmp_path / "main.c"
    src.write_text(_PROGRAM.replace("@N@", name).replace("@ROW@", str(row))
                   .replace("@COL@", str(col)))
    exe = tmp_path / "main"
    cmd = [CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-I", str(tmp_path),
           "-o", str(exe), str(src), str(tmp_path / f"{name}.c"), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0 and not proc.stderr, proc.stderr
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()
    assert out[:2] == ["1", "0"]
    assert abs(float(out[2]) - want[row, col]) <= 1e-12 * abs(want[row, col])


_NO_PARAMETERS = """system nop "a wagon without parameters"

coordinates M:
    x                   "position"

coordinates T:
    T > 0               "temperature"
    S                   "entropy"
    U                   "internal energy"

lagrangian:
    L = x'^2/2 - U

kinematic:
    internal_energy: U = 2*T
    entropy:         S = 2*log(T)
    energy:          x''*x' + U' = 0

variational:
    internal_energy_var: δU = 2*δT
    entropy_var:         δS = 2*δT/T
    friction_work:       x'*δx = δU

initial:
    x = 0
    x' = 1
    T = 1
"""


@needs_cc
def test_jac_p_without_parameters(tmp_path):
    """NP = 0: an empty (NY, 0) matrix on both backends, and the C compiles strictly."""
    spec = socs_compiler.load(_NO_PARAMETERS)
    for ext in ("h", "c"):
        (tmp_path / f"nop.{ext}").write_text(spec.generated.text(f"nop.{ext}"), encoding="utf-8")
    proc = subprocess.run([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-c",
                           "-o", str(tmp_path / "nop.o"), str(tmp_path / "nop.c")],
                          capture_output=True, text=True)
    assert proc.returncode == 0 and not proc.stderr, proc.stderr
    assert spec.meta["sizes"]["np"] == 0
    for m in (spec.compile("c"), spec.compile("numpy")):
        y = m.initial_state
        assert m.jac_p(0.0, y).shape == (m.ny, 0)
        assert m.jac_p(0.0, np.stack([y, y], axis=1)).shape == (m.ny, 0, 2)
