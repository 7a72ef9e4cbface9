"""Figures of a simulation: coordinates and temperatures, entropies (matplotlib)."""

from __future__ import annotations

import re

import numpy as np

from .errors import SimulationError
from .result import ENTROPY_PRODUCTION_OUTPUTS, SimulationResult

# --------------------------------------------------------------------------
# plots
# --------------------------------------------------------------------------
_PANEL = "{panel}"
_BLUES = ("tab:blue", "tab:purple", "tab:cyan", "tab:brown")
_WARM = ("tab:red", "goldenrod", "tab:green", "tab:orange", "tab:pink", "tab:gray")


def _is_temperature(c) -> bool:
    return c["group"] == "T" and (re.fullmatch(r"T(_\w+)?", c["name"]) is not None
                                  or "temperature" in (c.get("description") or "").lower())


def _is_entropy(c) -> bool:
    return c["group"] == "T" and (re.fullmatch(r"S(_\w+)?", c["name"]) is not None
                                  or "entropy" in (c.get("description") or "").lower())


def panels(result: SimulationResult) -> list[tuple[str, str, list[tuple[str, str, np.ndarray, str]]]]:
    """The curves to draw: [(panel key, title, [(name, label, values, colour)])].

    First panel: the mechanical coordinates and the temperatures ("temperatures",
    or "coordinates" if the model has no temperature); second: the entropy
    coordinates and the entropy outputs that are not one of them (the output
    ``entropy``, the total, in red as in the paper's Figure G4).
    """
    m = result.model
    coords = m.meta["coordinates"]
    first = []
    for i, c in enumerate(c for c in coords if c["group"] == "M"):
        first.append((c["name"], _label(c, m), result[c["name"]], _BLUES[i % len(_BLUES)]))
    temps = [c for c in coords if _is_temperature(c)]
    for i, c in enumerate(temps):
        first.append((c["name"], _label(c, m), result[c["name"]], _WARM[i % len(_WARM)]))
    out = []
    if first:
        key = "temperatures" if temps else "coordinates"
        title = "position and temperatures" if temps else "coordinates"
        out.append((key, f"{m.name}: {title}", first))
    ent = []
    colours = iter(("tab:blue", "goldenrod", "tab:green", "tab:purple", "tab:cyan", "tab:brown"))
    for c in coords:
        if _is_entropy(c):
            ent.append((c["name"], _label(c, m), result[c["name"]], next(colours, "black")))
    descr = {o["name"]: o.get("description", "") for o in m.meta["outputs"]}
    for name in m.output_names:
        if "entropy" not in name or name in ENTROPY_PRODUCTION_OUTPUTS or "production" in name:
            continue
        v = result[name]
        if any(np.allclose(v, w, rtol=1e-12, atol=1e-12) for _, _, w, _ in ent):
            continue
        colour = "tab:red" if name == "entropy" else next(colours, "black")
        ent.append((name, f"{_named(name, m)}: {descr.get(name, '')}".rstrip(": "), v, colour))
    if ent:
        out.append(("entropies", f"{m.name}: entropies", ent))
    return out


def _named(name: str, m) -> str:
    """'x [m]' in a model with units, else 'x'."""
    unit = (m.meta.get("units") or {}).get(name)
    return f"{name} [{unit}]" if unit else name


def _label(c, m=None) -> str:
    d = c.get("description")
    name = _named(c["name"], m) if m is not None else c["name"]
    return f"{name}: {d}" if d else name


def _y_label(result: SimulationResult, curves) -> str | None:
    """The unit of a panel whose curves share one (a model with units), else None."""
    units = result.model.meta.get("units")
    if not units:
        return None
    got = {units.get(name) for name, _, _, _ in curves}
    return f"[{got.pop()}]" if len(got) == 1 and None not in got else None


def plot(result: SimulationResult, path: str) -> list[str]:
    """Draw the panels into ``path`` (stacked), or one file per panel if ``path`` contains
    ``{panel}`` (replaced by "temperatures"/"coordinates" and "entropies").  Returns the files."""
    try:
        from matplotlib.figure import Figure
    except ImportError:
        raise SimulationError("plotting needs matplotlib: pip install 'socs-compiler[plot]' "
                              "(or pip install matplotlib)") from None
    groups = panels(result)
    if not groups:
        raise SimulationError(f"{result.model.name}: nothing to plot")
    written = []

    def draw(ax, title, curves):
        for _, label, v, colour in curves:
            ax.plot(result.t, v, label=label, color=colour, linewidth=1.6)
        ax.set_title(title)
        ax.set_xlabel(_named("t", result.model))
        if (ylabel := _y_label(result, curves)) is not None:
            ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small")

    if _PANEL in path:
        for key, title, curves in groups:
            fig = Figure(figsize=(7, 4.2), dpi=100, layout="constrained")
            draw(fig.add_subplot(), title, curves)
            fname = path.replace(_PANEL, key)
            fig.savefig(fname)
            written.append(fname)
    else:
        fig = Figure(figsize=(7, 3.6 * len(groups)), dpi=100, layout="constrained")
        axes = fig.subplots(len(groups), 1, squeeze=False)[:, 0]
        for ax, (_, title, curves) in zip(axes, groups):
            draw(ax, title, curves)
        fig.savefig(path)
        written.append(path)
    return written
