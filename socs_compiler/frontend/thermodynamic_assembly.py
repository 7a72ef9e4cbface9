"""Specs given by their thermodynamic data: the statements -> the SOCS triple.

Part of the model stage (docs/thermodynamic-form.md, paper Sec. 3.4).  The
'subsystem NAME:', 'heat:' and 'forces:' sections are read here into the
:class:`~.thermodynamic_form.Subsystem`, ``HeatFlow`` and ``Force`` data of
thermodynamic_form.py, with a located diagnostic for every mistake; the
triple (L, C_K, C_V) that module builds from them is wrapped here in
equations located at the lines they come from.
"""

from __future__ import annotations

import difflib
from typing import TYPE_CHECKING

import sympy as sp

from ..diagnostics import Location, did_you_mean
from . import thermodynamic_form as tf
from .rules import Abort
from .socs import ENTROPY_PRODUCTION, Equation, Output
from .syntax import ast

if TYPE_CHECKING:
    from .model import ModelBuilder


class ThermodynamicAssembly:
    """The thermodynamic sections of one spec, read with the model builder that owns it
    (its scope of names, its equation labels, its statement rules)."""

    def __init__(self, model: ModelBuilder):
        self.model = model
        self.diags = model.diags
        self.scope = model.scope
        self.expressions = model.expressions

    def check_arrows(self, spec: ast.SpecAST) -> None:
        for sec in spec.sections:
            for st in sec.statements:
                if st.target is not None and sec.kind not in ("heat", "forces"):
                    self.diags.error("'->' belongs to the heat and forces sections",
                                     st.arrow_location)

    def subsystem_roles(self, sec: ast.Section) -> dict:
        """The coordinates a subsystem declares: temperature, entropy, energy, pairs."""
        got: dict = {"intensive": [], "extensive": [], "equations": [], "fundamental": None}
        first: dict[str, ast.Statement] = {}
        for st in sec.statements:
            role = st.label
            if role == "fundamental":
                got["fundamental"] = st
                if st.unit is not None:
                    self.diags.error("a fundamental equation takes no unit; its energy "
                                     "coordinate has it", st.unit.location)
                continue
            if role is not None and role not in tf.ROLES and st.value is None \
                    and isinstance(st.expr, ast.Name):
                # 'entropie: S': a role line (a state equation has its '='), misspelt
                close = difflib.get_close_matches(role, tf.ROLES[:-1], n=1, cutoff=0.7)
                if close:
                    self.diags.error(f"unknown role '{role}'; did you mean '{close[0]}'?",
                                     st.label_location)
                    role = close[0]         # read as meant: no follow-on errors
                else:
                    self.diags.error(f"unknown role '{role}' (a subsystem line is "
                                     f"'ROLE: NAME' with ROLE one of {', '.join(tf.ROLES[:-1])}, "
                                     "or a state equation 'label: lhs = rhs')",
                                     st.label_location)
                    continue
            if role not in tf.ROLES:
                got["equations"].append(st)
                continue
            if st.value is not None:
                self.diags.error(f"'{role}:' declares the subsystem's {role} coordinate, as in "
                                 f"'{role}: NAME'; a state equation takes another label",
                                 st.equals_location)
                continue
            if role in ("temperature", "entropy", "energy") and role in first:
                self.diags.error(f"subsystem {sec.group} has two {role} coordinates",
                                 st.location, notes=[("first here", first[role].location)])
                continue
            first.setdefault(role, st)
            tmp = ast.Statement(None, None, st.expr, st.relation, st.bound, st.relation_location,
                                None, None, st.description, st.expr.location, st.expr_span,
                                st.bound_span, unit=st.unit)
            fake = ast.Section("coordinates", "T", (), sec.location)
            before = len(self.scope.coordinates)
            self.model.guard(self.model.coordinate, fake, tmp)
            if len(self.scope.coordinates) == before:
                continue
            name = self.scope.coordinates[-1].name
            if role in ("intensive", "extensive"):
                got[role].append(name)
            else:
                got[role] = name
        return got

    def subsystems(self, sections, roles):
        subsystems: list[tf.Subsystem] = []
        state_eqs: list[Equation] = []
        names: dict[str, Location] = {}
        for sec, got in zip(sections, roles):
            missing = [r for r in ("temperature", "entropy", "energy") if r not in got]
            if missing:
                self.diags.error(f"subsystem {sec.group} needs its {', '.join(missing)} "
                                 f"coordinate{'s' * (len(missing) > 1)} ('{missing[0]}: NAME')",
                                 sec.location)
                continue
            if len(got["intensive"]) != len(got["extensive"]):
                self.diags.error(f"subsystem {sec.group} has {len(got['intensive'])} intensive and "
                                 f"{len(got['extensive'])} extensive coordinates: they come in "
                                 "pairs (x_i, y_i) of theta = dU - T dS + sum x_i dy_i",
                                 sec.location)
                continue
            if sec.group in names or sec.group == tf.BATH:
                self.diags.error(f"subsystem name '{sec.group}' is "
                                 + ("reserved for the heat bath" if sec.group == tf.BATH
                                    else "used twice"), sec.location)
                continue
            names[sec.group] = sec.location
            sub = tf.Subsystem(sec.group, got["temperature"], got["entropy"], got["energy"],
                               tuple(zip(got["intensive"], got["extensive"])), (), None,
                               sec.location)
            eqs: list[Equation] = []
            for i, st in enumerate(got["equations"]):
                e = self.model.guard(self.model.equation, st, "kinematic", "state")
                if e is not None:
                    if not e.label:
                        e = Equation(f"{sub.name}_state_{i + 1}", e.lhs, e.rhs, e.kind, e.location)
                    eqs.append(e)
            phi = None
            fst = got["fundamental"]
            if fst is not None:
                phi = self.model.guard(self._fundamental, fst, sub)
                if phi is not None:
                    for label, lhs, rhs in tf.fundamental_state_equations(sub, phi, self.scope.jet):
                        if self._generated_label(label, fst.location):
                            eqs.append(Equation(label, lhs, rhs, "kinematic", fst.location))
            sub = tf.Subsystem(sub.name, sub.temperature, sub.entropy, sub.energy, sub.pairs,
                               tuple(e.label for e in eqs), phi, sec.location)
            subsystems.append(sub)
            state_eqs += eqs
        return subsystems, state_eqs

    def _fundamental(self, st: ast.Statement, sub: tf.Subsystem) -> sp.Expr:
        if not (isinstance(st.expr, ast.Name) and st.expr.id == sub.energy) or st.value is None:
            self.diags.error(f"expected 'fundamental: {sub.energy} = Phi(...)' with the "
                             f"subsystem's energy {sub.energy} on the left", st.span("body"))
            raise Abort()
        phi = self.expressions.expr(st.value, "state")
        jet = self.scope.jet
        allowed = {jet.symbol(sub.entropy)} | {jet.symbol(y) for _, y in sub.pairs}
        stray = sorted(str(s) for s in phi.free_symbols & set(jet.coordinates()) - allowed)
        if stray:
            self.diags.error(f"a fundamental equation U = Phi(y, S) depends on the entropy and "
                             f"extensive coordinates only, not on {', '.join(stray)}",
                             st.span("value"))
            raise Abort()
        self.scope.used.add(sub.energy)
        return phi

    def _generated_label(self, label: str, loc: Location | None) -> bool:
        if label in self.model.labels:
            self.diags.error(f"label '{label}' is also the name of an equation the thermodynamic "
                             "form generates; choose another", self.model.labels[label],
                             notes=[("generated from here", loc)])
            return False
        self.model.labels[label] = loc
        return True

    def _endpoints(self, st: ast.Statement, what: str):
        if st.target is None or st.value is None:
            shape = ("'[label:] SOURCE -> TARGET = rate'" if what == "heat flow"
                     else "'[label:] SUBSYSTEM -> COORDINATE = force'")
            self.diags.error(f"expected a {what} {shape}", st.span("body"))
            raise Abort()
        out = []
        for node in (st.expr, st.target):
            if not isinstance(node, ast.Name):
                self.diags.error(f"expected a name in a {what}", node.location)
                raise Abort()
            out.append(node)
        return out

    def heat_flow(self, st: ast.Statement, subsystems) -> tf.HeatFlow:
        src, dst = self._endpoints(st, "heat flow")
        known = [s.name for s in subsystems] + [tf.BATH]
        for node in (src, dst):
            if node.id not in known:
                self.diags.error(f"unknown subsystem '{node.id}' in a heat flow"
                                 f"{did_you_mean(node.id, known)}", node.location)
                raise Abort()
        if src.id == dst.id:
            self.diags.error("a heat flow joins two different subsystems", dst.location)
            raise Abort()
        rate = self.expressions.expr(st.value, "heat")
        label = st.label or f"heat_{src.id}_{dst.id}"
        return tf.HeatFlow(label, src.id, dst.id, rate, st.location)

    def force(self, st: ast.Statement, subsystems) -> tf.Force:
        src, dst = self._endpoints(st, "force")
        known = [s.name for s in subsystems]
        if src.id not in known:
            self.diags.error(f"unknown subsystem '{src.id}': a force is paid by a subsystem's "
                             f"energy{did_you_mean(src.id, known)}", src.location)
            raise Abort()
        mech = [c.name for c in self.scope.coordinates if c.group == "M"]
        if dst.id not in mech:
            self.diags.error(f"'{dst.id}' is not a mechanical coordinate; forces act on "
                             f"coordinates M{did_you_mean(dst.id, mech)}", dst.location)
            raise Abort()
        self.scope.used.add(dst.id)
        force = self.expressions.expr(st.value, "force")
        label = st.label or f"force_{src.id}_{dst.id}"
        return tf.Force(label, src.id, dst.id, force, st.location)

    def triple(self, thermo, lagrangian, state_eqs, kinematic, variational, outputs, lag_loc,
               sections):
        """(L, C_K, C_V) and outputs of a spec with subsystems (docs/thermodynamic-form.md)."""
        jet = self.scope.jet
        where = {s.name: s.location for s in thermo.subsystems}
        ck = list(state_eqs)
        cv: list[Equation] = []
        if thermo.generating:
            lagrangian = tf.lagrangian(thermo, jet)
            for e in state_eqs:
                lhs, rhs = tf.linearisation(e.lhs, e.rhs, jet)
                if self._generated_label(f"{e.label}_var", e.location):
                    cv.append(Equation(f"{e.label}_var", lhs, rhs, "variational", e.location))
            for sub in thermo.subsystems:
                label, lhs, rhs = tf.work_constraint(thermo, sub, jet)
                if self._generated_label(label, sub.location):
                    cv.append(Equation(label, lhs, rhs, "variational", sub.location))
            generated = []
            for label, lhs, rhs, sub in tf.kinematic_equations(thermo, lagrangian, jet):
                loc = lag_loc if sub is None else where[sub]
                if self._generated_label(label, loc):
                    generated.append(Equation(label, lhs, rhs, "kinematic", loc))
            ck += list(kinematic) + generated
        else:
            ck += list(kinematic)
        cv += list(variational)
        # the spec's outputs cannot take this name (reserved_output)
        outputs = list(outputs) + [Output(
            ENTROPY_PRODUCTION, tf.entropy_production(thermo, jet),
            "sigma = sum S_k' - sum (heat from the bath)/T_k (eq. cond): must stay >= 0",
            sections[0].location, derived=True)]
        return lagrangian, ck, cv, outputs
