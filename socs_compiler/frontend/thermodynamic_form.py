"""Thermo-mechanical systems given by their thermodynamic data (paper Sec. 3.4).

Part of the ``model`` stage.  A spec may describe Q = M x T by its simple
subsystems (contact coordinates T, S, U and intensive/extensive pairs, with
state equations or a fundamental equation U = Phi(y, S), Appendix eqs. (U),
(ee)), its mechanical Lagrangian L_mec, its heat 1-form đQ (heat flows between
subsystems and with a bath) and its external-force map F (eq. fvw).  This
module holds that data and builds from it the pieces of the SOCS triple
(docs/thermodynamic-form.md):

- L = L_mec - sum_k U_k                                    (Sec. 3.4, Definition)
- C_K: the state equations (N), the energy balance C_{E,đQ}  (eq. cke) and the
  first law of every subsystem but the last;
- C_V: the linearised state equations (T N) and, per subsystem k, the work
  constraint delta U_k + sum_{F from k} F . delta q = 0      (eqs. fvw, cvf).

It returns plain (label, lhs, rhs) triples: the model stage wraps them in its
own Equation with the source location of the line they come from.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import sympy as sp

from ..diagnostics import Location
from ..symbolic.jet import JetSpace

BATH = "bath"
ROLES = ("temperature", "entropy", "energy", "intensive", "extensive", "fundamental")


@dataclass(frozen=True)
class Subsystem:
    """A simple thermodynamic system: theta = dU - T dS + sum x_i dy_i (Sec. 3.4)."""

    name: str
    temperature: str
    entropy: str
    energy: str
    pairs: tuple[tuple[str, str], ...]           # (intensive x_i, extensive y_i)
    state_equations: tuple[str, ...]             # labels of its C_K equations
    fundamental: sp.Expr | None = None           # Phi(y, S) of U = Phi (eq. U)
    location: Location | None = field(default=None, compare=False, repr=False)

    @property
    def coordinates(self) -> tuple[str, ...]:
        out = [self.temperature, self.entropy, self.energy]
        for x, y in self.pairs:
            out += [x, y]
        return tuple(out)


@dataclass(frozen=True)
class HeatFlow:
    """Heat per unit time from ``source`` to ``target`` (a subsystem or the bath)."""

    label: str
    source: str
    target: str
    rate: sp.Expr
    location: Location | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class Force:
    """A generalised force on a mechanical coordinate, paid by a subsystem's energy."""

    label: str
    subsystem: str
    coordinate: str
    force: sp.Expr
    location: Location | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class Thermodynamics:
    """The thermodynamic structure of a SOCS; ``generating`` when L_mec was given."""

    subsystems: tuple[Subsystem, ...]
    heat: tuple[HeatFlow, ...] = ()
    forces: tuple[Force, ...] = ()
    mechanical_lagrangian: sp.Expr | None = None

    @property
    def generating(self) -> bool:
        return self.mechanical_lagrangian is not None

    def subsystem(self, name: str) -> Subsystem:
        return next(s for s in self.subsystems if s.name == name)


def fundamental_state_equations(sub: Subsystem, phi: sp.Expr, jet: JetSpace):
    """U = Phi(y, S), T = dPhi/dS, x_i = -dPhi/dy_i (Appendix, eq. ee)."""
    out = [(f"{sub.name}_fundamental", jet.symbol(sub.energy), phi),
           (f"{sub.name}_temperature", jet.symbol(sub.temperature),
            sp.diff(phi, jet.symbol(sub.entropy)))]
    for x, y in sub.pairs:
        out.append((f"{sub.name}_{x}", jet.symbol(x), -sp.diff(phi, jet.symbol(y))))
    return out


def lagrangian(thermo: Thermodynamics, jet: JetSpace) -> sp.Expr:
    """L = L_mec - sum_k U_k (Sec. 3.4, Definition of a thermo-mechanical system)."""
    return thermo.mechanical_lagrangian - sum((jet.symbol(s.energy) for s in thermo.subsystems),
                                              sp.S.Zero)


def energy(L: sp.Expr, jet: JetSpace) -> sp.Expr:
    """E = <FL(v), v> - L."""
    return sum((jet.symbol(n, 1) * sp.diff(L, jet.symbol(n, 1)) for n in jet.names), sp.S.Zero) - L


def heat_into(thermo: Thermodynamics, name: str) -> sp.Expr:
    """Net heat per unit time into a subsystem, or into the system from the bath."""
    total = sp.S.Zero
    for h in thermo.heat:
        if name == BATH:
            if h.source == BATH:
                total += h.rate
            elif h.target == BATH:
                total -= h.rate
        else:
            if h.target == name:
                total += h.rate
            if h.source == name:
                total -= h.rate
    return total


def power_of_forces(thermo: Thermodynamics, name: str, jet: JetSpace) -> sp.Expr:
    """Power sum F . q' that subsystem ``name`` delivers to the mechanics."""
    return sum((f.force * jet.symbol(f.coordinate, 1) for f in thermo.forces if f.subsystem == name),
               sp.S.Zero)


def kinematic_equations(thermo: Thermodynamics, L: sp.Expr, jet: JetSpace):
    """C_{E,đQ} (eq. cke) and the first law of every subsystem but the last.

    The last first law is the difference of the energy balance and the others
    (with Newton's law from C_F), so stating it too would over-determine.
    Yields (label, lhs, rhs, subsystem name or None).
    """
    E = energy(L, jet)
    yield "energy_balance", jet.total_derivative(E), heat_into(thermo, BATH), None
    for sub in thermo.subsystems[:-1]:
        yield (f"first_law_{sub.name}", jet.symbol(sub.energy, 1),
               heat_into(thermo, sub.name) - power_of_forces(thermo, sub.name, jet), sub.name)


def linearisation(lhs: sp.Expr, rhs: sp.Expr, jet: JetSpace) -> tuple[sp.Expr, sp.Expr]:
    """delta of a state equation: sum_j df/dq_j delta q_j on both sides (T N, Sec. 3.4.4)."""
    def delta(e):
        return sum((sp.diff(e, jet.symbol(n)) * jet.variation(n) for n in jet.names), sp.S.Zero)
    return delta(lhs), delta(rhs)


def work_constraint(thermo: Thermodynamics, sub: Subsystem, jet: JetSpace):
    """delta U_k = - sum_{F from k} F . delta q (C_F, eqs. fvw, cvf)."""
    rhs = -sum((f.force * jet.variation(f.coordinate) for f in thermo.forces
                if f.subsystem == sub.name), sp.S.Zero)
    return f"work_{sub.name}", jet.variation(sub.energy), rhs


def entropy_production(thermo: Thermodynamics, jet: JetSpace) -> sp.Expr:
    """sigma = sum_k S_k' - sum_k (heat from the bath into k)/T_k (eq. cond)."""
    sigma = sum((jet.symbol(s.entropy, 1) for s in thermo.subsystems), sp.S.Zero)
    for h in thermo.heat:
        if h.source == BATH:
            sigma -= h.rate / jet.symbol(thermo.subsystem(h.target).temperature)
        elif h.target == BATH:
            sigma += h.rate / jet.symbol(thermo.subsystem(h.source).temperature)
    return sigma


__all__ = ["BATH", "ROLES", "Force", "HeatFlow", "Subsystem", "Thermodynamics", "energy",
           "entropy_production", "fundamental_state_equations", "heat_into", "kinematic_equations",
           "lagrangian", "linearisation", "power_of_forces", "work_constraint"]
