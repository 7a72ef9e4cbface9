"""Figures of a sweep: one value of every run over one swept parameter (lines) or two (a heat map).

The value (``z``) is a final coordinate or velocity (``T``, ``x'``), the final value of
an output (``entropy``), or a per-run check (``energy_error``, ``invariant_drift``,
``min_sigma``, ``seconds``, ``nfev``).  Failed runs are NaN: gaps in a line, blank cells
in a heat map.
"""

from __future__ import annotations

import numpy as np

from .sweep_points import SweepError

PER_RUN = ("invariant_drift", "energy_error", "min_sigma", "t_final", "seconds", "nfev")
MAX_LINES = 12


def value_names(state_names, output_names) -> list[str]:
    """Every name ``z`` may take."""
    return list(dict.fromkeys([*state_names, *output_names, *PER_RUN]))


def check_plot(x: str | None, y: str | None, z: str | None, swept, state_names,
               output_names) -> None:
    """SweepError unless x (and y) are swept parameters and z a value of the store."""
    from ..diagnostics import did_you_mean
    swept = list(swept)
    if x is None or z is None:
        raise SweepError("--plot needs --x PARAMETER and --z VALUE (and --y PARAMETER for a "
                         "heat map)")
    for opt, name in (("--x", x), ("--y", y)):
        if name is not None and name not in swept:
            raise SweepError(f"{opt} {name}: not a swept parameter{did_you_mean(name, swept)}; "
                             f"the swept parameters are: {', '.join(swept)}")
    if y is not None and y == x:
        raise SweepError(f"--x and --y are both {x!r}")
    names = value_names(state_names, output_names)
    if z not in names:
        raise SweepError(f"--z {z}: no such value{did_you_mean(z, names)}; choose a coordinate, "
                         f"a velocity, an output or one of {', '.join(PER_RUN)}")
    others = [p for p in swept if p not in (x, y)]
    if y is not None and others:
        raise SweepError(f"a heat map of {x} and {y} needs them to be the only swept "
                         f"parameters (also swept: {', '.join(others)})")


def run_values(ds, z: str) -> np.ndarray:
    """The value ``z`` of every run of the Dataset ``ds``."""
    if z in ds["state"].values:
        return np.asarray(ds["final_state"].sel(state=z).values, dtype=float)
    if z in ds["output"].values:
        return np.asarray(ds["final_output"].sel(output=z).values, dtype=float)
    return np.asarray(ds[z].values, dtype=float)


def plot_sweep(ds, path: str, x: str, z: str, y: str | None = None, swept=()) -> str:
    """Draw ``z`` over ``x`` (lines, one per value of the other swept parameters) or a heat
    map over ``x`` and ``y``; write ``path``; the path."""
    try:
        from matplotlib.figure import Figure
    except ImportError:
        raise SweepError("--plot needs matplotlib: pip install 'socs-compiler[plot]'") from None
    v = run_values(ds, z)
    xs = np.asarray(ds[x].values, dtype=float)
    fig = Figure(figsize=(6.4, 4.8), layout="constrained")
    ax = fig.add_subplot()
    model = ds.attrs.get("model", "")
    if y is None:
        others = [p for p in swept if p != x]
        keys = [tuple(float(ds[p].values[k]) for p in others) for k in range(xs.size)]
        groups = list(dict.fromkeys(keys))
        if len(groups) > MAX_LINES:
            ax.scatter(xs, v, s=8)
        else:
            for g in groups:
                sel = np.array([k == g for k in keys])
                order = np.argsort(xs[sel], kind="stable")
                label = ", ".join(f"{p} = {val:g}" for p, val in zip(others, g)) or None
                ax.plot(xs[sel][order], v[sel][order], marker="o", ms=3, label=label)
            if others:
                ax.legend(fontsize="small")
        ax.set_xlabel(x)
        ax.set_ylabel(z)
    else:
        ys = np.asarray(ds[y].values, dtype=float)
        ux, uy = np.unique(xs), np.unique(ys)
        if ux.size * uy.size == xs.size and len(set(zip(xs, ys))) == xs.size:
            grid = np.full((uy.size, ux.size), np.nan)
            grid[np.searchsorted(uy, ys), np.searchsorted(ux, xs)] = v
            mesh = ax.pcolormesh(_edges(ux), _edges(uy), np.ma.masked_invalid(grid),
                                 shading="flat")
        else:                               # samples: a scatter coloured by the value
            mesh = ax.scatter(xs, ys, c=v, s=12)
        fig.colorbar(mesh, ax=ax, label=z)
        ax.set_xlabel(x)
        ax.set_ylabel(y)
    import json
    t_end = json.loads(ds.attrs.get("socs_sweep", "{}")).get("t_end")
    when = f" at t = {t_end:g}" if t_end is not None else ""
    ax.set_title(f"{model}: {z}{when}" if z not in PER_RUN else f"{model}: {z}")
    fig.savefig(path)
    return path


def _edges(u: np.ndarray) -> np.ndarray:
    """Cell edges around sorted centres ``u`` (a single value gets a unit cell)."""
    if u.size == 1:
        return np.array([u[0] - 0.5, u[0] + 0.5])
    mid = (u[1:] + u[:-1]) / 2
    return np.concatenate([[2 * u[0] - mid[0]], mid, [2 * u[-1] - mid[-1]]])
