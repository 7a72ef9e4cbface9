"""Physical units of a spec: every equation dimensionally homogeneous (issue 21).

Part of the model stage, after the SOCS is built (docs/spec-language.md,
sec. 4.10).  A dimension is a product of pint's base dimensions ([length],
[mass], [time], [temperature], [substance], [current], [luminosity]) with
exponents that are sympy numbers, or expressions (``T^alpha/T0^alpha`` is
[temperature]^(alpha - alpha), dimensionless).  The walk over a sympy
expression computes the dimension of every node: the terms of a sum agree,
the arguments of log, exp, sin, ... and the exponents are dimensionless;
a name without a unit (in a spec that gives units to some) has an unknown
dimension, and a term that holds one is never an error.

A spec with no unit at all is not looked at (pint is not even imported).
"""

from __future__ import annotations

import re

import sympy as sp

from ..diagnostics import Diagnostics, Location
from ..symbolic.jet import TIME
from .syntax import ast
from .unit_text import UnitError, canonical, parse_unit

Dim = tuple                     # ((base dimension, sympy exponent), ...), sorted, non-zero
ONE: Dim = ()
ENERGY: Dim = (("[length]", sp.Integer(2)), ("[mass]", sp.Integer(1)), ("[time]", sp.Integer(-2)))
TEMPERATURE: Dim = (("[temperature]", sp.Integer(1)),)
ENTROPY: Dim = ENERGY[:2] + (("[temperature]", sp.Integer(-1)), ("[time]", sp.Integer(-2)))

_DIMENSIONLESS_ARGS = (sp.exp, sp.log, sp.sin, sp.cos, sp.tan, sp.sinh, sp.cosh, sp.tanh,
                       sp.asin, sp.acos, sp.atan, sp.asinh, sp.acosh, sp.atanh)
_SI = (("[mass]", "kg"), ("[length]", "m"), ("[time]", "s"), ("[temperature]", "K"),
       ("[substance]", "mol"), ("[current]", "A"), ("[luminosity]", "cd"))
_NAMED = {"N": "kg*m/s^2", "J": "kg*m^2/s^2", "W": "kg*m^2/s^3", "Pa": "kg/(m*s^2)",
          "J/K": "kg*m^2/(s^2*K)", "W/K": "kg*m^2/(s^3*K)", "J/mol": "kg*m^2/(s^2*mol)",
          "J/(mol*K)": "kg*m^2/(s^2*mol*K)", "W/(m^2*K)": "kg/(s^3*K)", "N/m": "kg/s^2",
          "W/m^2": "kg/s^3", "m/s": "m/s", "m/s^2": "m/s^2", "kg/s": "kg/s", "N*s/m": "kg/s"}


class UnitMismatch(Exception):
    """Raised by the walk: a message naming the two dimensions and the term."""


def dimension(unit_text: str) -> Dim:
    """The dimension of a unit text (already checked to parse)."""
    return _from_pint(parse_unit(unit_text).dimensionality)


def _from_pint(dimensionality) -> Dim:
    out = []
    for base, e in dict(dimensionality).items():
        r = sp.Rational(e).limit_denominator(1000) if isinstance(e, float) else sp.Integer(e)
        if r != 0:
            out.append((base, r))
    return tuple(sorted(out))


def _mul(a: Dim, b: Dim, k=1) -> Dim:
    d: dict = dict(a)
    for base, e in b:
        d[base] = sp.expand(d.get(base, 0) + k * e)
    return tuple(sorted((b, e) for b, e in d.items() if e != 0))


def _pow(a: Dim, k) -> Dim:
    return tuple(sorted((b, sp.expand(e * k)) for b, e in a if sp.expand(e * k) != 0))


def show(d: Dim | None) -> str:
    """A dimension in SI units: 'J/s' style names when one fits, else kg*m^2/s^3."""
    if d is None:
        return "unknown"
    if d == ONE:
        return "1 (dimensionless)"
    exps = dict(d)
    num, den = [], []
    for base, sym in _SI:
        e = exps.pop(base, 0)
        if e == 0:
            continue
        (num if e.could_extract_minus_sign() is False else den).append(
            (sym, e if e.could_extract_minus_sign() is False else -e))
    for base, e in sorted(exps.items()):
        num.append((base, e))

    def join(items):
        return "*".join(s if e == 1 else f"{s}^{e}" if e.is_Integer or e.is_Symbol
                        else f"{s}^({e})" for s, e in items)
    text = join(num) or "1"
    if den:
        text += "/" + (join(den) if len(den) == 1 else f"({join(den)})")
    named = next((n for n, v in _NAMED.items() if v == text), None)
    return f"{named} ({text})" if named and named != text else text


class Dimensions:
    """The dimension of every name of one model, and the walk."""

    def __init__(self, table: dict[sp.Symbol, Dim | None], scales: dict | None = None):
        self.table = table
        self.scales = scales or {}      # symbol -> its unit in SI base units (km: 1000)
        self.scale_notes: list[str] = []

    def scale(self, e: sp.Expr) -> float | None:
        """The factor of e's unit to SI (coherent units: 1), None when unknown."""
        if e.is_Number or e.is_NumberSymbol:
            return 1.0
        if e.is_Symbol:
            return self.scales.get(e)
        if e.is_Add:
            return next((k for a in e.args if (k := self.scale(a)) is not None), None)
        if e.is_Mul:
            out = 1.0
            for a in e.args:
                k = self.scale(a)
                if k is None:
                    return None
                out *= k
            return out
        if e.is_Pow:
            k = self.scale(e.args[0])
            if k is None or k == 1.0:
                return k
            return k ** float(e.args[1]) if e.args[1].is_Number else None
        if isinstance(e, (sp.Abs, sp.Min, sp.Max)):
            return self.scale(e.args[0])
        return 1.0 if isinstance(e, (*_DIMENSIONLESS_ARGS, sp.sign, sp.atan2)) else None

    def same_scale(self, a: sp.Expr, b: sp.Expr, what: str) -> None:
        """A note (warned once per statement) when two terms of one dimension have
        units of different scales (km and m): the code computes with the numbers."""
        ka, kb = self.scale(a), self.scale(b)
        if ka is not None and kb is not None and abs(ka - kb) > 1e-9 * max(abs(ka), abs(kb)):
            self.scale_notes.append(
                f"in {what}: the terms '{sp.sstr(a)}' and '{sp.sstr(b)}' have one dimension "
                f"but units of different scales (factor {ka / kb:.6g}); the generated code "
                "adds the numbers as they are")

    def of(self, e: sp.Expr) -> Dim | None:
        if e.is_Number or e.is_NumberSymbol or e in (sp.E, sp.pi):
            return ONE
        if e.is_Symbol:
            return self.table.get(e)
        if e.is_Add:
            return self.homogeneous(sp.Add.make_args(e), "a sum")
        if e.is_Mul:
            out = ONE
            for a in e.args:
                d = self.of(a)
                if d is None:
                    return None
                out = _mul(out, d)
            return out
        if e.is_Pow:
            base, ex = e.args
            dex = self.of(ex)
            if dex not in (ONE, None):
                raise UnitMismatch(f"the exponent '{sp.sstr(ex)}' has the dimension "
                                   f"{show(dex)}; an exponent must be dimensionless")
            db = self.of(base)
            if db is None or db == ONE:
                return db
            return _pow(db, ex)
        if isinstance(e, _DIMENSIONLESS_ARGS):
            for a in e.args:
                d = self.of(a)
                if d not in (ONE, None):
                    raise UnitMismatch(f"the argument '{sp.sstr(a)}' of {type(e).__name__}() "
                                       f"has the dimension {show(d)}; it must be dimensionless")
            return ONE
        if isinstance(e, sp.Abs):
            return self.of(e.args[0])
        if isinstance(e, sp.sign):
            self.of(e.args[0])
            return ONE
        if isinstance(e, sp.atan2):
            self.homogeneous(e.args, "the arguments of atan2()")
            return ONE
        if isinstance(e, (sp.Min, sp.Max)):
            return self.homogeneous(e.args, f"the arguments of {type(e).__name__}()")
        if isinstance(e, sp.Piecewise):
            return self.homogeneous([a for a, _ in e.args], "the branches of a piecewise value")
        dims = [self.of(a) for a in e.args if isinstance(a, sp.Expr)]
        return ONE if all(d == ONE for d in dims) else None

    def homogeneous(self, terms, what: str) -> Dim | None:
        first = None
        for term in terms:
            if term == 0:
                continue                    # 0 has every dimension
            d = self.of(term)
            if d is None:
                continue
            if first is None:
                first = (term, d)
            elif not _equal(d, first[1]):
                raise UnitMismatch(f"in {what}: the term '{sp.sstr(term)}' is {show(d)} but "
                                   f"'{sp.sstr(first[0])}' is {show(first[1])}")
            elif not self.scale_notes:
                self.same_scale(term, first[0], what)
        return first[1] if first is not None else None


def _equal(a: Dim, b: Dim) -> bool:
    return _mul(a, b, -1) == ONE


def declared_unit(unit: ast.Unit | None, diags: Diagnostics) -> str | None:
    """The canonical text of a declaration's unit, or None (no unit, or an error
    reported at the offending name or character)."""
    if unit is None:
        return None
    try:
        parse_unit(unit.text)
    except UnitError as exc:
        loc = unit.location
        diags.error(exc.message, Location(loc.source, loc.line, loc.col + exc.offset, exc.length))
        return None
    return canonical(unit.text)


def has_units(socs) -> bool:
    return socs.time_unit is not None or any(
        x.unit is not None for group in (socs.coordinates, socs.parameters, socs.definitions,
                                         socs.outputs) for x in group)


def check_units(socs, diags: Diagnostics) -> None:
    """The dimensional checks of a built SOCS (nothing when it has no units)."""
    if not has_units(socs):
        return
    jet = socs.jet
    table: dict = {}
    time = (("[time]", sp.Integer(1)),)
    table[TIME] = time
    missing = [x.name for x in (*socs.coordinates, *socs.parameters) if x.unit is None]
    if missing:
        diags.warning("units are given to some names but not to "
                      + ", ".join(f"'{n}'" for n in missing)
                      + ": terms with these names are not checked",
                      next((x.location for x in (*socs.coordinates, *socs.parameters)
                            if x.unit is not None), None))
    for c in socs.coordinates:
        d = dimension(c.unit) if c.unit is not None else None
        for k in range(3):
            table[jet.symbol(c.name, k)] = None if d is None else _mul(d, _pow(time, k), -1)
        table[jet.variation(c.name)] = d
    for p in socs.parameters:
        table[p.symbol] = dimension(p.unit) if p.unit is not None else None
    scales: dict = {}
    tscale = _scale(socs.time_unit or "s")
    for c in socs.coordinates:
        if c.unit is not None:
            k = _scale(c.unit)
            for j in range(3):
                scales[jet.symbol(c.name, j)] = k / tscale ** j
            scales[jet.variation(c.name)] = k
    for p in socs.parameters:
        if p.unit is not None:
            scales[p.symbol] = _scale(p.unit)
    scales[TIME] = tscale
    dims = Dimensions(table, scales)

    def run(loc, fn):
        dims.scale_notes = []
        try:
            fn()
            if dims.scale_notes:
                diags.warning(dims.scale_notes[0], loc)
        except UnitMismatch as exc:
            diags.error(f"dimensions do not match: {exc}", loc)
        except (ArithmeticError, TypeError, ValueError, AttributeError, RecursionError) as exc:
            diags.warning(f"the units of this statement could not be checked ({exc})", loc)

    def lagrangian():
        for term in sp.Add.make_args(socs.lagrangian):
            d = dims.of(term)
            if d is not None and not _equal(d, ENERGY):
                raise UnitMismatch(f"the Lagrangian is an energy, {show(ENERGY)}, but its term "
                                   f"'{sp.sstr(term)}' is {show(d)}")
        dims.homogeneous(sp.Add.make_args(socs.lagrangian), "the Lagrangian")
    run(socs.lagrangian_location, lagrangian)
    for eq in (*socs.kinematic, *socs.variational):
        what = f"{'C_K' if eq.kind == 'kinematic' else 'C_V'} row '{eq.label}'"
        run(eq.location, lambda eq=eq, what=what: dims.homogeneous(
            [*sp.Add.make_args(eq.lhs), *sp.Add.make_args(eq.rhs)], what))
    for x, kind in ((d, "definition") for d in socs.definitions):
        run(x.location, lambda x=x, kind=kind: _declared(dims, x.expr, x.unit, f"{kind} '{x.name}'"))
    for o in socs.outputs:
        run(o.location, lambda o=o: _declared(dims, o.expr, o.unit, f"output '{o.name}'"))
    if socs.thermo is not None:
        for sub in socs.thermo.subsystems:
            for name, want, role in ((sub.temperature, TEMPERATURE, "temperature"),
                                     (sub.entropy, ENTROPY, "entropy")):
                c = socs.coordinate(name)
                if c.unit is not None and not _equal(dimension(c.unit), want):
                    diags.error(f"the {role} '{name}' of subsystem {sub.name} has the unit "
                                f"[{c.unit}], {show(dimension(c.unit))}; a {role} is "
                                f"{show(want)}", c.location)


def _scale(unit_text: str) -> float:
    """The factor of a unit to SI base units (km: 1000.0, h: 3600.0)."""
    q = parse_unit(unit_text)
    one = q.__class__(q.magnitude, q.units).to_base_units().magnitude
    two = q.__class__(2 * q.magnitude, q.units).to_base_units().magnitude
    return float(two - one)             # a slope: degC is the size of a kelvin


def _declared(dims: Dimensions, expr, unit, what: str) -> None:
    d = dims.of(expr)
    if unit is not None and d is not None and not _equal(d, dimension(unit)):
        raise UnitMismatch(f"{what} is declared [{unit}], {show(dimension(unit))}, but its "
                           f"expression '{sp.sstr(expr)}' is {show(d)}")
    k = dims.scale(expr)
    if unit is not None and d is not None and k is not None \
            and abs(k - _scale(unit)) > 1e-9 * max(abs(k), abs(_scale(unit))):
        dims.scale_notes.append(f"{what} is declared [{unit}], but its expression "
                                f"'{sp.sstr(expr)}' is in a unit {k / _scale(unit):.6g} times "
                                "as large; the generated code does not convert it")


def derivative_unit(unit: str | None, time_unit: str | None, order: int) -> str | None:
    """The unit of the order-th time derivative of a quantity of unit ``unit``:
    m, 1 -> m/s; J, 2 with time [h] -> J/h^2 (appending '/t' is right whatever the
    unit's text: division is left associative)."""
    t = time_unit or "s"
    for _ in range(order if unit is not None else 0):
        unit = per_time(unit, t)
    return unit


def per_time(unit: str, t: str) -> str:
    """unit/t, written m/s^2 rather than m/s/s."""
    m = re.fullmatch(rf"(.*)/{re.escape(t)}(?:\^(\d+))?", unit)
    if m and "(" not in unit[len(m.group(1)):]:
        return f"{m.group(1)}/{t}^{int(m.group(2) or 1) + 1}"
    return f"{unit}/{t}"


def unit_table(socs) -> dict[str, str | None] | None:
    """Name -> unit of every coordinate, velocity (x'), parameter and output of a
    model with units; None for a model without (its files stay as they were)."""
    if not has_units(socs):
        return None
    out: dict[str, str | None] = {}
    for c in socs.coordinates:
        for k in range(3):
            out[c.name + "'" * k] = derivative_unit(c.unit, socs.time_unit, k)
    for p in socs.parameters:
        out[p.name] = p.unit
    for o in socs.outputs:
        out[o.name] = o.unit
    out["t"] = socs.time_unit or "s"
    return out
