"""The Python API: load a spec, compile it, call the generated functions, simulate.

    >>> import socs_compiler
    >>> spec = socs_compiler.load("specs/piston_dissipative.socs")
    >>> model = spec.compile()                  # C (gcc/cc) if found, else numpy
    >>> model.rhs(0.0, model.initial_state)     # the generated NAME_rhs
    >>> result = model.simulate(t_end=50, init={"T": 30}, params={"mu": 0.5})
    >>> result.t, result["x"], result["x'"], result["entropy"]

:func:`load` runs the compiler pipeline up to code generation (or takes its
files from the compile cache, :mod:`socs_compiler.compile_cache`); a spec with
errors, or whose motion is not determined, raises :class:`LoadError` holding
the diagnostics.  :meth:`Spec.compile` gives a :class:`CompiledModel` with
the same functions, signatures and errors on both backends (those of the
generated numpy module ``NAME.py``, see its docstring):

* ``backend="c"``: ``NAME.c`` is built with ``$CC`` (else gcc, else cc)
  ``-std=c99 -O2 -fPIC -shared``, together with a small CPython extension
  module generated from ``templates/python_extension.c.j2`` (the Python and
  numpy include folders added), into a shared library kept in a cache folder
  under a content hash of the sources (the generated code, the wrapper, which
  names the Python and numpy versions) and the compiler command, and imported
  from there: a call from Python costs a few hundred nanoseconds.  When the
  Python or numpy headers are missing or the build fails, one
  :class:`ExtensionWarning` says why and ``NAME.c`` alone is built and loaded
  with ctypes (a few microseconds per call); ``compile(extension=False)`` or
  ``$SOCS_EXTENSION=0`` asks for ctypes.  The folder is ``$SOCS_CACHE_DIR``,
  else ``$XDG_CACHE_HOME/socs-compiler``, else ``~/.cache/socs-compiler``.
* ``backend="numpy"``: the generated ``NAME.py``, written to the same cache
  folder (under a hash of its text) and imported.
* ``backend=None`` (the default): C when a compiler is found, else numpy.
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib.util
import json
import math
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import warnings
from pathlib import Path
from typing import Mapping

import numpy as np

from ..diagnostics import Source, did_you_mean, sort_key

BACKENDS = ("c", "numpy")
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared")
_FUNCTIONS = ("rhs", "jac", "jac_sparse", "coordinates", "invariants", "outputs", "residual",
              "residual_jac", "socs_residual", "socs_residual_jac", "init")
# the generated functions but init: their input arrays (label, size) between t and p, and the
# shapes of their results, sizes named as in NAME.json's "sizes" (and "nnz", the Jacobian's
# structural nonzeros)
_SIGNATURES = {
    "rhs": ((("y", "ny"),), (("ny",),)),
    "jac": ((("y", "ny"),), (("ny", "ny"),)),
    "jac_sparse": ((("y", "ny"),), (("nnz",),)),
    "coordinates": ((("y", "ny"),), (("nq",), ("nq",))),
    "invariants": ((("y", "ny"),), (("ninv",),)),
    "outputs": ((("y", "ny"),), (("nout",),)),
    "residual": ((("y", "ny"), ("yd", "ny")), (("ny",),)),
    "residual_jac": ((("y", "ny"), ("yd", "ny")), (("ny", "ny"), ("ny", "ny"))),
    "socs_residual": ((("q", "nq"), ("qd", "nq"), ("qdd", "nq")), (("nsocs",),)),
    "socs_residual_jac": ((("q", "nq"), ("qd", "nq"), ("qdd", "nq")),
                          (("nsocs", "nq"), ("nsocs", "nq"), ("nsocs", "nq"))),
}
EXTENSION_TEMPLATE = "python_extension.c.j2"


class LoadError(Exception):
    """A spec that cannot be compiled: ``diagnostics`` holds every message."""

    def __init__(self, message: str, diagnostics=()):
        super().__init__(message)
        self.diagnostics = tuple(diagnostics)


class BuildError(Exception):
    """The C compiler is missing or failed on the generated code."""


class ExtensionWarning(RuntimeWarning):
    """The Python extension of a model could not be built: its C is called through ctypes."""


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
def load(spec: str | os.PathLike | Source, sizes: dict[str, int] | None = None, *,
         cache: bool | None = None, progress=None) -> "Spec":
    """Load a spec from a path, or from its text (a string with a newline).

    ``sizes`` overrides sizes of the spec's 'sizes' section (indexed families), e.g.
    ``load("chain.socs", sizes={"N": 100})``.  Runs every stage of the compiler, or
    takes the generated files of an earlier identical compilation from the cache
    (``socs_compiler.compile_cache``; ``cache=False`` or ``$SOCS_COMPILE_CACHE=0``
    turns it off); raises :class:`LoadError` when the spec has errors or its motion
    is not determined.  ``progress(stage)`` is called as each stage starts.
    """
    from .compile_cache import compile_spec
    if isinstance(spec, Source):
        source, path = spec, spec.path
    elif isinstance(spec, str) and "\n" in spec:
        source, path = Source("<string>", spec), None
    else:
        source, path = None, os.fspath(spec)
    got = compile_spec(source if source is not None else path, sizes, cache=cache,
                       progress=progress)
    errors = [d for d in got.diagnostics if d.severity == "error"]
    if errors or got.generated is None:
        lines = [d.render() for d in sorted(got.diagnostics, key=sort_key)]
        where = path or "<string>"
        if not errors:
            lines.append(f"{where}: no code generated")
        raise LoadError(f"{where}: cannot compile the spec\n" + "\n".join(lines), got.diagnostics)
    return Spec(got, path, sizes)


class Spec:
    """A compiled spec: the generated files, the metadata, the diagnostics, and the
    pipeline's IRs (``compilation``; after a cache hit the pipeline runs again the
    first time they are asked for)."""

    def __init__(self, compiled, path: str | None = None, sizes: dict[str, int] | None = None):
        self._compilation = compiled.compilation
        self._source = compiled.source
        self._sizes = dict(sizes) if sizes else None
        self.from_cache = compiled.from_cache
        self.path = path
        self.generated = compiled.generated
        self.diagnostics = compiled.diagnostics
        self.name = self.generated.name
        self.meta = json.loads(self.generated.text(f"{self.name}.json"))
        self._compiled: dict[str, CompiledModel] = {}

    @property
    def compilation(self):
        """The driver's Compilation: every IR of the pipeline and its timings."""
        if self._compilation is None:
            from ..driver import run
            self._compilation = run(self._source, until="emit", sizes=self._sizes)
        return self._compilation

    def compile(self, backend: str | None = None, *, cache_dir: str | os.PathLike | None = None,
                extension: bool | None = None) -> "CompiledModel":
        """The generated functions, callable: ``backend`` "c", "numpy" or None (C if possible).

        On the C backend, ``extension`` says how Python calls the C: True through the
        generated CPython extension (ctypes, with an :class:`ExtensionWarning`, if it
        cannot be built), False through ctypes, None (the default) as ``$SOCS_EXTENSION``
        says ("0" for ctypes), else through the extension.
        """
        if backend is None:
            backend = "c" if c_compiler() is not None else "numpy"
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}: choose one of {', '.join(BACKENDS)}")
        if extension is None:
            extension = os.environ.get("SOCS_EXTENSION", "1").strip().lower() not in (
                "0", "no", "false", "off")
        key = f"{backend}:{cache_dir}:{bool(extension) if backend == 'c' else ''}"
        if key not in self._compiled:
            impl = None
            if backend == "c" and extension:
                impl = _extension_functions(self, cache_dir)
            if backend == "c" and impl is None:
                impl = _CFunctions(self.name, self.meta,
                                   build_shared_library(self.generated, cache_dir=cache_dir))
            elif backend == "numpy":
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


# --------------------------------------------------------------------------
# the C backend's call path: a generated CPython extension
# --------------------------------------------------------------------------
def extension_include_dirs() -> tuple[str, str]:
    """The folders of Python.h and numpy/arrayobject.h; BuildError if one is missing."""
    py = sysconfig.get_paths().get("include") or ""
    if not os.path.isfile(os.path.join(py, "Python.h")):
        raise BuildError(f"Python.h is not in the include folder {py or '(none)'} of this "
                         "Python (install its development headers, e.g. python3-dev)")
    npy = np.get_include()
    if not os.path.isfile(os.path.join(npy, "numpy", "arrayobject.h")):
        raise BuildError(f"numpy/arrayobject.h is not in {npy}")
    return py, npy


def _sizes(meta: dict) -> dict[str, int]:
    sizes = dict(meta["sizes"])
    sizes["nnz"] = int((meta.get("jacobian_sparsity") or {}).get("nnz", 0))
    return sizes


def _wrapped(meta: dict) -> tuple[str, ...]:
    """The generated functions of _SIGNATURES that this model has (all but init)."""
    have = meta.get("functions")
    return tuple(fn for fn in _SIGNATURES if have is None or fn in have)


def _init_work(meta: dict) -> dict | None:
    """{"nwork", "niwork"} when the model has NAME_init_work (init's work arrays from the
    caller; NAME_init keeps them on the stack only when they are small), else None."""
    if "init_work" not in (meta.get("functions") or ()):
        return None
    s = meta["sizes"]
    return {"nwork": int(s["init_nwork"]), "niwork": int(s["init_niwork"])}


_DOCS = {
    "rhs": "f(t, y): dy/dt.",
    "jac": "df/dy, J[i, j] = df_i/dy_j.",
    "jac_sparse": "df/dy at its structural nonzeros, in compressed sparse column order.",
    "coordinates": "(q, qd): every coordinate and its velocity.",
    "invariants": "Residuals of the constraints kept as invariants.",
    "outputs": "The Lagrangian's energy, then the spec's outputs.",
    "residual": "G(t, y, y') of the implicit form.",
    "residual_jac": "(dG/dy, dG/dy').",
    "socs_residual": "The original SOCS equations at a point of the second-order jet.",
    "socs_residual_jac": "(d/dq, d/dq', d/dq'') of socs_residual.",
}


def extension_source(generated, meta: dict) -> tuple[str, str]:
    """(module name, C text) of the CPython extension that wraps the ABI of NAME.h."""
    import jinja2
    from .. import __version__
    from ..codegen.emit import template_dir
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(template_dir())),
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                             trim_blocks=True, lstrip_blocks=True, autoescape=False)
    name = generated.name
    sizes = _sizes(meta)
    functions = []
    for fn in _wrapped(meta):
        ins, outs = _SIGNATURES[fn]
        functions.append({"name": fn, "inputs": [(label, sizes[s]) for label, s in ins],
                          "outputs": [[sizes[s] for s in shape] for shape in outs],
                          "doc": _DOCS[fn]})
    module = f"_socs_{name}"
    text = env.get_template(EXTENSION_TEMPLATE).render(
        name=name, module=module, version=__version__, sizes=meta["sizes"],
        nnz=sizes["nnz"] if "jac_sparse" in _wrapped(meta) else None, functions=functions,
        init_work=_init_work(meta),
        python_version=" ".join(sys.version.split()), numpy_version=np.__version__)
    return module, text


def build_python_extension(generated, meta: dict, *, cache_dir=None, cc: str | None = None
                           ) -> tuple[Path, str]:
    """Build NAME.c with its extension module into the cache: (path of the module, its name).

    The cache key covers NAME.c, NAME.h, the wrapper's text (so the template, the
    Python and numpy versions), the compiler and the flags; BuildError when the
    headers are missing or the compiler fails.
    """
    py_inc, np_inc = extension_include_dirs()
    module, text = extension_source(generated, meta)
    suffix = sysconfig.get_config_var("EXT_SUFFIX") or ".so"
    path = build_shared_library(generated, cache_dir=cache_dir, cc=cc,
                                extra_sources={f"{module}.c": text},
                                cflags=(*CFLAGS, "-I", py_inc, "-I", np_inc),
                                output_name=module + suffix)
    return path, module


def import_extension(path: str | os.PathLike, module: str):
    """A new instance of the extension module at ``path`` (multi-phase initialisation: each
    import is a module of its own, not entered in sys.modules)."""
    spec = importlib.util.spec_from_file_location(module, str(path))
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import {path} as an extension module")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _extension_functions(spec: "Spec", cache_dir) -> "_ExtFunctions | None":
    """The C functions through the extension, or None after an ExtensionWarning."""
    try:
        path, module = build_python_extension(spec.generated, spec.meta, cache_dir=cache_dir)
        mod = import_extension(path, module)
    except (BuildError, ImportError, OSError) as exc:
        if isinstance(exc, BuildError) and c_compiler() is None:
            raise
        lines = str(exc).strip().splitlines() or [type(exc).__name__]
        head = lines[0].rstrip(":")
        first_error = next((ln.strip() for ln in lines[1:] if "error" in ln), None)
        if first_error:
            head += f": {first_error}"
        warnings.warn(f"socs-compiler: no Python extension for {spec.name} ({head}); the "
                      "generated C is called through ctypes instead (several microseconds "
                      "per call)", ExtensionWarning, stacklevel=3)
        return None
    return _ExtFunctions(spec.name, spec.meta, path, mod)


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
        self.sizes = _sizes(meta)
        self.np_ = self.sizes["np"]
        self.c = {}
        for fn in _wrapped(meta):
            ins, outs = _SIGNATURES[fn]
            f = getattr(self.lib, f"{name}_{fn}")
            f.restype = ctypes.c_int
            f.argtypes = [ctypes.c_double] + [_DP] * (len(ins) + 1 + len(outs))
            self.c[fn] = f
        self.init_work = _init_work(meta)
        if self.init_work:
            f = getattr(self.lib, f"{name}_init_work")
            f.argtypes = [ctypes.c_double, _DP, _IP, _DP, _DP, _DP, _IP]
        else:
            f = getattr(self.lib, f"{name}_init")
            f.argtypes = [ctypes.c_double, _DP, _IP, _DP, _DP]
        f.restype = ctypes.c_int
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
        shapes = [tuple(self.sizes[s] for s in shape) for shape in _SIGNATURES[fn][1]]
        outs, status = self._run(fn, t, inputs, [math.prod(s) for s in shapes])
        return [o.reshape(s) if len(s) > 1 else o for o, s in zip(outs, shapes)], status

    def init(self, t, target, mask, p, guess):
        p = self._p(p, "init")
        y = np.array(guess, dtype=float)
        target = np.ascontiguousarray(target, dtype=float)
        m = np.ascontiguousarray(mask, dtype=np.intc)
        work = []
        if self.init_work:                  # NAME_init_work, its work arrays from here
            w = np.empty(self.init_work["nwork"] + 1)
            iw = np.empty(self.init_work["niwork"] + 1, dtype=np.intc)
            work = [w.ctypes.data_as(_DP), iw.ctypes.data_as(_IP)]
        status = self.c["init"](float(t), target.ctypes.data_as(_DP), m.ctypes.data_as(_IP),
                                p.ctypes.data_as(_DP), y.ctypes.data_as(_DP), *work)
        return y, int(status)


class _ExtFunctions:
    """The generated C functions through the generated extension module (``ext``).

    ``ext.rhs`` & co. have the API's signatures and serve single states in C; the
    :class:`CompiledModel` configures them with its fallback for the other calls.
    """

    backend = "c"

    def __init__(self, name: str, meta: dict, library: Path, module):
        self.name, self.meta, self.library, self.ext = name, meta, library, module
        self.sizes = _sizes(meta)
        self.np_ = self.sizes["np"]
        self.functions = _wrapped(meta)
        self.defaults = np.array([p["default"] for p in meta["parameters"]], dtype=float)

    def call(self, fn, t, arrays, p):
        """arrays: [(label, array, size)], all 1-D. Returns (outputs, status)."""
        p = self.defaults if p is None else _arr(p, self.np_, "p", fn, self.name)
        inputs = [_arr(a, n, label, fn, self.name) for label, a, n in arrays]
        value, status = getattr(self.ext, fn)(float(t), *inputs, p, with_status=True)
        return list(value) if isinstance(value, tuple) else [value], status

    def batch(self, fn, t, arrays, p):
        """arrays: [(label, array, size)], the first 2-D (size, n), the others 2-D or 1-D
        (shared by the columns); t a number or (n,); p None, (NP,) or (NP, n).
        Returns (outputs stacked on a last axis of n, int64 statuses)."""
        n = np.shape(arrays[0][1])[1]
        tt = np.ascontiguousarray(np.broadcast_to(np.asarray(t, dtype=float), (n,)))
        inputs = []
        for label, a, size in arrays:
            a = np.asarray(a, dtype=float)
            if a.ndim == 2:
                if a.shape[0] != size:
                    raise ValueError(f"{self.name}.{fn}: {label} must have shape ({size},), "
                                     f"not {a.shape[:1]}")
                if a.shape[1] != n:
                    raise ValueError(f"{self.name}.{fn}: {label} must have {n} columns, "
                                     f"not {a.shape[1]}")
            else:
                a = _arr(a, size, label, fn, self.name)
            inputs.append(a)
        if p is None:
            p = self.defaults
        else:
            p = np.asarray(p, dtype=float)
            if p.ndim != 2 or p.shape != (self.np_, n):
                p = _arr(p, self.np_, "p", fn, self.name)
        outs, status = self.ext.batch(fn, tt, tuple(inputs), p)
        return list(outs), status

    def init(self, t, target, mask, p, guess):
        p = self.defaults if p is None else _arr(p, self.np_, "p", "init", self.name)
        return self.ext.init(float(t), np.ascontiguousarray(target, dtype=float),
                             np.ascontiguousarray(mask, dtype=np.intc), p,
                             np.array(guess, dtype=float))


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
    with ``with_status=True`` is returned beside NaN results.  Every function
    also takes batches (arrays of shape (N, n), one state per column): the
    numpy backend is vectorised, the C backend loops in C (through ctypes: in
    Python).

    On the C backend through the extension (``extension`` is then the module),
    the instance's ``rhs``, ``jac``, ... are the extension's functions
    themselves, with these signatures: a call on one state goes straight to C,
    and the others (batches, other shapes) come back to the methods below.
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
        sparsity = meta.get("jacobian_sparsity") or {}
        self.jac_nnz = int(sparsity.get("nnz", 0))
        self.jac_csc_indptr = np.array(sparsity.get("csc_indptr", [0] * (self.ny + 1)),
                                       dtype=np.int32)
        self.jac_csc_indices = np.array(sparsity.get("csc_indices", []), dtype=np.int32)
        self._sizes = _sizes(meta)
        self._value_index = {k: i for i, k in enumerate(self.coordinate_names + self.velocity_names)}
        self.extension = getattr(impl, "ext", None)
        if self.extension is not None:
            self.extension.configure(impl.defaults, self._fallback, self._raise_status)
            for fn in impl.functions:               # the fast path: straight to C
                setattr(self, fn, getattr(self.extension, fn))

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
    def _fallback(self, fn, t, arrays, p, with_status):
        """The extension's calls that are not one state of float64 arrays."""
        labels = _SIGNATURES[fn][0]
        return self._call(fn, t, [(lab, a, self._sizes[s]) for (lab, s), a in zip(labels, arrays)],
                          p, with_status, len(_SIGNATURES[fn][1]))

    def _raise_status(self, fn, status):
        raise ModelError(self.name, fn, status, self.status_names)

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
        if first.ndim == 2 and hasattr(impl, "batch"):     # a batch, looped in C
            outs, status = impl.batch(fn, t, arrays, p)
        elif first.ndim == 2:               # a batch: loop over the columns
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

    def jac_sparse(self, t, y, p=None, *, with_status=False):
        """df/dy at its structural nonzeros, compressed sparse column:
        ``scipy.sparse.csc_matrix((values, jac_csc_indices, jac_csc_indptr), (ny, ny))``."""
        return self._call("jac_sparse", t, [("y", y, self.ny)], p, with_status, 1)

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
        if isinstance(given, Mapping):
            index = self._value_index
            for key, value in given.items():
                if key not in index:
                    raise UnknownNameError(unknown_name_message(key, "coordinate or velocity", self))
                target[index[key]] = float(value)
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
