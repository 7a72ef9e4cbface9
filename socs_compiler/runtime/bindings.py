"""The generated functions called from Python: the extension, ctypes, or the numpy module.

Each class has ``call(fn, t, arrays, p)`` and ``init(...)`` with the same
results; :class:`socs_compiler.runtime.api.CompiledModel` picks one.
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib.util
import math
import os
import tempfile
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .abi import SIGNATURES, array_sizes, init_work_sizes, wrapped_functions
from .build import build_python_extension, c_compiler, cache_root, import_extension
from .errors import BuildError, ExtensionWarning

if TYPE_CHECKING:                   # annotations only: api imports this module
    from .api import Spec


def extension_functions(spec: "Spec", cache_dir) -> "ExtensionFunctions | None":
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
    return ExtensionFunctions(spec.name, spec.meta, path, mod)


_DP = ctypes.POINTER(ctypes.c_double)
_IP = ctypes.POINTER(ctypes.c_int)


def checked_array(a, size: int, label: str, fn: str, name: str) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    if a.shape != (size,):
        raise ValueError(f"{name}.{fn}: {label} must have shape ({size},), not {a.shape}")
    return a


class CFunctions:
    """The generated C functions through ctypes, one state at a time (a batch is a loop)."""

    backend = "c"

    def __init__(self, name: str, meta: dict, library: Path):
        self.name, self.meta, self.library = name, meta, library
        self.lib = ctypes.CDLL(str(library))
        self.sizes = array_sizes(meta)
        self.np_ = self.sizes["np"]
        self.c = {}
        for fn in wrapped_functions(meta):
            ins, outs = SIGNATURES[fn]
            f = getattr(self.lib, f"{name}_{fn}")
            f.restype = ctypes.c_int
            f.argtypes = [ctypes.c_double] + [_DP] * (len(ins) + 1 + len(outs))
            self.c[fn] = f
        self.init_work = init_work_sizes(meta)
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
        return self.defaults if p is None else checked_array(p, self.np_, "p", fn, self.name)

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
        inputs = [checked_array(a, n, label, fn, self.name) for label, a, n in arrays] + [p]
        shapes = [tuple(self.sizes[s] for s in shape) for shape in SIGNATURES[fn][1]]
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


class ExtensionFunctions:
    """The generated C functions through the generated extension module (``ext``).

    ``ext.rhs`` & co. have the API's signatures and serve single states in C; the
    :class:`CompiledModel` configures them with its fallback for the other calls.
    """

    backend = "c"

    def __init__(self, name: str, meta: dict, library: Path, module):
        self.name, self.meta, self.library, self.ext = name, meta, library, module
        self.sizes = array_sizes(meta)
        self.np_ = self.sizes["np"]
        self.functions = wrapped_functions(meta)
        self.defaults = np.array([p["default"] for p in meta["parameters"]], dtype=float)

    def call(self, fn, t, arrays, p):
        """arrays: [(label, array, size)], all 1-D. Returns (outputs, status)."""
        p = self.defaults if p is None else checked_array(p, self.np_, "p", fn, self.name)
        inputs = [checked_array(a, n, label, fn, self.name) for label, a, n in arrays]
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
                a = checked_array(a, size, label, fn, self.name)
            inputs.append(a)
        if p is None:
            p = self.defaults
        else:
            p = np.asarray(p, dtype=float)
            if p.ndim != 2 or p.shape != (self.np_, n):
                p = checked_array(p, self.np_, "p", fn, self.name)
        outs, status = self.ext.batch(fn, tt, tuple(inputs), p)
        return list(outs), status

    def init(self, t, target, mask, p, guess):
        p = self.defaults if p is None else checked_array(p, self.np_, "p", "init", self.name)
        return self.ext.init(float(t), np.ascontiguousarray(target, dtype=float),
                             np.ascontiguousarray(mask, dtype=np.intc), p,
                             np.array(guess, dtype=float))


class NumpyFunctions:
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
