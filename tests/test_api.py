"""The Python API: socs_compiler.load(...).compile(backend).simulate(...).

Closed forms from the paper: the isolated wagon (Sec. 2.1.1) has
m x'' = -mu x', so x(t) = x0 + v0 m/mu (1 - exp(-mu t/m)), and its energy
m x'^2/2 + U is conserved, so U(t) = U0 + m v0^2/2 (1 - exp(-2 mu t/m)).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

import socs_compiler
from socs_compiler.runtime.errors import BuildError, LoadError, ModelError, UnknownNameError
from socs_compiler.runtime.build import c_compiler
from socs_compiler.runtime.errors import InitError, SimulationError

from conftest import SPECS_DIR

needs_cc = pytest.mark.skipif(c_compiler() is None, reason="no C compiler")
# the specs are compiled once per session (conftest.shared_compile_cache)
pytestmark = pytest.mark.usefixtures("shared_compile_cache")
BACKENDS = [pytest.param("c", marks=needs_cc), "numpy"]




_SPECS: dict[str, socs_compiler.runtime.api.Spec] = {}


def spec(name: str):
    if name not in _SPECS:
        _SPECS[name] = socs_compiler.load(SPECS_DIR / f"{name}.socs")
    return _SPECS[name]


# --------------------------------------------------------------------------
# load
# --------------------------------------------------------------------------
def test_load_path_and_text_give_the_same_code():
    a = spec("wagon_isolated")
    b = socs_compiler.load((SPECS_DIR / "wagon_isolated.socs").read_text())
    assert a.name == b.name == "wagon_isolated"
    assert a.generated.text("wagon_isolated.c") == b.generated.text("wagon_isolated.c")
    assert b.path is None and a.path.endswith("wagon_isolated.socs")


def test_load_errors_carry_the_diagnostics():
    with pytest.raises(LoadError, match="under-determined") as exc:
        socs_compiler.load(SPECS_DIR / "wagon_bath_no_fourier.socs")
    assert any(d.severity == "error" for d in exc.value.diagnostics)
    with pytest.raises(LoadError, match="no such file"):
        socs_compiler.load("no/such/spec.socs")
    with pytest.raises(LoadError, match="<string>"):
        socs_compiler.load("system broken\ncoordinates M:\n    x\n")


def test_unknown_backend():
    with pytest.raises(ValueError, match="unknown backend 'fortran'"):
        spec("wagon_isolated").compile("fortran")


# --------------------------------------------------------------------------
# the generated functions, callable on both backends
# --------------------------------------------------------------------------
@needs_cc
@pytest.mark.parametrize("name", ["piston_dissipative", "pendulum_cartesian", "knife_edge"])
def test_backends_agree_on_every_function(name):
    c, py = spec(name).compile("c"), spec(name).compile("numpy")
    assert c.backend == "c" and py.backend == "numpy"
    assert c.library is not None and c.library.is_file()
    rng = np.random.default_rng(0)
    y = c.initial_state * (1 + 0.01 * rng.standard_normal(c.ny)) + 0.01
    yd = c.rhs(0.1, y)
    for fn, args in (("rhs", (y,)), ("jac", (y,)), ("outputs", (y,)), ("invariants", (y,)),
                     ("residual", (y, yd)), ("residual_jac", (y, yd)), ("coordinates", (y,))):
        a, b = getattr(c, fn)(0.1, *args), getattr(py, fn)(0.1, *args)
        for u, v in zip(a if isinstance(a, tuple) else (a,), b if isinstance(b, tuple) else (b,)):
            np.testing.assert_allclose(u, v, rtol=1e-12, atol=1e-12, err_msg=fn)
    np.testing.assert_allclose(c.residual(0.1, y, yd), 0, atol=1e-10)
    q, qd = c.coordinates(0.1, y)
    qdd = np.zeros(c.nq)
    for fn in ("socs_residual", "socs_residual_jac"):
        a, b = getattr(c, fn)(0.1, q, qd, qdd), getattr(py, fn)(0.1, q, qd, qdd)
        for u, v in zip(a if isinstance(a, tuple) else (a,), b if isinstance(b, tuple) else (b,)):
            np.testing.assert_allclose(u, v, rtol=1e-12, atol=1e-12, err_msg=fn)


@pytest.mark.parametrize("backend", BACKENDS)
def test_status_errors_and_with_status(backend):
    m = spec("piston_dissipative").compile(backend)
    bad = m.initial_state.copy()
    bad[0] = -1.0                                   # x > 0 violated
    with pytest.raises(ModelError, match="ERR_STATE_DOMAIN"):
        m.rhs(0.0, bad)
    f, status = m.rhs(0.0, bad, with_status=True)
    assert status == m.meta["status_codes"]["ERR_STATE_DOMAIN"] and np.all(np.isnan(f))
    with pytest.raises(ModelError, match="ERR_PARAMETER_DOMAIN"):
        m.rhs(0.0, m.initial_state, m.parameters({"mu": -1}))
    with pytest.raises(ValueError, match="shape"):
        m.rhs(0.0, [1.0, 2.0])


@pytest.mark.parametrize("backend", BACKENDS)
def test_batches(backend):
    m = spec("wagon_isolated").compile(backend)
    Y = np.stack([m.initial_state, 2 * m.initial_state], axis=1)
    F = m.rhs(0.0, Y)
    assert F.shape == (m.ny, 2)
    np.testing.assert_allclose(F[:, 1], m.rhs(0.0, Y[:, 1]), rtol=1e-14)


@needs_cc
def test_shared_library_cache(cache_dir, tmp_path):
    lib1 = spec("wagon_isolated").compile("c").library
    assert cache_dir in lib1.parents
    again = socs_compiler.load(SPECS_DIR / "wagon_isolated.socs").compile("c").library
    assert again == lib1                            # same generated code: same library
    mtime = lib1.stat().st_mtime_ns
    text = (SPECS_DIR / "wagon_isolated.socs").read_text().replace("mu > 0 = 0.5", "mu > 0 = 0.25")
    other = socs_compiler.load(text).compile("c")
    assert other.library != lib1 and other.library.is_file()
    assert lib1.stat().st_mtime_ns == mtime         # not rebuilt
    np.testing.assert_allclose(other.parameter_defaults[1], 0.25)
    own = spec("wagon_isolated").compile("c", cache_dir=tmp_path / "own")
    assert (tmp_path / "own") in own.library.parents


def test_no_compiler_falls_back_to_numpy(monkeypatch, tmp_path):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))        # no gcc, no cc
    fresh = socs_compiler.load(SPECS_DIR / "wagon_isolated.socs")
    assert fresh.compile().backend == "numpy"
    with pytest.raises(BuildError, match="no C compiler"):
        fresh.compile("c")


# --------------------------------------------------------------------------
# simulate
# --------------------------------------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
def test_wagon_isolated_closed_form(backend):
    m = spec("wagon_isolated").compile(backend)
    x0, v0, T0, mass, mu, nu = 0.3, 2.0, 1.5, 1.0, 0.7, 2.0
    r = m.simulate(6.0, init={"x": x0, "x'": v0, "T": T0}, params={"mu": mu}, points=61)
    t = r.t
    assert t[0] == 0 and t[-1] == 6.0 and t.size == 61
    decay = np.exp(-mu * t / mass)
    np.testing.assert_allclose(r["x"], x0 + v0 * mass / mu * (1 - decay), rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(r["x'"], v0 * decay, rtol=1e-6, atol=1e-8)
    U = nu * T0 + mass * v0 ** 2 / 2 * (1 - decay ** 2)
    np.testing.assert_allclose(r["U"], U, rtol=1e-7)
    np.testing.assert_allclose(r["T"], U / nu, rtol=1e-7)
    np.testing.assert_allclose(r["friction_power"], mu * r["x'"] ** 2, rtol=1e-12)
    s = r.summary()
    assert s.energy_output == "energy" and s.supply_output is None
    assert s.energy_error < 1e-7
    assert s.second_law is None and s.max_invariant_drift is None
    assert r.params == {"mu": mu}
    assert r.columns == ["t", "x", "T", "S", "U", "x'", "T'", "S'", "U'",
                         "lagrangian_energy", "energy", "entropy", "mechanical_energy",
                         "friction_power"]


@needs_cc
def test_backends_agree_on_a_simulation():
    # LSODA: the numpy module under Radau's Python steps took most of this test
    a = spec("piston_dissipative").simulate(20, backend="c", points=41, method="LSODA")
    b = spec("piston_dissipative").simulate(20, backend="numpy", points=41, method="LSODA")
    for k in a.columns:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-9, atol=1e-9, err_msg=k)


def test_piston_dissipative_reaches_the_equilibrium():
    """E = m g x + alpha N0 R T + nu T_c at rest with T = T_c and m g = N0 R T/x: T = E/3."""
    r = spec("piston_dissipative").simulate(60)
    E0 = 9 * 15 + 1.5 * 25 + 0.5 * 20
    assert abs(r["T"][-1] - E0 / 3) < 1e-3 and abs(r["T_c"][-1] - E0 / 3) < 1e-3
    assert abs(r["x"][-1] - E0 / 27) < 1e-3
    assert np.all(np.diff(r["entropy"]) > -1e-9)          # the Second Law, Figure G4
    s = r.summary()
    assert s.energy_error / s.energy_scale < 1e-8
    text = r.summary_text()
    assert "final state at t = 60" in text and "second law: no entropy-production" in text


def test_pendulum_invariant_drift_and_energy():
    r = spec("pendulum_cartesian").simulate(5, init={"x": 0.5})
    assert abs(r["y"][0] + math.sqrt(0.75)) < 1e-12          # found on the circle, below
    assert r["x'"][0] == 0.0 and abs(r["y'"][0]) < 1e-12
    s = r.summary()
    label, drift = s.max_invariant_drift
    assert label in ("rod", "rod'") and drift < 1e-6
    assert s.energy_error < 1e-6
    np.testing.assert_allclose(r["x"] ** 2 + r["y"] ** 2, 1.0, atol=1e-6)


def test_second_law_margin_summary():
    r = spec("wagon_bath").simulate(10)
    sl = r.summary().second_law
    assert sl["output"] == "entropy_production" and sl["min"] > 0 and sl["intervals"] == []
    assert r.summary().supply_output == "heat_rate" and r.summary().energy_error < 1e-6
    assert "never negative" in r.summary_text()


def test_negative_intervals():
    from socs_compiler.runtime.result import _negative_intervals
    t = np.linspace(0, 4, 5)
    assert _negative_intervals(t, np.array([1.0, -1.0, -1.0, 1.0, 1.0]), 0.0) == [(0.5, 2.5)]
    assert _negative_intervals(t, np.array([-1.0, 1.0, 1.0, 1.0, -1.0]), 0.0) == [(0.0, 0.5),
                                                                                   (3.5, 4.0)]


# --------------------------------------------------------------------------
# initial values
# --------------------------------------------------------------------------
def test_given_values_replace_the_implied_spec_values():
    m = spec("piston_dissipative").compile()
    r = m.simulate(1, init={"U": 40}, points=2)          # the spec's T = 25 is implied by U
    assert r.initial.implied == ("T",)
    assert r["U"][0] == pytest.approx(40) and r["x"][0] == pytest.approx(15)
    assert r["T"][0] == pytest.approx(40 / 1.5)
    assert r["T_c"][0] == pytest.approx(20)
    assert "implied, not used: T" in r.summary_text()


@pytest.mark.parametrize("init, message", [
    ({"Tc": 3}, "no coordinate or velocity 'Tc'; did you mean 'T_c'?"),
    ({"mu": 1}, "'mu' is a parameter"),
    ({"T": -5}, "T = -5 is outside its domain T > 0"),
    ({"T": 30, "U": 40}, "no state matches the initial values T=30, U=40 (given)"),
    ({"T": "warm"}, "initial value of T is not a number"),
])
def test_init_errors(init, message):
    m = spec("piston_dissipative").compile()
    with pytest.raises((InitError, UnknownNameError), match=re.escape(message)):
        m.simulate(1, init=init)


def test_unknown_parameter():
    with pytest.raises(UnknownNameError, match=re.escape("no parameter 'muu'; did you mean 'mu'?")):
        spec("piston_dissipative").compile().simulate(1, params={"muu": 1})


def test_initial_values_that_do_not_determine_a_state():
    text = (SPECS_DIR / "piston_dissipative.socs").read_text()
    text = re.sub(r"\ninitial:.*?\noutputs:", "\noutputs:", text, flags=re.S)
    m = socs_compiler.load(text).compile()
    assert m.initial_state is None
    with pytest.raises(InitError, match=r"fix 2 of the 4 dimensions .* give also 2 of: T_c, "):
        m.simulate(1, init={"x": 15, "T": 25})
    r = m.simulate(1, init={"x": 15, "T": 25, "x'": 0, "U_c": 10}, points=2)
    assert r["T_c"][0] == pytest.approx(20)


def test_pendulum_inconsistent_values():
    with pytest.raises(InitError, match=r"invariants \(rod, rod'\)"):
        spec("pendulum_cartesian").compile().simulate(1, init={"x": 0.5, "y": -0.5})


@pytest.mark.parametrize("kw, message", [
    ({"t_end": -1}, "end time"), ({"t_end": 1, "rtol": 0}, "rtol and atol"),
    ({"t_end": 1, "points": 1}, "points"), ({"t_end": 1, "method": "RK45"}, "unknown method"),
])
def test_bad_options(kw, message):
    with pytest.raises(SimulationError, match=message):
        spec("wagon_isolated").compile().simulate(**kw)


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


@pytest.mark.parametrize("backend", BACKENDS)
def test_leaving_the_domain_is_reported(backend):
    """x reaches 0 at t = 1: the integration stops with the time and the status."""
    m = socs_compiler.load(FREE_FALL).compile(backend)
    with pytest.raises(SimulationError, match=r"stopped before t = 2 .*left the model's domain "
                                              r"near t = 1(\.0*\d*)? \(ERR_STATE_DOMAIN\)") as exc:
        m.simulate(2)
    part = exc.value.result
    assert part is not None and part.t[-1] <= 1.0
    np.testing.assert_allclose(part["x"], 1 - part.t, atol=1e-9)


@pytest.mark.parametrize("method", ["Radau", "BDF", "LSODA"])
def test_every_stiff_method(method):
    m = spec("wagon_isolated").compile()
    r = m.simulate(6.0, method=method, points=31)
    x = 0.0 + 1.0 * 1.0 / 0.5 * (1 - np.exp(-0.5 * r.t))     # spec defaults: m=1, mu=0.5
    np.testing.assert_allclose(r["x"], x, atol=1e-6)
    assert r.method == method and method in r.summary_text()


def test_second_law_violation_is_reported():
    """A wrong copy of the wagon in a bath: heat flows from the cold bath into the hot wagon.

    With Q = kappa (T - T_b) the production S' - Q/T_b = mu x'^2/T - kappa (T - T_b)^2/(T T_b)
    turns negative once the friction has died out.
    """
    text = (SPECS_DIR / "wagon_bath.socs").read_text()
    wrong = (text.replace("U' = kappa*(T_b - T)", "U' = kappa*(T - T_b)")
                 .replace("heat_rate = kappa*(T_b - T)", "heat_rate = kappa*(T - T_b)")
                 .replace("entropy_production = S' - kappa*(T_b - T)/T",
                          "entropy_production = S' - kappa*(T - T_b)/T_b"))
    code = [line for line in wrong.splitlines() if not line.lstrip().startswith("#")]
    assert sum(line.count("T - T_b") for line in code) == 3
    try:
        spec_ = socs_compiler.load(wrong)
    except LoadError as exc:                 # a compiler that refuses it outright is fine too
        pytest.skip(f"the compiler rejects the wrong copy: {exc}")
    r = spec_.simulate(10, init={"T": 1.9})
    sl = r.summary().second_law
    assert sl["min"] < 0 and len(sl["intervals"]) == 1
    a, b = sl["intervals"][0]
    assert 3 < a < 6 and b == 10
    sigma = r["entropy_production"]
    assert np.all(sigma[r.t < a - 0.1] >= 0) and np.all(sigma[r.t > a + 0.1] < 0)
    assert "NEGATIVE" in r.summary_text()
    assert r.summary().energy_error < 1e-7              # the balance still closes


def test_numpy_backend_imports_the_generated_module_from_the_cache(cache_dir):
    m = spec("wagon_isolated").compile("numpy")
    path = m._impl.source
    assert cache_dir in path.parents and path.name == "wagon_isolated.py"
    assert path.read_text() == spec("wagon_isolated").generated.text("wagon_isolated.py")
    assert m._impl.module.__file__ == str(path)


def test_a_loaded_spec_pickles():
    """A Spec (every IR, and the memos the stages keep on the jet space) survives pickle,
    e.g. to another process: the memos, which may hold closures, are rebuilt there."""
    import pickle
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import chain
    from socs_compiler.diagnostics import Source
    spec = socs_compiler.load(Source("chain_3.socs", chain.chain_spec(3)))
    again = pickle.loads(pickle.dumps(spec))
    a, b = spec.compile("numpy"), again.compile("numpy")
    y = a.initial_state
    np.testing.assert_array_equal(a.rhs(0.0, y), b.rhs(0.0, y))
    assert again.compilation.reduction.jet.names == spec.compilation.reduction.jet.names
