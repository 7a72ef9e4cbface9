"""docs/paper-reproduction.md: the paper's systems, the compiler's equations beside the paper's.

    python tools/paper_reproduction.py [--output FILE] [--check]

For every system of the paper (*Finite dimensional thermo-mechanical systems
and second order constrained systems*, Cendra, Grillo and Palacios Amaya) and
every other spec of ``specs/`` and ``specs/thermodynamic/`` the page sets

- the paper's section and equation labels;
- the equations of motion the compiler derives (``driver.run``), as text and
  LaTeX, and the structural verdict with the degrees of freedom;
- the paper's own equations, transcribed by hand in :data:`SYSTEMS` below with
  their labels, each checked symbolically on the compiler's trajectories
  (the algebraic coordinates and the highest derivatives substituted, as in
  ``thermodynamics.OnTrajectory``): *holds* or *does not hold*, with what is
  left over;
- the thermodynamic verdicts (energy balance, Legendre, first law per
  subsystem, Second Law with the entropy production sigma);
- the figures of Sec. 2.3 and the numbers behind them;
- every discrepancy found in the paper (:data:`DISCREPANCIES`), where it is,
  what the compiler uses instead, and the evidence, computed here.

The output depends only on the specs and the compiler: no timings, no
absolute paths, floats rounded, so it is byte-identical across runs and hash
seeds.  ``--check`` exits 1 when the file differs from what would be written
(``tests/test_hash_seed.py`` compares the page :func:`build` gives under another
hash seed with the file).  Each transcription carries what the paper's
reader should find (``holds``); a result that differs from it is reported on
standard error and by :func:`build` (``Reproduction.surprises``).
"""

from __future__ import annotations

import argparse
import functools
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import sympy as sp

from socs_compiler.symbolic.algebra import tidy
from socs_compiler.diagnostics import Source
from socs_compiler.driver import Compilation, run
from socs_compiler.symbolic.jet import TIME
from socs_compiler.analysis.thermodynamics import (OnTrajectory, energy_rate, in_domain_coordinates, is_identically_zero,
                                                   readable_form, second_law_of)

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_OUTPUT = ROOT / "docs" / "paper-reproduction.md"
COMMAND = "python tools/paper_reproduction.py"
PAPER = ("*Finite dimensional thermo-mechanical systems and second order constraints*, "
         "H. Cendra, S. Grillo and M. Palacios Amaya")
SECOND_LAW_OUTPUTS = ("sigma", "entropy_production", "second_law_margin")


# ---------------------------------------------------------------------------
# the transcriptions
# ---------------------------------------------------------------------------
class Names:
    """The spec's symbols for the transcriptions: ``s("x", 2)`` is x'', ``s("mu")`` a parameter."""

    def __init__(self, comp: Compilation):
        socs = comp.model
        self.jet = socs.jet
        self.coordinates = {c.name for c in socs.coordinates}
        self.parameters = {p.name: p.symbol for p in socs.parameters}

    def __call__(self, name: str, order: int = 0) -> sp.Expr:
        if name in self.coordinates:
            return self.jet.symbol(name, order)
        if order == 0 and name in self.parameters:
            return self.parameters[name]
        raise KeyError(f"{name!r} is neither a coordinate nor a parameter of the spec")


# constants of integration of the paper's closed-form solutions (not spec symbols)
X0, V0_DOT, T_INIT = sp.Symbol("x_0", real=True), sp.Symbol("v_0", real=True), sp.Symbol("T_0", positive=True)


@dataclass(frozen=True)
class PaperEquation:
    """One equation of the paper (or of a spec's header), as the paper writes it.

    ``check(s)`` builds it in the spec's symbols; what is built depends on ``kind``:

    - ``"residual"``: an expression (or a tuple) lhs - rhs that must vanish on
      the compiler's trajectories;
    - ``"conserved"``: a quantity whose time derivative must vanish there;
    - ``"projected"``: lhs - rhs, proportional to a projected
      Lagrange-d'Alembert equation (for a spec without equations of motion);
    - ``"solution"``: {coordinate: function of t} for every differential
      unknown, which must solve the compiler's equations of motion;
    - ``"equilibrium"``: {state symbol: value}, where every highest derivative
      must vanish;
    - ``"sigma"``: the entropy production, which must equal the compiler's.
    """

    label: str
    text: str
    latex: str
    check: Callable[[Names], object] | None
    kind: str = "residual"
    holds: bool = True
    note: str = ""


@dataclass(frozen=True)
class System:
    spec: str                       # path under specs/, without .socs
    title: str
    origin: str                     # "paper", "textbook" or "new"
    sections: str
    labels: str
    equations: tuple[PaperEquation, ...]
    counterparts: tuple[str, ...] = ()
    discrepancies: tuple[str, ...] = ()
    remark: str = ""


def E(label, text, latex, check, kind="residual", holds=True, note=""):
    return PaperEquation(label, text, latex, check, kind, holds, note)


def _wagon_state_equations(s):
    return (s("U") - s("nu") * s("T"),
            s("S") - s("nu") * sp.log(s("T") / s("T0")) - s("S0"))


def _xt(s):
    """eq. (xt): x(t) = -(v0 m/mu)(exp(-mu t/m) - 1) + x0."""
    m, mu = s("m"), s("mu")
    return -V0_DOT * m / mu * (sp.exp(-mu * TIME / m) - 1) + X0


def _tdt(s):
    """eq. (tdt): T(t) = -(m v0^2/(2 nu)) exp(-2 mu t/m) + T_0."""
    m, mu, nu = s("m"), s("mu"), s("nu")
    return -m * V0_DOT ** 2 / (2 * nu) * sp.exp(-2 * mu * TIME / m) + T_INIT


def _tt(s):
    """eq. (tt): T(t) = -(T_b - T_0 - m v0^2/(2 nu)) exp(-kappa t/nu) - (m v0^2/(2 nu)) exp(-2 mu t/m) + T_b."""
    m, mu, nu, kappa, Tb = s("m"), s("mu"), s("nu"), s("kappa"), s("T_b")
    c = m * V0_DOT ** 2 / (2 * nu)
    return -(Tb - T_INIT - c) * sp.exp(-kappa * TIME / nu) - c * sp.exp(-2 * mu * TIME / m) + Tb


def _tt_corrected(s):
    """The solution of (nce) with (xt) and T(0) = T_0 (kappa m != 2 mu nu)."""
    m, mu, nu, kappa, Tb = s("m"), s("mu"), s("nu"), s("kappa"), s("T_b")
    B = m * mu * V0_DOT ** 2 / (kappa * m - 2 * mu * nu)
    return Tb + (T_INIT - Tb - B) * sp.exp(-kappa * TIME / nu) + B * sp.exp(-2 * mu * TIME / m)


def _gamma(s):
    return (s("alpha") + 1) / s("alpha")


def _gas_state_equations(s):
    N0R = s("N0") * s("R")
    return (s("P") * s("V") - N0R * s("T"),
            s("U") - s("alpha") * N0R * s("T"),
            s("S") - s("S0") - N0R * sp.log(s("T") ** s("alpha") * s("V") / (s("T0") ** s("alpha") * s("V0"))))


def _container_state_equations(s):
    return (s("U_c") - s("nu") * s("T_c"),
            s("S_c") - s("nu") * sp.log(s("T_c") / s("T_c0")) - s("S_c0"))


def _area(s):
    return s("a_h") * s("x")        # the paper's A (Sec. 2.3), "a linear function on x"


# -- the wagon (Sec. 2.1, 3.2) ------------------------------------------------
NEWTON_WAGON = E("(AH:Newq)", "m x'' = -mu x'", r"m\ddot{x}=-\mu\dot{x}",
                 lambda s: s("m") * s("x", 2) + s("mu") * s("x", 1))
CEC = E("(cec)", "m x'' x' + nu T' = -mu x'^2 + nu T' = 0",
        r"m\ddot{x}\dot{x}+\nu\dot{T}=-\mu\dot{x}^{2}+\nu\dot{T}=0",
        lambda s: (s("m") * s("x", 2) * s("x", 1) + s("nu") * s("T", 1),
                   -s("mu") * s("x", 1) ** 2 + s("nu") * s("T", 1)))
ENTROPY_WAGON = E("Sec. 2.1.1, after (tdt)", "S' = nu T'/T = mu x'^2/T",
                  r"\dot{S}=\frac{\nu\dot{T}}{T}=\frac{\mu\dot{x}^{2}}{T}",
                  lambda s: (s("S", 1) - s("nu") * s("T", 1) / s("T"),
                             s("S", 1) - s("mu") * s("x", 1) ** 2 / s("T")))
NCE = E("(nce)", "-mu x'^2 + nu T' = -kappa (T - T_b)",
        r"-\mu\dot{x}^{2}+\nu\dot{T}=-\kappa\left(T-T_{b}\right)",
        lambda s: -s("mu") * s("x", 1) ** 2 + s("nu") * s("T", 1) + s("kappa") * (s("T") - s("T_b")))
ENTROPY_BATH = E("Sec. 2.1.2, after (tt)", "dS = mu x'^2/T dt + kappa (T_b/T - 1) dt",
                 r"dS=\frac{\mu\dot{x}^{2}}{T}dt+\kappa\left(\frac{T_{b}}{T}-1\right)dt",
                 lambda s: s("S", 1) - s("mu") * s("x", 1) ** 2 / s("T")
                 - s("kappa") * (s("T_b") / s("T") - 1))

# -- the vertical piston (Sec. 2.2, 3.3) -------------------------------------
NEWTON_PISTON = E("(Ec:New EVA)", "m x'' = -m g + P A", r"m\ddot{x}=-mg+PA",
                  lambda s: s("m") * s("x", 2) + s("m") * s("g") - s("P") * s("A"))
NEWTON_ADIABATIC = E("(Ec:EA Newton)", "m x'' = -m g + k A/(A x)^gamma",
                     r"m\ddot{x}=-mg+\dfrac{kA}{(Ax)^{\gamma}}",
                     lambda s: s("m") * s("x", 2) + s("m") * s("g")
                     - s("k") * s("A") / (s("A") * s("x")) ** _gamma(s))
SICON = E("(sicon)", "m x'' x' + m g x' + U' = 0", r"m\ddot{x}\dot{x}+mg\dot{x}+\dot{U}=0",
          lambda s: s("m") * s("x", 2) * s("x", 1) + s("m") * s("g") * s("x", 1) + s("U", 1))
NEWTON_ISOTHERMAL = E("(nei)", "m x'' = -m g + N0 R T0/x", r"m\ddot{x}=-mg+\dfrac{N_{0}RT_{0}}{x}",
                      lambda s: s("m") * s("x", 2) + s("m") * s("g")
                      - s("N0") * s("R") * s("T0") / s("x"))
REI = E("(rei)", "P = N0 R T0/(A x), T = T0, V = A x, U = alpha N0 R T0",
        r"P=\frac{N_{0}RT_{0}}{Ax},\ T=T_{0},\ V=Ax,\ U=\alpha N_{0}RT_{0}",
        lambda s: (s("P") - s("N0") * s("R") * s("T0") / (s("A") * s("x")), s("T") - s("T0"),
                   s("V") - s("A") * s("x"), s("U") - s("alpha") * s("N0") * s("R") * s("T0")))
REI_ENTROPY = E("(rei)", "S(t) = S0 + N0 R ln(x(t)/x0)",
                r"S(t)=S_{0}+N_{0}R\ln\left(x(t)/x_{0}\right)",
                lambda s: s("S") - s("S0") - s("N0") * s("R") * sp.log(s("x") / X0),
                holds=False, note="holds only when V0 = A x0: see [D9](#d9)")
REI_ENTROPY_RATE = E("(rei), differentiated", "S' = N0 R x'/x", r"\dot{S}=N_{0}R\,\dot{x}/x",
                     lambda s: s("S", 1) - s("N0") * s("R") * s("x", 1) / s("x"))
NONCON = E("(noncon)", "m x'' x' + m g x' + U' = T0 S'",
           r"m\ddot{x}\dot{x}+mg\dot{x}+\dot{U}=T_{0}\dot{S}",
           lambda s: s("m") * s("x", 2) * s("x", 1) + s("m") * s("g") * s("x", 1) + s("U", 1)
           - s("T0") * s("S", 1))

# -- the dissipative piston (Sec. 2.3, 3.3.4) --------------------------------
STATE_DISSIPATIVE = E("(eec), (eeg), (gc)",
                      "U_c = nu T_c, S_c = nu ln(T_c/T_c0) + S_c0; PV = N0 R T, U = alpha N0 R T, "
                      "S = S0 + N0 R ln(T^alpha V/(T0^alpha V0)); V = A x",
                      r"U_{c}=\nu T_{c},\ S_{c}=\nu\ln\left(\frac{T_{c}}{T_{c,0}}\right)+S_{c,0};\ "
                      r"PV=N_{0}RT,\ U=\alpha N_{0}RT,\ S=S_{0}+N_{0}R\ln\left(\frac{T^{\alpha}V}"
                      r"{T_{0}^{\alpha}V_{0}}\right);\ V=Ax",
                      lambda s: _container_state_equations(s) + _gas_state_equations(s)
                      + (s("V") - s("A") * s("x"),))
ECF1 = E("(Ec:ECF1)", "m x'' = -m g + P A - mu x'", r"m\ddot{x}=-mg+PA-\mu\dot{x}",
         lambda s: s("m") * s("x", 2) + s("m") * s("g") - s("P") * s("A") + s("mu") * s("x", 1))
ENM = E("(enm)", "m x'' = -m g + N0 R T/x - mu x'", r"m\ddot{x}=-mg+\frac{N_{0}RT}{x}-\mu\dot{x}",
        lambda s: s("m") * s("x", 2) + s("m") * s("g") - s("N0") * s("R") * s("T") / s("x")
        + s("mu") * s("x", 1))
CE = E("(ce)", "(m x'' + m g) x' + alpha N0 R T' + nu T_c' = 0",
       r"\left(m\ddot{x}+mg\right)\dot{x}+\alpha N_{0}R\dot{T}+\nu\dot{T}_{c}=0",
       lambda s: (s("m") * s("x", 2) + s("m") * s("g")) * s("x", 1)
       + s("alpha") * s("N0") * s("R") * s("T", 1) + s("nu") * s("T_c", 1))


def _fl(holds=True, note=""):
    return E("(Fl)", "(m x'' + m g) x' + nu T_c' = kappa A (T - T_c), A = a_h x",
             r"\left(m\ddot{x}+mg\right)\dot{x}+\nu\dot{T}_{c}=\kappa\mathcal{A}\left(T-T_{c}\right)",
             lambda s: (s("m") * s("x", 2) + s("m") * s("g")) * s("x", 1) + s("nu") * s("T_c", 1)
             - s("kappa") * _area(s) * (s("T") - s("T_c")), holds=holds, note=note)


def _ecf2(holds=True, note=""):
    return E("(Ec:ECF2)", "T' = kappa A/(alpha N0 R) (T_c - T)",
             r"\dot{T}=\frac{\kappa\mathcal{A}}{\alpha N_{0}R}\left(T_{c}-T\right)",
             lambda s: s("T", 1) - s("kappa") * _area(s) / (s("alpha") * s("N0") * s("R"))
             * (s("T_c") - s("T")), holds=holds, note=note)


LISTING_334 = E("Sec. 3.3.4, C_K (and Sec. 2.3 before (Fl))", "E_mec' + U_c' = -kappa A (T - T_c)",
                r"\dot{E}_{mec}+\dot{U}_{c}=-\kappa\mathcal{A}(T-T_{c})",
                lambda s: (s("m") * s("x", 2) + s("m") * s("g")) * s("x", 1) + s("U_c", 1)
                + s("kappa") * _area(s) * (s("T") - s("T_c")),
                holds=False, note="the opposite sign of (Fl): see [D2](#d2)")
SIGMA_PAPER = E("spec header", "sigma = mu x'^2/T_c + kappa A (T - T_c)^2/(T T_c) + N0 R (x'/x)(1 - T/T_c)",
                r"\sigma=\frac{\mu\dot{x}^{2}}{T_{c}}+\frac{\kappa\mathcal{A}(T-T_{c})^{2}}{TT_{c}}"
                r"+N_{0}R\frac{\dot{x}}{x}\left(1-\frac{T}{T_{c}}\right)",
                lambda s: s("mu") * s("x", 1) ** 2 / s("T_c")
                + s("kappa") * _area(s) * (s("T") - s("T_c")) ** 2 / (s("T") * s("T_c"))
                + s("N0") * s("R") * s("x", 1) / s("x") * (1 - s("T") / s("T_c")), kind="sigma")
SIGMA_PHYSICAL = E("spec header", "sigma = mu x'^2/T_c + kappa A (T - T_c)^2/(T T_c)",
                   r"\sigma=\frac{\mu\dot{x}^{2}}{T_{c}}+\frac{\kappa\mathcal{A}(T-T_{c})^{2}}{TT_{c}}",
                   lambda s: s("mu") * s("x", 1) ** 2 / s("T_c")
                   + s("kappa") * _area(s) * (s("T") - s("T_c")) ** 2 / (s("T") * s("T_c")),
                   kind="sigma")
GAS_WORK = E("spec header", "U' = -P A x' - kappa A (T - T_c)",
             r"\dot{U}=-PA\dot{x}-\kappa\mathcal{A}(T-T_{c})",
             lambda s: s("U", 1) + s("P") * s("A") * s("x", 1)
             + s("kappa") * _area(s) * (s("T") - s("T_c")))
CONTAINER_HEAT = E("spec header", "U_c' = mu x'^2 + kappa A (T - T_c)",
                   r"\dot{U}_{c}=\mu\dot{x}^{2}+\kappa\mathcal{A}(T-T_{c})",
                   lambda s: s("U_c", 1) - s("mu") * s("x", 1) ** 2
                   - s("kappa") * _area(s) * (s("T") - s("T_c")))
ECP_BATH = E("Sec. 3.4.6, C_{E,đQ}", "m x'' x' + m g x' + U' + U_c' = kappa_e A_e (T_b - T_c)",
             r"m\ddot{x}\dot{x}+mg\dot{x}+\dot{U}+\dot{U}_{c}=\kappa_{e}\mathcal{A}_{e}(T_{b}-T_{c})",
             lambda s: s("m") * s("x", 2) * s("x", 1) + s("m") * s("g") * s("x", 1) + s("U", 1)
             + s("U_c", 1) - s("kappa_e") * s("A_e") * (s("T_b") - s("T_c")))
ECP_BATH_TD = E("Sec. 3.4.6, C_{E,đQ}", "m x'' x' + m g x' + U' + U_c' = kappa_e A_e (T_b - T_c)",
                ECP_BATH.latex, ECP_BATH.check)


def _fourier_bath(area, kappa, holds=True, note=""):
    return E("Sec. 3.4.6, Fourier", "U' = -kappa_i A_i (T - T_c)",
             r"\dot{U}=-\kappa_{i}\mathcal{A}_{i}(T-T_{c})",
             lambda s: s("U", 1) + s(kappa) * s(area) * s("x") * (s("T") - s("T_c")),
             holds=holds, note=note)


SYSTEMS: tuple[System, ...] = (
    System("wagon_isolated", "Thermally isolated wagon with internal friction", "paper",
           "Sec. 2.1.1, 3.2", "(Ec:CF EE), (AH:Newq), (xt), (E), (cec), (tdt), (lw), (kc), (vc), (Ec:CF1 var)",
           (E("(Ec:CF EE)", "U = nu T, S = nu ln(T/T0) + S0",
              r"U=\nu T,\quad S=\nu\ln\left(\frac{T}{T_{0}}\right)+S_{0}", _wagon_state_equations),
            NEWTON_WAGON, CEC, ENTROPY_WAGON,
            E("(Ec:CF1 var) with (vc)", "-m x'' δx - δU = 0 with mu x' δx = δU",
              r"-m\ddot{x}\,\delta x-\delta U=0,\quad\mu\dot{x}\,\delta x=\delta U",
              lambda s: s("m") * s("x", 2) + s("mu") * s("x", 1), kind="projected"),
            E("(xt), (tdt)", "x(t) = -(v0 m/mu)(e^(-mu t/m) - 1) + x0, T(t) = -(m v0^2/(2 nu)) e^(-2 mu t/m) + T_0",
              r"x(t)=-\dfrac{\dot{x}_{0}m}{\mu}\left(e^{\frac{-\mu t}{m}}-1\right)+x_{0},\ "
              r"T(t)=-\frac{m\dot{x}_{0}^{2}}{2\nu}e^{\frac{-2\mu t}{m}}+T_{0}",
              lambda s: {"x": _xt(s), "U": s("nu") * _tdt(s)}, kind="solution",
              note="T_0 is T(∞) here, not T(0): see [D7](#d7)")),
           counterparts=("thermodynamic/wagon_isolated",), discrepancies=("d7",)),
    System("wagon_bath", "Wagon with internal friction in a thermal bath (Fourier's law)", "paper",
           "Sec. 2.1.2, 3.2, 3.4.3", "(Ec:CF EE), (AH:Newq), (nce), (xt), (tt), (lw), (kc), (vc), (cke)",
           (NEWTON_WAGON, NCE,
            E("Sec. 3.2 end, (cke) of Sec. 3.4.3", "m x'' x' + U' = kappa (T_b - T)",
              r"m\ddot{x}\dot{x}+\dot{U}=\kappa\left(T_{b}-T\right)",
              lambda s: s("m") * s("x", 2) * s("x", 1) + s("U", 1) - s("kappa") * (s("T_b") - s("T"))),
            ENTROPY_BATH,
            E("(xt), (tt)", "T(t) = -(T_b - T_0 - m v0^2/(2 nu)) e^(-kappa t/nu) - (m v0^2/(2 nu)) e^(-2 mu t/m) + T_b",
              r"T(t)=-\left(T_{b}-T_{0}-\dfrac{m\dot{x}_{0}^{2}}{2\nu}\right)e^{-\frac{\kappa}{\nu}t}"
              r"-\dfrac{m\dot{x}_{0}^{2}}{2\nu}e^{-\frac{2\mu}{m}t}+T_{b}",
              lambda s: {"x": _xt(s), "U": s("nu") * _tt(s)}, kind="solution", holds=False,
              note="solves (nce) only for kappa = 0: see [D5](#d5)"),
            E("corrected (tt), [D5](#d5)", "T(t) = T_b + (T_0 - T_b - B) e^(-kappa t/nu) + B e^(-2 mu t/m), "
              "B = m mu v0^2/(kappa m - 2 mu nu)",
              r"T(t)=T_{b}+\left(T_{0}-T_{b}-B\right)e^{-\frac{\kappa}{\nu}t}+Be^{-\frac{2\mu}{m}t},\ "
              r"B=\frac{m\mu\dot{x}_{0}^{2}}{\kappa m-2\mu\nu}",
              lambda s: {"x": _xt(s), "U": s("nu") * _tt_corrected(s)}, kind="solution")),
           counterparts=("thermodynamic/wagon_bath",), discrepancies=("d5",)),
    System("wagon_bath_no_fourier", "Wagon in a thermal bath without a heat law", "paper",
           "Sec. 2.1.2, 3.2", "(Ec:CF EE), (AH:Newq), (sl3), (lw), (kc) without its energy balance, (vc)",
           (E("(AH:Newq), from (Ec:CF1 var)", "m x'' = -mu x'", r"m\ddot{x}=-\mu\dot{x}",
              NEWTON_WAGON.check, kind="projected"),
            E("(sl3)", "dS >= dE/T", r"dS\geq dE/T", None,
              note="an inequality, not a constraint; with (AH:Newq) it reads mu x'^2/T >= 0: see [R1](#r1)")),
           remark="Under-determined on purpose: the paper says that without a heat law the "
                  "equations \"do not determine completely the trajectories\" (Sec. 3.2); "
                  "the compiler names the coordinates left free.", discrepancies=("r1",)),
    System("piston_adiabatic", "Vertical piston, adiabatic ideal gas (holonomic form)", "paper",
           "Sec. 2.2.1, 2.2.2, 3.3.1",
           "(Ec:GI1), (Ec:GI2), (Ec:GI3), (Ec:GIA), (Scero), (Ec:New EVA), (Ec:EA VinG), (Pdeq), "
           "(Ec:EA Newton), (Tdeq), (Ec:EA Sol), (hu), (te), (q1), (q2), (p1)",
           (NEWTON_PISTON, NEWTON_ADIABATIC,
            E("(Ec:EA Sol)", "P = k (A x)^-gamma, T = k (A x)^(1-gamma)/(N0 R), V = A x, S = S0, "
              "U = alpha k (A x)^(1-gamma)",
              r"P=k(Ax)^{-\gamma},\ T=\dfrac{k(Ax)^{1-\gamma}}{N_{0}R},\ V=Ax,\ S=S_{0},\ "
              r"U=\alpha k(Ax)^{1-\gamma}",
              lambda s: (s("P") - s("k") * (s("A") * s("x")) ** -_gamma(s),
                         s("T") - s("k") * (s("A") * s("x")) ** (1 - _gamma(s)) / (s("N0") * s("R")),
                         s("V") - s("A") * s("x"), s("S") - s("S0"),
                         s("U") - s("alpha") * s("k") * (s("A") * s("x")) ** (1 - _gamma(s)))),
            E("(hu)", "H = p^2/(2m) + m g q + alpha k q^(1-gamma)/A^(gamma-1) is conserved (q = x, p = m x')",
              r"H(q,p)=\dfrac{p^{2}}{2m}+mgq+\dfrac{\alpha k}{A^{\gamma-1}}q^{1-\gamma}",
              lambda s: (s("m") * s("x", 1)) ** 2 / (2 * s("m")) + s("m") * s("g") * s("x")
              + s("alpha") * s("k") / s("A") ** (_gamma(s) - 1) * s("x") ** (1 - _gamma(s)),
              kind="conserved"),
            E("(te), Sec. 2.2.4", "E = m x'^2/2 + m g x + U is conserved",
              r"E=\frac{m\dot{x}^{2}}{2}+mgx+U",
              lambda s: s("m") * s("x", 1) ** 2 / 2 + s("m") * s("g") * s("x") + s("U"), kind="conserved"),
            E("Sec. 2.2.2", "equilibrium (q*, p*) = (k A^(1-gamma)/(m g), 0)",
              r"(q^{\ast},p^{\ast})=\left(\dfrac{kA^{1-\gamma}}{mg},0\right)",
              lambda s: {s("x"): s("k") * s("A") ** (1 - _gamma(s)) / (s("m") * s("g")), s("x", 1): 0},
              kind="equilibrium", holds=False, note="the power 1/gamma is missing: see [D6](#d6)")),
           counterparts=("thermodynamic/piston_adiabatic",), discrepancies=("d6",)),
    System("piston_adiabatic_energy", "Vertical piston, adiabatic ideal gas (energy form)", "paper",
           "Sec. 2.2.4, 3.3.1", "(te), (sicon), (q1) without A x = V, (q2), (p1) with -P A δx = δU",
           (SICON, NEWTON_PISTON,
            E("Sec. 2.2.4", "V = A x modulo an additive integration constant: V' = A x'",
              r"\dot{V}=A\dot{x}", lambda s: s("V", 1) - s("A") * s("x", 1)),
            E("(Ec:EA Newton), with V = A x", "m x'' = -m g + k A/(A x)^gamma",
              NEWTON_ADIABATIC.latex, lambda s: {"extra": {s("V"): s("A") * s("x")},
                                                 "residual": NEWTON_ADIABATIC.check(s)},
              note="once the integration constant is fixed by V(0) = A x(0)")),
           counterparts=("piston_adiabatic", "thermodynamic/piston_adiabatic")),
    System("piston_isothermal", "Vertical piston, isothermal ideal gas", "paper",
           "Sec. 2.2.3, 2.2.4, 3.3.2", "(Ec:GI1), (Ec:GI2), (Ec:GI3), (Ec:EA VinG), (nei), (rei), (te), "
           "(noncon), (q1), (ck), (p1), (cv)",
           (NEWTON_ISOTHERMAL, REI, REI_ENTROPY, REI_ENTROPY_RATE, NONCON),
           counterparts=("thermodynamic/piston_isothermal",), discrepancies=("d1", "d9")),
    System("piston_isothermal_helmholtz", "Vertical piston, isothermal, Helmholtz-energy Lagrangian", "paper",
           "Sec. 3.3.3", "(q1), (ck), (p1), (cv), (nei), (rei)",
           (NEWTON_ISOTHERMAL, REI, REI_ENTROPY_RATE,
            E("(noncon)", NONCON.text, NONCON.latex, NONCON.check,
              note="not a constraint of this SOCS; it follows")),
           counterparts=("piston_isothermal",), discrepancies=("d1", "d8")),
    System("piston_dissipative", "Dissipative vertical piston (friction, gas-container conduction)", "paper",
           "Sec. 2.3, 3.3.4", "(eec), (eeg), (Ec:ECF1), (gc), (enm), (ce), (Fl), (Ec:ECF2), (q1), (p1), (cv2); "
           "Figures G3, G4",
           (STATE_DISSIPATIVE, ECF1, ENM, CE, _fl(), _ecf2(), LISTING_334),
           counterparts=("thermodynamic/piston_dissipative_paper", "piston_dissipative_physical"),
           discrepancies=("d2", "d3")),
    System("piston_dissipative_bath", "Dissipative vertical piston in a thermal bath", "paper",
           "Sec. 3.4.6 (on Sec. 3.3.4, 2.3)", "(q1), (p1), (cv2), (eec), (eeg), (cke), (cond)",
           (E("Sec. 3.4.6, 𝓕", "m x'' = -m g + P A - mu x' (F = (-mu x' + P A, 0, 0, 0, 0, 1; 0, 0, 1))",
              r"m\ddot{x}=-mg+PA-\mu\dot{x}", ECF1.check),
            ECP_BATH, _fourier_bath("a_i", "kappa_i")),
           counterparts=("thermodynamic/piston_dissipative_bath",), discrepancies=("d4",)),
    System("pendulum_cartesian", "Planar pendulum in Cartesian coordinates (holonomic SOCS)", "textbook",
           "Sec. 3.1", "(ckcv)",
           (E("textbook", "m (x y'' - y x'') + m g x = 0, i.e. l theta'' = -g sin(theta)",
              r"m\left(x\ddot{y}-y\ddot{x}\right)+mgx=0",
              lambda s: s("m") * (s("x") * s("y", 2) - s("y") * s("x", 2)) + s("m") * s("g") * s("x")),
            E("(ckcv), T Q1", "x x' + y y' = 0 is preserved", r"x\dot{x}+y\dot{y}=0",
              lambda s: s("x") * s("x", 1) + s("y") * s("y", 1), kind="conserved"),
            E("textbook", "E = m (x'^2 + y'^2)/2 + m g y is conserved",
              r"E=\frac{m}{2}\left(\dot{x}^{2}+\dot{y}^{2}\right)+mgy",
              lambda s: s("m") * (s("x", 1) ** 2 + s("y", 1) ** 2) / 2 + s("m") * s("g") * s("y"),
              kind="conserved"))),
    System("knife_edge", "Knife edge on a plane (nonholonomic SOCS)", "textbook", "Sec. 3.1",
           "C_K = (tau^(1,2))^-1(D), C_V = TQ x_Q D",
           (E("textbook", "theta'' = 0", r"\ddot{\theta}=0", lambda s: s("theta", 2)),
            E("textbook", "v = x' cos(theta) + y' sin(theta) is constant",
              r"v=\dot{x}\cos\theta+\dot{y}\sin\theta",
              lambda s: s("x", 1) * sp.cos(s("theta")) + s("y", 1) * sp.sin(s("theta")), kind="conserved"),
            E("D", "x' sin(theta) - y' cos(theta) = 0 is preserved", r"\dot{x}\sin\theta-\dot{y}\cos\theta=0",
              lambda s: s("x", 1) * sp.sin(s("theta")) - s("y", 1) * sp.cos(s("theta")), kind="conserved"),
            E("textbook", "E = m (x'^2 + y'^2)/2 + J theta'^2/2 is conserved",
              r"E=\frac{m}{2}\left(\dot{x}^{2}+\dot{y}^{2}\right)+\frac{J}{2}\dot{\theta}^{2}",
              lambda s: s("m") * (s("x", 1) ** 2 + s("y", 1) ** 2) / 2 + s("J") * s("theta", 1) ** 2 / 2,
              kind="conserved"))),
    System("thermodynamic/wagon_isolated", "Thermally isolated wagon, thermodynamic form", "paper",
           "Sec. 2.1.1, 3.2, 3.4", "(lw), (kc), (vc) built from the data; (fwif)",
           (NEWTON_WAGON, CEC, ENTROPY_WAGON), counterparts=("wagon_isolated",)),
    System("thermodynamic/wagon_bath", "Wagon in a thermal bath, thermodynamic form", "paper",
           "Sec. 2.1.2, 3.2, 3.4", "(cke) built from đQ = kappa (T_b - T) dt",
           (NEWTON_WAGON, NCE, ENTROPY_BATH), counterparts=("wagon_bath",)),
    System("thermodynamic/piston_adiabatic", "Vertical piston, adiabatic, thermodynamic form", "paper",
           "Sec. 2.2.1, 3.3.1, 3.4", "(eeg), 𝓕 of Sec. 3.4.4, (sicon)",
           (NEWTON_PISTON, SICON,
            E("(Scero)", "S = S0 (S' = 0)", r"S=S_{0}", lambda s: s("S", 1)),
            E("(te)", "E = m x'^2/2 + m g x + U is conserved", r"E=\frac{m\dot{x}^{2}}{2}+mgx+U",
              lambda s: s("m") * s("x", 1) ** 2 / 2 + s("m") * s("g") * s("x") + s("U"), kind="conserved")),
           counterparts=("piston_adiabatic", "piston_adiabatic_energy")),
    System("thermodynamic/piston_isothermal", "Vertical piston, isothermal, thermodynamic form", "paper",
           "Sec. 2.2.3, 3.3.2, 3.4", "(eeg), đQ = T dS, (noncon)",
           (NEWTON_ISOTHERMAL, NONCON, REI_ENTROPY_RATE), counterparts=("piston_isothermal",)),
    System("thermodynamic/piston_dissipative_paper", "The paper's dissipative piston, annotated", "paper",
           "Sec. 2.3, 3.3.4", "the listing of Sec. 3.3.4 with (Fl) as printed in Sec. 2.3; (cond)",
           (ECF1, ENM, CE, _fl(), _ecf2(), SIGMA_PAPER,
            E(GAS_WORK.label, GAS_WORK.text, GAS_WORK.latex, GAS_WORK.check, holds=False,
              note="the gas's first law with its work: not this model's, see [D3](#d3)")),
           counterparts=("piston_dissipative", "piston_dissipative_physical"), discrepancies=("d3",)),
    System("thermodynamic/piston_dissipative_bath", "Dissipative piston in a bath, gas working on the piston",
           "paper", "Sec. 3.4.6", "(cke), (cond), 𝓕 of Sec. 3.4.6",
           (ECF1, ECP_BATH_TD,
            _fourier_bath("a_h", "kappa", holds=False, note="the paper's gas balance has no work term: "
                                                             "[D4](#d4)"),
            GAS_WORK, SIGMA_PHYSICAL),
           counterparts=("piston_dissipative_bath",), discrepancies=("d4",)),
    System("piston_dissipative_physical", "Dissipative piston whose gas works on the piston", "new",
           "Sec. 2.3, 3.3.4, 3.4 (corrected)", "(Ec:ECF1), (ce), (fvw), (cond)",
           (ECF1, ENM, CE,
            _fl(holds=False, note="differs by the work P A x' the gas does: [D3](#d3)"),
            _ecf2(holds=False, note="differs by the work P A x' the gas does: [D3](#d3)"),
            GAS_WORK, CONTAINER_HEAT, SIGMA_PHYSICAL),
           counterparts=("piston_dissipative", "thermodynamic/piston_dissipative_paper"),
           discrepancies=("d3",)),
    System("piston_two_gases", "Two ideal gases separated by a conducting piston with friction", "new",
           "not in the paper", "",
           (E("spec header", "m x'' = (P_1 - P_2) A - mu x'", r"m\ddot{x}=(P_{1}-P_{2})A-\mu\dot{x}",
              lambda s: s("m") * s("x", 2) - (s("P_1") - s("P_2")) * s("A") + s("mu") * s("x", 1)),
            E("spec header", "E = m x'^2/2 + U_1 + U_2 is conserved", r"E=\frac{m\dot{x}^{2}}{2}+U_{1}+U_{2}",
              lambda s: s("m") * s("x", 1) ** 2 / 2 + s("U_1") + s("U_2"), kind="conserved"),
            E("spec header", "sigma = mu x'^2 (1/T_1 + 1/T_2)/2 + kappa (T_1 - T_2)^2/(T_1 T_2)",
              r"\sigma=\frac{\mu\dot{x}^{2}}{2}\left(\frac{1}{T_{1}}+\frac{1}{T_{2}}\right)"
              r"+\frac{\kappa(T_{1}-T_{2})^{2}}{T_{1}T_{2}}",
              lambda s: s("mu") * s("x", 1) ** 2 * (1 / s("T_1") + 1 / s("T_2")) / 2
              + s("kappa") * (s("T_1") - s("T_2")) ** 2 / (s("T_1") * s("T_2")), kind="sigma"))),
    System("piston_chain", "Chain of three dissipative pistons whose containers conduct heat to "
           "their neighbours (indexed families)", "new", "on Sec. 2.3, 3.3.4",
           "(enm), (ce), (Fl), (Ec:ECF2), cell by cell",
           (E("(enm), each cell", "m x_i'' = -m g + N0 R T_i/x_i - mu x_i'  (i = 1, 2, 3)",
              r"m\ddot{x}_{i}=-mg+\frac{N_{0}RT_{i}}{x_{i}}-\mu\dot{x}_{i}",
              lambda s: tuple(s("m") * s(f"x_{i}", 2) + s("m") * s("g")
                              - s("N0") * s("R") * s(f"T_{i}") / s(f"x_{i}")
                              + s("mu") * s(f"x_{i}", 1) for i in (1, 2, 3))),
            E("(Ec:ECF2), each cell", "T_i' = kappa a_h x_i/(alpha N0 R) (T_c_i - T_i)",
              r"\dot{T}_{i}=\frac{\kappa a_{h}x_{i}}{\alpha N_{0}R}\left(T_{c,i}-T_{i}\right)",
              lambda s: tuple(s(f"T_{i}", 1) - s("kappa") * s("a_h") * s(f"x_{i}")
                              / (s("alpha") * s("N0") * s("R")) * (s(f"T_c_{i}") - s(f"T_{i}"))
                              for i in (1, 2, 3))),
            E("(Fl), middle cell", "(m x_2'' + m g) x_2' + nu T_c_2' = kappa a_h x_2 (T_2 - T_c_2) "
              "+ kappa_n (T_c_1 - T_c_2) - kappa_n (T_c_2 - T_c_3)",
              r"\left(m\ddot{x}_{2}+mg\right)\dot{x}_{2}+\nu\dot{T}_{c,2}=\kappa a_{h}x_{2}"
              r"\left(T_{2}-T_{c,2}\right)+\kappa_{n}\left(T_{c,1}-T_{c,2}\right)"
              r"-\kappa_{n}\left(T_{c,2}-T_{c,3}\right)",
              lambda s: (s("m") * s("x_2", 2) + s("m") * s("g")) * s("x_2", 1)
              + s("nu") * s("T_c_2", 1) - s("kappa") * s("a_h") * s("x_2") * (s("T_2") - s("T_c_2"))
              - s("kappa_n") * (s("T_c_1") - s("T_c_2")) + s("kappa_n") * (s("T_c_2") - s("T_c_3"))),
            E("spec header", "E = sum_i (m x_i'^2/2 + m g x_i + alpha N0 R T_i + nu T_c_i) is conserved",
              r"E=\sum_{i}\left(\frac{m\dot{x}_{i}^{2}}{2}+mgx_{i}+\alpha N_{0}RT_{i}+\nu T_{c,i}\right)",
              lambda s: sum(s("m") * s(f"x_{i}", 1) ** 2 / 2 + s("m") * s("g") * s(f"x_{i}")
                            + s("alpha") * s("N0") * s("R") * s(f"T_{i}") + s("nu") * s(f"T_c_{i}")
                            for i in (1, 2, 3)), kind="conserved")),
           counterparts=("piston_dissipative",),
           remark="Written once with indexed families (docs/spec-language.md, sec. 9) and unrolled "
                  "by the compiler; `--size N=...` compiles any length. The neighbours' fluxes "
                  "telescope, so the total energy is conserved."),
    System("heat_conduction_two_bodies", "Two bodies exchanging heat by Fourier's law", "new",
           "not in the paper", "",
           (E("spec header", "U_1 + U_2 is conserved", r"\frac{d}{dt}\left(U_{1}+U_{2}\right)=0",
              lambda s: s("U_1") + s("U_2"),
              kind="conserved"),
            E("spec header", "(T_1 - T_2)' = -kappa (1/C_1 + 1/C_2)(T_1 - T_2)",
              r"\frac{d}{dt}(T_{1}-T_{2})=-\kappa\left(\frac{1}{C_{1}}+\frac{1}{C_{2}}\right)(T_{1}-T_{2})",
              lambda s: s("T_1", 1) - s("T_2", 1)
              + s("kappa") * (1 / s("C_1") + 1 / s("C_2")) * (s("T_1") - s("T_2"))),
            E("spec header", "sigma = kappa (T_1 - T_2)^2/(T_1 T_2)",
              r"\sigma=\frac{\kappa(T_{1}-T_{2})^{2}}{T_{1}T_{2}}",
              lambda s: s("kappa") * (s("T_1") - s("T_2")) ** 2 / (s("T_1") * s("T_2")), kind="sigma")),
           remark="Every variation vanishes: as for the isothermal piston (Sec. 3.3.2) the motion comes "
                  "from C_K alone."),
)


# ---------------------------------------------------------------------------
# printing
# ---------------------------------------------------------------------------
def _s(expr) -> str:
    return sp.sstr(expr)


def _latex_names(comp: Compilation) -> dict:
    """x' -> \\dot{x}, U_c' -> \\dot{U}_{c}, as the paper writes them."""
    names = {}
    socs = comp.model
    for c in socs.coordinates:
        base = sp.latex(sp.Symbol(c.name))
        head, sep, tail = base.partition("_{")
        for k in range(4):
            sym = socs.jet.symbol(c.name, k)
            if k == 0:
                names[sym] = base
            else:
                accent = {1: r"\dot", 2: r"\ddot", 3: r"\dddot"}[k]
                names[sym] = f"{accent}{{{head}}}" + (sep + tail if sep else "")
    return names


def _tex(expr, names) -> str:
    return sp.latex(expr, symbol_names=names)


def _shown(expr, eom) -> sp.Expr:
    """A leftover or a rate, in the coordinates that carry a domain (T rather than U)."""
    expr = tidy(expr)
    if eom is not None:
        expr = in_domain_coordinates(expr, eom)
    if sp.count_ops(expr) < 400:
        expr = readable_form(expr)
    return expr


def _anchor(spec: str) -> str:
    return spec.replace("/", "-")


def _spec_link(spec: str, prefix: str = "../") -> str:
    return f"[`specs/{spec}.socs`]({prefix}specs/{spec}.socs)"


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


# ---------------------------------------------------------------------------
# checks
# ---------------------------------------------------------------------------
@dataclass
class Result:
    holds: bool | None               # None: not checked
    detail: str = ""


def _is_coordinate_free(expr, jet) -> bool:
    return not any(jet.split(sym) is not None for sym in expr.free_symbols)


def _on_invariants(value, eom):
    """value on the invariant manifold: each invariant solved for a state it is linear in (velocities first)."""
    jet = eom.jet
    states = sorted(eom.states, key=lambda y: (-jet.split(y)[1], eom.states.index(y)))
    for inv in reversed(eom.invariants):
        for y in states:
            a = sp.diff(inv.expr, y)
            if a != 0 and y not in a.free_symbols:        # linear in y (generically solvable)
                value = tidy(value.xreplace({y: tidy(y - inv.expr / a)}))
                break
    return value


def _vanishes(value, eom) -> tuple[bool, str]:
    """(zero, how): identically, or on the invariant manifold of the reduced system."""
    if is_identically_zero(value):
        return True, ""
    if eom.invariants and is_identically_zero(_on_invariants(value, eom)):
        names = ", ".join(inv.label for inv in eom.invariants)
        return True, f"on the invariant manifold ({names} = 0)"
    return False, ""


def check_equation(eq: PaperEquation, comp: Compilation, on: OnTrajectory | None) -> Result:
    if eq.check is None:
        return Result(None)
    s = Names(comp)
    eom = comp.reduction
    jet = comp.model.jet
    built = eq.check(s)
    if eq.kind == "projected":
        projected = comp.variational.projected if comp.variational is not None else ()
        for p in projected:
            ratio = sp.cancel(sp.together(p.residual / built))
            if _is_coordinate_free(ratio, jet):
                return Result(True, f"the projected equation {p.label}: {_s(p.residual)} = 0")
        return Result(False, "no projected equation is proportional to it")
    if on is None:
        return Result(None, "no equations of motion (the system is not determined)")
    if eq.kind == "residual":
        extra = {}
        if isinstance(built, dict):
            extra, built = built["extra"], built["residual"]
        parts = built if isinstance(built, tuple) else (built,)
        hows = set()
        for part in parts:
            value = on(part)
            if extra:
                value = on(value.xreplace(extra))
            zero, how = _vanishes(value, eom)
            if not zero:
                return Result(False, f"left over: `{_s(_shown(value, eom))}`")
            hows.add(how)
        return Result(True, "".join(sorted(hows)))
    if eq.kind == "conserved":
        value = on(jet.total_derivative(built))
        zero, how = _vanishes(value, eom)
        if zero:
            return Result(True, how)
        return Result(False, f"its derivative is `{_s(_shown(value, eom))}`")
    if eq.kind == "solution":
        subs = {}
        for u, d in zip(eom.unknowns, eom.orders):
            for k in range(d):
                subs[jet.symbol(u, k)] = sp.diff(built[u], TIME, k)
        for u, d, zj in zip(eom.unknowns, eom.orders, eom.highest):
            left = sp.simplify(sp.diff(built[u], TIME, d) - on.z[zj].xreplace(subs))
            if left != 0:
                return Result(False, f"{zj} - (its equation of motion) = `{_s(sp.factor(left))}`")
        return Result(True, "solves the compiler's equations of motion")
    if eq.kind == "equilibrium":
        for zj in eom.highest:
            value = sp.simplify(on.z[zj].xreplace(built))
            if value != 0:
                return Result(False, f"{zj} = `{_s(sp.factor(value))}` there")
        return Result(True)
    if eq.kind == "sigma":
        th = comp.thermodynamics
        if th is None or th.second_law is None:
            return Result(None, "the compiler computes no entropy production for this spec")
        if is_identically_zero(on(th.second_law.sigma - built)):
            return Result(True, "equals the compiler's sigma")
        return Result(False, f"differs from the compiler's sigma by `{_s(_shown(on(th.second_law.sigma - built), eom))}`")
    raise ValueError(f"unknown kind {eq.kind!r}")


@dataclass
class SecondLawOfOutput:
    output: str
    verdict: str
    sigma: sp.Expr
    terms: tuple = ()
    witness: tuple = ()


def second_law_of_output(eom, on: OnTrajectory, name: str, expr: sp.Expr) -> SecondLawOfOutput:
    """The checks of ``thermodynamics.check_thermodynamics`` on an output of a hand-written spec."""
    law = second_law_of(tidy(on(expr)), eom)
    return SecondLawOfOutput(name, law.verdict, law.sigma, law.terms, law.witness)


# ---------------------------------------------------------------------------
# one system
# ---------------------------------------------------------------------------
@dataclass
class Analysed:
    system: System
    comp: Compilation
    on: OnTrajectory | None = None
    results: list[Result] = field(default_factory=list)
    output_law: SecondLawOfOutput | None = None


@functools.lru_cache(maxsize=None)
def _compile(spec: str, text: str | None = None) -> Compilation:
    """specs/SPEC.socs (or ``text`` under its name) through the thermodynamics stage, once
    per process: the IRs are frozen, and tests/another_seed.py emits the goldens from the
    page's compilations."""
    rel = f"specs/{spec}.socs"
    if text is None:
        text = (ROOT / rel).read_text(encoding="utf-8")
    return run(Source(rel, text), until="thermodynamics")


def analyse(system: System) -> Analysed:
    comp = _compile(system.spec)
    if comp.model is None:
        raise RuntimeError(f"specs/{system.spec}.socs does not load:\n"
                           + "\n".join(d.render() for d in comp.diagnostics))
    on = OnTrajectory(comp.reduction) if comp.reduction is not None else None
    out = Analysed(system, comp, on)
    for eq in system.equations:
        out.results.append(check_equation(eq, comp, on))
    if comp.reduction is not None and comp.model.thermo is None:
        for name, expr in comp.reduction.outputs:
            if name in SECOND_LAW_OUTPUTS:
                out.output_law = second_law_of_output(comp.reduction, on, name, expr)
                break
    return out


def _witness_text(witness) -> str:
    return ", ".join(f"{n} = {v:.6g}" for n, v in witness)


def _structure_lines(comp: Compilation) -> list[str]:
    st = comp.structure
    if st is None:
        return ["- **Structure**: not analysed (the spec has errors)"]
    line = (f"- **Structure**: {len(st.equations)} equations in {len(st.unknowns)} unknowns "
            f"({', '.join(st.unknowns)}): **{st.verdict}**")
    if st.free_unknowns:
        line += f"; left free: {', '.join(st.free_unknowns)}"
    if st.redundant_equations:
        line += f"; redundant: {', '.join(st.redundant_equations)}"
    out = [line]
    if st.pryce is not None:
        p = st.pryce
        out.append(f"- **Degrees of freedom**: {p.dof}; structural index {p.index}"
                   + (f"; state y = ({', '.join(map(str, comp.reduction.states))})"
                      if comp.reduction is not None else ""))
    return out


def _motion_block(comp: Compilation, on: OnTrajectory) -> list[str]:
    eom = comp.reduction
    names = _latex_names(comp)
    text = []
    if comp.variational is not None and comp.variational.projected:
        text.append("projected Lagrange-d'Alembert equations N^T EL = 0 (eq. glde):")
        for p in comp.variational.projected:
            text.append(f"  {p.label}: {_s(p.residual)} = 0")
    elif comp.variational is not None:
        text.append("projected Lagrange-d'Alembert equations: none (every variation vanishes)")
    if eom.algebraic:
        text.append("algebraic coordinates eliminated:")
        for a in eom.algebraic:
            text.append(f"  {a.name} = {_s(a.expr)}   (from {a.equation})")
    for r in eom.removed_factors:
        text.append(f"removable factor {_s(r.factor)} cancelled in {r.equation}")
    text.append("reduced equations:")
    for e in eom.equations:
        d = f"   [differentiated {e.differentiations}x]" if e.differentiations else ""
        text.append(f"  {e.label}: {_s(e.residual)} = 0{d}")
    how = "explicit" if eom.z_explicit is not None else \
        f"A z = b ({eom.A.shape[0]}x{eom.A.shape[0]}) solved for this page; the generated code solves it numerically"
    text.append(f"highest derivatives ({how}):")
    for zj in eom.highest:
        text.append(f"  {zj} = {_s(on.z[zj])}")
    for inv in eom.invariants:
        text.append(f"invariant {inv.label}: {_s(inv.expr)} = 0")
    out = ["```text", *text, "```", ""]
    for a in eom.algebraic:
        out.append(f"$$ {_tex(comp.model.jet.symbol(a.name), names)} = {_tex(a.expr, names)} $$")
        out.append("")
    for zj in eom.highest:
        out.append(f"$$ {_tex(zj, names)} = {_tex(on.z[zj], names)} $$")
        out.append("")
    return out


def _paper_table(a: Analysed) -> list[str]:
    head = {"paper": "The paper's equations (by label; \"spec header\": a claim of the spec's comments)",
            "textbook": "Textbook equations (the paper gives none for this example)",
            "new": "The spec's closed forms (\"spec header\") and the paper's equations (by label)"}[
        a.system.origin]
    out = [f"**{head}, checked on the compiler's trajectories**", "",
           "| eq. | as written | on the compiler's trajectories |", "|---|---|---|"]
    for eq, r in zip(a.system.equations, a.results):
        if r.holds is None:
            verdict = "not checked" + (": " + r.detail if r.detail else "")
        else:
            verdict = "holds" if r.holds else "**does not hold**"
            if r.detail:
                verdict += ": " + r.detail
        if eq.note:
            verdict += f" ({eq.note})"
        out.append(f"| {eq.label} | `{_cell(eq.text)}`<br>${_cell(eq.latex)}$ | {_cell(verdict)} |")
    out.append("")
    return out


def _thermo_lines(a: Analysed) -> list[str]:
    comp = a.comp
    eom = comp.reduction
    th = comp.thermodynamics
    if th is None:
        return ["- **Thermodynamics**: not checked (no equations of motion)"]
    socs = comp.model
    rate = _shown(th.energy_rate if th.energy_rate is not None else energy_rate(eom, a.on), eom)
    zero, how = _vanishes(rate, eom)
    out = [f"- **Energy**: E = ⟨FL(v), v⟩ − L = `{_s(eom.energy)}`; along trajectories "
           + (f"dE/dt = 0 {how}".rstrip() if zero else f"dE/dt = `{_s(rate)}`")]
    if socs.thermo is not None:
        if th.heat_supplied is not None:
            out.append(f"- **Energy balance (ECP, eq. (cke))**: heat supplied ⟨đQ, v⟩ = "
                       f"`{_s(_shown(th.heat_supplied, eom))}`: "
                       + ("**holds**" if th.energy_balance_ok else "**fails**"))
        for chk in th.legendre:
            ok = chk.dimension_ok and chk.theta_vanishes
            out.append(f"- **Legendre (eq. (ee))**: subsystem {chk.subsystem}: "
                       + ("yes" if ok else "**no**"))
        if socs.thermo.forces:
            failed = {name for name, _, _ in th.first_law_failures}
            for sub in socs.thermo.subsystems:
                if sub.name not in failed:
                    out.append(f"- **First law of subsystem {sub.name}**: holds")
            for name, rate, expected in th.first_law_failures:
                sub = next(x for x in socs.thermo.subsystems if x.name == name)
                out.append(f"- **First law of subsystem {name}**: **fails**: along trajectories "
                           f"{sub.energy}' − (heat in − power of its forces) = "
                           f"`{_s(_shown(rate - expected, eom))}`")
        sl = th.second_law
        if sl is not None:
            out.append(f"- **Second Law (eq. (cond))**: σ = `{_s(sl.sigma)}`: **{sl.verdict}**"
                       + (f" (sum of {', '.join(f'`{_s(t)}`' for t in sl.terms)})" if sl.terms else "")
                       + (f"; σ < 0 at {_witness_text(sl.witness)}" if sl.witness else ""))
    else:
        out.append("- **Thermodynamic checks**: the spec declares no subsystems (a hand-written triple), so "
                   "only the consistency lint runs"
                   + (" (passed)" if comp.ok else ""))
        if a.output_law is not None:
            ol = a.output_law
            out.append(f"- **Second Law, on the output `{ol.output}`** (evaluated here with the checks of "
                       f"the thermodynamics stage): σ = `{_s(ol.sigma)}`: **{ol.verdict}**"
                       + (f"; σ < 0 at {_witness_text(ol.witness)}" if ol.witness else ""))
    if a.system.counterparts:
        out.append("- **The same system in other specs**: "
                   + ", ".join(f"[{spec}](#{_anchor(spec)})" for spec in a.system.counterparts))
    return out


def _diagnostic_lines(comp: Compilation) -> list[str]:
    shown = [d for d in comp.diagnostics if d.severity in ("error", "warning")]
    if not shown:
        return []
    out = ["", "Diagnostics of `socs check` (first lines):", "", "```text"]
    for d in shown:
        out.append(d.render().split("\n")[0])
    out += ["```"]
    return out


def _system_section(k: int, a: Analysed) -> list[str]:
    sys_ = a.system
    comp = a.comp
    out = [f'<a id="{_anchor(sys_.spec)}"></a>', "",
           f"### {k}. {sys_.title}: `{sys_.spec}`", ""]
    origin = {"paper": "the paper", "textbook": "the paper", "new": "a new system"}[sys_.origin]
    out.append(f"- **Spec**: {_spec_link(sys_.spec)} ({origin}: {sys_.sections})")
    if sys_.labels:
        out.append(f"- **Equation labels**: {sys_.labels}")
    out += _structure_lines(comp)
    if sys_.discrepancies:
        out.append("- **Discrepancies**: " + ", ".join(f"[{d.upper()}](#{d})" for d in sys_.discrepancies))
    if sys_.remark:
        out += ["", sys_.remark]
    out.append("")
    if comp.reduction is not None:
        out.append("**Equations of motion derived by the compiler**")
        out.append("")
        out += _motion_block(comp, a.on)
    elif comp.variational is not None and comp.variational.projected:
        out += ["**No equations of motion**: the projected equations are", "", "```text"]
        out += [f"{p.label}: {_s(p.residual)} = 0" for p in comp.variational.projected]
        out += ["```", ""]
    out += _paper_table(a)
    out += _thermo_lines(a)
    out += _diagnostic_lines(comp)
    out.append("")
    return out


def _verdict_cells(a: Analysed) -> tuple[str, str, str]:
    checked = [(eq, r) for eq, r in zip(a.system.equations, a.results) if r.holds is not None]
    holding = sum(1 for _, r in checked if r.holds)
    eqs = f"{holding}/{len(checked)} hold" if checked else "—"
    expected = sum(1 for eq, r in checked if not r.holds and not eq.holds)
    unexpected = sum(1 for eq, r in checked if r.holds != eq.holds)
    if expected:
        eqs += f"; {expected} expected not to (named in the table)"
    if unexpected:
        eqs += f"; **{unexpected} unexpected**"
    comp = a.comp
    th = comp.thermodynamics
    if th is None:
        energy, law = "—", "—"
    elif comp.model.thermo is not None:
        energy = "balance holds" if th.energy_balance_ok else "**balance fails**"
        law = th.second_law.verdict if th.second_law is not None else "—"
        if law == "violated":
            law = "**violated**"
    else:
        rate = _shown(th.energy_rate if th.energy_rate is not None else energy_rate(comp.reduction, a.on),
                      comp.reduction)
        zero, how = _vanishes(rate, comp.reduction)
        energy = f"dE/dt = `{_s(rate)}`" if not zero else "dE/dt = 0" + (" on the invariants" if how else "")
        if a.output_law is not None:
            law = a.output_law.verdict + f" (output `{a.output_law.output}`)"
            if a.output_law.verdict == "violated":
                law = "**" + law + "**"
        else:
            law = "not checked (no subsystems)"
    return eqs, energy, law


# ---------------------------------------------------------------------------
# the figures and the discrepancies
# ---------------------------------------------------------------------------
def _g4(x: float) -> str:
    return f"{x:.4g}"


def _figures(analysed) -> list[str]:
    from socs_compiler.runtime import api
    p = {q.name: float(q.default) for q in analysed["piston_dissipative"].comp.model.parameters}
    model = api.load(str(ROOT / "specs" / "piston_dissipative.socs")).compile("numpy")
    # LSODA (compiled, with the generated Jacobian) at rtol 1e-10: 1/4 of the time of
    # scipy's pure-Python Radau at the default 1e-8, and 10x less energy drift
    r = model.simulate(t_end=50, method="LSODA", rtol=1e-10, atol=1e-12)
    total = r["entropy"]
    increments = [b - a for a, b in zip(total[:-1], total[1:])]
    monotone = min(increments) >= -1e-9 * max(abs(v) for v in total)
    energy = r["energy"]
    drift = max(abs(e - energy[0]) for e in energy)
    return [
        '<a id="figures"></a>', "",
        "## The figures of Sec. 2.3 (dissipative piston)", "",
        "The paper integrates the dissipative piston with g = 9, m = 1, κ = 0.2, μ = 0.8, ν = 0.5, "
        "N0 R = 1, α = 3/2 from x(0) = 15, ẋ(0) = 0, T(0) = 25, T_c(0) = 20, with S0 = 0 = S_c0: the "
        "defaults of `specs/piston_dissipative.socs`. The two figures are made by "
        "`socs simulate specs/piston_dissipative.socs --t-end 20 --plot \"docs/piston_dissipative_{panel}.png\"` "
        "(see [simulate.md](simulate.md)).", "",
        "| Figure G3: position x (blue), gas temperature T (red), container temperature T_c (yellow) | "
        "Figure G4: S + S_c (red), S (blue), S_c (yellow) |", "|---|---|",
        "| ![temperatures and position](piston_dissipative_temperatures.png) | "
        "![entropies](piston_dissipative_entropies.png) |", "",
        "A run of the generated numpy code to t = 50 (LSODA, rtol 1e-10) for this page:", "",
        f"- at t = 50: x = {_g4(r['x'][-1])}, T = {_g4(r['T'][-1])}, T_c = {_g4(r['T_c'][-1])}, "
        f"E = {_g4(energy[-1])}: the equilibrium T = T_c = E/3, m g = N0 R T/x "
        f"(E/3 = {_g4(energy[0] / 3)}, N0 R T/(m g) = {_g4(p['N0'] * p['R'] * r['T'][-1] / (p['m'] * p['g']))});",
        f"- the total entropy S + S_c is {'nondecreasing' if monotone else '**not monotone**'} at all "
        f"{len(total)} output points, as Figure G4 shows, while S and S_c are not monotone;",
        f"- the total energy is conserved (eq. (ce)) to {drift:.0e}.", ""]


def _variant(spec: str, old: str, new: str) -> Compilation:
    text = (ROOT / "specs" / f"{spec}.socs").read_text(encoding="utf-8")
    if old not in text:
        raise RuntimeError(f"specs/{spec}.socs no longer contains {old!r}")
    return _compile(spec, text.replace(old, new))


@dataclass(frozen=True)
class Discrepancy:
    id: str
    title: str
    where: str
    paper: str
    compiler: str
    specs: tuple[str, ...]
    evidence: Callable[[dict], list[str]] | None = None


def _evidence_alpha(analysed):
    old = "entropy_var:         δS = N0*R*(δV/V + alpha*δT/T)"
    comp = _variant("piston_isothermal", old, old.replace("+ alpha", "- alpha"))
    errors = [d.render() for d in comp.diagnostics if d.severity == "error"]
    return ["With the paper's sign in `specs/piston_isothermal.socs`, `socs check` stops with:", "",
            "```text", *errors, "```"]


def _evidence_fourier(analysed):
    old = "fourier:           (m*x'' + m*g)*x' + U_c' = kappa*A_h*(T - T_c)"
    comp = _variant("piston_dissipative", old, old.replace("= kappa", "= -kappa"))
    eom = comp.reduction
    on = OnTrajectory(eom)
    rate = _shown(on(comp.model.jet.symbol("T", 1)), eom)
    good = analysed["piston_dissipative"].comp
    good_rate = _shown(analysed["piston_dissipative"].on(good.model.jet.symbol("T", 1)), good.reduction)
    return [f"With the listing's sign the compiler derives T' = `{_s(rate)}`: the gas warms up when it is "
            f"hotter than its container. With the sign of (Fl) it derives T' = `{_s(good_rate)}`, "
            "which is (Ec:ECF2)."]


def _evidence_gas_work(analysed):
    paper = analysed["thermodynamic/piston_dissipative_paper"].comp.thermodynamics
    phys = analysed["piston_dissipative_physical"].comp.thermodynamics
    eom = analysed["thermodynamic/piston_dissipative_paper"].comp.reduction
    socs = eom.socs
    lines = [f"`specs/thermodynamic/piston_dissipative_paper.socs` (the paper's triple, annotated): "
             f"σ = `{_s(paper.second_law.sigma)}`, **{paper.second_law.verdict}**"
             + (f" (σ < 0 at {_witness_text(paper.second_law.witness)})" if paper.second_law.witness else "")
             + "."]
    for name, rate, expected in paper.first_law_failures:
        sub = next(x for x in socs.thermo.subsystems if x.name == name)
        lines.append(f"The first law of subsystem {name} fails: {sub.energy}' − (heat in − power of its "
                     f"forces) = `{_s(_shown(rate - expected, eom))}`.")
    lines.append(f"`specs/piston_dissipative_physical.socs`: σ = `{_s(phys.second_law.sigma)}`, "
                 f"**{phys.second_law.verdict}**.")
    return [" ".join(lines)]


def _evidence_bath(analysed):
    hand = analysed["piston_dissipative_bath"].output_law
    td = analysed["thermodynamic/piston_dissipative_bath"].comp.thermodynamics.second_law
    return [f"The output `entropy_production` of `specs/piston_dissipative_bath.socs` (the paper's listing) "
            f"is σ = `{_s(hand.sigma)}` on the trajectories: **{hand.verdict}**"
            + (f" (σ < 0 at {_witness_text(hand.witness)})" if hand.witness else "")
            + f". With the work in the gas balance (`specs/thermodynamic/piston_dissipative_bath.socs`) "
              f"σ = `{_s(td.sigma)}`: **{td.verdict}**."]


def _evidence_tt(analysed):
    comp = analysed["wagon_bath"].comp
    s = Names(comp)
    mu, nu, kappa, Tb = s("mu"), s("nu"), s("kappa"), s("T_b")
    x1 = sp.diff(_xt(s), TIME)
    left = sp.factor(sp.simplify(nu * sp.diff(_tt(s), TIME) - mu * x1 ** 2 + kappa * (_tt(s) - Tb)))
    # the numbers: the spec's defaults, x'(0) = 1, T(0) = 1, at t = 10
    from socs_compiler.runtime import api
    r = api.load(str(ROOT / "specs" / "wagon_bath.socs")).compile("numpy").simulate(t_end=10)
    defaults = comp.model.parameter_defaults()
    at = {**defaults, V0_DOT: sp.Float(r["x'"][0]), T_INIT: sp.Float(r["T"][0]), TIME: 10, X0: 0}
    paper = float(_tt(s).xreplace(at))
    fixed = float(_tt_corrected(s).xreplace(at))
    return [f"Substituting (xt) and (tt) into (nce) leaves ν T' − μ ẋ² + κ (T − T_b) = `{_s(left)}`, "
            "zero only for κ = 0 (then (tt) reduces to (tdt) with T_0 = T(0)). The solution of (nce) is "
            "T(t) = T_b + (T_0 − T_b − B) e^(−κt/ν) + B e^(−2μt/m) with B = m μ ẋ0²/(κ m − 2 μ ν) "
            "(the table of [wagon_bath](#wagon_bath) checks it on the compiler's equations). "
            f"With the defaults of `specs/wagon_bath.socs` (ẋ0 = 1, T_0 = 1) a simulation gives "
            f"T(10) = {r['T'][-1]:.6g}; the corrected formula gives {fixed:.6g}, (tt) gives {paper:.6g}."]


def _evidence_equilibrium(analysed):
    comp = analysed["piston_adiabatic"].comp
    s = Names(comp)
    on = analysed["piston_adiabatic"].on
    g = _gamma(s)
    right = (s("k") * s("A") ** (1 - g) / (s("m") * s("g"))) ** (1 / g)
    at = sp.simplify(on.z[comp.reduction.highest[0]].xreplace({s("x"): right, s("x", 1): 0}))
    return [f"m g = k A^(1−γ) x^(−γ) gives x* = (k A^(1−γ)/(m g))^(1/γ), at which the compiler's ẍ is "
            f"`{_s(at)}`; at the paper's x* it is not zero (table of [piston_adiabatic](#piston_adiabatic)). "
            "With the figure values of Sec. 2.2.2, m = g = A = k = 1, both are 1: the graph of H and the orbits "
            "are not affected."]


def _evidence_tdt(analysed):
    comp = analysed["wagon_isolated"].comp
    s = Names(comp)
    return [f"At t = 0 (tdt) gives T(0) = `{_s(_tdt(s).subs(TIME, 0))}`: its T_0 is the final temperature "
            "T(∞); in (tt) T(0) = T_0; and (Ec:CF EE) uses T_0 for the reference temperature of the "
            "entropy. The compiler's specs keep T0 for the entropy reference and take T(0) from "
            "`initial:`; with T_0 = T(∞), (xt) and (tdt) solve the compiler's equations "
            "(table of [wagon_isolated](#wagon_isolated))."]


def _evidence_helmholtz(analysed):
    comp = analysed["piston_isothermal_helmholtz"].comp
    projected = comp.variational.projected
    return ["The compiler's projected Lagrange-d'Alembert equation is "
            + ", ".join(f"{p.label}: `{_s(p.residual)} = 0`" for p in projected)
            + ", i.e. (nei); (rei) are the constraints (q1), (ck)."]


def _evidence_rei(analysed):
    a = analysed["piston_isothermal"]
    r = a.results[a.system.equations.index(REI_ENTROPY)]
    return [f"On the compiler's trajectories S − S0 − N0 R ln(x/x0) is constant but not zero ({r.detail}); "
            "it vanishes for V0 = A x0. The derivative form Ṡ = N0 R ẋ/x holds."]


def _evidence_no_heat_law(analysed):
    t = TIME
    m, mu, nu, T0, S0 = sp.symbols("m mu nu T0 S0", positive=True)
    x, T = sp.Function("x")(t), sp.Function("T")(t)
    S = nu * sp.log(T / T0) + S0
    Edot = sp.diff(m * sp.diff(x, t) ** 2 / 2 + nu * T, t)
    margin = sp.diff(S, t) - Edot / T
    margin = sp.simplify(margin.subs(sp.diff(x, t, 2), -mu * sp.diff(x, t) / m))
    shown = _s(margin.subs({sp.diff(x, t): sp.Symbol("x'"), T: sp.Symbol("T")}))
    return [f"With đQ = dE (the paper's ECP), (Ec:CF EE) and (AH:Newq): Ṡ − Ė/T = `{shown}` ≥ 0 for "
            "every temperature history T(t)."]


DISCREPANCIES: tuple[Discrepancy, ...] = (
    Discrepancy(
        "d1", "The sign of α in the linearised entropy of the ideal gas",
        "Sec. 3.3.2, eq. (cv) (used again in Sec. 3.3.3)",
        "δS = N0 R (δV/V − α δT/T), which is not the linearisation of eq. (ck) "
        "S = S0 + N0 R ln(T^α V/(T0^α V0)); the paper itself writes + α in Sec. 3.3.4.",
        "δS = N0 R (δV/V + α δT/T). The consistency lint of the thermodynamics stage rejects a "
        "variational constraint that is not the linearisation of its state equation. Since δT = 0 "
        "there, the trajectories do not change.",
        ("piston_isothermal", "piston_isothermal_helmholtz"), _evidence_alpha),
    Discrepancy(
        "d2", "The sign of Fourier's law for the container",
        "Sec. 3.3.4, the C_K listing Ė_mec + U̇_c = −κ𝒜(T − T_c); Sec. 2.3, the sentence before eq. (Fl) "
        "(\"must be equal to −κ𝒜(T − T_c)\")",
        "Both have the opposite sign of eq. (Fl) itself, (m ẍ + m g) ẋ + ν Ṫ_c = κ𝒜(T − T_c), of "
        "eq. (Ec:ECF2) derived from it, and of Fourier's law (heat flows from the hotter gas into the "
        "container).",
        "Eq. (Fl): (m x'' + m g) x' + U_c' = kappa A_h (T − T_c), with A_h = a_h x.",
        ("piston_dissipative", "thermodynamic/piston_dissipative_paper"), _evidence_fourier),
    Discrepancy(
        "d3", "The dissipative piston's gas does work on the piston but its energy balance has no work term",
        "Sec. 2.3, eqs. (Ec:ECF1), (ce), (Fl), (Ec:ECF2); Sec. 3.3.4",
        "Newton's law m ẍ = −m g + P A − μ ẋ (Ec:ECF1) lets the pressure push the piston, but (Fl) and "
        "(ce) give α N0 R Ṫ = κ𝒜(T_c − T) (Ec:ECF2): the work P A ẋ is drawn from the container, and "
        "the entropy production has the extra term N0 R (ẋ/x)(1 − T/T_c), negative for ẋ > 0 and "
        "T > T_c. The remark after Figure G4 (\"for another choice of parameters, some curves do not "
        "satisfy the Second Law\") allows for it; this term is where it comes from.",
        "`specs/piston_dissipative.socs` keeps the paper's model (it reproduces Figures G3, G4); "
        "`specs/thermodynamic/piston_dissipative_paper.socs` annotates it so that the checks name the "
        "cause; `specs/piston_dissipative_physical.socs` is the consistent model: each subsystem pays "
        "for the force it exerts (eq. (fvw)), U' = −P A x' − κ A_h (T − T_c), "
        "U_c' = μ x'² + κ A_h (T − T_c).",
        ("piston_dissipative", "thermodynamic/piston_dissipative_paper", "piston_dissipative_physical"),
        _evidence_gas_work),
    Discrepancy(
        "d4", "The same missing work in the bath example",
        "Sec. 3.4.6, the example at the end of Sec. 3.4: U̇ = −κ_i 𝒜_i (T − T_c)",
        "The gas balance again has no work term although 𝓕 = (−μ ẋ + P A, ...) lets the gas push the "
        "piston; the paper asks to discard the trajectories that violate (cond).",
        "`specs/piston_dissipative_bath.socs` keeps the paper's listing; "
        "`specs/thermodynamic/piston_dissipative_bath.socs` builds the gas balance with the work, "
        "U' = −P A x' − κ A_h (T − T_c), and its σ is proved nonnegative. The bath heat enters (cond) "
        "at the container's temperature T_c, the subsystem that receives it.",
        ("piston_dissipative_bath", "thermodynamic/piston_dissipative_bath"), _evidence_bath),
    Discrepancy(
        "d5", "The temperature of the wagon in a bath, eq. (tt)",
        "Sec. 2.1.2, eq. (tt)",
        "T(t) = −(T_b − T_0 − m ẋ0²/(2ν)) e^(−κt/ν) − (m ẋ0²/(2ν)) e^(−2μt/m) + T_b does not solve "
        "(nce) unless κ = 0: its friction-heating term −(m ẋ0²/(2ν)) e^(−2μt/m) is the one of (tdt), "
        "which solves the equation only without the bath.",
        "The compiler integrates (nce) itself (the equation is right; only its closed-form solution is "
        "wrong); the header of `specs/wagon_bath.socs` gives the corrected closed form.",
        ("wagon_bath",), _evidence_tt),
    Discrepancy(
        "d6", "The equilibrium of the adiabatic piston",
        "Sec. 2.2.2: (q*, p*) = (k A^(1−γ)/(m g), 0)",
        "The power 1/γ is missing: the equilibrium of (Ec:EA Newton) is "
        "q* = (k A^(1−γ)/(m g))^(1/γ).",
        "Nothing to choose (the equilibrium is not an input); the header of "
        "`specs/piston_adiabatic.socs` gives the corrected formula (both are 1 for its defaults).",
        ("piston_adiabatic",), _evidence_equilibrium),
    Discrepancy(
        "d7", "Three meanings of T_0 in the wagon's formulas",
        "Sec. 2.1.1, eqs. (Ec:CF EE) and (tdt); Sec. 2.1.2, eq. (tt)",
        "T_0 is the reference temperature of the entropy in (Ec:CF EE), the final temperature in (tdt) "
        "and the initial temperature in (tt).",
        "T0 is the entropy reference (a parameter); initial temperatures are given in `initial:`.",
        ("wagon_isolated", "wagon_bath"), _evidence_tdt),
    Discrepancy(
        "d8", "(nei) and (rei) swapped in the Helmholtz-energy description",
        "Sec. 3.3.3: \"the generalized Lagrange-D'Alembert equation, together with the constraints "
        "T = T0 and Ax = V, give exactly the Eq. (rei). The Eqs. (nei) are obtained from (q1) and (ck).\"",
        "The roles are the other way round: the variational principle gives Newton's law (nei), and "
        "(q1), (ck) give the observables (rei).",
        "The header of `specs/piston_isothermal_helmholtz.socs` states the correct attribution.",
        ("piston_isothermal_helmholtz",), _evidence_helmholtz),
    Discrepancy(
        "d9", "The entropy of the isothermal piston, eq. (rei)",
        "Sec. 2.2.3, eq. (rei): S(t) = S0 + N0 R ln(x(t)/x0)",
        "With (Ec:GI3) at T = T0 and V = A x, S = S0 + N0 R ln(A x/V0): (rei) holds only for V0 = A x0, "
        "i.e. its S0 is the entropy at the initial position, not the S0 of (Ec:GI3).",
        "The state equation (Ec:GI3) with its own S0, T0, V0.",
        ("piston_isothermal",), _evidence_rei),
)

REMARKS: tuple[Discrepancy, ...] = (
    Discrepancy(
        "r1", "The Second Law restricts nothing for the wagon without a heat law",
        "Sec. 2.1.2 and the end of Sec. 3.2: without a heat law \"we must ask the trajectories to "
        "satisfy the Second Law\", dS ≥ dE/T",
        "Not an error: with đQ = dE, (Ec:CF EE) and (AH:Newq), dS − dE/T = μ ẋ²/T dt ≥ 0 on every "
        "curve, so the condition discards no trajectory.",
        "`specs/wagon_bath_no_fourier.socs` is reported under-determined (T, S, U left free).",
        ("wagon_bath_no_fourier",), _evidence_no_heat_law),
)


def _discrepancy_section(d: Discrepancy, analysed: dict, level: str = "###") -> list[str]:
    out = [f'<a id="{d.id}"></a>', "", f"{level} {d.id.upper()}. {d.title}", "",
           f"- **Where**: {d.where}", f"- **The paper**: {d.paper}", f"- **The compiler uses**: {d.compiler}",
           "- **Specs**: " + ", ".join(f"[{s}](#{_anchor(s)})" for s in d.specs), ""]
    if d.evidence is not None:
        out += ["**Evidence** (computed for this page):", ""] + d.evidence(analysed) + [""]
    return out


# ---------------------------------------------------------------------------
# the page
# ---------------------------------------------------------------------------
@dataclass
class Reproduction:
    text: str
    surprises: list[str]


# specs/multibody/ holds the multibody benchmarks of issue 16 (Bari test set and
# textbook mechanisms), not systems of the paper; they are verified by
# benchmarks/multibody_reference.py and tests/test_multibody_specs.py; specs/units/ holds
# specs of the page with physical units (issue 21), verified by tests/test_units.py
NOT_ON_THE_PAGE = ("multibody/", "units/")


def _spec_names() -> list[str]:
    specs = sorted(p.relative_to(ROOT / "specs").with_suffix("").as_posix()
                   for p in (ROOT / "specs").rglob("*.socs"))
    return [s for s in specs if not s.startswith(NOT_ON_THE_PAGE)]


def build() -> Reproduction:
    covered = [s.spec for s in SYSTEMS]
    missing = sorted(set(_spec_names()) - set(covered))
    if missing:
        raise RuntimeError("specs without an entry in paper_reproduction.SYSTEMS: " + ", ".join(missing))
    analysed = {s.spec: analyse(s) for s in SYSTEMS}
    surprises = []
    for a in analysed.values():
        for eq, r in zip(a.system.equations, a.results):
            if r.holds is not None and r.holds != eq.holds:
                surprises.append(f"{a.system.spec}: {eq.label} `{eq.text}`: expected "
                                 f"{'to hold' if eq.holds else 'not to hold'}, got {r.detail or r.holds}")
    out = [f"<!-- generated by `{COMMAND}`; do not edit: `{COMMAND} --check` "
           "(tests/test_hash_seed.py) fails when this file is out of date -->", "",
           "# The paper, reproduced", "",
           f"The reference of this project is {PAPER}. This page sets, for each of its systems and for the "
           "other specs of `specs/`, the equations of motion the compiler derives beside the paper's own "
           "equations (transcribed by hand, with the paper's labels, in `tools/paper_reproduction.py`), "
           "the verdicts of the structural and thermodynamic checks, the figures, and every discrepancy found "
           "in the paper.", "",
           "Each of the paper's equations is checked symbolically on the compiler's trajectories: the algebraic "
           "coordinates are replaced by their formulas and the highest derivatives by the solution of "
           "A(y) z = b(y); an equation *holds* when what is left vanishes identically (for every parameter "
           "value, not only the defaults). A closed-form solution x(t), T(t) is substituted into the "
           "compiler's equations of motion; a conserved quantity has a vanishing derivative.", "",
           f"Regenerate with `{COMMAND}` (about 20 s).", "",
           "## Summary", "",
           "| # | spec | paper | structure | DOF | equations checked | energy | Second Law |",
           "|---|---|---|---|---|---|---|---|"]
    for k, a in enumerate(analysed.values(), 1):
        st = a.comp.structure
        dof = st.pryce.dof if st is not None and st.pryce is not None else "—"
        eqs, energy, law = _verdict_cells(a)
        out.append(f"| {k} | [`{a.system.spec}`](#{_anchor(a.system.spec)}) | {a.system.sections} | "
                   f"{st.verdict if st else '—'} | {dof} | {eqs} | {_cell(energy)} | {_cell(law)} |")
    out += ["", "Where an equation does not hold, the paper's equation and the spec differ on purpose "
            "(a discrepancy of the paper, listed below) or the equation is a corrected one; every such case "
            "is named in the tables.", ""]
    out += ["## Discrepancies found in the paper", "",
            "Each is recorded where it matters in the header comment of the specs, which follow the "
            "derivation rather than the misprint.", ""]
    for d in DISCREPANCIES:
        out += _discrepancy_section(d, analysed)
    out += ["### Remarks", "", "Not errors, but worth knowing when reading the paper.", ""]
    for d in REMARKS:
        out += _discrepancy_section(d, analysed, level="####")
    out += _figures(analysed)
    out += ["## The systems", ""]
    for k, a in enumerate(analysed.values(), 1):
        out += _system_section(k, a)
    text = "\n".join(out).rstrip("\n") + "\n"
    while "\n\n\n" in text:
        text = text.replace("\n\n\n", "\n\n")
    return Reproduction(text, surprises)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=COMMAND, description=__doc__.split("\n")[0])
    parser.add_argument("--output", "-o", default=str(DEFAULT_OUTPUT),
                        help="the file to write (default docs/paper-reproduction.md)")
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 if the file differs from what would be written")
    args = parser.parse_args(argv)
    rep = build()
    for s in rep.surprises:
        print(f"paper_reproduction: warning: {s}", file=sys.stderr)
    path = Path(args.output)
    if args.check:
        current = path.read_text(encoding="utf-8") if path.is_file() else None
        if current != rep.text:
            print(f"{path} is out of date: run `{COMMAND}`"
                  + ("" if path == DEFAULT_OUTPUT else f" --output {path}"), file=sys.stderr)
            return 1
        print(f"{path} is up to date")
        return 0
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(rep.text, encoding="utf-8")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
