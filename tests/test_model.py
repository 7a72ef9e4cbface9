"""The model stage: every shipped spec loads, and the Python API builds the same SOCS."""

from __future__ import annotations

import dataclasses

import pytest
import sympy as sp

from conftest import SPEC_PATHS
from socs_compiler.diagnostics import CompileError
from socs_compiler.driver import run
from socs_compiler.frontend.builder import SOCSBuilder
from socs_compiler.frontend.socs import SOCS, Domain

EXPECTED_SPECS = {
    "wagon_isolated", "wagon_bath", "wagon_bath_no_fourier", "piston_adiabatic",
    "piston_adiabatic_energy", "piston_isothermal", "piston_isothermal_helmholtz",
    "piston_dissipative", "piston_dissipative_bath", "pendulum_cartesian", "knife_edge",
}


def load(name: str) -> SOCS:
    comp = run(str(next(p for p in SPEC_PATHS if p.stem == name)), until="model")
    assert comp.ok, "\n".join(d.render() for d in comp.diagnostics)
    return comp.model


def test_every_system_of_the_paper_has_its_spec():
    assert EXPECTED_SPECS <= {p.stem for p in SPEC_PATHS}


@pytest.mark.parametrize("path", SPEC_PATHS, ids=[p.stem for p in SPEC_PATHS])
def test_every_spec_loads_without_errors(path):
    comp = run(str(path), until="model")
    errors = [d.render() for d in comp.diagnostics if d.severity == "error"]
    assert errors == []
    assert comp.model is not None
    assert comp.model.name == path.stem          # file names are fixed: name == file stem
    assert comp.model.lagrangian is not None
    assert comp.model.coordinates


def test_wagon_isolated_spot_checks():
    m = load("wagon_isolated")
    assert [c.name for c in m.group("M")] == ["x"]
    assert [c.name for c in m.group("T")] == ["T", "S", "U"]
    assert [c.name for c in m.coordinates] == ["x", "T", "S", "U"]
    T = m.jet.symbol("T")
    assert T.is_positive is True                   # domain T > 0 -> sympy assumption
    assert m.coordinate("T").domain == Domain(">", sp.Integer(0))
    assert m.jet.symbol("S").is_positive is None   # no domain: only real
    assert m.jet.symbol("S").is_real is True
    assert len(m.kinematic) == 3 and len(m.variational) == 3
    assert [e.label for e in m.kinematic] == ["internal_energy", "entropy", "energy"]
    defaults = {p.name: p.default for p in m.parameters}
    assert defaults["mu"] == sp.Rational(1, 2)     # the literal 0.5 is exact
    assert isinstance(defaults["mu"], sp.Rational)
    assert {i.key: i.value for i in m.initial} == {"x": 0, "x'": 1, "T": 1}
    # equations keep their source location
    energy = m.kinematic[2]
    assert energy.location is not None and energy.location.line > 0
    assert energy.location.path.endswith("wagon_isolated.socs")


def test_piston_dissipative_defaults_are_the_papers_figure_parameters():
    m = load("piston_dissipative")
    d = {p.name: p.default for p in m.parameters}
    assert (d["g"], d["m"], d["kappa"], d["mu"], d["nu"], d["alpha"]) == (
        9, 1, sp.Rational(1, 5), sp.Rational(4, 5), sp.Rational(1, 2), sp.Rational(3, 2))
    assert d["N0"] * d["R"] == 1
    init = {i.key: i.value for i in m.initial}
    assert init == {"x": 15, "x'": 0, "T": 25, "T_c": 20}
    assert [d.name for d in m.definitions] == ["A_h"]
    assert m.definitions[0].expr == sp.Symbol("a_h", positive=True, real=True) * m.jet.symbol("x")


def test_model_is_immutable():
    m = load("wagon_isolated")
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.name = "other"                            # type: ignore[misc]


def test_derivatives_and_definitions_are_expanded_in_the_model():
    m = load("piston_dissipative")
    fourier = next(e for e in m.kinematic if e.label == "fourier")
    jet = m.jet
    a_h = sp.Symbol("a_h", positive=True)
    # A_h is inlined: kappa*a_h*x*(T - T_c)
    assert fourier.rhs.has(a_h)
    assert jet.symbol("x", 2) in fourier.lhs.free_symbols       # x''
    assert jet.symbol("U_c", 1) in fourier.lhs.free_symbols     # U_c'


# ---------------------------------------------------------------------------
# The Python API route
# ---------------------------------------------------------------------------
def wagon_isolated_by_api() -> SOCS:
    b = SOCSBuilder("wagon_isolated",
                    "thermally isolated wagon with internal friction (paper Sec. 2.1.1, 3.2)")
    x = b.coordinate("x", "M", description="position of the chassis")
    T = b.coordinate("T", "T", domain=(">", 0), description="temperature of the wagon")
    S = b.coordinate("S", "T", description="entropy of the wagon")
    U = b.coordinate("U", "T", description="internal energy of the wagon")
    m = b.parameter("m", 1, (">", 0), "mass of the wagon")
    mu = b.parameter("mu", 0.5, (">", 0), "friction coefficient between axles and chassis")
    nu = b.parameter("nu", 2, (">", 0), "heat capacity of the wagon (U = nu T)")
    T0 = b.parameter("T0", 1, (">", 0), "reference temperature of the entropy")
    S0 = b.parameter("S0", 0, description="entropy at the reference temperature T0")
    xd, xdd = b.der(x), b.der(x, 2)
    b.lagrangian(m * xd**2 / 2 - U)
    b.kinematic(U, nu * T, label="internal_energy")
    b.kinematic(S, S0 + nu * sp.log(T / T0), label="entropy")
    b.kinematic(m * xdd * xd + b.der(U), 0, label="energy")
    b.variational(b.delta(U), nu * b.delta(T), label="internal_energy_var")
    b.variational(b.delta(S), nu * b.delta(T) / T, label="entropy_var")
    b.variational(mu * xd * b.delta(x), b.delta(U), label="friction_work")
    b.initial("x", 0)
    b.initial("x'", 1)
    b.initial("T", 1)
    b.output("energy", m * xd**2 / 2 + U, "total energy E = E_mec + U, eq. (E)")
    b.output("entropy", S, "total entropy")
    b.output("mechanical_energy", m * xd**2 / 2, "E_mec (kinetic energy only, Remark ExtForce)")
    b.output("friction_power", mu * xd**2, "power dissipated by the friction force")
    return b.build()


def piston_dissipative_by_api() -> SOCS:
    b = SOCSBuilder("piston_dissipative",
                    "dissipative vertical piston: friction and gas-container heat conduction "
                    "(paper Sec. 2.3, 3.3.4)")
    pos = (">", 0)
    x = b.coordinate("x", "M", pos, "height of the piston")
    P = b.coordinate("P", "T", pos, "pressure of the gas")
    T = b.coordinate("T", "T", pos, "temperature of the gas")
    V = b.coordinate("V", "T", pos, "volume of the gas")
    S = b.coordinate("S", "T", None, "entropy of the gas")
    U = b.coordinate("U", "T", None, "internal energy of the gas")
    T_c = b.coordinate("T_c", "T", pos, "temperature of the container (cylinder and piston)")
    S_c = b.coordinate("S_c", "T", None, "entropy of the container")
    U_c = b.coordinate("U_c", "T", None, "internal energy of the container")
    g = b.parameter("g", 9, pos, "acceleration of gravity")
    m = b.parameter("m", 1, pos, "mass of the piston")
    kappa = b.parameter("kappa", 0.2, pos, "conduction coefficient between gas and container")
    mu = b.parameter("mu", 0.8, pos, "friction coefficient between cylinder and piston")
    nu = b.parameter("nu", 0.5, pos, "heat capacity of the container (U_c = nu T_c)")
    N0 = b.parameter("N0", 1, pos, "number of moles of the gas (N0 R = 1 in the paper's figures)")
    R = b.parameter("R", 1, pos, "gas constant")
    alpha = b.parameter("alpha", sp.Rational(3, 2), pos,
                        "U = alpha N0 R T (3/2 for a monatomic gas)")
    A = b.parameter("A", 1, pos, "area of the horizontal section of the piston")
    a_h = b.parameter("a_h", 1, pos, "heat-exchange area per unit height, A_h = a_h x")
    T0 = b.parameter("T0", 1, pos, "reference temperature of the gas entropy")
    V0 = b.parameter("V0", 1, pos, "reference volume of the gas entropy")
    S0 = b.parameter("S0", 0, None, "gas entropy at the reference state (T0, V0)")
    T_c0 = b.parameter("T_c0", 1, pos, "reference temperature of the container entropy")
    S_c0 = b.parameter("S_c0", 0, None, "container entropy at T_c0")
    A_h = b.definition("A_h", a_h * x, "heat-exchange area (linear in x)")
    xd, xdd, d = b.der(x), b.der(x, 2), b.delta
    b.lagrangian(m * xd**2 / 2 - m * g * x - U - U_c)
    b.kinematic(P * V, N0 * R * T, label="gas_law")
    b.kinematic(U, alpha * N0 * R * T, label="internal_energy")
    b.kinematic(A * x, V, label="geometry")
    b.kinematic(S, S0 + N0 * R * sp.log(T**alpha * V / (T0**alpha * V0)), label="entropy")
    b.kinematic(U_c, nu * T_c, label="container_energy")
    b.kinematic(S_c, nu * sp.log(T_c / T_c0) + S_c0, label="container_entropy")
    b.kinematic((m * xdd + m * g) * xd + b.der(U_c), kappa * A_h * (T - T_c), label="fourier")
    b.kinematic(sp.Eq((m * xdd + m * g) * xd + b.der(U) + b.der(U_c), 0), label="energy")
    b.variational(d(P) * V + P * d(V), N0 * R * d(T), label="gas_law_var")
    b.variational(d(U), alpha * N0 * R * d(T), label="internal_energy_var")
    b.variational(A * d(x), d(V), label="geometry_var")
    b.variational(d(S), N0 * R * (d(V) / V + alpha * d(T) / T), label="entropy_var")
    b.variational(d(U_c), nu * d(T_c), label="container_energy_var")
    b.variational(d(S_c), nu * d(T_c) / T_c, label="container_entropy_var")
    b.variational(d(U), -P * d(V), label="pressure_work")
    b.variational(d(U_c), mu * xd * d(x), label="friction_work")
    for key, value in (("x", 15), ("x'", 0), ("T", 25), ("T_c", 20)):
        b.initial(key, value)
    b.output("energy", m * xd**2 / 2 + m * g * x + U + U_c,
             "total energy E = E_mec + U + U_c (conserved, eq. (ce))")
    b.output("entropy", S + S_c, "total entropy S + S_c (Figure G4, red)")
    b.output("entropy_gas", S, "entropy of the gas (Figure G4, blue)")
    b.output("entropy_container", S_c, "entropy of the container (Figure G4, yellow)")
    b.output("mechanical_energy", m * xd**2 / 2 + m * g * x, "E_mec")
    b.output("heat_flow", kappa * A_h * (T - T_c),
             "heat per unit time from the gas to the container (eq. (Fl))")
    return b.build()


def _field_diff(a: SOCS, b: SOCS) -> list[str]:
    return [f.name for f in dataclasses.fields(SOCS)
            if f.compare and getattr(a, f.name) != getattr(b, f.name)]


@pytest.mark.parametrize("name, build", [("wagon_isolated", wagon_isolated_by_api),
                                         ("piston_dissipative", piston_dissipative_by_api)])
def test_python_api_builds_the_same_model_as_the_text(name, build):
    text_model = load(name)
    api_model = build()
    assert _field_diff(text_model, api_model) == []
    assert api_model == text_model
    assert hash(api_model) == hash(text_model)


def test_equality_of_models_is_not_vacuous():
    ref = load("wagon_isolated")
    # another friction coefficient, label or description: another model
    other_mu = dataclasses.replace(ref, parameters=tuple(
        dataclasses.replace(p, default=sp.Rational(1, 3)) if p.name == "mu" else p
        for p in ref.parameters))
    other_label = dataclasses.replace(ref, kinematic=(
        dataclasses.replace(ref.kinematic[0], label="renamed"),) + ref.kinematic[1:])
    other_desc = dataclasses.replace(ref, description="another description")
    for other in (other_mu, other_label, other_desc):
        assert other != ref
    assert wagon_isolated_by_api() != load("wagon_bath")


def test_python_api_checks_like_the_text_route():
    b = SOCSBuilder("demo")
    x = b.coordinate("x")
    U = b.coordinate("U", "T")
    b.coordinate("log")                                          # shadows a function
    b.lagrangian(b.der(x) ** 2 / 2 + b.delta(U))                 # variation in L
    b.kinematic(b.der(x, 3), 0, label="jerk")                    # third derivative
    b.variational(b.delta(x) * b.delta(U), 0, label="nonlinear")  # not linear in δq
    b.variational(b.der(x, 2) * b.delta(x), 0, label="accel")    # acceleration in C_V
    with pytest.raises(CompileError) as info:
        b.build()
    text = info.value.render()
    for fragment in ("shadows the built-in function 'log'", "variation in the Lagrangian",
                     "at most second derivatives", "not linear in the variations",
                     "acceleration in variational constraint accel"):
        assert fragment in text


def test_python_api_rejects_a_name_declared_twice():
    b = SOCSBuilder("demo")
    x = b.coordinate("x")
    b.parameter("x", 1)
    b.lagrangian(b.der(x) ** 2)
    with pytest.raises(CompileError, match="declared twice"):
        b.build()


def test_python_api_rejects_strings_instead_of_expressions(tmp_path, monkeypatch):
    """The API never sympifies strings: a string is a TypeError, not code that runs."""
    monkeypatch.chdir(tmp_path)
    b = SOCSBuilder("demo")
    b.coordinate("x")
    with pytest.raises(TypeError):
        b.lagrangian("__import__('os').system('touch MARKER')")
    with pytest.raises(TypeError):
        b.kinematic("x", "__import__('os').system('touch MARKER')")
    assert not (tmp_path / "MARKER").exists()


def test_an_api_model_runs_through_the_driver():
    comp = run(wagon_isolated_by_api(), until="variational")
    assert comp.ok
    assert comp.variational.rank == 3
