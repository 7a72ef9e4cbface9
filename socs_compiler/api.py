"""The Python API: load a spec, compile it, call the generated functions, simulate.

    >>> import socs_compiler
    >>> spec = socs_compiler.load("specs/piston_dissipative.socs")
    >>> model = spec.compile()                  # C (gcc/cc) if found, else numpy
    >>> model.rhs(0.0, model.initial_state)     # the generated NAME_rhs
    >>> result = model.simulate(t_end=50, init={"T": 30}, params={"mu": 0.5})
    >>> result.t, result["x"], result["x'"], result["entropy"]

:func:`load` runs the compiler pipeline up to code generation; a spec with
errors, or whose motion is not determined, raises :class:`LoadError` holding
the diagnostics.  :meth:`Spec.compile` gives a :class:`CompiledModel` with
the same functions, signatures and errors on both backends (those of the
generated numpy module ``NAME.py``, see its docstring):

* ``backend="c"``: ``NAME.c`` is built with ``$CC`` (else gcc, else cc)
  ``-std=c99 -O2 -fPIC -shared`` into a shared library kept in a cache folder
  under a content hash of the generated code and the compiler command, and
  loaded with ctypes.  The folder is ``$SOCS_CACHE_DIR``, else
  ``$XDG_CACHE_HOME/socs-compiler``, else ``~/.cache/socs-compiler``.
* ``backend="numpy"``: the generated ``NAME.py``, written to the same cache
  folder (under a hash of its text) and imported.
* ``backend=None`` (the default): C when a compiler is found, else numpy.
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Mapping

import numpy as np

from .diagnostics import Source, did_you_mean, sort_key

BACKENDS = ("c", "numpy")
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared")
_FUNCTIONS = ("rhs", "jac", "coordinates", "invariants", "outputs", "residual", "residual_jac",
              "socs_residual", "socs_residual_jac", "init")


class LoadError(Exception):
    """A spec that cannot be compiled: ``diagnostics`` holds every message."""

    def __init__(self, message: str, diagnostics=()):
        super().__init__(message)
        self.diagnostics = tuple(diagnostics)


class BuildError(Exception):
    """The C compiler is missing or failed on the generated code."""


class UnknownNameError(KeyError, ValueError):
    """A parameter, coordinate or velocity name the model does not have (message with did-you-mean)."""

    def __str__(self):
        return str(self.args[0]) if self.args else ""


class ModelError(ValueError):
    """A generated function returned a nonzero status (state or parameters outside the domain...)."""

    def __init__(self, model: str, function: str, status, status_names: Mapping[int, str]):
        self.function = function
        self.status = status
        codes = sorted(set(int(s) for s in np.ravel(status)) - {0})
        super().__init__(f"{model}.{function}: "
                         + ", ".join(status_names.get(c, str(c)) for c in codes))


# --------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------
def load(spec: str | os.PathLike | Source) -> "Spec":
    """Load a spec from a path, or from its text (a string with a newline).

    Runs every stage of the compiler; raises :class:`LoadError` when the spec
    has errors or its motion is not determined.
    """
    from .driver import run
    if isinstance(spec, Source):
        source, path = spec, spec.path
    elif isinstance(spec, str) and "\n" in spec:
        source, path = Source("<string>", spec), None
    else:
        source, path = None, os.fspath(spec)
    comp = run(source if source is not None else path, until="emit")
    errors = [d for d in comp.diagnostics if d.severity == "error"]
    if errors or comp.generated is None:
        lines = [d.render() for d in sorted(comp.diagnostics, key=sort_key)]
        where = path or "<string>"
        if not errors:
            lines.append(f"{where}: no code generated")
        raise LoadError(f"{where}: cannot compile the spec\n" + "\n".join(lines), comp.diagnostics)
    return Spec(comp, path)


class Spec:
    """A compiled spec: the pipeline's IRs (``compilation``), the generated files, the metadata."""

    def __init__(self, compilation, path: str | None = None):
        self.compilation = compilation
        self.path = path
        self.generated = compilation.generated
        self.name = self.generated.name
        self.meta = json.loads(self.generated.text(f"{self.name}.json"))
        self._compiled: dict[str, CompiledModel] = {}

    @property
    def diagnostics(self):
        return self.compilation.diagnostics

    def compile(self, backend: str | None = None, *, cache_dir: str | os.PathLike | None = None
                ) -> "CompiledModel":
        """The generated functions, callable: ``backend`` "c", "numpy" or None (C if possible)."""
        if backend is None:
            backend = "c" if c_compiler() is not None else "numpy"
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}: choose one of {', '.join(BACKENDS)}")
        key = f"{backend}:{cache_dir}"
        if key not in self._compiled:
            if backend == "c":
                impl = _CFunctions(self.name, self.meta,
                                   build_shared_library(self.generated, cache_dir=cache_dir))
            else:
                impl = _NumpyFunctions(self.name, self.generated, cache_dir)
            self._compiled[key] = CompiledModel(self, backend, impl)
        return self._compiled[key]

    def simulate(self, t_end: float, *, backend: str | None = None, **options):
        """``self.compile(backend).simulate(t_end, **options)``."""
        return self.compile(backend).simulate(t_end, **options)

    def __repr__(self):
        return f"<socs_compiler.Spec {self.name} ({self.path or '<string>'})>"


# --------------------------------------------------------------------------
# the C backend: build, cache, ctypes
# --------------------------------------------------------------------------
def c_compiler() -> str | None:
    """$CC, else gcc, else cc, as an absolute path; None if none is found."""
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand:
            found = shutil.which(cand)
            if found:
                return found
    return None


def cache_root(cache_dir: str | os.PathLike | None = None) -> Path:
    """Where shared libraries are kept: the argument, $SOCS_CACHE_DIR, $XDG_CACHE_HOME/socs-compiler
    or ~/.cache/socs-compiler."""
    if cache_dir is not None:
        return Path(cache_dir)
    if os.environ.get("SOCS_CACHE_DIR"):
        return Path(os.environ["SOCS_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "socs-compiler"


def build_shared_library(generated, *, cache_dir=None, cc: str | None = None,
                         extra_sources: Mapping[str, str] | None = None,
                         cflags: tuple[str, ...] = CFLAGS, ldflags: tuple[str, ...] = ("-lm",),
                         output_name: str | None = None) -> Path:
    """Compile NAME.c (and ``extra_sources``, file name -> text) into a cached shared library.

    The cache key is the SHA-256 of every source text, the compiler's path and
    the flags: a library is rebuilt only when the generated code changes.  A
    build goes to a temporary folder renamed into place, so concurrent builds
    of the same model are safe.
    """
    cc = cc or c_compiler()
    if cc is None:
        raise BuildError("no C compiler found (set CC, or install gcc); "
                         "use the numpy backend instead")
    name = generated.name
    sources = {f"{name}.c": generated.text(f"{name}.c"), f"{name}.h": generated.text(f"{name}.h")}
    sources.update(extra_sources or {})
    libname = output_name or f"lib{name}.so"
    h = hashlib.sha256()
    for fname in sorted(sources):
        h.update(fname.encode() + b"\0" + sources[fname].encode() + b"\0")
    h.update("\0".join((cc, *cflags, *ldflags, libname, sys.platform)).encode())
    key = h.hexdigest()[:24]
    root = cache_root(cache_dir)
    final = root / f"{name}-{key}"
    lib = final / libname
    if lib.is_file():
        return lib
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=root))
    try:
        for fname, text in sources.items():
            (tmp / fname).write_text(text, encoding="utf-8")
        cfiles = [str(tmp / f) for f in sorted(sources) if f.endswith(".c")]
        cmd = [cc, *cflags, "-I", str(tmp), "-o", str(tmp / libname), *cfiles, *ldflags]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise BuildError(f"the C compiler failed on the generated code of {name}:\n"
                             f"{' '.join(cmd)}\n{proc.stderr.strip()}")
        try:
            os.replace(tmp, final)
        except OSError:                     # another process built it first
            if not lib.is_file():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return lib


_DP = ctypes.POINTER(ctypes.c_double)
_IP = ctypes.POINTER(ctypes.c_int)


def _arr(a, size: int, label: str, fn: str, name: str) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    if a.shape != (size,):
        raise ValueError(f"{name}.{fn}: {label} must have shape ({size},), not {a.shape}")
    return a


class _CFunctions:
    """The generated C functions through ctypes, one state at a time (a batch is a loop)."""

    backend = "c"

    def __init__(self, name: str, meta: dict, library: Path):
        self.name, self.meta, self.library = name, meta, library
        self.lib = ctypes.CDLL(str(library))
        s = meta["sizes"]
        self.ny, self.nq, self.np_, self.nout, self.ninv, self.nsocs = (
            s["ny"], s["nq"], s["np"], s["nout"], s["ninv"], s["nsocs"])
        nargs = {"rhs": 4, "jac": 4, "coordinates": 5, "invariants": 4, "outputs": 4,
                 "residual": 5, "residual_jac": 6, "socs_residual": 6, "socs_residual_jac": 8}
        self.c = {}
        for fn, n in nargs.items():
            f = getattr(self.lib, f"{name}_{fn}")
            f.restype = ctypes.c_int
            f.argtypes = [ctypes.c_double] + [_DP] * (n - 1)
            self.c[fn] = f
        f = getattr(self.lib, f"{name}_init")
        f.restype = ctypes.c_int
        f.argtypes = [ctypes.c_double, _DP, _IP, _DP, _DP]
        self.c["init"] = f
        self.defaults = np.array([p["default"] for p in meta["parameters"]], dtype=float)

    def _p(self, p, fn):
        return self.defaults if p is None else _arr(p, self.np_, "p", fn, self.name)

    def _run(self, fn, t, inputs, sizes):
        outs = [np.full(max(n, 1), np.nan) for n in sizes]
        status = self.c[fn](float(t), *[a.ctypes.data_as(_DP) for a in inputs],
                            *[o.ctypes.data_as(_DP) for o in outs])
        outs = [o[:n] for o, n in zip(outs, sizes)]
        if status:
            for o in outs:
                o[:] = np.nan
        return outs, int(status)

    def call(self, fn, t, arrays, p):
        """arrays: [(label, array, size)], all 1-D. Returns (outputs, status)."""
        p = self._p(p, fn)
        inputs = [_arr(a, n, label, fn, self.name) for label, a, n in arrays] + [p]
        ny, nq, ns = self.ny, self.nq, self.nsocs
        sizes = {"rhs": [ny], "jac": [ny * ny], "coordinates": [nq, nq], "invariants": [self.ninv],
                 "outputs": [self.nout], "residual": [ny], "residual_jac": [ny * ny, ny * ny],
                 "socs_residual": [ns], "socs_residual_jac": [ns * nq] * 3}[fn]
        outs, status = self._run(fn, t, inputs, sizes)
        shapes = {"jac": [(ny, ny)], "residual_jac": [(ny, ny)] * 2,
                  "socs_residual_jac": [(ns, nq)] * 3}
        if fn in shapes:
            outs = [o.reshape(s) for o, s in zip(outs, shapes[fn])]
        return outs, status

    def init(self, t, target, mask, p, guess):
        p = self._p(p, "init")
        y = np.array(guess, dtype=float)
        target = np.ascontiguousarray(target, dtype=float)
        m = np.ascontiguousarray(mask, dtype=np.intc)
        status = self.c["init"](float(t), target.ctypes.data_as(_DP), m.ctypes.data_as(_IP),
                                p.ctypes.data_as(_DP), y.ctypes.data_as(_DP))
        return y, int(status)


class _NumpyFunctions:
    """The generated numpy module, written to the cache (under a hash of its text) and imported."""

    backend = "numpy"

    def __init__(self, name: str, generated, cache_dir=None):
        self.name = name
        text = generated.text(f"{name}.py")
        key = hashlib.sha256(text.encode()).hexdigest()[:24]
        try:
            folder = cache_root(cache_dir) / f"{name}-py-{key}"
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:                     # no writable cache: a private temporary folder
            folder = Path(tempfile.mkdtemp(prefix=f"socs-{name}-"))
        path = folder / f"{name}.py"
        if not path.is_file() or path.read_text(encoding="utf-8") != text:
            fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".py", dir=folder)
            with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
                fh.write(text)
            os.replace(tmp, path)
        spec = importlib.util.spec_from_file_location(f"socs_generated_{name}_{key}", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        self.module = mod
        self.source = path


# --------------------------------------------------------------------------
# the compiled model
# --------------------------------------------------------------------------
class CompiledModel:
    """The generated functions of one model on one backend, and :meth:`simulate`.

    Every function takes ``p=None`` (the spec's defaults) and
    ``with_status=False``; a nonzero status raises :class:`ModelError`, or
    with ``with_status=True`` is returned beside NaN results.  The numpy
    backend also takes batches (arrays of shape (N, n)); the C backend loops.
    """

    def __init__(self, spec: Spec, backend: str, impl):
        self.spec, self.backend, self._impl = spec, backend, impl
        meta = self.meta = spec.meta
        self.name = spec.name
        s = meta["sizes"]
        self.ny, self.nz, self.nq, self.np, self.nout, self.ninv, self.nsocs = (
            s["ny"], s["nz"], s["nq"], s["np"], s["nout"], s["ninv"], s["nsocs"])
        names = meta["names"]
        self.state_names = tuple(names["states"])
        self.coordinate_names = tuple(names["coordinates"])
        self.velocity_names = tuple(names["velocities"])
        self.parameter_names = tuple(names["parameters"])
        self.output_names = tuple(names["outputs"])
        self.invariant_names = tuple(names["invariants"])
        self.parameter_defaults = np.array([p["default"] for p in meta["parameters"]], dtype=float)
        init = meta.get("initial_state")
        self.initial_state = None if init is None else np.array(init, dtype=float)
        self.initial_values = dict(meta.get("initial_values") or {})
        self.status_names = {v: k for k, v in meta["status_codes"].items()}
        self.library = getattr(impl, "library", None)

    def __repr__(self):
        return f"<socs_compiler.CompiledModel {self.name} ({self.backend})>"

    # -- parameters -----------------------------------------------------
    def parameters(self, params: Mapping[str, float] | None = None) -> np.ndarray:
        """The parameter vector: the spec's defaults with ``params`` (name -> value) set."""
        p = self.parameter_defaults.copy()
        for key, value in (params or {}).items():
            if key not in self.parameter_names:
                raise UnknownNameError(unknown_name_message(key, "parameter", self))
            p[self.parameter_names.index(key)] = float(value)
        return p

    # -- the generated functions ----------------------------------------
    def _call(self, fn, t, arrays, p, with_status, n_out):
        impl = self._impl
        if self.backend == "numpy":
            mod = impl.module
            try:
                res = getattr(mod, fn)(t, *[a for _, a, _ in arrays], p, with_status=with_status)
            except mod.ModelError as exc:
                raise ModelError(self.name, fn, exc.status, self.status_names) from None
            return res
        first = np.asarray(arrays[0][1], dtype=float)
        if first.ndim == 2:                 # a batch: loop over the columns
            n = first.shape[1]
            tt = np.broadcast_to(np.asarray(t, dtype=float), (n,))
            pp = None if p is None else np.asarray(p, dtype=float)
            cols, stats = [], []
            for k in range(n):
                col = [(lab, np.asarray(a, dtype=float)[:, k] if np.ndim(a) == 2 else a, sz)
                       for lab, a, sz in arrays]
                pk = pp[:, k] if pp is not None and pp.ndim == 2 else pp
                outs, st = impl.call(fn, tt[k], col, pk)
                cols.append(outs)
                stats.append(st)
            outs = [np.stack([c[i] for c in cols], axis=-1) for i in range(len(cols[0]))]
            status = np.array(stats, dtype=np.int64)
        else:
            outs, status = impl.call(fn, t, arrays, p)
        value = outs[0] if n_out == 1 else tuple(outs)
        if with_status:
            return value, status
        if np.any(status):
            raise ModelError(self.name, fn, status, self.status_names)
        return value

    def rhs(self, t, y, p=None, *, with_status=False):
        """f(t, y): dy/dt."""
        return self._call("rhs", t, [("y", y, self.ny)], p, with_status, 1)

    def jac(self, t, y, p=None, *, with_status=False):
        """df/dy, J[i, j] = df_i/dy_j."""
        return self._call("jac", t, [("y", y, self.ny)], p, with_status, 1)

    def coordinates(self, t, y, p=None, *, with_status=False):
        """(q, qd): every coordinate and its velocity."""
        return self._call("coordinates", t, [("y", y, self.ny)], p, with_status, 2)

    def invariants(self, t, y, p=None, *, with_status=False):
        """Residuals of the constraints kept as invariants."""
        return self._call("invariants", t, [("y", y, self.ny)], p, with_status, 1)

    def outputs(self, t, y, p=None, *, with_status=False):
        """The Lagrangian's energy, then the spec's outputs."""
        return self._call("outputs", t, [("y", y, self.ny)], p, with_status, 1)

    def residual(self, t, y, yd, p=None, *, with_status=False):
        """G(t, y, y') of the implicit form."""
        return self._call("residual", t, [("y", y, self.ny), ("yd", yd, self.ny)], p,
                          with_status, 1)

    def residual_jac(self, t, y, yd, p=None, *, with_status=False):
        """(dG/dy, dG/dy')."""
        return self._call("residual_jac", t, [("y", y, self.ny), ("yd", yd, self.ny)], p,
                          with_status, 2)

    def socs_residual(self, t, q, qd, qdd, p=None, *, with_status=False):
        """The original SOCS equations at a point of the second-order jet."""
        return self._call("socs_residual", t, [("q", q, self.nq), ("qd", qd, self.nq),
                                               ("qdd", qdd, self.nq)], p, with_status, 1)

    def socs_residual_jac(self, t, q, qd, qdd, p=None, *, with_status=False):
        """(d/dq, d/dq', d/dq'') of socs_residual."""
        return self._call("socs_residual_jac", t, [("q", q, self.nq), ("qd", qd, self.nq),
                                                   ("qdd", qdd, self.nq)], p, with_status, 3)

    def init(self, given, t=0.0, p=None, guess=None, *, with_status=False):
        """A state matching ``given`` (name -> value for coordinates "x" and velocities "x'",
        or an array of 2*NQ targets with NaN where not given) and the invariants.

        This is the generated NAME_init alone (damped Gauss-Newton from ``guess``):
        it does not check that ``given`` determines the state; :meth:`simulate`
        (:func:`socs_compiler.simulate.initial_state`) does.
        """
        target = np.full(2 * self.nq, np.nan)
        names = self.coordinate_names + self.velocity_names
        if isinstance(given, Mapping):
            for key, value in given.items():
                if key not in names:
                    raise UnknownNameError(unknown_name_message(key, "coordinate or velocity", self))
                target[names.index(key)] = float(value)
        else:
            target[:] = np.asarray(given, dtype=float)
        if guess is None:
            guess = self.initial_state if self.initial_state is not None else np.zeros(self.ny)
        guess = _arr(guess, self.ny, "guess", "init", self.name)
        p = self.parameter_defaults if p is None else _arr(p, self.np, "p", "init", self.name)
        if self.backend == "numpy":
            y, status = self._impl.module.init(target, t, p, guess, with_status=True)
        else:
            mask = ~np.isnan(target)
            y, status = self._impl.init(t, np.where(mask, target, 0.0), mask, p, guess)
            if status:
                y = np.full(self.ny, np.nan)
        if with_status:
            return y, int(status)
        if status:
            raise ModelError(self.name, "init", status, self.status_names)
        return y

    # -- simulation -----------------------------------------------------
    def simulate(self, t_end: float, **options):
        """Integrate from consistent initial values; see :func:`socs_compiler.simulate.simulate`."""
        from .simulate import simulate
        return simulate(self, t_end, **options)


def unknown_name_message(name: str, kind: str, model: CompiledModel) -> str:
    """"unknown parameter 'Tc'; did you mean 'T_c'?" and a hint when it is another kind of name."""
    pools = {"parameter": model.parameter_names,
             "coordinate or velocity": model.coordinate_names + model.velocity_names}
    msg = f"{model.name} has no {kind} '{name}'{did_you_mean(name, pools[kind])}"
    for other, pool in pools.items():
        if other != kind and name in pool:
            hint = "--set / params" if other == "parameter" else "--init / init"
            msg += f" ('{name}' is a {other}: give it with {hint})"
    if not did_you_mean(name, pools[kind]):
        known = ", ".join(pools[kind]) or "none"
        msg += f"; the {kind}s are: {known}"
    return msg
