"""Thermodynamic checks: Legendre, consistency, energy (ECP) and the Second Law.

Stage ``thermodynamics``: EquationsOfMotion -> :class:`ThermodynamicReport`.

- consistency lint (:mod:`.consistency`): the variational constraints over
  the variations of state equations must be their linearisations;
- Legendre (Appendix, eq. ee): the state equations of each subsystem define a
  submanifold N of dimension d of its (2d+1)-dimensional phase space on which
  theta = dU - T dS + sum x_i dy_i vanishes.
- energy (ECP, eq. cke): along trajectories dE/dt equals the heat supplied
  from outside.
- Second Law (eq. cond): sigma = dS_total/dt - sum dQ_ext/T >= 0, proved on
  the domain when possible, otherwise a state where sigma < 0 is searched for.
"""

from __future__ import annotations

import random
from dataclasses import dataclass

import sympy as sp

from ..diagnostics import Diagnostics, Location
from ..frontend import thermodynamic_form as tf
from ..frontend.socs import SOCS
from ..symbolic.algebra import is_identically_zero, negative_at_a_sample, solve_linear, tidy
from ..symbolic.cell_shapes import ShapeMemo, jet_elements
from ..symbolic.jet import JetSpace, expand_terms
from .block_solve import closed_forms_of, solve_by_blocks
from .consistency import consistency_lint
from .reduction import EquationsOfMotion

PROVED, NOT_PROVED, VIOLATED = "proved", "not proved", "violated"
SAMPLES = 400


@dataclass(frozen=True)
class LegendreCheck:
    subsystem: str
    dimension_ok: bool
    theta_vanishes: bool
    residual: tuple[sp.Expr, ...]          # coefficients of theta on N that did not cancel


@dataclass(frozen=True)
class SecondLaw:
    verdict: str                           # proved / not proved / violated
    sigma: sp.Expr                         # entropy production in t, states
    terms: tuple[sp.Expr, ...] = ()        # the nonnegative terms of a proof
    witness: tuple[tuple[str, float], ...] = ()   # a state where sigma < 0


@dataclass(frozen=True)
class ThermodynamicReport:
    eom: EquationsOfMotion
    legendre: tuple[LegendreCheck, ...]
    energy_rate: sp.Expr | None            # dE/dt along trajectories (None: no thermodynamic
                                           # structure given, see energy_rate())
    heat_supplied: sp.Expr | None          # <đQ, v> when the spec gives đQ
    energy_balance_ok: bool | None
    second_law: SecondLaw | None
    # subsystem -> (U_k' along trajectories, heat in - power of its forces), for
    # the subsystems whose first law fails; checked when the spec gives forces
    first_law_failures: tuple[tuple[str, sp.Expr, sp.Expr], ...] = ()


# ---------------------------------------------------------------------------
# on-trajectory evaluation
# ---------------------------------------------------------------------------
class OnTrajectory:
    """Evaluates expressions in (q, q', q'') along solutions of the reduced system."""

    def __init__(self, eom: EquationsOfMotion):
        self.eom = eom
        self.jet = eom.ujet
        # the closed forms of block_solve where they exist: sums of terms each divided
        # by its pivot, in which the terms of a balance cancel on expansion (a
        # cancel() of a chain's total energy rate over one common denominator is
        # quadratic in N); the other unknowns from the explicit or block solve
        closed = closed_forms_of(eom.A, eom.b, eom.highest, ShapeMemo(jet_elements(eom.jet)))
        if len(closed) < len(eom.highest):
            z = list(eom.z_explicit) if eom.z_explicit is not None else \
                solve_by_blocks(sp.SparseMatrix(eom.A), eom.b)
        self.z = {zj: closed[j] if j in closed else tidy(z[j])
                  for j, zj in enumerate(eom.highest)}
        # the derivatives of the algebraic coordinates (orders 0..2) and of the unknowns
        # beyond the highest ones, formed on first use only: a check reads a few of
        # them, and a chain of N cells has O(N) of each, every one a total derivative
        self._algebraic = {a.name: a.expr for a in eom.algebraic}
        self._beyond = {self.jet.symbol(u, d + 1): zj
                        for u, d, zj in zip(eom.unknowns, eom.orders, eom.highest)}
        self._memo: dict[sp.Symbol, sp.Expr] = {}

    def _entry(self, sym: sp.Symbol) -> sp.Expr | None:
        """The value of a derived symbol along trajectories (None: not derived)."""
        if sym in self._memo:
            return self._memo[sym]
        hit = self.jet.split(sym)
        if hit is None:
            return None
        name, k = hit
        if name in self._algebraic and k <= 2:
            cur = self._algebraic[name] if k == 0 else \
                self.reduce(self.jet.total_derivative(self._entry(self.jet.symbol(name, k - 1))))
        elif sym in self._beyond:
            cur = self.reduce(self.jet.total_derivative(self.z[self._beyond[sym]]))
        else:
            return None
        self._memo[sym] = cur
        return cur

    @property
    def table(self) -> dict[sp.Symbol, sp.Expr]:
        """Every derived symbol and its value (all formed: for inspection)."""
        for name in self._algebraic:
            for k in range(3):
                self._entry(self.jet.symbol(name, k))
        for sym in self._beyond:
            self._entry(sym)
        return dict(self._memo)

    def reduce(self, expr: sp.Expr) -> sp.Expr:
        for _ in range(3):
            new = expr.xreplace(self.z)
            if new == expr:
                break
            expr = new
        return expr

    def __call__(self, expr: sp.Expr) -> sp.Expr:
        sub = {}
        for s in expr.free_symbols:
            if isinstance(s, sp.Symbol) and s not in self.z:
                v = self._entry(s)
                if v is not None:
                    sub[s] = v
        return self.reduce(expr.xreplace(sub))




# ---------------------------------------------------------------------------
# Legendre
# ---------------------------------------------------------------------------
def legendre_check(socs: SOCS, subsystem, jet: JetSpace) -> LegendreCheck:
    """theta = dU - T dS + sum x_i dy_i vanishes on N and dim N = d (Appendix, eq. ee)."""
    coords = [subsystem.temperature, subsystem.entropy, subsystem.energy]
    for xi, yi in subsystem.pairs:
        coords += [xi, yi]
    d = 1 + len(subsystem.pairs)
    eqs = [e for e in socs.kinematic if e.label in subsystem.state_equations]
    residuals = [expand_terms(e.residual) for e in eqs]
    # eliminate d+1 coordinates explicitly; the remaining d are coordinates on N
    solved: dict[str, sp.Expr] = {}
    pending = list(residuals)
    progress = True
    while pending and progress:
        progress = False
        for r in pending:
            name = next((n for n in coords if n not in solved
                         and jet.symbol(n) in r.free_symbols
                         and solve_linear(r, jet.symbol(n)) is not None), None)
            if name is None:
                continue
            sym = jet.symbol(name)
            sol = solve_linear(r, sym)
            sub = {sym: sol}
            solved = {k: tidy(v.xreplace(sub)) for k, v in solved.items()}
            solved[name] = sol
            pending = [expand_terms(p.xreplace(sub)) for p in pending if p is not r]
            pending = [p for p in pending if p != 0]
            progress = True
            break
    independent = [c for c in coords if c not in solved]
    dimension_ok = len(eqs) == d + 1 and not pending and len(independent) == d
    # theta pulled back: express every coordinate in the independent ones
    value = {jet.symbol(c): e for c, e in solved.items()}
    full = {c: value.get(jet.symbol(c), jet.symbol(c)) for c in coords}
    leftover = []
    for c in independent:
        s = jet.symbol(c)
        coeff = sp.diff(full[subsystem.energy], s) - full[subsystem.temperature] * sp.diff(
            full[subsystem.entropy], s)
        for xi, yi in subsystem.pairs:
            coeff += full[xi] * sp.diff(full[yi], s)
        if not is_identically_zero(coeff):
            leftover.append(tidy(coeff))
    return LegendreCheck(subsystem.name, dimension_ok, not leftover and not pending, tuple(leftover))


# ---------------------------------------------------------------------------
# Second Law
# ---------------------------------------------------------------------------
def prove_nonnegative(expr: sp.Expr, rates: tuple[sp.Symbol, ...]) -> tuple[bool, tuple[sp.Expr, ...]]:
    """Try to show expr >= 0 under the symbols' assumptions: (proved, terms)."""
    if negative_at_a_sample(expr):          # no proof exists: spare the factorisations
        return False, ()
    num, den = sp.fraction(sp.together(expr))
    if not (den.is_positive or (den.is_number and den > 0)):
        if den.is_negative:
            num, den = -num, -den
        else:
            return False, ()
    num = expand_terms(num)
    if num == 0 or num.is_nonnegative:
        return True, (num / den,)
    # collect by the rate parameters (mu, kappa, ...): each coefficient a sign-definite product
    groups = sp.collect(num, list(rates), evaluate=False) if rates else {sp.S.One: num}
    terms = []
    for key, coeff in sorted(groups.items(), key=lambda kv: sp.default_sort_key(kv[0])):
        if negative_at_a_sample(key * coeff):
            return False, ()
        part = sp.factor(coeff) if sp.count_ops(coeff) < 300 else coeff
        term = key * part
        if not (term.is_nonnegative or _product_nonnegative(term)):
            return False, ()
        terms.append(term / den)
    return True, tuple(terms)


def _product_nonnegative(term: sp.Expr) -> bool:
    sign = 1
    for f in sp.Mul.make_args(term):
        if f.is_nonnegative:
            continue
        if f.is_nonpositive:
            sign = -sign
            continue
        if f.is_Pow and f.exp.is_even:
            continue
        return False
    return sign > 0


def _sample_negative(sigma: sp.Expr, eom: EquationsOfMotion, seed: int = 0):
    """A state in the domain where sigma < 0, by seeded random sampling."""
    socs = eom.socs
    params = {p.symbol: float(p.default) for p in socs.parameters}
    f = sp.lambdify(list(eom.states) + [sp.Symbol("t", real=True)],
                    sigma.xreplace(params), modules="math")
    rng = random.Random(seed)
    formulas = eom.coordinate_formulas()
    checks = []
    for c in socs.coordinates:
        if c.domain is not None:
            checks.append((sp.lambdify(list(eom.states), formulas[c.name].xreplace(params),
                                       modules="math"), c.domain))
    base = {}
    for v in socs.initial:
        base[eom.jet.symbol(v.name, v.order)] = float(v.value)
    for _ in range(SAMPLES):
        y = []
        for s in eom.states:
            centre = base.get(s, 1.0)
            y.append(centre + rng.uniform(-1, 1) * max(1.0, abs(centre)))
        try:
            if not all(dom.contains(fn(*y)) for fn, dom in checks):
                continue
            val = f(*y, 0.0)
            val = float(val)
        except (ValueError, ZeroDivisionError, OverflowError, TypeError):
            continue
        if val < -1e-12 * max(1.0, abs(val)):
            return tuple((str(s), v) for s, v in zip(eom.states, y))
    return None


def entropy_production(eom: EquationsOfMotion, on: OnTrajectory) -> sp.Expr | None:
    """sigma of eq. (cond) along trajectories, in the states."""
    thermo = eom.socs.thermo
    if thermo is None:
        return None
    return tidy(on(tf.entropy_production(thermo, eom.jet)))


def in_domain_coordinates(expr: sp.Expr, eom: EquationsOfMotion) -> sp.Expr:
    """Rewrite states without a domain through algebraic coordinates that have one.

    The wagon's state is U, but only T > 0 is declared; with T = U/nu the
    substitution U = nu*T lets the assumptions see that U > 0.
    """
    socs = eom.socs
    jet = eom.jet
    for a in eom.algebraic:
        coord = socs.coordinate(a.name)
        if coord.domain is None:
            continue
        for s in sorted(a.expr.free_symbols, key=sp.default_sort_key):
            split = jet.split(s)
            if split is None or split[1] != 0 or socs.coordinate(split[0]).domain is not None:
                continue
            inverse = _invert(jet.symbol(a.name) - a.expr, s)
            if inverse is not None:
                expr = tidy(expr.xreplace({s: inverse}))
    return expr


def _first_laws(thermo, eom: EquationsOfMotion, on: OnTrajectory, diags: Diagnostics):
    """U_k' = heat into k - power of the forces k exerts, for every subsystem (ECP).

    The total balance can hold while a subsystem's does not: the paper's
    dissipative piston conserves E but takes the work of the gas from the
    container.  A warning: the SOCS is still well posed, but its energy
    accounting contradicts the declared forces.
    """
    jet = eom.jet
    out = []
    for sub in thermo.subsystems:
        rate = tidy(on(jet.symbol(sub.energy, 1)))
        expected = tidy(on(tf.heat_into(thermo, sub.name) - tf.power_of_forces(thermo, sub.name, jet)))
        if not is_identically_zero(rate - expected):
            out.append((sub.name, rate, expected))
            diags.warning(f"first law of subsystem {sub.name} fails: along trajectories "
                          f"{sub.energy}' = {sp.sstr(rate)}, but its heat flows and the forces it "
                          f"exerts give {sp.sstr(expected)} (difference "
                          f"{sp.sstr(tidy(rate - expected))})", sub.location)
    return out


PAIR_REWRITE_OPS = 150


def _prove_through_coordinates(sigma: sp.Expr, eom: EquationsOfMotion, rates):
    """Try sigma >= 0 after trading a state for a declared coordinate (T_2 for P_2, ...).

    The states the reduction picked need not be the quantities whose signs the
    domain gives; one or two rewrites s -> f(a) through a coordinate a with a
    domain often expose the sum of nonnegative terms.
    """
    socs = eom.socs
    jet = eom.jet
    candidates = []
    for a in eom.algebraic:
        if socs.coordinate(a.name).domain is None:
            continue
        for st in sorted(a.expr.free_symbols & set(eom.states), key=sp.default_sort_key):
            inverse = _invert(jet.symbol(a.name) - a.expr, st)
            if inverse is not None:
                candidates.append({st: inverse})
    tries = [[c] for c in candidates]
    # pairs of rewrites only on a small sigma: on a chain of three pistons (270
    # operations, 15 candidates) 40 tries cost 40 s and none proved it
    if sp.count_ops(sigma) <= PAIR_REWRITE_OPS:
        tries += [[c, d] for i, c in enumerate(candidates)
                  for d in candidates[i + 1:] if set(c) != set(d)]
    tried = {sigma}
    for subs in tries[:40]:
        expr = sigma
        for sub in subs:
            expr = expr.xreplace(sub)
        # a rewrite of a state sigma does not contain gives a form already tried (on the
        # chain of three pistons, 10 of its 15 single rewrites)
        if expr in tried:
            continue
        tried.add(expr)
        if negative_at_a_sample(expr):      # negative where the domain allows: no proof
            continue
        expr = readable_form(tidy(expr))
        ok, terms = prove_nonnegative(expr, rates)
        if ok:
            return True, terms, expr
    return False, (), sigma


def readable_form(expr: sp.Expr) -> sp.Expr:
    """exp(a log T) -> T^a and the like, on the (small) entropy production only."""
    expr = expr.replace(sp.exp, lambda a: sp.exp(sp.expand(a)))
    expr = sp.powsimp(sp.expand_power_exp(expr), force=True)
    expr = sp.expand_log(expr, force=True)
    if sp.count_ops(expr) < 400:
        expr = sp.factor_terms(sp.cancel(sp.together(expr)))
    return expr


def _invert(residual: sp.Expr, s: sp.Symbol) -> sp.Expr | None:
    """s from residual = 0 when it is unique: linear, or one sympy solution (U = Phi(S))."""
    got = solve_linear(residual, s)
    if got is not None or sp.count_ops(residual) > 40:
        return got
    try:
        sols = sp.solve(residual, s, dict=False)
    except (NotImplementedError, ValueError, TypeError):
        return None
    return tidy(sols[0]) if len(sols) == 1 else None


def check_structure(socs: SOCS, diags: Diagnostics) -> tuple[LegendreCheck, ...]:
    """The checks that need only the model: consistency lint and Legendre (eq. ee).

    They run right after the model stage, so that a state-equation set that is
    not Legendre is reported as such, not as the under-determined system it
    makes.
    """
    consistency_lint(socs, diags)
    thermo = socs.thermo
    if thermo is None:
        return ()
    jet = socs.jet
    legendre: list[LegendreCheck] = []
    for sub in thermo.subsystems:
        chk = legendre_check(socs, sub, jet)
        legendre.append(chk)
        if not chk.dimension_ok:
            diags.error(f"the state equations of subsystem {sub.name} do not define a "
                        f"submanifold of dimension {1 + len(sub.pairs)} (they must fix "
                        f"{2 + len(sub.pairs)} of its {3 + 2 * len(sub.pairs)} coordinates)",
                        sub.location)
        elif not chk.theta_vanishes:
            diags.error(f"the state equations of subsystem {sub.name} are not a Legendre "
                        "submanifold: theta = dU - T dS + sum x_i dy_i does not vanish on them "
                        f"(left over: {', '.join(map(sp.sstr, chk.residual))})", sub.location)
    return tuple(legendre)


def second_law_of(sigma_states: sp.Expr, eom: EquationsOfMotion) -> SecondLaw:
    """The Second-Law verdict (eq. cond) of an entropy production given on the states.

    *proved* with the nonnegative terms it is the sum of (in the coordinates
    that carry a domain, T rather than U, and through them if need be),
    *violated* with a state of the domain where it is negative, or *not proved*.
    """
    sigma = readable_form(in_domain_coordinates(sigma_states, eom))
    rates = tuple(sorted((p.symbol for p in eom.socs.parameters
                          if p.domain is not None and p.symbol.is_positive),
                         key=sp.default_sort_key))
    ok, terms = prove_nonnegative(sigma, rates)
    if not ok:
        ok, terms, sigma = _prove_through_coordinates(sigma, eom, rates)
    if ok:
        return SecondLaw(PROVED, sigma, terms)
    witness = _sample_negative(sigma_states, eom)
    if witness:
        return SecondLaw(VIOLATED, sigma, (), witness)
    return SecondLaw(NOT_PROVED, sigma)


def energy_rate(eom: EquationsOfMotion, on: OnTrajectory | None = None) -> sp.Expr:
    """dE/dt along trajectories, E = <FL(v), v> - L (``on``: an OnTrajectory of eom)."""
    on = on or OnTrajectory(eom)
    # term by term: E of a chain has O(N) terms, and D E as one expression would be
    # differentiated once per symbol of every cell
    return tidy(expand_terms(on(sp.Add(*[eom.jet.total_derivative(t)
                                         for t in sp.Add.make_args(eom.energy)]))))


def check_thermodynamics(eom: EquationsOfMotion, diags: Diagnostics,
                         legendre: tuple[LegendreCheck, ...] | None = None) -> ThermodynamicReport:
    """Stage ``thermodynamics``: energy (ECP) and Second-Law checks on the reduced system.

    ``legendre``: the result of :func:`check_structure` when the driver ran it
    after the model stage; otherwise it runs here.
    """
    socs = eom.socs
    if legendre is None:
        legendre = check_structure(socs, diags)
    thermo = socs.thermo
    if thermo is None:
        # a triple written by hand: nothing says which coordinates are temperatures and
        # entropies, so there is no balance to check (energy_rate(eom) gives dE/dt);
        # evaluating along trajectories would solve A z = b symbolically for nothing
        return ThermodynamicReport(eom, tuple(legendre), None, None, None, None, ())
    on = OnTrajectory(eom)
    where: Location | None = socs.lagrangian_location
    rate = energy_rate(eom, on)
    heat = tidy(on(tf.heat_into(thermo, tf.BATH)))
    balance_ok = is_identically_zero(rate - heat)
    if not balance_ok:
        diags.error("energy balance (ECP, eq. cke) fails: along trajectories dE/dt = "
                    f"{sp.sstr(rate)} but the heat supplied is {sp.sstr(heat)}", where)
    failures = _first_laws(thermo, eom, on, diags) if thermo.forces else ()
    second = second_law_of(entropy_production(eom, on), eom)
    if second.verdict == VIOLATED:
        shown = ", ".join(f"{n} = {v:.6g}" for n, v in second.witness)
        # a warning: the paper keeps such models and discards the
        # trajectories along which sigma < 0 (Sec. 3.4.5)
        diags.warning("the Second Law (eq. cond) is violated: the entropy production "
                      f"sigma = {sp.sstr(second.sigma)} is negative at {shown}; trajectories "
                      "through such states must be discarded", where)
    elif second.verdict == NOT_PROVED:
        diags.warning("the Second Law (eq. cond) could not be proved: sigma = "
                      f"{sp.sstr(second.sigma)} (no state with sigma < 0 was found either); "
                      "trajectories where it is negative must be discarded", where)
    return ThermodynamicReport(eom, tuple(legendre), rate, heat, balance_ok, second,
                               tuple(failures))


NOT_CHECKED = ("no energy-balance or Second-Law check ran: the spec is a triple "
               "(L, C_K, C_V) written by hand, so nothing says which coordinates are "
               "temperatures and entropies; write it in the thermodynamic form ('subsystem' "
               "sections, docs/thermodynamic-form.md) to have both checked")


def strict_violations(r: ThermodynamicReport) -> list[tuple[str, Location | None]]:
    """What ``--strict`` refuses (like -Werror for the thermodynamic checks): a failing
    energy balance or first law, a Second Law violated or not proved, and thermodynamic
    coordinates that no check looked at."""
    socs = r.eom.socs
    where = socs.lagrangian_location
    out: list[tuple[str, Location | None]] = []
    if socs.thermo is None:
        if socs.group("T"):
            out.append((f"--strict: {NOT_CHECKED}", where))
        return out
    if r.energy_balance_ok is False:
        out.append(("--strict: the energy balance (eq. cke) fails", where))
    for name, _, _ in r.first_law_failures:
        out.append((f"--strict: the first law of subsystem {name} fails", where))
    if r.second_law is not None and r.second_law.verdict != PROVED:
        out.append((f"--strict: the Second Law (eq. cond) is {r.second_law.verdict}", where))
    return out


def report_lines(r: ThermodynamicReport) -> list[str]:
    if r.eom.socs.thermo is None:
        if r.eom.socs.group("T"):
            return ["  thermodynamics: not checked", f"    {NOT_CHECKED}"]
        return []          # a mechanical spec: only the consistency lint ran
    out = ["  thermodynamics:"]
    out.append(f"    dE/dt along trajectories = {sp.sstr(r.energy_rate)}")
    if r.heat_supplied is not None:
        out.append(f"    heat supplied <đQ, v> = {sp.sstr(r.heat_supplied)}: energy balance "
                   + ("holds" if r.energy_balance_ok else "FAILS"))
    for chk in r.legendre:
        out.append(f"    subsystem {chk.subsystem}: Legendre submanifold "
                   + ("yes" if chk.dimension_ok and chk.theta_vanishes else "NO"))
    for name, rate, expected in r.first_law_failures:
        out.append(f"    subsystem {name}: first law FAILS ({sp.sstr(rate)} != {sp.sstr(expected)})")
    if r.second_law is not None:
        s = r.second_law
        out.append(f"    entropy production sigma = {sp.sstr(s.sigma)}")
        out.append(f"    Second Law sigma >= 0: {s.verdict}"
                   + (" (sum of " + ", ".join(map(sp.sstr, s.terms)) + ")" if s.terms else ""))
    return out


__all__ = ["check_structure", "check_thermodynamics", "consistency_lint", "energy_rate",
           "in_domain_coordinates",
           "is_identically_zero", "legendre_check", "OnTrajectory", "prove_nonnegative", "readable_form",
           "second_law_of", "SecondLaw", "strict_violations", "ThermodynamicReport"]
