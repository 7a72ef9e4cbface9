"""Independent verification of the multibody benchmark specs (specs/multibody/, issue 16).

    PYTHONPATH=. python benchmarks/multibody_reference.py              # all five specs
    PYTHONPATH=. python benchmarks/multibody_reference.py four_bar     # some of them
    PYTHONPATH=. python benchmarks/multibody_reference.py --mpmath     # + mpmath references (slow)

The compiler is used only to *parse* each spec into its SOCS model
(``run(path, until="model")``: L, C_K, C_V, parameters and initial values as sympy
expressions on the jet symbols q, q', q''); everything else is done here with sympy,
numpy and scipy, independently of the later stages of the compiler:

1. **EL**: the Euler-Lagrange expressions d/dt dL/dq' - dL/dq of the spec's L are
   compared entry by entry with the published equations M(q) q'' - f(q, q') (Bari's
   for Andrews, the car axis and the rigid slider crank; a closed form written by hand
   for the double pendulum and the four-bar), symbolically (expand_trig + expand) and
   at random points of (t, q, q', q'', parameters).
2. **C_V**: every C_V row is matched with the C_K row whose gradient it is a multiple
   of (symbolically), and the row spans of C_V and of the Jacobian of C_K are compared
   at random points (ranks of C_V, dC_K/dq and of both stacked).
3. **initial values**: C_K and its time derivative at the spec's initial values.
4. **integration**: the index-1 multiplier form
       [M V^T; J 0] [q''; lam] = [f; -b],   J = dC_K/dq,  J q'' + b = d^2 C_K/dt^2,
   i.e. M q'' = f - V^T lam with EL = M q'' - f and V the C_V rows, integrated with scipy's solve_ivp (DOP853, or Radau with
   ``--method Radau``; rtol = atol = 1e-12) from the spec's initial values to t_end,
   and compared with the reference: the published values for Andrews (Ex_andrews.f,
   andsoln) and the car axis (ex_reference.R, reference("caraxis")); for the three
   others a minimal-coordinate solution computed here from the positions of the
   bodies (not from the spec's L), and the values stated in the spec's header.

Prints one table per spec.  The whole run takes about 15 s on one core with DOP853
(the default: none of the five is stiff in this form), about 2 minutes with
``--method Radau``; both give the same errors against the references.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp

ROOT = Path(__file__).resolve().parent.parent
SPECS = ROOT / "specs" / "multibody"
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from socs_compiler.driver import run  # the parse stages only

TIME = sp.Symbol("t", real=True)      # the jet's time symbol (socs_compiler/symbolic/jet.py)
RTOL = ATOL = 1e-12


# ---------------------------------------------------------------------------
# the spec, parsed
# ---------------------------------------------------------------------------
class Spec:
    """A spec's SOCS model with the symbols of its coordinates and parameters."""

    def __init__(self, name: str):
        self.name = name
        self.path = SPECS / f"{name}.socs"
        comp = run(str(self.path), until="model")
        errors = [d.render() for d in comp.diagnostics if d.severity == "error"]
        if errors or comp.model is None:
            raise RuntimeError(f"{self.path} does not parse:\n" + "\n".join(errors))
        self.model = m = comp.model
        jet = m.jet
        self.names = tuple(jet.names)
        self.q = sp.Matrix(jet.coordinates(0))
        self.qd = sp.Matrix(jet.coordinates(1))
        self.qdd = sp.Matrix(jet.coordinates(2))
        self.deltas = tuple(jet.variations())
        self.par = {p.name: p.symbol for p in m.parameters}
        self.defaults = {p.symbol: p.default for p in m.parameters}
        init = {(v.name, v.order): v.value for v in m.initial}
        self.q0 = [init.get((n, 0), sp.S.Zero) for n in self.names]
        self.qd0 = [init.get((n, 1), sp.S.Zero) for n in self.names]
        self.lagrangian = m.lagrangian
        self.ck = [e.residual for e in m.kinematic]
        self.ck_labels = [e.label for e in m.kinematic]
        self.cv_labels = [e.label for e in m.variational]
        self.V = sp.Matrix([[sp.diff(e.residual, d) for d in self.deltas] for e in m.variational])

    def s(self, name: str, order: int = 0) -> sp.Symbol:
        return (self.q, self.qd, self.qdd)[order][self.names.index(name)]

    def p(self, name: str) -> sp.Symbol:
        return self.par[name]

    def value(self, name: str) -> float:
        return float(self.defaults[self.par[name]])


def total_derivative(expr: sp.Expr, spec: Spec) -> sp.Expr:
    """d/dt along a curve: d/dt + q' d/dq + q'' d/dq' (our own, not the compiler's)."""
    out = sp.diff(expr, TIME)
    for x, dx in zip(list(spec.q) + list(spec.qd), list(spec.qd) + list(spec.qdd)):
        out += sp.diff(expr, x) * dx
    return out


def euler_lagrange(spec: Spec) -> list[sp.Expr]:
    L = spec.lagrangian
    return [total_derivative(sp.diff(L, v), spec) - sp.diff(L, x) for x, v in zip(spec.q, spec.qd)]


# ---------------------------------------------------------------------------
# checks
# ---------------------------------------------------------------------------
def random_point(spec: Spec, rng, with_params: bool = True) -> dict:
    """Random t, q, q', q'' and parameters (defaults scaled by 0.7..1.3)."""
    point = {TIME: rng.uniform(0, 1)}
    for x in list(spec.q) + list(spec.qd) + list(spec.qdd):
        point[x] = rng.uniform(-1.5, 1.5)
    for sym, val in spec.defaults.items():
        point[sym] = float(val) * (rng.uniform(0.7, 1.3) if with_params else 1.0)
    return point


def symbolic_zero(expr: sp.Expr) -> bool:
    return sp.expand(sp.expand_trig(sp.expand(expr))) == 0


def check_el(spec: Spec, expected: list[sp.Expr], rng, points: int = 6) -> tuple[str, float, bool]:
    got = euler_lagrange(spec)
    assert len(got) == len(expected)
    diffs = [g - e for g, e in zip(got, expected)]
    symbolic = all(symbolic_zero(d) for d in diffs)
    worst = 0.0
    args = sorted(set().union(*(e.free_symbols for e in got + expected)), key=sp.default_sort_key)
    fg = sp.lambdify(args, got, "numpy")
    fe = sp.lambdify(args, expected, "numpy")
    for _ in range(points):
        pt = random_point(spec, rng)
        vals = [pt.get(a, 0.0) for a in args]
        g, e = np.array(fg(*vals), float), np.array(fe(*vals), float)
        worst = max(worst, float(np.max(np.abs(g - e) / np.maximum(np.abs(e), 1e-300))))
    text = ("identical (symbolic)" if symbolic else "NOT shown symbolically") + \
        f"; {points} random points: max rel diff {worst:.1e}"
    return text, worst, symbolic


def check_cv(spec: Spec, rng, points: int = 5) -> tuple[str, bool]:
    """Pair each C_V row with the C_K row it linearises; compare the spans numerically."""
    J = sp.Matrix(spec.ck).jacobian(spec.q)
    pairs, matched, ok = [], set(), True
    for i in range(spec.V.rows):
        row = spec.V[i, :]
        found = None
        for j in range(J.rows):
            k = next((k for k in range(J.cols) if J[j, k] != 0), None)
            if k is None or row[k] == 0:
                continue
            ratio = sp.simplify(row[k] / J[j, k])
            if ratio.free_symbols & (set(spec.q) | set(spec.qd) | {TIME}):
                continue
            if all(symbolic_zero(row[c] - ratio * J[j, c]) for c in range(J.cols)):
                found = (j, ratio)
                break
        if found is None:
            ok = False
            pairs.append(f"{spec.cv_labels[i]}: no C_K row")
        else:
            j, ratio = found
            matched.add(j)
            pairs.append(f"{spec.cv_labels[i]} = {sp.sstr(ratio)}*d({spec.ck_labels[j]})")
    fV = sp.lambdify([TIME] + list(spec.q) + list(spec.defaults), spec.V, "numpy")
    fJ = sp.lambdify([TIME] + list(spec.q) + list(spec.defaults), J, "numpy")
    ranks = set()
    for _ in range(points):
        pt = random_point(spec, rng)
        vals = [pt[TIME]] + [pt[x] for x in spec.q] + [pt[s] for s in spec.defaults]
        V, Jn = np.array(fV(*vals), float), np.array(fJ(*vals), float)
        ranks.add((int(np.linalg.matrix_rank(V)), int(np.linalg.matrix_rank(Jn)),
                   int(np.linalg.matrix_rank(np.vstack([V, Jn])))))
    m = spec.V.rows
    span = ranks == {(m, m, m)}
    ok = ok and span and len(matched) == m
    return "; ".join(pairs) + f"; ranks (C_V, dC_K, both) at {points} random points: " + \
        ", ".join(str(r) for r in sorted(ranks)), ok


def check_initial(spec: Spec) -> tuple[float, float]:
    """max |C_K| and max |d C_K/dt| at the initial values (40 digits)."""
    subs = dict(spec.defaults)
    subs.update({TIME: 0})
    subs.update(dict(zip(spec.q, spec.q0)))
    subs.update(dict(zip(spec.qd, spec.qd0)))
    pos = max(abs(sp.N(sp.sympify(c).xreplace(subs), 40)) for c in spec.ck)
    vel = max(abs(sp.N(total_derivative(c, spec).xreplace(subs), 40)) for c in spec.ck)
    return float(pos), float(vel)


# ---------------------------------------------------------------------------
# the index-1 multiplier form, integrated
# ---------------------------------------------------------------------------
@dataclass
class DAE:
    spec: Spec
    n: int
    m: int
    parts: Callable                  # (t, q, q') -> M, f, V, J, b
    constraints: Callable            # (t, q, q') -> C_K, dC_K/dt
    energy: Callable | None = None

    def accelerations(self, t, q, qd):
        M, f, V, J, b = (np.array(a, float) for a in self.parts(t, *q, *qd))
        n, m = self.n, self.m
        K = np.zeros((n + m, n + m))
        K[:n, :n], K[:n, n:], K[n:, :n] = M, V.T, J
        sol = np.linalg.solve(K, np.concatenate([f.ravel(), -b.ravel()]))
        return sol[:n], sol[n:]

    def rhs(self, t, y):
        q, qd = y[:self.n], y[self.n:]
        return np.concatenate([qd, self.accelerations(t, q, qd)[0]])


def build_dae(spec: Spec) -> DAE:
    EL = sp.Matrix(euler_lagrange(spec))
    n, m = len(spec.q), len(spec.ck)
    M = EL.jacobian(spec.qdd)
    f = -EL.xreplace({a: 0 for a in spec.qdd})
    c = sp.Matrix(spec.ck)
    J = c.jacobian(spec.q)
    cdot = J * spec.qd + sp.diff(c, TIME)
    b = cdot.jacobian(spec.q) * spec.qd + sp.diff(cdot, TIME)
    num = {k: sp.Float(v, 30) for k, v in spec.defaults.items()}
    args = [TIME] + list(spec.q) + list(spec.qd)
    parts = sp.lambdify(args, [x.xreplace(num) for x in (M, f, spec.V, J, b)], "numpy", cse=True)
    constraints = sp.lambdify(args, [c.xreplace(num), cdot.xreplace(num)], "numpy")
    energy = None
    out = {o.name: o.expr for o in spec.model.outputs}
    if "energy" in out:
        energy = sp.lambdify(args, out["energy"].xreplace(num), "numpy")
    return DAE(spec, n, m, parts, constraints, energy)


@dataclass
class Run:
    q: np.ndarray
    qd: np.ndarray
    lam: np.ndarray
    seconds: float
    nfev: int
    drift: tuple[float, float]
    energy: tuple[float, float] | None
    lam0: np.ndarray = field(default_factory=lambda: np.zeros(0))
    qdd0: np.ndarray = field(default_factory=lambda: np.zeros(0))


def integrate(dae: DAE, t_end: float, method: str) -> Run:
    spec = dae.spec
    y0 = np.array([float(v) for v in spec.q0 + spec.qd0])
    n = dae.n
    qdd0, lam0 = dae.accelerations(0.0, y0[:n], y0[n:])
    start = time.perf_counter()
    sol = solve_ivp(dae.rhs, (0.0, t_end), y0, method=method, rtol=RTOL, atol=ATOL)
    seconds = time.perf_counter() - start
    if not sol.success:
        raise RuntimeError(f"{spec.name}: solve_ivp failed: {sol.message}")
    y = sol.y[:, -1]
    q, qd = y[:n], y[n:]
    _, lam = dae.accelerations(t_end, q, qd)
    c, cd = (np.array(a, float).ravel() for a in dae.constraints(t_end, *q, *qd))
    energy = None
    if dae.energy is not None:
        energy = (float(dae.energy(0.0, *y0)), float(dae.energy(t_end, *y)))
    return Run(q, qd, lam, seconds, sol.nfev, (float(np.max(np.abs(c))), float(np.max(np.abs(cd)))),
               energy, lam0, qdd0)


# ---------------------------------------------------------------------------
# minimal-coordinate references (double pendulum, four-bar, slider crank)
# ---------------------------------------------------------------------------
@dataclass
class Minimal:
    """A Lagrangian in minimal coordinates s, built from the positions of the bodies,
    and the spec's coordinates as functions of s."""

    s: list[sp.Symbol]
    sd: list[sp.Symbol]
    lagrangian: sp.Expr
    coordinates: dict[str, sp.Expr]           # spec coordinate -> expression in s
    from_spec: Callable[[dict], list[float]]  # spec initial positions -> s(0)


def minimal_solution(mini: Minimal, spec: Spec, t_end: float, use_mpmath: bool = False):
    """q(t_end), q'(t_end) of the minimal-coordinate Lagrange equations."""
    s, sd = sp.Matrix(mini.s), sp.Matrix(mini.sd)
    sdd = sp.Matrix([sp.Symbol(f"{x}__dd", real=True) for x in mini.s])
    L = mini.lagrangian
    EL = sp.Matrix([sum((sp.diff(sp.diff(L, v), y) * dy for y, dy in
                         zip(list(s) + list(sd), list(sd) + list(sdd))), sp.S.Zero) - sp.diff(L, x)
                    for x, v in zip(s, sd)])
    Mm = EL.jacobian(sdd)
    fm = -EL.xreplace({a: 0 for a in sdd})
    qexpr = sp.Matrix([mini.coordinates[n] for n in spec.names])
    Jq = qexpr.jacobian(s)
    q0 = {n: float(v) for n, v in zip(spec.names, spec.q0)}
    s0 = mini.from_spec(q0)
    Jq0 = np.array(sp.lambdify(list(s), Jq, "numpy")(*s0), float)
    sd0 = np.linalg.lstsq(Jq0, np.array([float(v) for v in spec.qd0]), rcond=None)[0]
    k = len(mini.s)
    if use_mpmath:
        import mpmath as mpm
        mpm.mp.dps = 25
        fMf = sp.lambdify(list(s) + list(sd), [Mm, fm], "mpmath", cse=True)

        def rhs(t, y):
            M, f = fMf(*y)
            acc = mpm.lu_solve(mpm.matrix(M), mpm.matrix(f))
            return list(y[k:]) + [acc[i] for i in range(k)]
        ode = mpm.odefun(rhs, 0, [mpm.mpf(x) for x in list(s0) + list(sd0)])
        y = [float(v) for v in ode(t_end)]
    else:
        fMf = sp.lambdify(list(s) + list(sd), [Mm, fm], "numpy", cse=True)

        def rhs(t, y):
            M, f = fMf(*y)
            acc = np.linalg.solve(np.array(M, float), np.array(f, float).ravel())
            return np.concatenate([y[k:], acc])
        sol = solve_ivp(rhs, (0.0, t_end), np.concatenate([s0, sd0]), method="DOP853",
                        rtol=1e-13, atol=1e-13)
        y = sol.y[:, -1]
    sv, sdv = np.array(y[:k]), np.array(y[k:])
    q = np.array(sp.lambdify(list(s), qexpr, "numpy")(*sv), float).ravel()
    qd = np.array(sp.lambdify(list(s), Jq, "numpy")(*sv), float) @ sdv
    return q, qd


def _planar(angle):
    return sp.Matrix([sp.cos(angle), sp.sin(angle)])


def _kinetic(mass, point, s, sd):
    v = point.jacobian(s) * sp.Matrix(sd)
    return mass * (v.T * v)[0, 0] / 2


def _rotation(inertia, angle, s, sd):
    w = (sp.Matrix([angle]).jacobian(s) * sp.Matrix(sd))[0, 0]
    return inertia * w**2 / 2


def minimal_double_pendulum(spec: Spec) -> Minimal:
    """Angles a1, a2 of the rods from the downward vertical; two point masses."""
    m1, m2, l1, l2, g = (spec.value(n) for n in ("m1", "m2", "l1", "l2", "g"))
    a1, a2, v1, v2 = sp.symbols("a1 a2 a1d a2d", real=True)
    s, sd = [a1, a2], [v1, v2]
    r1 = l1 * sp.Matrix([sp.sin(a1), -sp.cos(a1)])
    r2 = r1 + l2 * sp.Matrix([sp.sin(a2), -sp.cos(a2)])
    T = _kinetic(m1, r1, s, sd) + _kinetic(m2, r2, s, sd)
    V = g * (m1 * r1[1] + m2 * r2[1])
    coords = {"x1": r1[0], "y1": r1[1], "x2": r2[0], "y2": r2[1]}
    return Minimal(s, sd, T - V, coords,
                   lambda q: [np.arctan2(q["x1"], -q["y1"]),
                              np.arctan2(q["x2"] - q["x1"], q["y1"] - q["y2"])])


def minimal_four_bar(spec: Spec) -> Minimal:
    """The crank angle th1; th2, th3 from the intersection of two circles (B above the ground)."""
    l0, l1, l2, l3, m1, m2, m3, J1, J2, J3, g = (
        spec.value(n) for n in ("l0", "l1", "l2", "l3", "m1", "m2", "m3", "J1", "J2", "J3", "g"))
    th1, v1 = sp.symbols("th1 th1d", real=True)
    s, sd = [th1], [v1]
    A = l1 * _planar(th1)
    B0 = sp.Matrix([l0, 0])
    w = B0 - A
    dist = sp.sqrt(w.dot(w))
    th2 = sp.atan2(w[1], w[0]) + sp.acos((l2**2 + dist**2 - l3**2) / (2 * l2 * dist))
    B = A + l2 * _planar(th2)
    th3 = sp.atan2(B[1], B[0] - l0)
    c1, c2, c3 = A / 2, A + l2 / 2 * _planar(th2), B0 + (B - B0) / 2
    T = (_rotation(J1, th1, s, sd) + _kinetic(m2, c2, s, sd) + _rotation(J2, th2, s, sd)
         + _rotation(J3, th3, s, sd))
    V = g * (m1 * c1[1] + m2 * c2[1] + m3 * c3[1])
    return Minimal(s, sd, T - V, {"th1": th1, "th2": th2, "th3": th3}, lambda q: [q["th1"]])


def minimal_slider_crank(spec: Spec) -> Minimal:
    """The crank angle phi1; phi2 = -asin(L1 sin(phi1)/L2), the slider on the x axis."""
    M1, M2, M3, L1, L2, J1, J2, g = (spec.value(n) for n in ("M1", "M2", "M3", "L1", "L2", "J1", "J2", "g"))
    p1, v1 = sp.symbols("phi1 phi1d", real=True)
    s, sd = [p1], [v1]
    p2 = -sp.asin(L1 * sp.sin(p1) / L2)
    A = L1 * _planar(p1)                      # crank pin
    x3 = A[0] + L2 * sp.cos(p2)
    c1, c2, c3 = A / 2, A + L2 / 2 * _planar(p2), sp.Matrix([x3, 0])
    J2c = J2 - M2 * L2**2 / 4                 # Bari's J2 is about the crank pin
    T = (_rotation(J1, p1, s, sd) + _kinetic(M2, c2, s, sd) + _rotation(J2c, p2, s, sd)
         + _kinetic(M3, c3, s, sd))
    V = g * (M1 * c1[1] + M2 * c2[1])
    return Minimal(s, sd, T - V, {"phi1": p1, "phi2": p2, "x3": x3}, lambda q: [q["phi1"]])


# ---------------------------------------------------------------------------
# published and hand-written equations
# ---------------------------------------------------------------------------
def el_double_pendulum(S: Spec) -> list[sp.Expr]:
    m1, m2, g = S.p("m1"), S.p("m2"), S.p("g")
    return [m1 * S.s("x1", 2), m1 * S.s("y1", 2) + m1 * g, m2 * S.s("x2", 2), m2 * S.s("y2", 2) + m2 * g]


def el_four_bar(S: Spec) -> list[sp.Expr]:
    """By hand: T of the header; its EL expressions plus the gradient of V."""
    p = S.p
    t1, t2, t3 = (S.s(n) for n in ("th1", "th2", "th3"))
    v1, v2 = (S.s(n, 1) for n in ("th1", "th2"))
    a1, a2, a3 = (S.s(n, 2) for n in ("th1", "th2", "th3"))
    c = p("m2") * p("l1") * p("l2") / 2
    return [
        (p("J1") + p("m2") * p("l1")**2) * a1 + c * sp.cos(t1 - t2) * a2 + c * sp.sin(t1 - t2) * v2**2
        + p("g") * (p("m1") / 2 + p("m2")) * p("l1") * sp.cos(t1),
        c * sp.cos(t1 - t2) * a1 + (p("J2") + p("m2") * p("l2")**2 / 4) * a2 - c * sp.sin(t1 - t2) * v1**2
        + p("g") * p("m2") * p("l2") / 2 * sp.cos(t2),
        p("J3") * a3 + p("g") * p("m3") * p("l3") / 2 * sp.cos(t3),
    ]


def el_slider_crank(S: Spec) -> list[sp.Expr]:
    """Bari Ex_crank.f, RESMBS, rigid part (q = 0): AM p'' - F."""
    p = S.p
    M1, M2, M3, L1, L2, J1, J2, g = (p(n) for n in ("M1", "M2", "M3", "L1", "L2", "J1", "J2", "g"))
    p1, p2 = S.s("phi1"), S.s("phi2")
    v1, v2 = S.s("phi1", 1), S.s("phi2", 1)
    w = sp.Matrix([S.s("phi1", 2), S.s("phi2", 2), S.s("x3", 2)])
    AM = sp.Matrix([[J1 + M2 * L1**2, L1 * L2 * M2 * sp.cos(p1 - p2) / 2, 0],
                    [L1 * L2 * M2 * sp.cos(p1 - p2) / 2, J2, 0],
                    [0, 0, M3]])
    F = sp.Matrix([-L1 * g * (M1 + 2 * M2) * sp.cos(p1) / 2 - L1 * L2 * M2 * v2**2 * sp.sin(p1 - p2) / 2,
                   -L2 * g * M2 * sp.cos(p2) / 2 + L1 * L2 * M2 * v1**2 * sp.sin(p1 - p2) / 2,
                   0])
    return list(AM * w - F)


def el_car_axis(S: Spec) -> list[sp.Expr]:
    """Bari Ex_car.f, carfunc/carres: k p'' - f(t, p) with the multipliers set to 0."""
    p = S.p
    eps, M, L, L0, r, w, g = (p(n) for n in ("eps", "M", "La", "L0", "r", "w", "g"))
    xl, yl, xr, yr = (S.s(n) for n in ("xl", "yl", "xr", "yr"))
    k = M * eps**2 / 2
    yb = r * sp.sin(w * TIME)
    xb = sp.sqrt(L**2 - yb**2)
    Ll = sp.sqrt(xl**2 + yl**2)
    Lr = sp.sqrt((xr - xb)**2 + (yr - yb)**2)
    f = [(L0 - Ll) * xl / Ll, (L0 - Ll) * yl / Ll - k * g,
         (L0 - Lr) * (xr - xb) / Lr, (L0 - Lr) * (yr - yb) / Lr - k * g]
    return [k * S.s(n, 2) - fi for n, fi in zip(("xl", "yl", "xr", "yr"), f)]


ANDREWS = ("beta", "Theta", "gamma", "Phi", "delta_", "Omega", "epsilon")


def el_andrews(S: Spec) -> list[sp.Expr]:
    """Bari Ex_andrews.f, andfunc: M(p) p'' - ff(p, p')."""
    P = S.par
    m1, m2, m3, m4, m5, m6, m7 = (P[f"m{i}"] for i in range(1, 8))
    i1, i2, i3, i4, i5, i6, i7 = (P[f"i{i}"] for i in range(1, 8))
    xb, yb, xc, yc, c0 = (P[n] for n in ("xb", "yb", "xc", "yc", "c0"))
    da, e, ea, rr, ra, l0 = (P[n] for n in ("da", "e", "ea", "rr", "ra", "l0"))
    sa, sb, sc, sd, ta, tb = (P[n] for n in ("sa", "sb", "sc", "sd", "ta", "tb"))
    u, ua, ub, zf, zt, fa, mom = (P[n] for n in ("u", "ua", "ub", "zf", "zt", "fa", "mom"))
    th, ga, ph, om = (S.s(n) for n in ("Theta", "gamma", "Phi", "Omega"))
    bep, thp, php, dep, omp, epp = (S.s(n, 1) for n in ("beta", "Theta", "Phi", "delta_", "Omega", "epsilon"))
    w = sp.Matrix([S.s(n, 2) for n in ANDREWS])
    M = sp.zeros(7, 7)
    M[0, 0] = m1 * ra**2 + m2 * (rr**2 - 2 * da * rr * sp.cos(th) + da**2) + i1 + i2
    M[1, 0] = m2 * (da**2 - da * rr * sp.cos(th)) + i2
    M[1, 1] = m2 * da**2 + i2
    M[2, 2] = m3 * (sa**2 + sb**2) + i3
    M[3, 3] = m4 * (e - ea)**2 + i4
    M[4, 3] = m4 * ((e - ea)**2 + zt * (e - ea) * sp.sin(ph)) + i4
    M[4, 4] = m4 * (zt**2 + 2 * zt * (e - ea) * sp.sin(ph) + (e - ea)**2) + m5 * (ta**2 + tb**2) + i4 + i5
    M[5, 5] = m6 * (zf - fa)**2 + i6
    M[6, 5] = m6 * ((zf - fa)**2 - u * (zf - fa) * sp.sin(om)) + i6
    M[6, 6] = m6 * ((zf - fa)**2 - 2 * u * (zf - fa) * sp.sin(om) + u**2) + m7 * (ua**2 + ub**2) + i6 + i7
    for j in range(7):
        for i in range(j):
            M[i, j] = M[j, i]
    xd = sd * sp.cos(ga) + sc * sp.sin(ga) + xb
    yd = sd * sp.sin(ga) - sc * sp.cos(ga) + yb
    lang = sp.sqrt((xd - xc)**2 + (yd - yc)**2)
    force = -c0 * (lang - l0) / lang
    fx, fy = force * (xd - xc), force * (yd - yc)
    ff = sp.Matrix([
        mom - m2 * da * rr * thp * (thp + 2 * bep) * sp.sin(th),
        m2 * da * rr * bep**2 * sp.sin(th),
        fx * (sc * sp.cos(ga) - sd * sp.sin(ga)) + fy * (sd * sp.cos(ga) + sc * sp.sin(ga)),
        m4 * zt * (e - ea) * dep**2 * sp.cos(ph),
        -m4 * zt * (e - ea) * php * (php + 2 * dep) * sp.cos(ph),
        -m6 * u * (zf - fa) * epp**2 * sp.cos(om),
        m6 * u * (zf - fa) * omp * (omp + 2 * epp) * sp.cos(om),
    ])
    return list(M * w - ff)


# ---------------------------------------------------------------------------
# the cases
# ---------------------------------------------------------------------------
@dataclass
class Case:
    name: str
    t_end: float
    el_source: str
    expected_el: Callable[[Spec], list[sp.Expr]]
    reference_source: str
    published: dict[str, float] | None = None        # Bari: q and q' at t_end
    stated: dict[str, float] | None = None           # the values in the spec's header
    minimal: Callable[[Spec], Minimal] | None = None
    position_target: float | None = None
    extra: Callable[[Spec, Run], list[tuple[str, str]]] | None = None


def _velocities(names, values):
    return dict(zip([n + "'" for n in names], values))


ANDSOLN = dict(zip(ANDREWS, (0.1581077119629904e+2, -0.1575637105984298e+2, 0.4082224013073101e-1,
                             -0.5347301163226948e+0, 0.5244099658805304e+0, 0.5347301163226948e+0,
                             0.1048080741042263e+1)))
ANDSOLN.update(_velocities(ANDREWS, (0.1139920302151208e+4, -0.1424379294994111e+4,
                                     0.1103291221937134e+2, 0.1929337464421385e+2,
                                     0.5735699284790808e+0, -0.1929337464421385e+2,
                                     0.3231791658026955e+0)))

CAR = ("xl", "yl", "xr", "yr")
CAR_REFERENCE = dict(zip(CAR, (0.493455784275402809122e-1, 0.496989460230171153861,
                               0.104174252488542151681e1, 0.373911027265361256927)))
CAR_REFERENCE.update(_velocities(CAR, (-0.770583684040972357970e-1, 0.744686658723778553466e-2,
                                       0.175568157537232222276e-1, 0.770341043779251976443)))
CAR_LAMBDA = (-0.473688659084893324729e-2, -0.110468033125734368808e-2)
CARSOLN = (0.4934557842755629e-001, 0.4969894602303324e+000, 0.1041742524885400e+001,
           0.3739110272652214e+000, -0.7705836840321485e-001, 0.7446866596327776e-002,
           0.1755681574942899e-001, 0.7703410437794031e+000, -0.4736886750784630e-002,
           -0.1104680411345730e-002)


def _andrews_extra(spec: Spec, r: Run) -> list[tuple[str, str]]:
    """Bari's consistent p''(0), lambda(0) (ex_andrews.R): M p'' = f - G^T lambda_Bari,
    ours M q'' + V^T lambda = f with V = G: the same lambda."""
    qdd0 = np.array([14222.4439199541138705911625887, -10666.8329399655854029433719415, 0, 0, 0, 0, 0])
    lam0 = np.array([98.5668703962410896057654982170, -6.12268834425566265503114393122, 0, 0, 0, 0])
    return [("p''(0) vs ex_andrews.R yini", f"max abs diff {np.max(np.abs(r.qdd0 - qdd0)):.1e} "
             f"(|p''| up to {np.max(np.abs(qdd0)):.3g})"),
            ("lambda(0) vs ex_andrews.R yini", f"max abs diff {np.max(np.abs(r.lam0 - lam0)):.1e} "
             f"(|lambda| up to {np.max(np.abs(lam0)):.3g})")]


def _car_extra(spec: Spec, r: Run) -> list[tuple[str, str]]:
    """Bari's multipliers: k p'' = f + G^T lambda_Bari, ours M q'' + V^T lambda = f with
    V = G (the rows as written in the spec): lambda = -lambda_Bari."""
    bari = np.array(CAR_LAMBDA)
    soln = np.array(CARSOLN)
    ref = np.array([CAR_REFERENCE[n] for n in CAR] + [CAR_REFERENCE[n + "'"] for n in CAR])
    rel = np.abs(soln[:8] - ref) / np.abs(ref)
    return [("-lambda(t_end) vs ex_reference.R", "max rel diff "
             f"{np.max(np.abs(-r.lam - bari) / np.abs(bari)):.1e}"),
            ("Ex_car.f carsoln vs ex_reference.R", f"positions {np.max(rel[:4]):.1e}, velocities "
             f"{np.max(rel[4:]):.1e}, multipliers {np.max(np.abs(soln[8:] - bari) / np.abs(bari)):.1e} rel")]


CASES = {
    "double_pendulum": Case(
        "double_pendulum", 2.0, "hand-written: m_i x_i'', m_i y_i'' + m_i g", el_double_pendulum,
        "minimal coordinates (the two rod angles)",
        stated=dict(zip(("x1", "y1", "x2", "y2", "x1'", "y1'", "x2'", "y2'"),
                        (0.1270413430082717, -0.9918974227039078, 0.1973024965675093, -1.688362332301315,
                         2.946603706337815, 0.3773983918073471, 2.905331337626896, 0.3732347301557822))),
        minimal=minimal_double_pendulum),
    "four_bar": Case(
        "four_bar", 2.0, "hand-written M(th) th'' - f (header of the spec)", el_four_bar,
        "minimal coordinates (the crank angle)",
        stated=dict(zip(("th1", "th2", "th3", "th1'", "th2'", "th3'"),
                        (10.68414672234371, 1.010911292719076, 2.222542695853813,
                         12.66322922654777, 3.701742134580083, -1.663124424555119))),
        minimal=minimal_four_bar),
    "slider_crank": Case(
        "slider_crank", 0.1, "Bari Ex_crank.f RESMBS, rigid part: AM p'' - F", el_slider_crank,
        "minimal coordinates (the crank angle)",
        stated=dict(zip(("phi1", "phi2", "x3", "phi1'", "phi2'", "x3'"),
                        (12.15060041922579, 0.2033457948831304, 0.4310397431234663,
                         130.3963639670108, -60.89838313236481, 11.5894381325643))),
        minimal=minimal_slider_crank),
    "car_axis": Case(
        "car_axis", 3.0, "Bari Ex_car.f carfunc/carres: k p'' - f", el_car_axis,
        "Bari: ex_reference.R reference(\"caraxis\")", published=CAR_REFERENCE,
        position_target=1e-7, extra=_car_extra),
    "andrews_squeezer": Case(
        "andrews_squeezer", 0.03, "Bari Ex_andrews.f andfunc: M(p) p'' - ff", el_andrews,
        "Bari: Ex_andrews.f andsoln", published=ANDSOLN, position_target=1e-7, extra=_andrews_extra),
}


# ---------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------
def compare(spec: Spec, q, qd, ref: dict[str, float]) -> tuple[float, float, str]:
    rows = []
    worst_p = worst_v = 0.0
    for i, n in enumerate(spec.names):
        for order, vals in ((0, q), (1, qd)):
            key = n + "'" * order
            if key not in ref:
                continue
            err = abs(vals[i] - ref[key]) / abs(ref[key]) if ref[key] != 0 else abs(vals[i])
            if order == 0:
                worst_p = max(worst_p, err)
            else:
                worst_v = max(worst_v, err)
            rows.append(f"      {key:<10} {vals[i]: .15e}  {ref[key]: .15e}  {err:.1e}")
    return worst_p, worst_v, "\n".join(rows)


def verify(case: Case, method: str, use_mpmath: bool, rng) -> bool:
    start = time.perf_counter()
    spec = Spec(case.name)
    lines: list[tuple[str, str]] = []
    el_text, _, el_symbolic = check_el(spec, case.expected_el(spec), rng)
    lines.append((f"EL vs {case.el_source}", el_text))
    cv_text, cv_ok = check_cv(spec, rng)
    lines.append(("C_V vs linearised C_K", cv_text))
    pos, vel = check_initial(spec)
    lines.append(("initial values", f"max |C_K| = {pos:.1e}, max |dC_K/dt| = {vel:.1e}"))
    dae = build_dae(spec)
    r = integrate(dae, case.t_end, method)
    lines.append((f"multiplier form, {method}", f"rtol = atol = {RTOL:g}, {r.nfev} evaluations, "
                  f"{r.seconds:.1f} s; at t_end |C_K| = {r.drift[0]:.1e}, |dC_K/dt| = {r.drift[1]:.1e}"))
    if r.energy is not None:
        e0, e1 = r.energy
        lines.append(("energy output", f"{e0:.12g} at t = 0, {e1:.12g} at t_end "
                      f"(rel change {abs(e1 - e0) / max(abs(e0), 1e-300):.1e})"))
    ok = el_symbolic and cv_ok and pos < 1e-9 and vel < 1e-9
    tables = []
    refs: list[tuple[str, dict]] = []
    if case.published is not None:
        refs.append((case.reference_source, case.published))
    if case.minimal is not None:
        mini = case.minimal(spec)
        q, qd = minimal_solution(mini, spec, case.t_end)
        own = {n: v for n, v in zip(spec.names, q)}
        own.update({n + "'": v for n, v in zip(spec.names, qd)})
        refs.append((case.reference_source + ", DOP853 rtol = atol = 1e-13", own))
        if use_mpmath:
            q, qd = minimal_solution(mini, spec, case.t_end, use_mpmath=True)
            mp_ref = {n: v for n, v in zip(spec.names, q)}
            mp_ref.update({n + "'": v for n, v in zip(spec.names, qd)})
            refs.append((case.reference_source + ", mpmath.odefun 25 digits", mp_ref))
    if case.stated is not None:
        refs.append(("the values stated in the spec's header", case.stated))
    for source, ref in refs:
        wp, wv, table = compare(spec, r.q, r.qd, ref)
        lines.append((f"vs {source}", f"max rel error: positions {wp:.1e}, velocities {wv:.1e}"))
        tables.append((source, table))
        if case.position_target is not None:
            ok = ok and wp < case.position_target
    if case.extra is not None:
        lines.extend(case.extra(spec, r))
    print(f"\n== {case.name}  ({spec.path.relative_to(ROOT)}, t_end = {case.t_end:g})")
    width = max(len(k) for k, _ in lines)
    for k, v in lines:
        print(f"  {k:<{width}}  {v}")
    for source, table in tables:
        print(f"    {source}:\n      {'':<10} {'computed':<22}  {'reference':<22}  rel err\n{table}")
    print(f"  verdict: {'OK' if ok else 'FAILED'}  ({time.perf_counter() - start:.1f} s)")
    return ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help=f"specs to check (default: all of {', '.join(CASES)})")
    ap.add_argument("--method", default="DOP853", choices=("DOP853", "Radau"))
    ap.add_argument("--mpmath", action="store_true",
                    help="also compute the minimal-coordinate references with mpmath.odefun (minutes)")
    ap.add_argument("--seed", type=int, default=16)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    names = args.names or list(CASES)
    unknown = [n for n in names if n not in CASES]
    if unknown:
        ap.error(f"unknown spec(s): {', '.join(unknown)}")
    results = {n: verify(CASES[n], args.method, args.mpmath, rng) for n in names}
    print("\nsummary: " + ", ".join(f"{n} {'OK' if ok else 'FAILED'}" for n, ok in results.items()))
    return 0 if all(results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
