"""The Python API route of the model stage: :class:`SOCSBuilder`.

It builds a SOCS (paper Definition "dsocs") from sympy expressions, for users
who prefer code to text files, with the checks of the text route (the rules
of rules.py, derivative orders, linearity in the variations): both routes
give equal models.
"""

from __future__ import annotations

import sympy as sp

from ..diagnostics import Diagnostics
from ..symbolic.jet import JetSpace
from .rules import (GROUPS, MAX_DERIVATIVE_ORDER, bad_constant, check_name, double_problem,
                    short_value, system_name_problem)
from .socs import (SOCS, reserved_output, Coordinate, Definition, Domain, Equation, InitialValue, Output, Parameter,
                   has_variation, jet_space, parameter_symbol, variation_coefficients)


def _as_number(value) -> sp.Expr:
    """A Python number as the exact sympy number the text route would make of its literal."""
    if isinstance(value, sp.Basic):
        return value
    if isinstance(value, bool):
        raise TypeError("a number is expected")
    if isinstance(value, int):
        return sp.Integer(value)
    if isinstance(value, float):
        return sp.Rational(repr(value))     # 0.8 -> 4/5, as the literal 0.8 in a spec
    raise TypeError(f"a number is expected, not {type(value).__name__}")


def _as_expr(value) -> sp.Expr:
    """A sympy expression or a Python number; strings are refused, never sympified.

    (sympify of a string uses eval: the API must not turn text into code.)
    """
    if isinstance(value, sp.Basic):
        if not isinstance(value, sp.Expr):
            raise TypeError(f"a sympy expression is expected, not {type(value).__name__}")
        return value
    return _as_number(value)


class SOCSBuilder:
    """Build a :class:`SOCS` from sympy expressions, with the checks of the text route.

    >>> b = SOCSBuilder("wagon_isolated", "wagon with internal friction")
    >>> x = b.coordinate("x", "M"); T = b.coordinate("T", "T", domain=(">", 0))
    >>> m = b.parameter("m", 1, domain=(">", 0))
    >>> b.lagrangian(m * b.der(x) ** 2 / 2)            # doctest: +SKIP

    ``der(q, k)`` and ``delta(q)`` give the jet and variation symbols that the
    text route uses, so both routes give equal models.
    """

    def __init__(self, name: str, description: str | None = None):
        self.name = name
        self.description = description
        self._coordinates: list[Coordinate] = []
        self._parameters: list[Parameter] = []
        self._definitions: list[Definition] = []
        self._lagrangian: sp.Expr | None = None
        self._kinematic: list[Equation] = []
        self._variational: list[Equation] = []
        self._initial: list[InitialValue] = []
        self._outputs: list[Output] = []
        self._diags = Diagnostics()
        if (problem := system_name_problem(name)) is not None:
            self._diags.error(problem)

    def _domain(self, name: str, domain: tuple[str, object] | None) -> Domain | None:
        if not domain:
            return None
        bound = _as_number(domain[1])
        if (why := double_problem(bound)) is not None:
            self._diags.error(f"the domain bound of '{name}' is not a finite double "
                              f"({short_value(bound)} {why})")
            return None
        return Domain(domain[0], bound)

    def _jet(self) -> JetSpace:
        return jet_space(self._coordinates)

    def _names(self) -> set[str]:
        return {c.name for c in self._coordinates} | {p.name for p in self._parameters} | \
            {d.name for d in self._definitions} | {o.name for o in self._outputs}

    def _declare(self, name: str, what: str) -> None:
        if check_name(name, what, None, self._diags) and name in self._names():
            self._diags.error(f"'{name}' is declared twice")

    def coordinate(self, name: str, group: str = "M", domain: tuple[str, object] | None = None,
                   description: str | None = None) -> sp.Symbol:
        if group not in GROUPS:
            self._diags.error(f"coordinate group must be M or T, not {group!r}")
        self._declare(name, "coordinate")
        dom = self._domain(name, domain)
        self._coordinates.append(Coordinate(name, group, dom, description))
        return self._jet().symbol(name)

    def parameter(self, name: str, default, domain: tuple[str, object] | None = None,
                  description: str | None = None) -> sp.Symbol:
        self._declare(name, "parameter")
        dom = self._domain(name, domain)
        value = _as_number(default)
        if (why := double_problem(value)) is not None:
            self._diags.error(f"default of '{name}' is not a finite double ({short_value(value)} {why})")
            value = sp.Integer(1)       # reported: a stand-in, so that later checks run
        if dom is not None and not dom.contains(float(value)):
            self._diags.error(f"default {value} of '{name}' is outside its domain {dom.text(name)}")
        self._parameters.append(Parameter(name, value, dom, description))
        return parameter_symbol(name, dom)

    def der(self, q: sp.Symbol, order: int = 1) -> sp.Symbol:
        name, k = self._jet().split(q) or (None, None)
        if name is None:
            raise ValueError(f"{q} is not a coordinate")
        return self._jet().symbol(name, k + order)

    def delta(self, q: sp.Symbol) -> sp.Symbol:
        name, k = self._jet().split(q) or (None, None)
        if name is None or k != 0:
            raise ValueError(f"{q} is not a coordinate")
        return self._jet().variation(name)

    def definition(self, name: str, expr: sp.Expr, description: str | None = None) -> sp.Expr:
        self._declare(name, "definition")
        expr = _as_expr(expr)
        self._definitions.append(Definition(name, expr, description))
        return expr

    def lagrangian(self, expr: sp.Expr) -> None:
        expr = _as_expr(expr)
        if self._jet().max_order(expr) > 1:
            self._diags.error("the Lagrangian depends on an acceleration; L may depend on q and q' only")
        if has_variation(expr, self._jet()):
            self._diags.error("variation in the Lagrangian")
        self._lagrangian = expr

    def _equation(self, kind: str, lhs, rhs, label: str | None) -> Equation:
        if isinstance(lhs, sp.Equality):
            lhs, rhs = lhs.lhs, lhs.rhs
        lhs, rhs = _as_expr(lhs), _as_expr(0 if rhs is None else rhs)
        bucket = self._kinematic if kind == "kinematic" else self._variational
        prefix = "C_K" if kind == "kinematic" else "C_V"
        eq = Equation(label or f"{prefix}[{len(bucket) + 1}]", lhs, rhs, kind)
        jet = self._jet()
        if kind == "kinematic":
            if has_variation(eq.residual, jet):
                self._diags.error(f"variation in kinematic constraint {eq.label}")
            if jet.max_order(eq.residual) > MAX_DERIVATIVE_ORDER:
                self._diags.error(f"kinematic constraint {eq.label}: a SOCS involves at most "
                                  "second derivatives")
            if not jet.orders(eq.residual):
                self._diags.error(f"kinematic constraint {eq.label}: constraint with no coordinate in it")
        else:
            if jet.max_order(eq.residual) > 1:
                self._diags.error(f"acceleration in variational constraint {eq.label}")
            _, problem = variation_coefficients(eq.residual, jet)
            if problem:
                self._diags.error(f"variational constraint {eq.label} {problem}")
        bucket.append(eq)
        return eq

    def kinematic(self, lhs, rhs=None, label: str | None = None) -> Equation:
        return self._equation("kinematic", lhs, rhs, label)

    def variational(self, lhs, rhs=None, label: str | None = None) -> Equation:
        return self._equation("variational", lhs, rhs, label)

    def initial(self, key: str, value) -> None:
        name = key.rstrip("'")
        order = len(key) - len(name)
        if name not in self._jet().names or order > 1:
            self._diags.error(f"initial value of '{key}', which is not a coordinate or velocity")
        value = _as_number(value)
        if (why := double_problem(value)) is not None:
            self._diags.error(f"initial value of '{key}' is not a finite double "
                              f"({short_value(value)} {why})")
        self._initial.append(InitialValue(name, order, value))

    def output(self, name: str, expr: sp.Expr, description: str | None = None) -> None:
        self._declare(name, "output")
        why = reserved_output(name, False)
        if why is not None:
            self._diags.error(f"output name '{name}' is reserved: {why}")
        self._outputs.append(Output(name, _as_expr(expr), description))

    def _expressions(self):
        if self._lagrangian is not None:
            yield "the Lagrangian", self._lagrangian
        for e in self._kinematic + self._variational:
            yield f"constraint {e.label}", e.residual
        for d in self._definitions:
            yield f"definition {d.name}", d.expr
        for o in self._outputs:
            yield f"output {o.name}", o.expr

    def build(self) -> SOCS:
        if self._lagrangian is None:
            self._diags.error("no Lagrangian: call lagrangian(...)")
        if not self._coordinates:
            self._diags.error("no coordinates")
        for what, expr in self._expressions():
            if (bad := bad_constant(expr)) is not None:
                self._diags.error(f"{what} holds the constant {short_value(bad[0])}, which {bad[1]} "
                                  "(the generated code computes in doubles)")
        self._diags.raise_if_errors()
        return SOCS(self.name, self.description, tuple(self._coordinates), tuple(self._parameters),
                    tuple(self._definitions), self._lagrangian, tuple(self._kinematic),
                    tuple(self._variational), tuple(self._initial), tuple(self._outputs))
