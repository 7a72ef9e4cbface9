"""Thermodynamic form and checks (issue 5): the triple built from subsystems,
forces and heat equals the hand-written one; Legendre, consistency, energy
and Second-Law checks pass on correct specs and fire on wrong copies."""

from __future__ import annotations

import importlib.util
import math
import re
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from socs_compiler.diagnostics import Source
from socs_compiler.driver import run
from socs_compiler.frontend.spec_text import spec_text
from socs_compiler.analysis.thermodynamics import NOT_PROVED, OnTrajectory, PROVED, VIOLATED, energy_rate

SPECS = Path(__file__).resolve().parent.parent / "specs"
TD = SPECS / "thermodynamic"


def compile_path(path: Path, until: str = "thermodynamics"):
    comp = run(str(path), until=until)
    assert comp.ok, "\n".join(d.render() for d in comp.diagnostics)
    return comp


def compile_text(text: str, name: str = "test.socs", until: str = "thermodynamics"):
    return run(Source(name, text), until=until)


def motion(comp) -> dict[str, sp.Expr]:
    """State name -> its time derivative in the states (the reduced ODE)."""
    eom = comp.reduction
    on = OnTrajectory(eom)
    return {str(s): on(eom.jet.total_derivative(s)) for s in eom.states}


def same_motion(a, b) -> bool:
    ma, mb = motion(a), motion(b)
    if set(ma) != set(mb):
        return False
    return all(sp.cancel(sp.together(ma[k] - mb[k])) == 0 for k in ma)


def errors(comp, severity="error"):
    return [d for d in comp.diagnostics if d.severity == severity]


# --------------------------------------------------------------------------
# hand-written and thermodynamic forms give the same equations of motion
# --------------------------------------------------------------------------
@pytest.mark.parametrize("td, hand", [
    ("wagon_isolated", "wagon_isolated"),
    ("wagon_bath", "wagon_bath"),
    ("piston_isothermal", "piston_isothermal"),
])
def test_thermodynamic_form_gives_the_hand_written_motion(td, hand):
    a = compile_path(TD / f"{td}.socs")
    b = compile_path(SPECS / f"{hand}.socs")
    assert a.model.thermo is not None and a.model.thermo.generating
    assert a.reduction.dof == b.reduction.dof
    assert same_motion(a, b)


def test_adiabatic_thermodynamic_form_is_the_papers_adiabatic_piston():
    """The paper's forms use P V^gamma = k (holonomic) or S = S0; the built one
    conserves S along trajectories, so it moves on an adiabat P V^gamma = k, with
    Newton's law m x'' = -m g + P A on it: the same motion (Sec. 2.2.1, 2.2.4)."""
    a = compile_path(TD / "piston_adiabatic.socs")
    eom = a.reduction
    on = OnTrajectory(eom)
    jet = eom.jet
    f = eom.coordinate_formulas()
    assert on(jet.symbol("S", 1)) == 0 or sp.cancel(sp.together(on(jet.symbol("S", 1)))) == 0
    p = {q.name: q.symbol for q in a.model.parameters}
    xdd = on(jet.symbol("x", 2))
    assert sp.cancel(sp.together(xdd - (-p["g"] + f["P"] * p["A"] / p["m"]))) == 0
    # P V^gamma is a first integral
    gamma = (p["alpha"] + 1) / p["alpha"]
    pv = f["P"] * f["V"] ** gamma
    rate = on(jet.total_derivative(pv))
    assert sp.simplify(rate) == 0
    assert a.reduction.dof == compile_path(SPECS / "piston_adiabatic_energy.socs").reduction.dof


def test_the_built_triple_is_the_papers_wagon():
    m = compile_path(TD / "wagon_isolated.socs", until="model").model
    hand = compile_path(SPECS / "wagon_isolated.socs", until="model").model
    assert sp.simplify(m.lagrangian - hand.lagrangian) == 0
    assert [e.label for e in m.kinematic] == ["internal_energy", "entropy_law", "energy_balance"]
    assert [e.label for e in m.variational] == ["internal_energy_var", "entropy_law_var",
                                                "work_wagon"]
    for built, written in zip(m.variational, hand.variational):
        assert sp.simplify(built.residual - written.residual) == 0 or \
            sp.simplify(built.residual + written.residual) == 0


def test_expand_prints_a_spec_with_the_same_triple_and_motion():
    comp = compile_path(TD / "piston_dissipative_bath.socs")
    text = spec_text(comp.model)
    again = compile_text(text, "expanded.socs")
    assert again.ok, "\n".join(d.render() for d in again.diagnostics)
    assert again.model.lagrangian == comp.model.lagrangian
    assert [e.residual for e in again.model.kinematic] == [e.residual for e in comp.model.kinematic]
    assert [e.residual for e in again.model.variational] == \
        [e.residual for e in comp.model.variational]
    assert same_motion(again, comp)


def test_fundamental_equation_gives_the_state_equations():
    m = compile_path(SPECS / "piston_dissipative_physical.socs", until="model").model
    eqs = {e.label: e for e in m.kinematic}
    T_c, S_c = (sp.Symbol(n, **a) for n, a in (("T_c", {"real": True, "positive": True}),
                                              ("S_c", {"real": True})))
    t = eqs["container_temperature"]
    assert str(t.lhs) == "T_c"
    nu = next(p.symbol for p in m.parameters if p.name == "nu")
    assert sp.simplify(t.rhs - sp.diff(eqs["container_fundamental"].rhs,
                                       next(s for s in t.rhs.free_symbols if str(s) == "S_c"))) == 0
    assert nu in t.rhs.free_symbols and T_c is not None and S_c is not None


# --------------------------------------------------------------------------
# checks on correct specs
# --------------------------------------------------------------------------
@pytest.mark.parametrize("path, verdict", [
    (TD / "wagon_isolated.socs", PROVED),
    (TD / "wagon_bath.socs", PROVED),
    (TD / "piston_adiabatic.socs", PROVED),
    (TD / "piston_isothermal.socs", PROVED),
    (SPECS / "piston_dissipative_physical.socs", PROVED),
    (TD / "piston_dissipative_bath.socs", PROVED),
    (SPECS / "piston_two_gases.socs", PROVED),
    (SPECS / "heat_conduction_two_bodies.socs", PROVED),
], ids=lambda v: v.stem if isinstance(v, Path) else v)
def test_checks_pass_on_correct_specs(path, verdict):
    comp = compile_path(path)
    r = comp.thermodynamics
    assert r.energy_balance_ok is True
    assert r.legendre and all(c.dimension_ok and c.theta_vanishes for c in r.legendre)
    assert r.second_law.verdict == verdict
    assert not [d for d in comp.diagnostics if "Second Law" in d.message]
    assert not r.first_law_failures
    assert not [d for d in comp.diagnostics if "first law" in d.message]


def test_second_law_terms_of_the_physical_piston():
    r = compile_path(SPECS / "piston_dissipative_physical.socs").thermodynamics
    shown = sorted(sp.sstr(t) for t in r.second_law.terms)
    assert shown == ["a_h*kappa*x*(T - T_c)**2/(T*T_c)", "mu*x'**2/T_c"]


def test_the_papers_dissipative_piston_violates_the_second_law():
    comp = run(str(TD / "piston_dissipative_paper.socs"), until="thermodynamics")
    r = comp.thermodynamics
    assert r.energy_balance_ok is True             # E is conserved, eq. (ce)
    assert r.second_law.verdict == VIOLATED
    warn = [d for d in comp.diagnostics if "Second Law" in d.message]
    assert len(warn) == 1 and warn[0].severity == "warning"
    assert "is negative at" in warn[0].message
    # with the forces of its C_V annotated, the cause is named: the gas's U' lacks
    # the work -P A x', which the container's U_c' carries instead
    failed = {name: sp.cancel(sp.together(rate - expected))
              for name, rate, expected in r.first_law_failures}
    assert set(failed) == {"gas", "container"}
    f = comp.reduction.coordinate_formulas()
    A = next(p.symbol for p in comp.model.parameters if p.name == "A")
    xd = comp.reduction.jet.symbol("x", 1)
    assert sp.cancel(failed["gas"] - f["P"] * A * xd) == 0
    assert sp.cancel(failed["container"] + f["P"] * A * xd) == 0
    lines = [d for d in comp.diagnostics if "first law of subsystem" in d.message]
    assert [d.severity for d in lines] == ["warning", "warning"]
    # the witness really has sigma < 0
    eom = comp.reduction
    sigma_states = r.second_law.sigma
    assert sigma_states.free_symbols
    # the extra term is N0 R (x'/x)(1 - T/T_c): sigma of the paper minus that of the
    # physical model
    phys = compile_path(SPECS / "piston_dissipative_physical.socs").thermodynamics.second_law.sigma
    syms = {str(s): s for s in sigma_states.free_symbols | phys.free_symbols}
    extra = syms["N0"] * syms["R"] * syms["x'"] / syms["x"] * (1 - syms["T"] / syms["T_c"])
    diff = sp.cancel(sp.together(sigma_states - phys.xreplace(
        {s: syms.get(str(s), s) for s in phys.free_symbols}) - extra))
    assert diff == 0, diff
    assert eom is not None


# --------------------------------------------------------------------------
# checks on deliberately wrong copies
# --------------------------------------------------------------------------
def edited(path: Path, old: str, new: str) -> str:
    text = path.read_text(encoding="utf-8")
    assert old in text, old
    return text.replace(old, new, 1)


def test_flipped_sign_in_a_linearised_state_equation_is_an_error_naming_both_lines():
    # the paper's eq. (cv) prints the gas entropy linearisation with -alpha
    text = edited(SPECS / "piston_dissipative.socs",
                  "entropy_var:           δS = N0*R*(δV/V + alpha*δT/T)",
                  "entropy_var:           δS = N0*R*(δV/V - alpha*δT/T)")
    comp = compile_text(text, "flipped.socs")
    errs = errors(comp)
    assert len(errs) == 1
    e = errs[0]
    assert "entropy_var is not the linearisation of the state equation entropy" in e.message
    line = text.split("\n").index(next(l for l in text.split("\n") if "entropy_var:" in l)) + 1
    assert e.location.line == line
    ke_line = text.split("\n").index(next(l for l in text.split("\n")
                                          if l.strip().startswith("entropy:"))) + 1
    assert any(n[1] is not None and n[1].line == ke_line for n in e.notes)


def test_state_equations_that_are_not_legendre_are_an_error():
    text = edited(TD / "wagon_isolated.socs", "entropy_law:     S = S0 + nu*log(T/T0)",
                  "entropy_law:     S = S0 + 2*nu*log(T/T0)")
    comp = compile_text(text, "not_legendre.socs")
    errs = errors(comp)
    assert len(errs) == 1 and "not a Legendre submanifold" in errs[0].message
    assert "subsystem wagon" in errs[0].message
    assert errs[0].location.line == text.split("\n").index("subsystem wagon:") + 1


def test_too_few_state_equations_is_a_dimension_error():
    text = edited(TD / "wagon_isolated.socs", "    entropy_law:     S = S0 + nu*log(T/T0)\n", "")
    comp = compile_text(text, "few.socs")
    msgs = [d.message for d in errors(comp)]
    assert any("do not define a submanifold of dimension 1" in m for m in msgs), msgs


ANNOTATED_BATH_WAGON = """\
system wagon_forgot_heat "wagon in a bath whose energy balance forgets the heat"
coordinates M:
    x
parameters:
    m > 0 = 1
    mu > 0 = 0.5
    nu > 0 = 2
    kappa > 0 = 0.3
    T_b > 0 = 2
subsystem wagon:
    temperature: T > 0
    entropy: S
    energy: U
    internal_energy: U = nu*T
    entropy_law: S = nu*log(T)
lagrangian:
    L = m*x'^2/2 - U
heat:
    bath -> wagon = kappa*(T_b - T)
kinematic:
    energy: m*x''*x' + U' = 0
variational:
    δU = nu*δT
    δS = nu*δT/T
    mu*x'*δx = δU
"""


def test_energy_balance_missing_a_term_is_an_error():
    comp = compile_text(ANNOTATED_BATH_WAGON, "forgot.socs")
    errs = errors(comp)
    assert len(errs) == 1 and "energy balance (ECP, eq. cke) fails" in errs[0].message
    assert "kappa" in errs[0].message
    fixed = compile_text(ANNOTATED_BATH_WAGON.replace("m*x''*x' + U' = 0",
                                                      "m*x''*x' + U' = kappa*(T_b - T)"))
    assert fixed.ok and fixed.thermodynamics.energy_balance_ok


def test_heat_from_cold_to_hot_violates_the_second_law():
    text = edited(SPECS / "heat_conduction_two_bodies.socs",
                  "fourier: body_1 -> body_2 = kappa*(T_1 - T_2)",
                  "fourier: body_1 -> body_2 = kappa*(T_2 - T_1)")
    comp = compile_text(text, "backwards.socs")
    assert comp.thermodynamics.second_law.verdict == VIOLATED
    warn = [d for d in comp.diagnostics if "Second Law" in d.message]
    assert warn and "negative at" in warn[0].message


def test_backwards_fourier_law_in_the_piston_is_flagged():
    text = edited(SPECS / "piston_dissipative_physical.socs",
                  "fourier: gas -> container = kappa*A_h*(T - T_c)",
                  "fourier: gas -> container = kappa*A_h*(T_c - T)")
    comp = compile_text(text, "backwards_piston.socs")
    assert comp.thermodynamics.second_law.verdict in (VIOLATED, NOT_PROVED)
    assert comp.thermodynamics.second_law.verdict != PROVED


# --------------------------------------------------------------------------
# diagnostics of the thermodynamic sections
# --------------------------------------------------------------------------
@pytest.mark.parametrize("old, new, message", [
    ("friction: wagon -> x = -mu*x'", "friction: wagn -> x = -mu*x'",
     "unknown subsystem 'wagn': a force is paid by a subsystem's energy; did you mean 'wagon'?"),
    ("friction: wagon -> x = -mu*x'", "friction: wagon -> T = -mu*x'",
     "'T' is not a mechanical coordinate"),
    ("friction: wagon -> x = -mu*x'", "friction: wagon -> x = -mu*x''",
     "x'' is not allowed in a force"),
    ("    internal_energy: U = nu*T", "    internal_energy: U' = nu*T",
     "U' is not allowed in a state equation"),
    ("    energy: U           \"internal energy of the wagon\"\n", "",
     "subsystem wagon needs its energy coordinate"),
    ("L_mec = m*x'^2/2", "L_mech = m*x'^2/2", "expected 'L = expression'"),
    ("    entropy: S          \"entropy of the wagon\"",
     "    entropy: S = 1",
     "'entropy:' declares the subsystem's entropy coordinate"),
])
def test_thermodynamic_section_diagnostics(old, new, message):
    text = edited(TD / "wagon_isolated.socs", old, new)
    comp = compile_text(text, "bad.socs", until="model")
    msgs = [d.render() for d in errors(comp)]
    assert any(message in m for m in msgs), msgs
    assert all(re.match(r"bad\.socs:\d+:\d+: error: ", m) for m in msgs), msgs


def test_arrow_outside_heat_and_forces_is_an_error():
    text = edited(TD / "wagon_isolated.socs", "    x = 0\n", "    x -> y = 0\n")
    comp = compile_text(text, "arrow.socs", until="model")
    assert any("'->' belongs to the heat and forces sections" in d.message for d in errors(comp))


# --------------------------------------------------------------------------
# sigma is a generated output; closed form of the two bodies
# --------------------------------------------------------------------------
def _numpy_module(comp, tmp_path):
    gen = comp.generated
    path = tmp_path / f"{gen.name}.py"
    path.write_text(gen.text(f"{gen.name}.py"), encoding="utf-8")
    spec = importlib.util.spec_from_file_location(gen.name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_two_bodies_closed_form_and_entropy_production_output(tmp_path):
    from scipy.integrate import solve_ivp
    comp = compile_path(SPECS / "heat_conduction_two_bodies.socs", until="emit")
    mod = _numpy_module(comp, tmp_path)
    C1, C2, kappa = 1.0, 2.0, 0.5
    y0 = np.array(mod.INITIAL_STATE, dtype=float)
    names = list(mod.STATE_NAMES)
    assert names == ["U_1", "U_2"]
    sol = solve_ivp(lambda t, y: mod.rhs(t, y), (0, 4), y0, method="Radau",
                    jac=lambda t, y: mod.jac(t, y), rtol=1e-11, atol=1e-12, dense_output=True)
    for t in (0.5, 1.0, 4.0):
        y = sol.sol(t)
        T1, T2 = y[0] / C1, y[1] / C2
        assert math.isclose(T1 - T2, 2.0 * math.exp(-kappa * (1 / C1 + 1 / C2) * t), rel_tol=1e-8)
        assert math.isclose(y[0] + y[1], y0[0] + y0[1], rel_tol=1e-10)
        out = dict(zip(mod.OUTPUT_NAMES, mod.outputs(t, y)))
        assert math.isclose(out["entropy_production"], kappa * (T1 - T2) ** 2 / (T1 * T2),
                            rel_tol=1e-9)


def test_annotated_paper_piston_has_the_hand_written_motion():
    a = compile_path(TD / "piston_dissipative_paper.socs")
    b = compile_path(SPECS / "piston_dissipative.socs")
    assert a.model.thermo is not None and not a.model.thermo.generating
    assert same_motion(a, b)


def test_physical_piston_differs_from_the_papers_by_the_gas_work_only():
    """Newton's law is the same; the gas loses P A x', the container does not."""
    a = compile_path(SPECS / "piston_dissipative_physical.socs")
    b = compile_path(TD / "piston_dissipative_paper.socs")
    ma, mb = motion(a), motion(b)
    assert sp.cancel(sp.together(ma["x'"] - mb["x'"])) == 0
    fa = a.reduction.coordinate_formulas()
    A = next(p.symbol for p in a.model.parameters if p.name == "A")
    xd = a.reduction.jet.symbol("x", 1)
    # the paper's state has U_c where the fundamental-equation container has S_c
    Uc = next(s for s in mb["U"].free_symbols if str(s) == "U_c")
    diff = ma["U"] - mb["U"].xreplace({Uc: fa["U_c"]}) + fa["P"] * A * xd
    assert sp.simplify(diff) == 0


def test_on_trajectory_uses_the_closed_forms_of_the_highest_derivatives():
    """U_1' of two conducting bodies is the heat flow as derived by hand (block_solve
    closed forms, one term per heat path), and the energy rate of a chain cancels on
    expansion to exactly 0."""
    comp = run(str(SPECS / "heat_conduction_two_bodies.socs"), until="reduction")
    eom = comp.reduction
    on = OnTrajectory(eom)
    s = {str(v): v for v in eom.states}
    p = {q.name: q.symbol for q in eom.socs.parameters}
    (u1d,) = [z for z in eom.highest if str(z) == "U_1'"]
    assert on.z[u1d] == sp.expand(p["kappa"] * (s["U_2"] / p["C_2"] - s["U_1"] / p["C_1"]))
    import sys
    sys.path.insert(0, str(SPECS.parent / "benchmarks"))
    import chain
    comp = run(Source("chain_6.socs", chain.chain_spec(6)), until="thermodynamics")
    assert comp.ok and energy_rate(comp.reduction) == 0


def test_the_sign_samples_find_negative_values_only_where_the_assumptions_allow_them():
    """negative_at_a_sample, which lets the Second-Law prover skip what cannot be proved:
    never True for an expression that is >= 0 under its symbols' assumptions (rational
    ones exactly, logs within rounding), True for ones that are negative somewhere."""
    from socs_compiler.symbolic.algebra import negative_at_a_sample
    T, V = sp.symbols("T V", positive=True)
    x = sp.Symbol("x", real=True)
    n = sp.Symbol("n", integer=True, negative=True)
    y = sp.Symbol("y")
    for nonnegative in ((T - V) ** 2 / (T * V), x ** 2 + T, sp.log(T ** 2) - 2 * sp.log(T),
                        sp.exp(x) - 1 - x, -n, T * (x - 1) ** 2, sp.Integer(0)):
        assert not negative_at_a_sample(nonnegative), nonnegative
    for somewhere_negative in (T - 1, sp.log(T), x * y, -x ** 2 - 1, (T - V) / V, n):
        assert negative_at_a_sample(somewhere_negative), somewhere_negative
    # a huge power is not evaluated (a million digits at a rational point): no answer
    assert not negative_at_a_sample(-T ** 1000000)
    # the same answer for every run (seeded)
    assert negative_at_a_sample(T - V, seed=3) == negative_at_a_sample(T - V, seed=3)
