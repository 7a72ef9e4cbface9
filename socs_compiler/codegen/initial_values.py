"""The default initial state of a model (NAME_INITIAL_STATE): the spec's initial values made consistent."""

from __future__ import annotations

import math

import sympy as sp

from ..analysis.reduction import EquationsOfMotion
from .escape import not_a_double
from .generated import EmitError


# --------------------------------------------------------------------------
# Initial state
# --------------------------------------------------------------------------
def _connected_groups(eqs: list[sp.Expr], unknowns: list[sp.Symbol]):
    """The equations in groups connected through shared unknowns, each with its unknowns
    (in the order of ``unknowns``)."""
    parent = {u: u for u in unknowns}

    def root(u):
        while parent[u] is not u:
            parent[u] = parent[parent[u]]
            u = parent[u]
        return u

    order = {u: k for k, u in enumerate(unknowns)}
    used = [sorted((s for s in e.free_symbols if s in order), key=order.__getitem__) for e in eqs]
    for us in used:
        for u in us[1:]:
            parent[root(u)] = root(us[0])
    groups: dict[sp.Symbol, tuple[list, list]] = {}
    for e, us in zip(eqs, used):
        groups.setdefault(root(us[0]), ([], []))[0].append(e)
    for u in unknowns:
        if root(u) in groups:
            groups[root(u)][1].append(u)
    return list(groups.values())


def _solve_initial(eqs: list[sp.Expr], unknowns: list[sp.Symbol]) -> dict | None:
    """The unique real solution of a small group, or None."""
    if len(eqs) == 1 and len(unknowns) == 1:
        (e,), (u,) = eqs, unknowns
        a = e.diff(u)
        if u not in a.free_symbols and a != 0:          # linear: u = -e(u=0)/a
            v = -e.xreplace({u: sp.S.Zero}) / a
            return {u: v} if v.is_real else None
    plain = {s: sp.Symbol(f"_u{i}") for i, s in enumerate(unknowns)}
    try:
        sols = sp.solve([e.xreplace(plain) for e in eqs], list(plain.values()), dict=True)
    except (NotImplementedError, ValueError):   # pragma: no cover
        return None
    good = [sol for sol in sols
            if len(sol) == len(unknowns) and all(v.is_real for v in sol.values())]
    if len(good) != 1:
        return None
    return {s: good[0][plain[s]] for s in unknowns}


def default_initial_state(eom: EquationsOfMotion) -> tuple[float, ...] | None:
    """A state from the spec's initial values (exact solve of the coordinate formulas)."""
    jet = eom.jet
    defaults = eom.socs.parameter_defaults()
    given = {iv.key: iv.value for iv in eom.socs.initial}
    values: dict[sp.Symbol, sp.Expr] = {}
    for s in eom.states:
        if str(s) in given:
            values[s] = sp.S(given[str(s)])
    missing = [s for s in eom.states if s not in values]
    if missing:
        formulas = eom.coordinate_formulas()
        states, unknown = set(eom.states), set(missing)
        eqs = []
        for iv in eom.socs.initial:
            if iv.order != 0 or jet.symbol(iv.name) in states:
                continue
            eq = (formulas[iv.name] - iv.value).xreplace(defaults).xreplace(values)
            if not eq.free_symbols.isdisjoint(unknown):
                eqs.append(eq)
        if not eqs:
            return None
        # one solve per group of equations sharing unknowns (the cells of a chain
        # are independent): sp.solve on all of them at once grows faster than linearly
        for group_eqs, group in _connected_groups(eqs, missing):
            solved = _solve_initial(group_eqs, group)
            if solved is None:
                return None
            values.update(solved)
        if any(s not in values for s in missing):
            return None
    out = []
    for s in eom.states:
        v = sp.S(values[s]).xreplace(defaults)
        if not v.is_number:
            return None
        try:
            f = float(sp.N(v, 30))
        except (OverflowError, TypeError, ValueError):     # huge, or complex
            f = None
        if f is None or not math.isfinite(f):
            raise EmitError(f"the initial state {s} = {not_a_double(v).removeprefix('the constant ')}")
        out.append(f)
    return tuple(out)
