"""The Python API: load a spec, compile it, call the generated functions, simulate.

    >>> import socs_compiler
    >>> spec = socs_compiler.load("specs/piston_dissipative.socs")
    >>> model = spec.compile()                  # C (gcc/cc) if found, else numpy
    >>> model.rhs(0.0, model.initial_state)     # the generated NAME_rhs
    >>> result = model.simulate(t_end=50, init={"T": 30}, params={"mu": 0.5})
    >>> result.t, result["x"], result["x'"], result["entropy"]

:func:`load` runs the compiler pipeline up to code generation (or takes its
files from the compile cache, :mod:`socs_compiler.runtime.compile_cache`); a spec with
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

import json
import os
from collections.abc import Mapping

import numpy as np

from ..diagnostics import Source, sort_key
from .abi import SIGNATURES, array_sizes
from .bindings import CFunctions, NumpyFunctions, checked_array, extension_functions
from .build import build_shared_library, c_compiler, extra_cflags
from .errors import LoadError, ModelError, UnknownNameError, unknown_name_message

BACKENDS = ("c", "numpy")


# --------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------
def load(spec: str | os.PathLike | Source, sizes: dict[str, int] | None = None, *,
         cache: bool | None = None, progress=None) -> Spec:
    """Load a spec from a path, or from its text (a string with a newline).

    ``sizes`` overrides sizes of the spec's 'sizes' section (indexed families), e.g.
    ``load("chain.socs", sizes={"N": 100})``.  Runs every stage of the compiler, or
    takes the generated files of an earlier identical compilation from the cache
    (``socs_compiler.runtime.compile_cache``; ``cache=False`` or ``$SOCS_COMPILE_CACHE=0``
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
        self._compiled: dict[tuple, CompiledModel] = {}

    @property
    def compilation(self):
        """The driver's Compilation: every IR of the pipeline and its timings."""
        if self._compilation is None:
            from ..driver import run
            self._compilation = run(self._source, until="emit", sizes=self._sizes)
        return self._compilation

    def compile(self, backend: str | None = None, *, cache_dir: str | os.PathLike | None = None,
                extension: bool | None = None) -> CompiledModel:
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
        # $SOCS_CFLAGS is read at each call: another value builds another library; a bad
        # value raises here, before the extension's fallback could take it for a failed build
        key = (backend, cache_dir, bool(extension), extra_cflags()) if backend == "c" else \
            (backend, cache_dir)
        if key not in self._compiled:
            impl = None
            if backend == "c" and extension:
                impl = extension_functions(self, cache_dir)
            if backend == "c" and impl is None:
                impl = CFunctions(self.name, self.meta,
                                   build_shared_library(self.generated, cache_dir=cache_dir))
            elif backend == "numpy":
                impl = NumpyFunctions(self.name, self.generated, cache_dir)
            self._compiled[key] = CompiledModel(self, backend, impl)
        return self._compiled[key]

    def simulate(self, t_end: float, *, backend: str | None = None, **options):
        """``self.compile(backend).simulate(t_end, **options)``."""
        return self.compile(backend).simulate(t_end, **options)

    def sweep(self, t_end: float, *, backend: str | None = "c", **options):
        """``self.compile(backend).sweep(t_end, **options)``: a parameter sweep on Dask."""
        return self.compile(backend).sweep(t_end, **options)

    def __repr__(self):
        return f"<socs_compiler.Spec {self.name} ({self.path or '<string>'})>"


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
        # the compiler's own outputs (NAME.json "derived"): the checks of simulate trust these
        self.derived_outputs = frozenset(o["name"] for o in meta["outputs"] if o.get("derived"))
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
        psparsity = meta.get("jac_p_sparsity") or {}
        self.jac_p_csc_indptr = np.array(psparsity.get("csc_indptr", [0] * (self.np + 1)),
                                         dtype=np.int32)
        self.jac_p_csc_indices = np.array(psparsity.get("csc_indices", []), dtype=np.int32)
        self._sizes = array_sizes(meta)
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
        labels = SIGNATURES[fn][0]
        return self._call(fn, t, [(lab, a, self._sizes[s]) for (lab, s), a in zip(labels, arrays)],
                          p, with_status, len(SIGNATURES[fn][1]))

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

    def jac_p(self, t, y, p=None, *, with_status=False):
        """df/dp, of shape (ny, np): dfdp[i, k] = df_i/dp_k (zero in the chain rows)."""
        return self._call("jac_p", t, [("y", y, self.ny)], p, with_status, 1)

    def jac_p_sparse(self, t, y, p=None, *, with_status=False):
        """df/dp at its structural nonzeros, compressed sparse column: ``scipy.sparse.csc_matrix(
        (values, jac_p_csc_indices, jac_p_csc_indptr), (ny, np))`` is jac_p."""
        return self._call("jac_p_sparse", t, [("y", y, self.ny)], p, with_status, 1)

    def outputs_jac(self, t, y, p=None, *, with_status=False):
        """(d out/dy, d out/dp), of shapes (nout, ny) and (nout, np)."""
        return self._call("outputs_jac", t, [("y", y, self.ny)], p, with_status, 2)

    def coordinates_jac(self, t, y, p=None, *, with_status=False):
        """(d(q, qd)/dy, d(q, qd)/dp), of shapes (2 nq, ny) and (2 nq, np): rows q, then qd."""
        return self._call("coordinates_jac", t, [("y", y, self.ny)], p, with_status, 2)

    def coordinates(self, t, y, p=None, *, with_status=False):
        """(q, qd): every coordinate and its velocity."""
        return self._call("coordinates", t, [("y", y, self.ny)], p, with_status, 2)

    def invariants(self, t, y, p=None, *, with_status=False):
        """Residuals of the constraints kept as invariants."""
        return self._call("invariants", t, [("y", y, self.ny)], p, with_status, 1)

    def invariants_jac(self, t, y, p=None, *, with_status=False):
        """dr/dy of the invariants, of shape (ninv, ny): dr[k, i] = dr_k/dy_i."""
        return self._call("invariants_jac", t, [("y", y, self.ny)], p, with_status, 1)

    def project(self, t, y, p=None, *, with_status=False):
        """The state nearest to ``y`` on the invariants' manifold (NAME_project: Gauss-Newton
        on r(y_out) = 0 minimising |y_out - y|); ``y`` itself (to rounding) on it."""
        return self._call("project", t, [("y", y, self.ny)], p, with_status, 1)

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

    def dae_residual(self, t, Y, Yd, p=None, *, with_status=False):
        """F(t, Y, Y') of the DAE form: Y = (y, w), w the entries of z that are no state's
        derivative (``meta["dae_residual"]`` names them and flags the algebraic ones)."""
        n = self._sizes["ndae"]
        return self._call("dae_residual", t, [("Y", Y, n), ("Yd", Yd, n)], p, with_status, 1)

    def dae_residual_jac(self, t, Y, Yd, p=None, *, with_status=False):
        """(dF/dY, dF/dY') of the DAE form, each (ndae, ndae)."""
        n = self._sizes["ndae"]
        return self._call("dae_residual_jac", t, [("Y", Y, n), ("Yd", Yd, n)], p, with_status, 2)

    def dae_init(self, t, y, p=None, *, with_status=False):
        """(Y, Y'): the consistent DAE variables of the state ``y`` (w' is returned as 0)."""
        return self._call("dae_init", t, [("y", y, self.ny)], p, with_status, 2)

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
        (:func:`socs_compiler.runtime.initial_state.initial_state`) does.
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
        guess = checked_array(guess, self.ny, "guess", "init", self.name)
        p = self.parameter_defaults if p is None else checked_array(p, self.np, "p", "init", self.name)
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
    def simulate(self, t_end: float, *, sensitivities=None, **options):
        """Integrate from consistent initial values; see :func:`socs_compiler.runtime.simulate.simulate`.

        ``sensitivities`` (parameter names): also integrate dy/dp of those parameters
        (``result.sensitivities``, (points, NY, m)); see :mod:`socs_compiler.runtime.sensitivity`.
        """
        if sensitivities:
            from .sensitivity import simulate_with_sensitivities
            return simulate_with_sensitivities(self, t_end, list(sensitivities), **options)
        from .simulate import simulate
        return simulate(self, t_end, **options)

    def sweep(self, t_end: float, **options):
        """Simulate over a grid or samples of parameters on Dask, into a Zarr store; the
        xarray Dataset.  See :func:`socs_compiler.runtime.sweep.sweep`."""
        from .sweep import sweep
        return sweep(self, t_end, **options)

    def fit(self, data, fit, **options):
        """Least-squares estimates of the parameters ``fit`` from ``data`` (a CSV path or
        name -> array with "t"); see :func:`socs_compiler.runtime.fit.fit`."""
        from .fit import fit as _fit
        return _fit(self, data, fit, **options)
