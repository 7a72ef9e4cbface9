"""Stage ``model``: SpecAST -> SOCS (paper Definition "dsocs"; the IR is in socs.py).

Names get their meaning section by section and every semantic rule of
docs/spec-language.md is checked with a located diagnostic.  Three classes
share the work: :class:`ModelBuilder` reads the sections and statements,
declares the names and checks the rules of statements; it owns an
:class:`~.expressions.ExpressionBuilder`, which builds the sympy expressions
node by node from the syntax tree, and a
:class:`~.thermodynamic_assembly.ThermodynamicAssembly` for specs given by
subsystems, forces and heat flows.  :class:`~.builder.SOCSBuilder` builds the
same model from sympy expressions; both routes share the rules of rules.py and
give equal models.
"""

from __future__ import annotations

import sympy as sp

from ..symbolic.cell_shapes import ShapeMemo, jet_elements
from ..diagnostics import Diagnostics, Location, did_you_mean
from .syntax import ast
from . import thermodynamic_form as tf
from .expressions import ExpressionBuilder, Scope
from .rules import (C_IDENT, Abort, bad_constant, brief, check_name, double_problem, short_value,
                    system_name_problem)
from .socs import (SOCS, reserved_output, Coordinate, Definition, Domain, Equation, InitialValue, Output, Parameter,
                   jet_space, variation_coefficients, vanishes_identically)
from .thermodynamic_assembly import ThermodynamicAssembly
from .units import check_units, declared_unit


class _DoubleExpressions(ExpressionBuilder):
    """Expressions whose constants the generated code can hold: every constant
    subexpression a finite real double (a constant expression, a default or an
    initial value, is checked as a whole by its statement)."""

    def expr(self, node: ast.Expr, context: str) -> sp.Expr:
        out = super().expr(node, context)
        if context != "constant" and (bad := bad_constant(out)) is not None:
            value, why = bad
            self.diags.error(f"this expression holds the constant {short_value(value)}, which "
                             f"{why} (the generated code computes in doubles)", _extent(node))
            raise Abort()
        return out


def _extent(node: ast.Expr) -> Location:
    """The span of an expression's tokens on its first line (an operator node's own
    location is its operator's)."""
    first = last = node.location
    todo = [node]
    while todo:
        n = todo.pop()
        loc = getattr(n, "location", None)
        if isinstance(loc, Location) and loc.line == node.location.line:
            first = min(first, loc, key=lambda x: x.col)
            last = max(last, loc, key=lambda x: x.col + x.length)
        for value in vars(n).values():
            for v in value if isinstance(value, (tuple, list)) else (value,):
                if isinstance(v, ast.Expr):
                    todo.append(v)
    return first.to(last)


class ModelBuilder:
    """The SOCS of one syntax tree, or None after reporting its errors."""

    def __init__(self, spec: ast.SpecAST, diags: Diagnostics):
        self.spec = spec
        self.diags = diags
        # the names declared so far, shared with the expressions and the thermodynamic form
        self.scope = Scope(spec.broken_names, ahead=_declarations(spec))
        self.expressions = _DoubleExpressions(self.scope, diags)
        self.assembly = ThermodynamicAssembly(self)
        self.labels: dict[str, Location | None] = {}
        self._deltas: dict | None = None          # δq symbol -> name, built once

    def build(self) -> SOCS | None:
        spec = self.spec
        name = spec.name
        if name is None and not spec.sections:
            return None      # an empty file, or only a broken header: the parser said so
        if name is not None and (problem := system_name_problem(name)) is not None:
            self.diags.error(problem, spec.name_location)
        sections: dict[str, list[ast.Section]] = {}
        for sec in spec.sections:
            key = sec.kind if sec.kind not in ("coordinates", "subsystem") \
                else f"{sec.kind} {sec.group}"
            if key in sections:
                self.diags.error(f"section '{key}' appears twice", sec.location,
                                 notes=[("first here", sections[key][0].location)])
            sections.setdefault(key, []).append(sec)
            if not sec.statements and not sec.broken:
                self.diags.error(f"empty section '{key}'", sec.location)

        first_line = Location(spec.source, 1, 1)
        self.assembly.check_arrows(spec)
        if not any(k.startswith(("coordinates", "subsystem")) for k in sections):
            self.diags.error("no coordinates: add a 'coordinates M:' or 'coordinates T:' section",
                             first_line, same_place_ok=True)
        if "lagrangian" not in sections:
            self.diags.error("no Lagrangian: add a 'lagrangian:' section with 'L = ...'", first_line,
                             same_place_ok=True)

        def each(kind: str):
            keys = [kind] if kind != "coordinates" else ["coordinates M", "coordinates T"]
            for k in keys:
                for sec in sections.get(k, []):
                    for st in sec.statements:
                        yield sec, st

        for sec, st in each("coordinates"):
            self.guard(self.coordinate, sec, st)
        subsystem_sections = [sec for sec in spec.sections if sec.kind == "subsystem"
                              and sec.group is not None]
        roles = [self.assembly.subsystem_roles(sec) for sec in subsystem_sections]
        self.scope.jet = jet_space(self.scope.coordinates)
        self._shapes = ShapeMemo(jet_elements(self.scope.jet))
        for sec, st in each("parameters"):
            self.guard(self._parameter, st)
        for sec, st in each("definitions"):
            self.guard(self._definition, st)
        subsystems, state_eqs = self.assembly.subsystems(subsystem_sections, roles)
        lagrangian = None
        lag_loc = None
        for sec, st in each("lagrangian"):
            if lagrangian is not None or lag_loc is not None:
                if sec is sections["lagrangian"][0]:      # else: 'appears twice' said it
                    self.diags.error("the Lagrangian is given twice", st.location,
                                     notes=[("first here", lag_loc)])
                continue
            lag_loc = st.location
            lagrangian = self.guard(self._lagrangian, st, bool(subsystem_sections))
        heat = [h for sec, st in each("heat")
                if (h := self.guard(self.assembly.heat_flow, st, subsystems)) is not None]
        forces = [f for sec, st in each("forces")
                  if (f := self.guard(self.assembly.force, st, subsystems)) is not None]
        if (heat or forces) and not subsystem_sections:
            self.diags.error("heat flows and forces connect subsystems: declare them in "
                             "'subsystem NAME:' sections", (heat or forces)[0].location)
        kinematic = [e for sec, st in each("kinematic")
                     if (e := self.guard(self.equation, st, "kinematic")) is not None]
        variational = [e for sec, st in each("variational")
                       if (e := self.guard(self.equation, st, "variational")) is not None]
        self._default_labels(kinematic, variational)
        self.scope.variational_labels = tuple(e.label for e in variational)
        initial = [v for sec, st in each("initial") if (v := self.guard(self._initial, st)) is not None]
        outputs = [o for sec, st in each("outputs") if (o := self.guard(self._output, st, bool(subsystem_sections))) is not None]
        self._check_duplicate_initial(initial)
        self._warn_unused()
        if self.diags.has_errors or lagrangian is None or name is None:
            return None
        thermo = None
        if subsystem_sections:
            mech = lagrangian[1] if lagrangian[0] == "L_mec" else None
            thermo = tf.Thermodynamics(tuple(subsystems), tuple(heat), tuple(forces), mech)
        lagrangian = lagrangian[1]
        if thermo is not None:
            lagrangian, kinematic, variational, outputs = self.assembly.triple(
                thermo, lagrangian, state_eqs, kinematic, variational, outputs,
                lag_loc, subsystem_sections)
            if self.diags.has_errors:
                return None
        time_unit = declared_unit(spec.time_unit, self.diags)
        socs = SOCS(name, spec.description, tuple(self.scope.coordinates),
                    tuple(self.scope.parameters), tuple(self.scope.definitions.values()),
                    lagrangian, tuple(kinematic), tuple(variational), tuple(initial),
                    tuple(outputs), lag_loc, spec.source.path, thermo, time_unit)
        check_units(socs, self.diags)
        return None if self.diags.has_errors else socs

    def guard(self, fn, *args):
        # names are only ever added to declared (in order): those of this statement are
        # the ones after the mark (a copy of the set per statement was O(N^2) on a chain)
        mark = len(self.scope.declared)
        try:
            return fn(*args)
        except Abort:
            self.scope.failed |= set(list(self.scope.declared)[mark:])
            return None
        except (ArithmeticError, TypeError, ValueError, AttributeError, RecursionError,
                MemoryError) as exc:
            # sympy gave up on an expression (a hostile number, a deep nesting):
            # a located error on the statement, never a traceback
            st = next((a for a in args if isinstance(a, ast.Statement)), None)
            self.diags.error(f"cannot evaluate this statement ({brief(exc)})",
                             st.location if st is not None else None)
            self.scope.failed |= set(list(self.scope.declared)[mark:])
            return None

    def _declare(self, name: str, what: str, loc: Location) -> bool:
        if not check_name(name, what, loc, self.diags):
            return False
        if name in self.scope.declared:
            self.diags.error(f"'{name}' is declared twice", loc,
                             notes=[("previously declared here", self.scope.declared[name])])
            return False
        self.scope.declared[name] = loc
        return True

    def _simple_name(self, st: ast.Statement, what: str) -> str:
        if st.label is not None:
            self.diags.error(f"a {what} takes no label", st.label_location)
            raise Abort()
        if not isinstance(st.expr, ast.Name):
            self.diags.error(f"expected a {what} name", st.span("expr"))
            raise Abort()
        return st.expr.id

    def _domain(self, st: ast.Statement) -> Domain | None:
        if st.relation is None:
            return None
        bound = self.expressions.expr(st.bound, "constant")
        if not bound.free_symbols and (why := double_problem(bound)) is not None:
            self.diags.error(f"the domain bound is not a finite double ({short_value(bound)} {why})",
                             st.span("bound"))
            raise Abort()
        return Domain(st.relation, bound)

    def coordinate(self, sec: ast.Section, st: ast.Statement) -> None:
        name = self._simple_name(st, "coordinate")
        if st.value is not None:
            self.diags.error("a coordinate takes no value here; initial values go in the "
                             "'initial:' section", st.equals_location)
            raise Abort()
        if not self._declare(name, "coordinate", st.expr.location):
            raise Abort()
        domain = self._domain(st)
        if domain is not None and domain.bound.free_symbols:
            self.diags.error("a coordinate's domain bound must be a number", st.span("bound"))
            raise Abort()
        self.scope.coordinates.append(Coordinate(name, sec.group or "M", domain, st.description,
                                                 st.expr.location,
                                                 declared_unit(st.unit, self.diags)))

    def _parameter(self, st: ast.Statement) -> None:
        name = self._simple_name(st, "parameter")
        if st.value is None:
            self.diags.error(f"parameter '{name}' needs a default value, as in '{name} = 1'",
                             st.expr.location)
            raise Abort()
        if not self._declare(name, "parameter", st.expr.location):
            raise Abort()
        domain = self._domain(st)
        if domain is not None and domain.bound.free_symbols:
            self.diags.error("a parameter's domain bound must be a number", st.span("bound"))
            raise Abort()
        # defaults may use earlier parameters: they stand for their defaults
        value = self.expressions.value(st.value)
        if value.free_symbols or not value.is_real:
            self.diags.error(f"default of '{name}' is not a real number", st.span("value"))
            raise Abort()
        if (why := double_problem(value)) is not None:
            self.diags.error(f"default of '{name}' is not a finite double ({short_value(value)} "
                             f"{why})", st.span("value"))
            raise Abort()
        if domain is not None and not domain.contains(float(value)):
            self.diags.error(f"default {sp.sstr(value)} of '{name}' is outside its domain "
                             f"{domain.text(name)}", st.span("value"))
            raise Abort()
        self.scope.parameters.append(Parameter(name, value, domain, st.description, st.expr.location,
                                               declared_unit(st.unit, self.diags)))

    def _definition(self, st: ast.Statement) -> None:
        name = self._simple_name(st, "definition")
        if st.value is None:
            self.diags.error(f"expected '{name} = expression'", st.expr.location)
            raise Abort()
        if st.relation is not None:
            self.diags.error("a definition takes no domain", st.relation_location)
            raise Abort()
        if not self._declare(name, "definition", st.expr.location):
            raise Abort()
        value = self.expressions.expr(st.value, "definition")
        self.scope.definitions[name] = Definition(name, value, st.description, st.expr.location,
                                                  declared_unit(st.unit, self.diags))

    def _lagrangian(self, st: ast.Statement, thermodynamic: bool = False) -> tuple[str, sp.Expr]:
        """('L', L) or, with subsystems, ('L_mec', L_mec): L = L_mec - sum U_k is built."""
        which = st.expr.id if isinstance(st.expr, ast.Name) else None
        if which not in ("L", "L_mec") or st.value is None:
            self.diags.error("expected 'L = expression' in the lagrangian section"
                             + (" (or 'L_mec = expression' to build L = L_mec - sum of the "
                                "subsystems' energies)" if thermodynamic else ""), st.location)
            raise Abort()
        if which == "L_mec" and not thermodynamic:
            self.diags.error("'L_mec' builds L = L_mec - sum U_k from 'subsystem NAME:' sections; "
                             "without subsystems write 'L = ...'", st.expr.location)
            raise Abort()
        if st.relation is not None:
            self.diags.error("the Lagrangian takes no domain", st.relation_location)
            raise Abort()
        return which, self.expressions.expr(st.value, "lagrangian")

    def equation(self, st: ast.Statement, kind: str, context: str | None = None) -> Equation:
        what = {"kinematic": "kinematic constraint", "variational": "variational constraint",
                "state": "state equation"}[context or kind]
        if st.unit is not None:
            self.diags.error(f"a {what} takes no unit; units are declared with the names "
                             "(coordinates, parameters, definitions, outputs)", st.unit.location)
            raise Abort()
        if st.relation is not None:
            self.diags.error(f"a {what} is an equation; '{st.relation}' is only for domains",
                             st.relation_location)
            raise Abort()
        if st.value is None:
            self.diags.error(f"expected an equation 'lhs = rhs', found an expression "
                             f"(a {what} must be an equation)", st.span("body"))
            raise Abort()
        if st.label is not None:
            if not C_IDENT.match(st.label):
                self.diags.error(f"label '{st.label}' must be an ASCII identifier",
                                 st.label_location)
                raise Abort()
            if st.label in self.labels:
                self.diags.error(f"label '{st.label}' is used twice", st.label_location,
                                 notes=[("first here", self.labels[st.label])])
                raise Abort()
            self.labels[st.label] = st.label_location
        lhs = self.expressions.expr(st.expr, context or kind)
        rhs = self.expressions.expr(st.value, context or kind)
        eq = Equation(st.label or "", lhs, rhs, kind, st.location)
        residual = eq.residual
        if kind == "kinematic":
            if not self.scope.jet.orders(residual):
                self.diags.error("constraint with no coordinate in it", st.span("body"))
                raise Abort()
        else:
            if self._deltas is None:
                self._deltas = {self.scope.jet.variation(n): n for n in self.scope.jet.names}
            # the verdict once per shape (the cells of a chain); the message, naming
            # the offending variation, is made for the equation itself
            if not self._shapes.apply("linear in the variations", self._linear, residual):
                _, problem = variation_coefficients(residual, self.scope.jet, self._deltas)
                self.diags.error(f"variational constraint {problem}", st.span("body"))
                raise Abort()
        if self._shapes.apply("vanishes identically", vanishes_identically, residual):
            self.diags.warning("this equation holds identically (both sides are equal)",
                               st.span("body"))
        return eq

    def _linear(self, residual: sp.Expr) -> bool:
        return variation_coefficients(residual, self.scope.jet, self._deltas)[1] is None

    def _default_labels(self, kinematic: list[Equation], variational: list[Equation]) -> None:
        for eqs, prefix in ((kinematic, "C_K"), (variational, "C_V")):
            for i, e in enumerate(eqs):
                if not e.label:
                    eqs[i] = Equation(f"{prefix}[{i + 1}]", e.lhs, e.rhs, e.kind, e.location)

    def _initial(self, st: ast.Statement) -> InitialValue:
        target = st.expr
        order = 0
        if isinstance(target, ast.Derivative):
            order, target = target.order, target.operand
        if not isinstance(target, ast.Name) or st.value is None or st.label is not None:
            self.diags.error("expected 'x = value' or \"x' = value\" in the initial section",
                             st.location)
            raise Abort()
        if target.id not in self.scope.jet:
            known = list(self.scope.jet.names)
            self.diags.error(f"initial value of '{target.id}', which is not a coordinate"
                             f"{did_you_mean(target.id, known)}", target.location)
            raise Abort()
        if order > 1:
            self.diags.error("initial values are given for coordinates and velocities only",
                             st.expr.location)
            raise Abort()
        value = self.expressions.value(st.value)
        if value.free_symbols or not value.is_real:
            self.diags.error("initial value is not a real number", st.span("value"))
            raise Abort()
        if (why := double_problem(value)) is not None:
            self.diags.error(f"initial value is not a finite double ({short_value(value)} {why})",
                             st.span("value"))
            raise Abort()
        coord = self.scope.coordinates[self.scope.jet.index(target.id)]
        if order == 0 and coord.domain is not None and not coord.domain.contains(float(value)):
            self.diags.error(f"initial value {sp.sstr(value)} is outside the domain "
                             f"{coord.domain.text(coord.name)}", st.span("value"))
            raise Abort()
        return InitialValue(target.id, order, value, st.location)

    def _check_duplicate_initial(self, initial: list[InitialValue]) -> None:
        seen: dict[str, InitialValue] = {}
        for v in initial:
            if v.key in seen:
                self.diags.error(f"initial value of {v.key} is given twice", v.location,
                                 notes=[("first here", seen[v.key].location)])
            seen[v.key] = v

    def _output(self, st: ast.Statement, thermodynamic_form: bool) -> Output:
        name = self._simple_name(st, "output")
        if st.value is None:
            self.diags.error(f"expected '{name} = expression'", st.expr.location)
            raise Abort()
        if not self._declare(name, "output", st.expr.location):
            raise Abort()
        why = reserved_output(name, thermodynamic_form)
        if why is not None:
            self.diags.error(f"output name '{name}' is reserved: {why}", st.expr.location)
            raise Abort()
        return Output(name, self.expressions.expr(st.value, "output"), st.description,
                      st.expr.location, unit=declared_unit(st.unit, self.diags))

    def _warn_unused(self) -> None:
        # used in equations/L/outputs: collected by the expressions; initial values alone
        # don't count
        for c in self.scope.coordinates:
            if c.name not in self.scope.used:
                self.diags.warning(f"coordinate '{c.name}' is used nowhere", c.location)
        for p in self.scope.parameters:
            if p.name not in self.scope.used:
                self.diags.warning(f"parameter '{p.name}' is used nowhere", p.location)


def _declarations(spec: ast.SpecAST) -> dict[str, tuple[str, Location]]:
    """The names the statements of spec declare, with their section and location
    (the first declaration of each)."""
    out: dict[str, tuple[str, Location]] = {}
    for sec in spec.sections:
        if sec.kind not in ("coordinates", "parameters", "definitions", "outputs", "subsystem"):
            continue
        for st in sec.statements:
            if not isinstance(st, ast.Statement) or not isinstance(st.expr, ast.Name):
                continue
            if sec.kind == "subsystem" and (st.label not in tf.ROLES or st.value is not None):
                continue
            out.setdefault(st.expr.id, (sec.kind, st.expr.location))
    return out


def build_model(spec: ast.SpecAST, diags: Diagnostics) -> SOCS | None:
    """Stage ``model``: the SOCS of a syntax tree, or None after reporting errors."""
    return ModelBuilder(spec, diags).build()
