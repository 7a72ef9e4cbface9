"""Where a linkage's equations of motion are singular, said in terms of its constraints.

A linkage kept in multiplier form (variational.multiplier_rows) has highest
derivatives that solve A z = b with, up to the order of rows and columns and the
elimination of coordinates by explicit constraints,

    A = [ M   V^T ]      M = d^2 L / dq' dq'   (the mass matrix),
        [ G   0   ]      V: the C_V rows kept with multipliers,
                         G: the acceleration coefficients of the twice
                            differentiated C_K rows (their linearisations).

det A is then a long trigonometric polynomial (264 characters for the slider
crank) whose zero set is not readable, and it is not about what the user wrote.
When M is positive definite and V spans the linearisations of C_K (G = T V, T
invertible), det A = -det(M) det(V M^-1 V^T) det(T) vanishes exactly where the
rows of V are linearly dependent: the dead points of the mechanism, where all
maximal minors of V vanish together.  The warning then names the rows and those
minors (without their factors that cannot vanish on the domain); when one minor
cannot vanish at all, the rows never become dependent and there is nothing to say.

The two hypotheses are tested at random points of the domain (as the span lint of
consistency.py and the rank test of structure.py): M's eigenvalues all positive at
DEFINITE_POINTS random configurations with the parameters at their values, and the
ranks of V and of [V; G] equal at random points.
A wrong answer needs a mass matrix that is indefinite somewhere yet positive at
every point tried; the message says that the test was numeric.
"""

from __future__ import annotations

import itertools
import random
from dataclasses import dataclass

import numpy as np
import sympy as sp

from ..frontend.socs import SOCS
from ..symbolic.algebra import can_vanish, factors
from .consistency import generic_rank, random_point
from .variational import VariationalElimination

MAX_ROWS = 3                # V rows: minors of at most 3 x 3
MAX_MINORS = 20
DEFINITE_POINTS = 8
SIMPLIFY_MAX_OPS = 40          # minors shown after trigsimp when at most this size


@dataclass(frozen=True)
class DeadPoints:
    """The rows of V whose dependence makes A singular, and the maximal minors of V
    (each a product of the factors that can vanish) whose common zeros are the locus."""

    rows: tuple[str, ...]
    minors: tuple[sp.Expr, ...]
    points: int                  # random points of the positive-definiteness test


def dead_points(var: VariationalElimination) -> DeadPoints | None:
    """The locus of det A = 0 as dependence of the multiplier rows of C_V, or None
    when the hypotheses (module docstring) do not hold or cannot be tested."""
    socs: SOCS = var.socs
    jet = socs.jet
    m = len(var.multipliers)
    if not m or m > MAX_ROWS or m != len(socs.variational) or len(socs.kinematic) != m:
        return None
    if any(c.group != "M" for c in socs.coordinates):
        return None
    names = list(jet.names)
    column = {n: j for j, n in enumerate(names)}
    V = [[sp.S.Zero] * len(names) for _ in range(m)]
    for i, mult in enumerate(var.multipliers):
        for n, e in mult.coefficients:
            V[i][column[n]] = e
    G = []
    for eq in socs.kinematic:            # position constraints only, linearised
        if any(k > 0 for k in jet.orders(eq.residual).values()):
            return None
        G.append([sp.diff(eq.residual, jet.symbol(n)) for n in names])
    if generic_rank(V) != m or generic_rank(V + G) != m:
        return None
    if not _mass_matrix_positive_definite(socs):
        return None
    used = [j for j in range(len(names)) if any(V[i][j] != 0 for i in range(m))]
    choices = list(itertools.combinations(used, m))
    if len(choices) > MAX_MINORS:
        return None
    minors: list[sp.Expr] = []
    for cols in choices:
        det = sp.Matrix([[V[i][j] for j in cols] for i in range(m)]).det(method="berkowitz")
        if det == 0:
            continue
        vanishing = [f ** k for f, k in factors(det) if can_vanish(f)]
        if not vanishing:
            return DeadPoints(tuple(x.row for x in var.multipliers), (), DEFINITE_POINTS)
        product = sp.Mul(*vanishing)
        if sp.count_ops(product) <= SIMPLIFY_MAX_OPS:       # small: sin(phi2 - phi1), not a sum
            product = sp.trigsimp(product)
        if product.could_extract_minus_sign():               # only its zeros matter
            product = -product
        if product not in minors:
            minors.append(product)
    return DeadPoints(tuple(x.row for x in var.multipliers), tuple(minors), DEFINITE_POINTS)


def _mass_matrix_positive_definite(socs: SOCS) -> bool:
    """d^2 L / dq' dq' free of velocities and positive definite at random points of the
    coordinates, with the parameters at their values (a mass matrix is positive definite
    for physical inertias, not for any numbers: J1 J2 > (L1 L2 M2 cos/2)^2 ...)."""
    jet = socs.jet
    vel = [jet.symbol(n, 1) for n in jet.names]
    L = socs.lagrangian
    M = [[sp.diff(L, a, b) for b in vel] for a in vel]
    velocities = set(vel) | {jet.symbol(n, 2) for n in jet.names}
    if any(e.free_symbols & velocities for row in M for e in row):
        return False
    symbols = set().union(*(e.free_symbols for row in M for e in row))
    fixed = {s: v for s, v in socs.parameter_defaults().items() if v is not None}
    rng = random.Random(len(vel))
    for _ in range(DEFINITE_POINTS):
        at = {**random_point(symbols - set(fixed), rng), **fixed}
        try:
            values = np.array([[float(sp.N(e.xreplace(at), 20)) for e in row] for row in M])
        except (TypeError, ValueError):        # complex, or outside an entry's domain
            return False
        if not np.all(np.isfinite(values)) or np.linalg.eigvalsh(values).min() <= 0:
            return False
    return True
