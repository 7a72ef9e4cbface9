"""The pipeline driver: one call per stage, each timed, every IR returned.

As in Devito's ``Operator._lower``, the driver is a short list of stage
calls; tests and users can look at any intermediate IR in the returned
:class:`Compilation`.
"""

from __future__ import annotations

import gc
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

from .analysis.reduction import EquationsOfMotion, reduce_equations
from .analysis.structure import StructuralAnalysis, analyse_structure
from .analysis.thermodynamics import ThermodynamicReport, check_structure, check_thermodynamics
from .analysis.variational import VariationalElimination, eliminate_variations
from .codegen.generated import EmitError, GeneratedModel
from .diagnostics import CompileError, Diagnostic, Diagnostics, Source, watched
from .frontend.families import expand_families
from .frontend.model import build_model
from .frontend.socs import SOCS
from .frontend.syntax import SpecAST, parse, read_source

STAGES = ("parse", "families", "model", "variational", "structure", "reduction", "thermodynamics", "emit")


@dataclass(frozen=True)
class Compilation:
    source: Source | None
    ast: SpecAST | None = None          # as parsed, families and all
    unrolled: SpecAST | None = None     # families unrolled: the model stage's input
    model: SOCS | None = None
    variational: VariationalElimination | None = None
    structure: StructuralAnalysis | None = None
    reduction: EquationsOfMotion | None = None
    thermodynamics: ThermodynamicReport | None = None
    generated: GeneratedModel | None = None
    timings: tuple[tuple[str, float], ...] = ()
    diagnostics: tuple[Diagnostic, ...] = field(default=(), repr=False)

    @property
    def ok(self) -> bool:
        return not any(d.severity == "error" for d in self.diagnostics)


class _Timer:
    def __init__(self, progress=None):
        self.current = "read"
        self.timings: list[tuple[str, float]] = []
        self.progress = progress

    def __call__(self, name, fn, *args):
        self.current = name
        if self.progress is not None:
            self.progress(name)
        t0 = time.perf_counter()
        try:
            return fn(*args)
        finally:
            self.timings.append((name, time.perf_counter() - t0))


def _emit(eom: EquationsOfMotion, source: Source | None, diags: Diagnostics):
    # imported here: `socs check` stops before this stage and need not load the code
    # generators (jinja2, the printers: 0.1 s of its start)
    from .codegen.emit import emit
    try:
        return emit(eom, source.text if source is not None else None)
    except EmitError as exc:          # e.g. two names that collide as C identifiers
        diags.error(f"cannot generate code: {exc}", eom.socs.lagrangian_location)
        return None


@contextmanager
def rare_collections():
    """The cyclic garbage collector's thresholds raised for the time of a compilation.

    The stages allocate millions of small sympy objects, most of which live until the
    end (the IRs); with the default thresholds the collector traverses all of them
    again at every full collection.  Chain of 300 cells, end to end: 34.3 s with the
    defaults, 29.3 s with these (28.1 s with no collection at all), 13% more memory.
    The previous thresholds are restored afterwards."""
    old = gc.get_threshold()
    gc.set_threshold(max(old[0], 100_000), max(old[1], 50), max(old[2], 100))
    try:
        yield
    finally:
        gc.set_threshold(*old)


def run(spec: str | Source | SOCS, until: str = "reduction",
        sizes: dict[str, int] | None = None, progress=None) -> Compilation:
    """Run the stages up to ``until`` on a path, a Source or a SOCS from the API.

    ``sizes`` overrides sizes of the spec's 'sizes' section (indexed families);
    ``progress(stage)``, if given, is called as each stage starts (the CLI shows it
    on a terminal); if it has a method ``detail(text)``, that gets what a stage is
    working on (``equation g2 (line 14)``, see diagnostics.working_on).  Bad input
    never raises: the diagnostics are in the result.
    """
    with rare_collections(), recursion_headroom(), watched(getattr(progress, "detail", None)):
        return _run(spec, until, sizes, progress)


# sympy recurses several frames per level of an expression (diff six): the parser
# bounds the nesting (frontend.syntax.parser.MAX_NESTING_DEPTH) and the stages run
# with this much room; what still goes past it is a located error, not a crash
RECURSION_LIMIT = 4000


@contextmanager
def recursion_headroom():
    """Python's recursion limit raised to RECURSION_LIMIT for a compilation, then restored."""
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(max(old, RECURSION_LIMIT))
    try:
        yield
    finally:
        sys.setrecursionlimit(old)


def _run(spec, until, sizes, progress=None) -> Compilation:
    diags = Diagnostics()
    timer = _Timer(progress)
    stop = STAGES.index(until)
    source = ast = unrolled = model = None
    state: dict[str, object] = {}

    def result() -> Compilation:
        return Compilation(source, ast, unrolled, model, state.get("variational"), state.get("structure"),
                           state.get("reduction"), state.get("thermodynamics"),
                           state.get("generated"), tuple(timer.timings),
                           diags.items)

    try:
        if isinstance(spec, SOCS):
            model = spec
        else:
            source = spec if isinstance(spec, Source) else timer("read", read_source, spec)
            ast = timer("parse", parse, source, diags)
            if stop == 0:
                return result()
            unrolled = timer("families", expand_families, ast, diags, sizes)
            if unrolled is None or stop == 1:
                return result()
            # the model stage runs after syntax errors too, to report all errors at once
            model = timer("model", build_model, unrolled, diags)
            if model is None or diags.has_errors or stop == 2:
                return result()
        # consistency lint and Legendre need only the model (part of the
        # thermodynamics stage, run early so their errors explain later ones)
        state["legendre"] = timer("legendre", check_structure, model, diags)
        if diags.has_errors:
            return result()
        state["variational"] = timer("variational", eliminate_variations, model, diags)
        if diags.has_errors or stop == 3:
            return result()
        state["structure"] = timer("structure", analyse_structure, state["variational"], diags)
        if diags.has_errors or stop == 4:
            return result()
        state["reduction"] = timer("reduction", reduce_equations, state["structure"], diags)
        if diags.has_errors or stop == 5:
            return result()
        state["thermodynamics"] = timer("thermodynamics", check_thermodynamics,
                                        state["reduction"], diags, state["legendre"])
        if diags.has_errors or stop == 6:
            return result()
        state["generated"] = timer("emit", _emit, state["reduction"], source, diags)
    except CompileError as exc:
        diags.extend(exc.diagnostics)
    except RecursionError:
        where = model.lagrangian_location if model is not None else None
        diags.error(f"the model is nested too deeply for the {timer.current} stage (past "
                    "Python's recursion limit); split deep expressions with definitions", where)
    return result()
