"""Least-squares fit of chosen parameters to measurements, with the analytic sensitivities.

``CompiledModel.fit(data, fit=["kappa", "mu"])`` and ``socs fit SPEC DATA.csv --fit
kappa,mu``: ``data`` is a CSV (or name -> array) with a column ``t`` and measured
columns named as the CSV of ``socs simulate`` (coordinates ``x``, ``T``, velocities
``x'``, outputs); an empty cell or NaN is a missing measurement.  The residuals are

    r_i = (c(t_i; p) - c_i) / sigma_c

for every chosen column c and data time t_i (sigma_c = 1 unless given), c(t; p) from a
simulation (:mod:`socs_compiler.runtime.sensitivity`) that also gives dr/dp exactly
(up to the integration tolerance), the Jacobian given to ``scipy.optimize.least_squares``
("trf", bounds from the parameters' declared domains, e.g. ``kappa > 0``).  At the
solution, with J = dr/dp, N residuals and M parameters:

    cov = (J^T J)^-1 s^2,  s^2 = |r|^2 / (N - M),   stderr_k = sqrt(cov_kk)

(the residual variance scales the covariance, as scipy's curve_fit with
``absolute_sigma=False``: the sigmas weigh the columns against each other).
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from ..diagnostics import did_you_mean
from .errors import SimulationError
from .sensitivity import sensitivity_indices


class FitError(SimulationError):
    """Data, columns or parameters that cannot be fitted; the message says why."""


@dataclass
class FitResult:
    """Estimates, standard errors and the statistics of a fit."""

    names: tuple
    estimates: dict                   # name -> value
    stderr: dict                      # name -> standard error
    start: dict                       # name -> starting value
    covariance: np.ndarray
    residual_norm: float              # |r| (weighted)
    n_residuals: int
    nfev: int                         # residual evaluations (simulations)
    njev: int                         # Jacobian evaluations
    success: bool
    message: str
    columns: tuple
    result: object = None             # the simulation at the estimates
    residuals: np.ndarray = field(default_factory=lambda: np.empty(0))

    def as_dict(self) -> dict:
        return {"parameters": {n: {"estimate": self.estimates[n], "stderr": self.stderr[n],
                                   "start": self.start[n]} for n in self.names},
                "residual_norm": self.residual_norm, "residuals": self.n_residuals,
                "columns": list(self.columns), "evaluations": self.nfev,
                "jacobian_evaluations": self.njev, "success": self.success,
                "message": self.message,
                "covariance": self.covariance.tolist()}

    def summary_text(self) -> str:
        w = max(len(n) for n in self.names)
        lines = [f"fit of {', '.join(self.names)} to {self.n_residuals} measurements of "
                 f"{', '.join(self.columns)}: {self.message}"]
        for n in self.names:
            e, s = self.estimates[n], self.stderr[n]
            rel = f" ({100 * s / abs(e):.2g}%)" if e and math.isfinite(s) else ""
            lines.append(f"  {n:<{w}} = {e:<+18.10g} +- {s:.3g}{rel}   (start {self.start[n]:.6g})")
        lines.append(f"residual norm {self.residual_norm:.6g}; {self.nfev} evaluations, "
                     f"{self.njev} Jacobian evaluations")
        return "\n".join(lines)


def read_data(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """A CSV with a header: column name -> values (an empty cell is NaN); :class:`FitError`."""
    try:
        with open(path, encoding="utf-8", newline="") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as exc:
        raise FitError(f"cannot read {os.fspath(path)}: {getattr(exc, 'strerror', None) or exc}"
                       ) from None
    except csv.Error as exc:
        raise FitError(f"{os.fspath(path)}: not a CSV file: {exc}") from None
    rows = [r for r in rows if r]
    if not rows:
        raise FitError(f"{os.fspath(path)}: empty, expected a header with a column 't'")
    head = [h.strip() for h in rows[0]]
    if len(set(head)) != len(head):
        raise FitError(f"{os.fspath(path)}: a column name appears twice in the header")
    data = np.full((len(rows) - 1, len(head)), np.nan)
    for i, r in enumerate(rows[1:]):
        if len(r) != len(head):
            raise FitError(f"{os.fspath(path)}:{i + 2}: {len(r)} values, the header has "
                           f"{len(head)} columns")
        for j, v in enumerate(r):
            v = v.strip()
            if v:
                try:
                    data[i, j] = float(v)
                except ValueError:
                    raise FitError(f"{os.fspath(path)}:{i + 2}: column {head[j]}: {v!r} is not "
                                   "a number") from None
    return {h: data[:, j] for j, h in enumerate(head)}


def parameter_bounds(model, p, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) of the parameters ``names`` from their declared domains (a bound that
    is another parameter takes its value in ``p``)."""
    lo, hi = np.full(len(names), -np.inf), np.full(len(names), np.inf)
    info = {d["name"]: d for d in model.meta["parameters"]}
    for j, n in enumerate(names):
        dom = info[n].get("domain")
        if not dom:
            continue
        bound = dom["bound"]
        if bound in model.parameter_names:
            b = float(p[model.parameter_names.index(bound)])
        else:
            try:
                b = float(bound)
            except ValueError:
                b = float(dom["bound_default"])
        if dom["relation"] in (">", ">="):
            lo[j] = b
        elif dom["relation"] in ("<", "<="):
            hi[j] = b
    return lo, hi


def _domain_text(model, name) -> str:
    dom = next(d for d in model.meta["parameters"] if d["name"] == name).get("domain") or {}
    return f"{name} {dom.get('relation', '')} {dom.get('bound', '')}".strip()


def fit(model, data, fit: Sequence[str], *, columns: Sequence[str] | None = None,
        params: Mapping[str, float] | None = None, init: Mapping[str, float] | None = None,
        sigma: Mapping[str, float] | None = None, start: Mapping[str, float] | None = None,
        t_start: float = 0.0, rtol: float = 1e-8, atol: float = 1e-10,
        method: str = "Radau", max_nfev: int = 100) -> FitResult:
    """Fit the parameters ``fit`` of ``model`` to ``data`` (see the module's docstring).

    ``params``: the other parameters (and the default start); ``start``: starting values
    of fitted ones; ``init``: initial values as for simulate; ``sigma``: column -> the
    measurement's standard deviation (its weight 1/sigma)."""
    from scipy.optimize import least_squares
    if not isinstance(data, Mapping):
        data = read_data(data)
    data = {k: np.asarray(v, dtype=float) for k, v in data.items()}
    names = list(fit)
    idx = sensitivity_indices(model, names)
    p = model.parameters(params)
    for n, v in (start or {}).items():
        if n not in names:
            raise FitError(f"start value of '{n}', which is not fitted (--fit {','.join(names)})")
        p[model.parameter_names.index(n)] = float(v)
    if "t" not in data:
        raise FitError(f"the data has no column 't'{did_you_mean('t', data)}: columns are "
                       + ", ".join(data))
    t = data["t"]
    if t.size < 1 or not np.all(np.isfinite(t)):
        raise FitError("the data's times (column t) must be finite, at least one row")
    if np.min(t) < t_start or np.max(t) <= t_start:
        raise FitError(f"the data's times must be at or after the start time {t_start:g} and "
                       "not all equal to it")
    known = [*model.coordinate_names, *model.velocity_names, *model.output_names]
    if columns is None:
        columns = [c for c in data if c != "t" and not c.startswith("d ")]
    columns = list(columns)
    if not columns:
        raise FitError("no measured column to fit: the data has only 't'")
    for c in columns:
        if c not in known:
            raise FitError(f"{model.name} has no column '{c}'{did_you_mean(c, known)} (the "
                           "columns are the coordinates, velocities (x') and outputs)")
        if c not in data:
            raise FitError(f"the data has no column '{c}'{did_you_mean(c, data)}")
    sig = np.ones(len(columns))
    for c, s in (sigma or {}).items():
        if c not in columns:
            raise FitError(f"--sigma {c}: '{c}' is not a fitted column ({', '.join(columns)})")
        if not (s > 0 and math.isfinite(s)):
            raise FitError(f"--sigma {c}={s}: must be positive")
        sig[columns.index(c)] = float(s)
    meas = np.stack([data[c] for c in columns])              # (ncol, nt)
    mask = np.isfinite(meas)
    if mask.sum() < len(names):
        raise FitError(f"{int(mask.sum())} measurements for {len(names)} parameters")
    lo, hi = parameter_bounds(model, p, names)
    x0 = p[idx].copy()
    for j, n in enumerate(names):
        rel = model.meta["parameters"][idx[j]].get("domain", {}).get("relation")
        inside = (lo[j] < x0[j] if rel == ">" else lo[j] <= x0[j]) and \
            (x0[j] < hi[j] if rel == "<" else x0[j] <= hi[j])
        if not inside:
            raise FitError(f"the start value {n} = {x0[j]:.10g} is outside its declared domain "
                           f"{_domain_text(model, n)}")
    # least_squares keeps the iterates strictly inside [lo, hi]; x0 on a closed bound moves in
    x0 = np.clip(x0, np.where(np.isfinite(lo), np.nextafter(lo, np.inf), lo),
                 np.where(np.isfinite(hi), np.nextafter(hi, -np.inf), hi))
    others = {n: float(v) for n, v in zip(model.parameter_names, p)}
    t_end = float(np.max(t))
    cache: dict = {}

    def run(x):
        key = tuple(x)
        if key not in cache:
            pr = dict(others)
            pr.update(zip(names, map(float, x)))
            try:
                res = model.simulate(t_end, params=pr, init=init, t_start=t_start, times=t,
                                     rtol=rtol, atol=atol, method=method, sensitivities=names)
            except SimulationError:
                res = None
            cache.clear()
            cache[key] = res
        return cache[key]

    def residuals(x):
        res = run(x)
        if res is None:                         # outside the domain: a huge residual
            return np.full(int(mask.sum()), 1e10)
        k = np.searchsorted(res.t, t)
        sim = np.stack([res[c][k] for c in columns])
        return ((sim - meas) / sig[:, None])[mask]

    def jacobian(x):
        res = run(x)
        if res is None:
            raise FitError("the simulation failed at an accepted point of the fit")
        k = np.searchsorted(res.t, t)
        cols = []
        for n in names:
            d = np.stack([res[f"d {c}/d {n}"][k] for c in columns]) / sig[:, None]
            cols.append(d[mask])
        return np.stack(cols, axis=1)

    if run(x0) is None:
        raise FitError(f"{model.name}: the simulation fails at the start values "
                       + ", ".join(f"{n} = {v:.6g}" for n, v in zip(names, x0)))
    scale = np.where(x0 != 0, np.abs(x0), 1.0)
    sol = least_squares(residuals, x0, jac=jacobian, bounds=(lo, hi), x_scale=scale,
                        method="trf", max_nfev=max_nfev)
    J = jacobian(sol.x)
    r = residuals(sol.x)
    n_res, m = r.size, len(names)
    try:
        cov = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(J.T @ J)
    s2 = float(r @ r) / (n_res - m) if n_res > m else np.inf
    cov = cov * s2
    se = np.sqrt(np.abs(np.diag(cov)))
    return FitResult(tuple(names), {n: float(v) for n, v in zip(names, sol.x)},
                     {n: float(v) for n, v in zip(names, se)},
                     {n: float(v) for n, v in zip(names, x0)}, cov,
                     float(np.linalg.norm(r)), n_res, int(sol.nfev), int(sol.njev or 0),
                     bool(sol.success), str(sol.message), tuple(columns), run(sol.x), r)
