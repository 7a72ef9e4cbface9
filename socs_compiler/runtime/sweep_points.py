"""The points of a parameter sweep: grids, samples, their texts (``socs sweep --grid/--dist``).

* ``--grid NAME=START:STOP:COUNT`` is ``numpy.linspace(START, STOP, COUNT)`` (both ends
  included); ``--grid NAME=A,B,C`` the listed values; several grids form their product
  (the first grid varies slowest, as ``itertools.product``);
* ``--sample N --dist NAME=uniform(a,b)`` (also ``normal(mu,sigma)``,
  ``loguniform(a,b)``) draws N points with ``numpy.random.default_rng(seed)``, one
  column per distribution in the order given; with grids too, every grid point is
  combined with every sample.

The texts are read by the small parsers below (numbers: Python floats or fractions
such as ``3/2``), never by ``eval``.  A bad text raises :class:`SweepError` with a
message that names the option.
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass
from fractions import Fraction
from typing import Mapping, Sequence

import numpy as np

DISTRIBUTIONS = ("uniform", "normal", "loguniform")
MAX_GRID_COUNT = 10 ** 7
MAX_RUNS = 10 ** 8


class SweepError(ValueError):
    """A sweep that cannot be defined or run as asked (bad option, another sweep in the store)."""


def number(text: str, what: str) -> float:
    """A finite float from ``text`` ("0.5", "1e-3", "3/2"); SweepError naming ``what``."""
    t = text.strip()
    try:
        value = float(t)
    except ValueError:
        try:
            value = float(Fraction(t))
        except (ValueError, ZeroDivisionError):
            raise SweepError(f"{what}: {t!r} is not a number") from None
    if not math.isfinite(value):
        raise SweepError(f"{what}: {t!r} is not a finite number")
    return value


def _name_value(item: str, option: str) -> tuple[str, str]:
    name, eq, value = item.partition("=")
    name, value = name.strip(), value.strip()
    if not eq or not name or not value:
        raise SweepError(f"{option} {item!r}: expected NAME=VALUES")
    return name, value


def parse_grid(item: str) -> tuple[str, np.ndarray]:
    """``NAME=START:STOP:COUNT`` or ``NAME=A,B,C`` -> (name, values)."""
    name, value = _name_value(item, "--grid")
    what = f"--grid {name}={value}"
    if ":" in value:
        parts = value.split(":")
        if len(parts) != 3:
            raise SweepError(f"{what}: expected START:STOP:COUNT (e.g. 0.05:0.5:10) or a list "
                             "A,B,C")
        start, stop = number(parts[0], what), number(parts[1], what)
        count_text = parts[2].strip()
        if not re.fullmatch(r"[0-9]+", count_text):
            raise SweepError(f"{what}: COUNT {count_text!r} must be a positive whole number")
        count = int(count_text)
        if not 1 <= count <= MAX_GRID_COUNT:
            raise SweepError(f"{what}: COUNT must be between 1 and {MAX_GRID_COUNT}, not {count}")
        return name, np.linspace(start, stop, count)
    items = value.split(",")
    if any(not s.strip() for s in items):
        raise SweepError(f"{what}: an empty value in the list")
    return name, np.array([number(s, what) for s in items], dtype=float)


@dataclass(frozen=True)
class Distribution:
    kind: str                       # uniform, normal, loguniform
    a: float
    b: float

    def text(self) -> str:
        return f"{self.kind}({self.a!r},{self.b!r})"

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        if self.kind == "uniform":
            return rng.uniform(self.a, self.b, n)
        if self.kind == "normal":
            return rng.normal(self.a, self.b, n)
        return np.exp(rng.uniform(math.log(self.a), math.log(self.b), n))


_DIST = re.compile(r"\s*([A-Za-z_]+)\s*\(([^()]*)\)\s*")


def parse_distribution(text: str, what: str) -> Distribution:
    """``uniform(a,b)``, ``normal(mu,sigma)``, ``loguniform(a,b)``."""
    m = _DIST.fullmatch(text)
    if m is None or m.group(1) not in DISTRIBUTIONS:
        raise SweepError(f"{what}: expected one of uniform(a,b), normal(mu,sigma), "
                         "loguniform(a,b)")
    kind, args = m.group(1), m.group(2).split(",")
    if len(args) != 2:
        raise SweepError(f"{what}: {kind} takes two numbers, not {len(args)}")
    a, b = number(args[0], what), number(args[1], what)
    if kind == "normal" and not b > 0:
        raise SweepError(f"{what}: the standard deviation must be positive, not {b!r}")
    if kind != "normal" and not a < b:
        raise SweepError(f"{what}: the lower bound must be below the upper one")
    if kind == "loguniform" and not a > 0:
        raise SweepError(f"{what}: loguniform needs positive bounds")
    return Distribution(kind, a, b)


def parse_dist(item: str) -> tuple[str, Distribution]:
    name, value = _name_value(item, "--dist")
    return name, parse_distribution(value, f"--dist {name}={value}")


@dataclass(frozen=True)
class SweepPoints:
    """The parameter values of every run: ``values`` of shape (runs, len(names))."""

    names: tuple[str, ...]
    values: np.ndarray
    definition: dict                # the grids and samples, as text (the store's attrs)

    @property
    def runs(self) -> int:
        return int(self.values.shape[0])

    def params(self, k: int) -> dict[str, float]:
        return {n: float(v) for n, v in zip(self.names, self.values[k])}


def sweep_points(grid: Mapping[str, Sequence[float]] | None = None,
                 samples: int | None = None,
                 dist: Mapping[str, Distribution | str] | None = None,
                 seed: int | None = None) -> SweepPoints:
    """The runs of ``grid`` (name -> values; product) and ``samples`` draws of ``dist``."""
    grid = dict(grid or {})
    dist = {k: parse_distribution(v, f"dist {k}={v}") if isinstance(v, str) else v
            for k, v in (dist or {}).items()}
    both = sorted(set(grid) & set(dist))
    if both:
        raise SweepError(f"{both[0]!r} is both in a grid and in a distribution")
    if dist and samples is None:
        raise SweepError("a distribution (--dist) needs the number of samples (--sample N)")
    if samples is not None:
        if int(samples) != samples or samples < 1:
            raise SweepError(f"the number of samples must be a positive whole number, "
                             f"not {samples}")
        if not dist:
            raise SweepError("--sample N needs at least one distribution (--dist "
                             "NAME=uniform(a,b))")
    if not grid and not dist:
        raise SweepError("nothing to sweep: give --grid NAME=... or --sample N with --dist")
    columns = []
    for name, values in grid.items():
        arr = np.asarray(values, dtype=float).ravel()
        if arr.size == 0:
            raise SweepError(f"the grid of {name!r} has no values")
        if not np.all(np.isfinite(arr)):
            raise SweepError(f"the grid of {name!r} has values that are not finite")
        columns.append(arr)
    total = math.prod(c.size for c in columns) * (int(samples) if dist else 1)
    if total > MAX_RUNS:
        raise SweepError(f"{total} runs: more than {MAX_RUNS}; split the sweep")
    names = tuple(grid) + tuple(dist)
    if columns:
        rows = np.array(list(itertools.product(*columns)), dtype=float).reshape(-1, len(columns))
    else:
        rows = np.zeros((1, 0))
    if dist:
        rng = np.random.default_rng(seed)
        drawn = np.column_stack([d.draw(rng, int(samples)) for d in dist.values()])
        rows = np.hstack([np.repeat(rows, drawn.shape[0], axis=0),
                          np.tile(drawn, (rows.shape[0], 1))])
    definition = {"grid": {k: [float(v) for v in c] for k, c in zip(grid, columns)},
                  "samples": int(samples) if dist else None,
                  "dist": {k: d.text() for k, d in dist.items()},
                  "seed": seed if dist else None}
    return SweepPoints(names, rows, definition)
