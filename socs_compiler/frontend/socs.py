"""The SOCS model (paper Definition "dsocs"): the output IR of the model stage.

A second order constrained system (L, C_K, C_V) on Q = M x T: its coordinates,
parameters, definitions, Lagrangian, kinematic and variational constraints,
initial values and outputs, as sympy expressions on the jet space of its
coordinates.  The tests on those expressions that the model stage and the
analysis stages both ask (linearity in the variations, identically zero) are
here too.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Iterable

import sympy as sp

from ..diagnostics import Location
from ..symbolic.jet import JetSpace, derivative_name
from . import thermodynamic_form as tf


@dataclass(frozen=True)
class Domain:
    """``name relation bound``, e.g. T > 0: sympy assumptions and run-time checks."""

    relation: str                     # > >= < <=
    bound: sp.Expr                    # constant: numbers and parameters

    def assumptions(self) -> tuple[tuple[str, bool], ...]:
        if self.bound == 0:
            key = {">": "positive", ">=": "nonnegative", "<": "negative", "<=": "nonpositive"}
            return ((key[self.relation], True), ("real", True))
        return (("real", True),)

    def contains(self, value: float, bound_value: float | None = None) -> bool:
        b = float(self.bound) if bound_value is None else bound_value
        return {">": value > b, ">=": value >= b, "<": value < b, "<=": value <= b}[self.relation]

    def text(self, name: str) -> str:
        return f"{name} {self.relation} {sp.sstr(self.bound)}"


@dataclass(frozen=True)
class Coordinate:
    name: str
    group: str                        # 'M' mechanical, 'T' thermodynamic
    domain: Domain | None = None
    description: str | None = None
    location: Location | None = field(default=None, compare=False, repr=False)
    unit: str | None = None           # '[m]' of the spec, as written without spaces


@dataclass(frozen=True)
class Parameter:
    name: str
    default: sp.Expr                  # an exact constant
    domain: Domain | None = None
    description: str | None = None
    location: Location | None = field(default=None, compare=False, repr=False)
    unit: str | None = None

    @property
    def symbol(self) -> sp.Symbol:
        return parameter_symbol(self.name, self.domain)


@dataclass(frozen=True)
class Definition:
    name: str
    expr: sp.Expr
    description: str | None = None
    location: Location | None = field(default=None, compare=False, repr=False)
    unit: str | None = None


@dataclass(frozen=True)
class Equation:
    """One constraint ``lhs = rhs``; kind is 'kinematic' (C_K) or 'variational' (C_V)."""

    label: str
    lhs: sp.Expr
    rhs: sp.Expr
    kind: str
    location: Location | None = field(default=None, compare=False, repr=False)

    @property
    def residual(self) -> sp.Expr:
        return self.lhs - self.rhs

    def text(self) -> str:
        return f"{sp.sstr(self.lhs)} = {sp.sstr(self.rhs)}"


@dataclass(frozen=True)
class InitialValue:
    name: str                         # coordinate
    order: int                        # 0: q(0), 1: q'(0)
    value: sp.Expr
    location: Location | None = field(default=None, compare=False, repr=False)

    @property
    def key(self) -> str:
        return derivative_name(self.name, self.order)


@dataclass(frozen=True)
class Output:
    name: str
    expr: sp.Expr
    description: str | None = None
    location: Location | None = field(default=None, compare=False, repr=False)
    derived: bool = False             # by the compiler (thermodynamic form), not the spec
    unit: str | None = None


# Outputs the compiler provides itself; a spec's output of the same name would pass
# its own formula for the compiler's (issue 17, class 5), so the names are reserved.
LAGRANGIAN_ENERGY = "lagrangian_energy"           # E = <FL(v), v> - L, every model
ENTROPY_PRODUCTION = "entropy_production"         # eq. cond, the thermodynamic form


def reserved_output(name: str, thermodynamic_form: bool) -> str | None:
    """Why ``name`` cannot be a spec's output, or None."""
    if name == LAGRANGIAN_ENERGY:
        return ("the compiler provides the Lagrangian's energy E = <FL(v), v> - L under "
                "that name")
    if name == ENTROPY_PRODUCTION and thermodynamic_form:
        return ("in the thermodynamic form the compiler derives the entropy production "
                "(eq. cond) from the subsystems under that name; give yours another name "
                "to compare them")
    return None


@dataclass(frozen=True)
class SOCS:
    """A second order constrained system (L, C_K, C_V) on Q = M x T."""

    name: str
    description: str | None
    coordinates: tuple[Coordinate, ...]
    parameters: tuple[Parameter, ...]
    definitions: tuple[Definition, ...]
    lagrangian: sp.Expr
    kinematic: tuple[Equation, ...]
    variational: tuple[Equation, ...]
    initial: tuple[InitialValue, ...] = ()
    outputs: tuple[Output, ...] = ()
    lagrangian_location: Location | None = field(default=None, compare=False, repr=False)
    path: str | None = field(default=None, compare=False)
    # thermodynamic structure (subsystems, đQ, forces), when the spec gives it
    thermo: tf.Thermodynamics | None = None
    time_unit: str | None = None      # 'time [h]'; None: seconds, or a spec without units

    @functools.cached_property
    def jet(self) -> JetSpace:
        # built once per model: its symbol tables are memoised, and a fresh
        # JetSpace per access made repeated lookups quadratic on long chains
        return jet_space(self.coordinates)

    @functools.cached_property
    def multiplier_outputs(self) -> tuple[str, ...]:
        """The labels of the C_V rows whose multiplier an output reads (multiplier(label))."""
        labels = {e.label for e in self.variational}
        asked = {s.name[len(MULTIPLIER_PREFIX):] for o in self.outputs for s in o.expr.free_symbols
                 if isinstance(s, sp.Symbol) and s.name.startswith(MULTIPLIER_PREFIX)}
        return tuple(sorted(asked & labels))

    def coordinate(self, name: str) -> Coordinate:
        return self.coordinates[self.jet.index(name)]       # jet order = coordinates order

    def group(self, group: str) -> tuple[Coordinate, ...]:
        return tuple(c for c in self.coordinates if c.group == group)

    @property
    def parameter_symbols(self) -> tuple[sp.Symbol, ...]:
        return tuple(p.symbol for p in self.parameters)

    def parameter_defaults(self) -> dict[sp.Symbol, sp.Expr]:
        return {p.symbol: p.default for p in self.parameters}


MULTIPLIER_PREFIX = "λ_"          # the multiplier of C_V row 'rod' is the symbol λ_rod


def multiplier_symbol(label: str) -> sp.Symbol:
    """The Lagrange multiplier of the C_V row ``label`` (see analysis.variational)."""
    return sp.Symbol(MULTIPLIER_PREFIX + label, real=True)


def jet_space(coordinates: Iterable[Coordinate]) -> JetSpace:
    coords = tuple(coordinates)
    return JetSpace(tuple(c.name for c in coords),
                    tuple(c.domain.assumptions() if c.domain else (("real", True),)
                          for c in coords))


def parameter_symbol(name: str, domain: Domain | None) -> sp.Symbol:
    return sp.Symbol(name, **dict(domain.assumptions() if domain else (("real", True),)))


# --------------------------------------------------------------------------
# Tests on the expressions of a SOCS (by the model stage and the analysis)
# --------------------------------------------------------------------------
def has_variation(expr: sp.Expr, jet: JetSpace | None) -> bool:
    """Whether expr holds a variation δq (no jet yet: no coordinates, no variation)."""
    if jet is None:
        return False
    return bool(expr.free_symbols & set(jet.variations()))


def variation_coefficients(expr: sp.Expr, jet: JetSpace,
                           deltas: dict | None = None) -> tuple[dict[str, sp.Expr], str | None]:
    """Coefficients of δq_j in a C_V residual, or an explanation of why it is not linear.

    ``deltas`` (δq symbol -> name) may be passed by callers that loop over many rows.
    """
    if deltas is None:
        deltas = {jet.variation(n): n for n in jet.names}
    present = expr.free_symbols & deltas.keys()
    if not present:
        return {}, "has no variation in it (a variational constraint is linear in the δq)"
    coeffs: dict[str, sp.Expr] = {}
    for d in sorted(present, key=sp.default_sort_key):
        c = sp.diff(expr, d)
        if c.free_symbols & deltas.keys():
            return {}, f"is not linear in the variations (in {d})"
        coeffs[deltas[d]] = c
    rest = expr.xreplace({d: sp.S.Zero for d in present})
    if not vanishes_identically(rest):
        return {}, "is not homogeneous in the variations (it has a term without any δq)"
    return coeffs, None


def vanishes_identically(expr: sp.Expr) -> bool:
    """Whether expr is identically zero, without expanding hostile input.

    ``sp.expand`` of ``(x + T + U)^1000`` does not finish: numeric probes at a
    few points first show (cheaply) that almost every expression is not
    zero; only expressions that vanish at every probe, or that no probe could
    evaluate, are expanded, and only when expanding them is cheap.
    """
    expr = sp.S.Zero + expr
    if expr == 0:
        return True
    symbols = sorted(expr.free_symbols, key=sp.default_sort_key)
    terms = sp.Add.make_args(expr)
    for k in range(3):
        # positive, incommensurate values: inside every domain 'x > 0' and
        # away from the zeros of the usual functions
        point = {s: sp.Float(1 + 0.37 * (i + 1) / (k + 2) + 0.011 * k, 30)
                 for i, s in enumerate(symbols)}
        try:
            values = [term.evalf(30, subs=point) for term in terms]
            if not all(v.is_number and v.is_finite for v in values):
                continue                      # undefined at this point: no verdict
            total = abs(sp.Add(*values).evalf(30))
            scale = sum((abs(v) for v in values), sp.S.Zero).evalf(30)
            if not (total.is_Number and scale.is_Number):
                continue
            if total > 1e-12 * scale:
                return False
        except (TypeError, ValueError, ArithmeticError, RecursionError):
            continue
    return _cheap_to_expand(expr) and sp.expand(expr) == 0


def _cheap_to_expand(expr: sp.Expr) -> bool:
    """No power of a sum with a large exponent, and not too many operations."""
    for p in expr.atoms(sp.Pow):
        if p.base.is_Add and p.exp.is_Integer and abs(p.exp) > 12:
            return False
    return sp.count_ops(expr) < 2000
