"""Forward parameter sensitivities: S_k = dy/dp_k integrated along with the state.

``CompiledModel.simulate(t_end, sensitivities=["kappa", "mu"])`` and ``socs simulate
--sensitivities kappa,mu`` integrate, beside y' = f(t, y, p), for each chosen parameter
p_k the forward sensitivity equations

    S_k' = J_y(t, y, p) S_k + J_p(t, y, p)[:, k],     S_k(t0) = dy0/dp_k,

with J_y = NAME_jac (df/dy) and J_p = NAME_jac_p (df/dp), both generated.  The augmented
system [y, (W), S_1, ..., S_m] (W the supply integral of the energy balance, see
:mod:`socs_compiler.runtime.simulate`) is integrated by the same method with the same
tolerances (the sensitivities are under the error control too), and its Jacobian is
given to the integrator as block diagonal, J_y repeated on the diagonal: the exact
Jacobian is block lower triangular, with d(J_y S_k + J_p[:, k])/dy below the diagonal,
which needs second derivatives of f; leaving it out is the usual simultaneous-corrector
approximation (only the Newton matrix of the implicit method changes, not the equations
it solves: each S_k is linear given y, and converges with y).

S_k(t0): the initial state depends on p where the consistent initialisation solves the
constraints (e.g. U = alpha N0 R T from T = 25): dy0/dp_k is a central finite
difference of the generated NAME_init (the same initial values, p_k +- h, h = 6e-6
max(|p_k|, 1e-3)); a state given directly has dy0/dp_k = 0 exactly.

The result has ``sensitivities`` (points, NY, m), the exact (integrated) dy/dp, and
``sensitivity_columns``: d c/d p_k of every CSV column c (coordinates, velocities,
outputs) at the output points, named "d c/d p_k".  The coordinates and outputs are
functions c(y, p) of the state, so d c/d p_k = dc/dy S_k + dc/dp_k, computed as a
central difference along the direction (S_k, e_k) (error ~1e-10 relative); columns
that are states are the integrated values themselves.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .errors import SimulationError, UnknownNameError, unknown_name_message
from .simulate import SPARSE_JACOBIAN_MIN_NY, simulate

_FD_REL = 6e-6                  # ~ eps^(1/3): the relative step of the central differences


def sensitivity_indices(model, names: Sequence[str]) -> list[int]:
    """The parameter indices of ``names``; :class:`UnknownNameError` (did you mean) else."""
    names = list(names)
    if not names:
        raise SimulationError("no parameter to differentiate by: give at least one name")
    out = []
    for n in names:
        if n not in model.parameter_names:
            raise UnknownNameError(unknown_name_message(n, "parameter", model))
        if n in (model.parameter_names[i] for i in out):
            raise SimulationError(f"parameter '{n}' is listed twice in the sensitivities")
        out.append(model.parameter_names.index(n))
    return out


def simulate_with_sensitivities(model, t_end: float, sensitivities: Sequence[str], **options):
    """:func:`socs_compiler.runtime.simulate.simulate` with the sensitivities of the state
    with respect to the parameters ``sensitivities`` (names)."""
    idx = sensitivity_indices(model, sensitivities)
    method = options.get("method", "Radau")
    aug = _Augmented(model, idx, sparse=method != "LSODA" and model.ny >= SPARSE_JACOBIAN_MIN_NY)
    return simulate(model, t_end, augment=aug, **options)


def _step(v: float) -> float:
    return _FD_REL * max(abs(v), 1e-3)


def initial_sensitivities(model, ini, p, t0: float, idx: Sequence[int]) -> np.ndarray:
    """dy0/dp_k (NY, m): central differences of NAME_init with the same initial values."""
    used = {**ini.given, **ini.from_spec}
    y0 = ini.y0
    out = np.zeros((model.ny, len(idx)))
    if not used:
        return out
    for j, k in enumerate(idx):
        h = _step(p[k])
        ys = []
        for sign in (1.0, -1.0):
            pk = p.copy()
            pk[k] += sign * h
            y, st = model.init(used, t0, pk, y0, with_status=True)
            ys.append(None if st else y)
        if ys[0] is not None and ys[1] is not None:
            out[:, j] = (ys[0] - ys[1]) / (2 * h)
        elif ys[0] is not None or ys[1] is not None:      # at a domain's edge: one-sided
            sign = 1.0 if ys[0] is not None else -1.0
            out[:, j] = sign * ((ys[0] if sign > 0 else ys[1]) - y0) / h
        else:
            raise SimulationError(f"{model.name}: no initial state for {model.parameter_names[k]}"
                                  " +- h: cannot differentiate the initial state")
    # states given directly do not move with p
    for n in ini.given:
        if n in model.state_names:
            out[model.state_names.index(n)] = 0.0
    return out


class _Augmented:
    """The augmented system [y, (W), S_1..S_m] for simulate(augment=...)."""

    def __init__(self, model, idx, sparse=False):
        self.model, self.idx, self.sparse = model, list(idx), sparse
        self.p = None

    def system(self, model, p, ini, t0, k_supply, errors):
        ny, m = model.ny, len(self.idx)
        self.p, self.w = p, int(k_supply is not None)
        off = ny + self.w
        idx = self.idx
        S0 = initial_sensitivities(model, ini, p, t0, idx)
        z0 = np.concatenate([ini.y0, [0.0] * self.w, S0.T.ravel()])
        rhs, jac, jac_p, outputs = model.rhs, model.jac, model.jac_p, model.outputs

        def fun(t, z):
            y = z[:ny]
            f, s = rhs(t, y, p, with_status=True)
            if not s:
                J, s = jac(t, y, p, with_status=True)
            if not s:
                Jp, s = jac_p(t, y, p, with_status=True)
            if not s and k_supply is not None:
                o, s = outputs(t, y, p, with_status=True)
            if s:
                errors.append((t, s))
                return np.full(z.shape, np.nan)
            S = z[off:].reshape(m, ny).T
            dS = np.asarray(J) @ S + np.asarray(Jp)[:, idx]
            dz = np.empty(z.shape)
            dz[:ny] = f
            if k_supply is not None:
                dz[ny] = o[k_supply]
            dz[off:] = dS.T.ravel()
            return dz

        n = z0.size

        def jacobian(t, z):
            J, s = jac(t, z[:ny], p, with_status=True)
            if s:
                raise SimulationError(f"{model.name}: the Jacobian is not defined at t = {t:.10g}"
                                      f" ({model.status_names.get(s, s)})")
            if self.sparse:
                from scipy.sparse import block_diag, csc_matrix
                blocks = [csc_matrix(J)] + ([csc_matrix((1, 1))] if self.w else []) \
                    + [csc_matrix(J)] * m
                return block_diag(blocks, format="csc")
            A = np.zeros((n, n))
            for b in range(m + 1):
                a = 0 if b == 0 else off + (b - 1) * ny
                A[a:a + ny, a:a + ny] = J
            return A
        return fun, jacobian, z0

    def attach(self, result, z):
        model, ny, m = self.model, self.model.ny, len(self.idx)
        off = ny + self.w
        n = result.t.size
        S = np.asarray(z[off:off + m * ny, :n]).reshape(m, ny, n)
        result.sensitivities = np.transpose(S, (2, 1, 0)).copy()       # (points, ny, m)
        result.sensitivity_names = tuple(model.parameter_names[k] for k in self.idx)
        result.sensitivity_columns = column_sensitivities(model, result, self.p, self.idx)


def column_sensitivities(model, result, p, idx) -> dict[str, np.ndarray]:
    """"d c/d p_k" -> (points,) for every coordinate, velocity and output c."""
    n = result.t.size
    cols = [*model.coordinate_names, *model.velocity_names, *model.output_names]
    out: dict[str, np.ndarray] = {}
    if n == 0:
        for k in idx:
            for c in cols:
                out[f"d {c}/d {model.parameter_names[k]}"] = np.empty(0)
        return out
    y, t = result.y, result.t
    for j, k in enumerate(idx):
        pname = model.parameter_names[k]
        h = _step(p[k])
        S = result.sensitivities[:, :, j].T                 # (ny, n)
        vals = []
        for sign in (1.0, -1.0):
            pp = p.copy()
            pp[k] += sign * h
            yy = y + sign * h * S
            q, qd = model.coordinates(t, yy, pp, with_status=True)[0]
            o = model.outputs(t, yy, pp, with_status=True)[0]
            vals.append(np.vstack([np.reshape(q, (model.nq, n)), np.reshape(qd, (model.nq, n)),
                                   np.reshape(o, (model.nout, n))]))
        d = (vals[0] - vals[1]) / (2 * h)
        for i, c in enumerate(cols):
            if c in model.state_names:
                out[f"d {c}/d {pname}"] = S[model.state_names.index(c)].copy()
            else:
                out[f"d {c}/d {pname}"] = d[i]
    return out
