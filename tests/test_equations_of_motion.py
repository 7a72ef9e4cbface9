"""Equations of motion of every paper system, checked against the paper's closed forms.

Each check is symbolic: the difference between the paper's equation and the
compiler's vanishes after the constraints are substituted (the algebraic
coordinates by their formulas, the highest derivatives by A^{-1} b).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import sympy as sp

from socs_compiler.diagnostics import Source
from socs_compiler.driver import run

from conftest import reduced

SPECS = Path(__file__).resolve().parent.parent / "specs"


def compile_spec(name: str):
    comp = reduced(name)
    assert comp.reduction is not None, "\n".join(d.render() for d in comp.diagnostics)
    return comp


def compile_text(text: str, path: str = "test.socs"):
    return run(Source(path, text))


class Trajectory:
    """Substitutes everything the equations of motion know into an expression."""

    def __init__(self, comp):
        self.eom = eom = comp.reduction
        self.jet = jet = eom.jet
        self.params = {p.name: p.symbol for p in comp.model.parameters}
        z = eom.z_explicit if eom.z_explicit is not None else sp.Matrix(eom.A).LUsolve(sp.Matrix(eom.b))
        self.z = {zj: sp.together(v) for zj, v in zip(eom.highest, z)}
        self.table = {}
        for a in eom.algebraic:
            cur = a.expr
            for k in range(3):
                self.table[jet.symbol(a.name, k)] = cur
                cur = self.reduce(jet.total_derivative(cur))

    def reduce(self, expr):
        """Replace highest derivatives by their values (iterated for composites)."""
        for _ in range(3):
            expr = expr.xreplace(self.z)
        return expr

    def __getattr__(self, name):
        raise AttributeError(name)

    def sym(self, name, order=0):
        return self.jet.symbol(name, order)

    def p(self, name):
        return self.params[name]

    def value(self, expr):
        expr = expr.xreplace(self.table)
        return self.reduce(expr)

    def vanishes(self, expr, extra=None) -> bool:
        v = self.value(expr)
        if extra:
            v = v.xreplace(extra)
            v = self.reduce(v)
        v = sp.simplify(sp.together(sp.expand_log(v, force=True)))
        return v == 0


# ---------------------------------------------------------------------------
# wagon (paper Sec. 2.1, 3.2)
# ---------------------------------------------------------------------------
def test_wagon_isolated_newton_and_heating():
    tr = Trajectory(compile_spec("wagon_isolated"))
    x1, x2, T1 = tr.sym("x", 1), tr.sym("x", 2), tr.sym("T", 1)
    m, mu, nu = tr.p("m"), tr.p("mu"), tr.p("nu")
    assert tr.vanishes(m * x2 + mu * x1)                 # eq. (AH:Newq)
    assert tr.vanishes(nu * T1 - mu * x1 ** 2)           # eq. (cec): nu T' = mu x'^2
    assert tr.eom.dof == 3


def test_wagon_projection_is_fraction_free_and_regular_at_rest():
    comp = compile_spec("wagon_isolated")
    var = comp.variational
    for entry in var.null_space:
        assert sp.fraction(sp.together(entry))[1] == 1, "denominator in the null-space basis"
    (proj,) = var.projected
    x1, x2 = comp.model.jet.symbol("x", 1), comp.model.jet.symbol("x", 2)
    m, mu = (p.symbol for p in comp.model.parameters[:2])
    # equivalent to m x'' + mu x' = 0, and still so at x' = 0
    assert sp.simplify(proj.residual - (m * x2 + mu * x1)) == 0
    assert proj.residual.subs(x1, 0) == m * x2


def test_wagon_bath_fourier():
    tr = Trajectory(compile_spec("wagon_bath"))
    x1, T, T1 = tr.sym("x", 1), tr.sym("T"), tr.sym("T", 1)
    mu, nu, kappa, Tb = tr.p("mu"), tr.p("nu"), tr.p("kappa"), tr.p("T_b")
    # eq. (nce): nu T' = mu x'^2 - kappa (T - T_b)
    assert tr.vanishes(nu * T1 - mu * x1 ** 2 + kappa * (T - Tb))


def test_wagon_without_heat_law_is_under_determined():
    comp = run(str(SPECS / "wagon_bath_no_fourier.socs"))
    assert comp.structure.verdict == "under-determined"
    assert set(comp.structure.free_unknowns) == {"T", "S", "U"}
    (err,) = [d for d in comp.diagnostics if d.severity == "error"]
    text = err.render()
    assert "under-determined" in text and "T, S, U" in text and "eq. cond" in text
    assert comp.reduction is None


# ---------------------------------------------------------------------------
# vertical piston (Sec. 2.2, 3.3)
# ---------------------------------------------------------------------------
def _adiabatic_newton(tr, x):
    m, g, k, A, alpha = (tr.p(n) for n in ("m", "g", "k", "A", "alpha"))
    gamma = (alpha + 1) / alpha
    return m * tr.sym("x", 2) + m * g - k * A / (A * x) ** gamma     # eq. (Ec:EA Newton)


def test_piston_adiabatic_holonomic():
    tr = Trajectory(compile_spec("piston_adiabatic"))
    assert tr.vanishes(_adiabatic_newton(tr, tr.sym("x")))
    assert tr.eom.dof == 2
    assert [str(s) for s in tr.eom.states] == ["x", "x'"]


def test_piston_adiabatic_energy_form_same_motion_modulo_constant():
    tr = Trajectory(compile_spec("piston_adiabatic_energy"))
    assert tr.eom.dof == 3
    A = tr.p("A")
    # V - A x is constant along the motion (its derivative vanishes) ...
    assert tr.vanishes(tr.sym("V", 1) - A * tr.sym("x", 1))
    # ... and with the constant fixed to 0 (V = A x) the motion is the holonomic one
    assert tr.vanishes(_adiabatic_newton(tr, tr.sym("x")), extra={tr.sym("V"): A * tr.sym("x")})


def test_piston_isothermal_removable_factor():
    comp = compile_spec("piston_isothermal")
    tr = Trajectory(comp)
    m, g, N0, R, T0 = (tr.p(n) for n in ("m", "g", "N0", "R", "T0"))
    x = tr.sym("x")
    # eq. (nei), regular at rest: m x'' = -m g + N0 R T0 / x
    assert tr.vanishes(m * tr.sym("x", 2) + m * g - N0 * R * T0 / x)
    assert comp.variational.null_space.shape[1] == 0          # every variation vanishes
    (removed,) = comp.reduction.removed_factors
    assert removed.factor == tr.sym("x", 1) and removed.equation == "energy"
    assert any(d.severity == "note" and "x'" in d.message and "energy" in d.message
               for d in comp.diagnostics)
    assert comp.reduction.dof == 2 and comp.structure.dof == 2
    assert tr.sym("x", 1) in comp.structure.singular_locus
    # eq. (rei): S - S0 = N0 R ln(x / x0) up to the constant, i.e. S' = N0 R x'/x
    assert tr.vanishes(tr.sym("S", 1) - N0 * R * tr.sym("x", 1) / x)


def test_piston_isothermal_helmholtz_same_motion():
    tr = Trajectory(compile_spec("piston_isothermal_helmholtz"))
    m, g, N0, R, T0 = (tr.p(n) for n in ("m", "g", "N0", "R", "T0"))
    assert tr.vanishes(m * tr.sym("x", 2) + m * g - N0 * R * T0 / tr.sym("x"))
    assert tr.eom.dof == 2


# ---------------------------------------------------------------------------
# dissipative piston (Sec. 2.3, 3.3.4) and in a bath (Sec. 3.4)
# ---------------------------------------------------------------------------
def test_piston_dissipative_paper_equations():
    tr = Trajectory(compile_spec("piston_dissipative"))
    m, g, mu, N0, R, alpha, nu, kappa, a_h = (
        tr.p(n) for n in ("m", "g", "mu", "N0", "R", "alpha", "nu", "kappa", "a_h"))
    x, x1, x2 = tr.sym("x"), tr.sym("x", 1), tr.sym("x", 2)
    T, T1, Tc, Tc1 = tr.sym("T"), tr.sym("T", 1), tr.sym("T_c"), tr.sym("T_c", 1)
    assert tr.vanishes(m * x2 + m * g - N0 * R * T / x + mu * x1)                  # eq. (enm)
    assert tr.vanishes((m * x2 + m * g) * x1 + alpha * N0 * R * T1 + nu * Tc1)      # eq. (ce)
    assert tr.vanishes(T1 - kappa * a_h * x / (alpha * N0 * R) * (Tc - T))          # eq. (Ec:ECF2)
    assert tr.eom.dof == 4


def test_piston_dissipative_bath_section_3_4():
    tr = Trajectory(compile_spec("piston_dissipative_bath"))
    m, g, mu, A = (tr.p(n) for n in ("m", "g", "mu", "A"))
    ke, Ae, ki, ai, Tb, nu = (tr.p(n) for n in ("kappa_e", "A_e", "kappa_i", "a_i", "T_b", "nu"))
    x, x1, x2 = tr.sym("x"), tr.sym("x", 1), tr.sym("x", 2)
    P, T, Tc = tr.sym("P"), tr.sym("T"), tr.sym("T_c")
    U1, Uc1 = tr.sym("U", 1), tr.sym("U_c", 1)
    assert tr.vanishes(m * x2 + m * g - P * A + mu * x1)                 # Newton, C_F of Sec. 3.4
    assert tr.vanishes(U1 + ki * ai * x * (T - Tc))                      # Fourier gas-container
    assert tr.vanishes(m * x2 * x1 + m * g * x1 + U1 + Uc1 - ke * Ae * (Tb - Tc))   # ECP
    assert tr.eom.dof == 4


# ---------------------------------------------------------------------------
# holonomic and nonholonomic systems as SOCS
# ---------------------------------------------------------------------------
def test_pendulum_textbook():
    tr = Trajectory(compile_spec("pendulum_cartesian"))
    x, y, x1, y1 = tr.sym("x"), tr.sym("y"), tr.sym("x", 1), tr.sym("y", 1)
    g, l = tr.p("g"), tr.p("l")
    lam = (x1 ** 2 + y1 ** 2 - g * y) / l ** 2          # multiplier of the textbook DAE
    on_circle = {x: sp.sqrt(l ** 2 - y ** 2)}
    assert tr.vanishes(tr.sym("x", 2) + lam * x, extra=on_circle)
    assert tr.vanishes(tr.sym("y", 2) + lam * y + g, extra=on_circle)
    assert tr.eom.dof == 2
    assert [inv.label for inv in tr.eom.invariants] == ["rod", "rod'"]
    assert tr.eom.pryce.c == (0, 2)


def test_knife_edge_textbook():
    tr = Trajectory(compile_spec("knife_edge"))
    x1, y1, th = tr.sym("x", 1), tr.sym("y", 1), tr.sym("theta")
    assert tr.vanishes(tr.sym("theta", 2))
    speed = x1 * sp.cos(th) + y1 * sp.sin(th)
    on_distribution = {y1: x1 * sp.tan(th)}                   # x' sin θ = y' cos θ
    assert tr.vanishes(tr.jet.total_derivative(speed), extra=on_distribution)   # v' = 0
    assert tr.vanishes(tr.jet.total_derivative(x1 * sp.sin(th) - y1 * sp.cos(th)))
    assert tr.eom.dof == 5
    assert not tr.eom.singular_locus                          # sin^2 + cos^2 is not a locus


@pytest.mark.parametrize("name", sorted(p.stem for p in SPECS.glob("*.socs")
                                        if p.stem != "wagon_bath_no_fourier"))
def test_every_determined_spec_reduces(name):
    comp = compile_spec(name)
    assert comp.structure.determined
    eom = comp.reduction
    assert eom.A.shape == (len(eom.highest), len(eom.highest))
    assert eom.dof == comp.structure.dof


# ---------------------------------------------------------------------------
# verdicts on small hand-made systems
# ---------------------------------------------------------------------------
PENDULUM_BOTH = """system pendulum_both "the tangency written too"
coordinates M:
    x
    y
parameters:
    m > 0 = 1
    g > 0 = 9.81
    l > 0 = 1
lagrangian:
    L = m*(x'^2 + y'^2)/2 - m*g*y
kinematic:
    rod: x^2 + y^2 = l^2
    tangency: x*x' + y*y' = 0
variational:
    x*δx + y*δy = 0
"""


def test_over_determined_names_equations():
    comp = compile_text(PENDULUM_BOTH)
    assert comp.structure.verdict == "over-determined"
    (err,) = [d for d in comp.diagnostics if d.severity == "error"]
    assert "over-determined" in err.message
    assert "rod" in err.message or "tangency" in err.message


SINGULAR = """system singular "two equations in x only"
coordinates M:
    x
    y
parameters:
    m > 0 = 1
lagrangian:
    L = m*x'^2/2 + m*y'^2/2
kinematic:
    a: x = 1
    b: x^2 = 1
variational:
    δx = 0
    δy = 0
"""


def test_structurally_singular_is_diagnosed():
    comp = compile_text(SINGULAR)
    assert comp.structure.verdict in ("structurally singular", "over-determined")
    assert any("y" in d.message and d.severity == "error" for d in comp.diagnostics)


def test_rank_drop_reported():
    text = """system drop "rank of C_V drops at x' = 0"
coordinates M:
    x
    y
parameters:
    m > 0 = 1
lagrangian:
    L = m*x'^2/2 + m*y'^2/2
kinematic:
    c: x' = y'
variational:
    x'*δx = 0
"""
    comp = compile_text(text)
    assert comp.variational.rank == 1
    assert comp.variational.rank_drop == (comp.model.jet.symbol("x", 1),)
