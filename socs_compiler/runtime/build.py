"""Building the generated C: the compiler, the cache folder, shared libraries, the extension.

* ``NAME.c`` is built with ``$CC`` (else gcc, else cc) ``-std=c99 -O2 -fPIC
  -shared`` into a shared library kept under a content hash of its sources and
  of the compiler command (:func:`build_shared_library`);
* the CPython extension module generated from
  ``templates/python_extension.c.j2`` (:func:`extension_source`) is built with
  it when the Python and numpy headers are there (:func:`build_python_extension`);
* ``$SOCS_CFLAGS`` (split as a shell splits words) is added after those flags, and
  the cache key covers it (:func:`extra_cflags`): ``-O0`` builds a model three to
  seven times faster while it changes (its code then runs three to six times
  slower), ``-O3 -march=native`` for long studies on one machine.

The folder is ``$SOCS_CACHE_DIR``, else ``$XDG_CACHE_HOME/socs-compiler``,
else ``~/.cache/socs-compiler`` (:func:`cache_root`).
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path
from typing import Mapping

import numpy as np

from .abi import DOCS, SIGNATURES, array_sizes, init_work_sizes, wrapped_functions
from .errors import BuildError

CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared")
EXTENSION_TEMPLATE = "python_extension.c.j2"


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


def extra_cflags() -> tuple[str, ...]:
    """The words of $SOCS_CFLAGS, added after the default flags (gcc keeps the last -O);
    BuildError if the text does not split into words (an unclosed quote)."""
    text = os.environ.get("SOCS_CFLAGS", "")
    try:
        return tuple(shlex.split(text))
    except ValueError as exc:
        raise BuildError(f"SOCS_CFLAGS={text!r} is not a list of compiler flags ({exc})") from None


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
    the flags (with $SOCS_CFLAGS): a library is rebuilt only when the generated
    code or the flags change.  A build goes to a temporary folder renamed into
    place, so concurrent builds of the same model are safe.
    """
    cc = cc or c_compiler()
    if cc is None:
        raise BuildError("no C compiler found (set CC, or install gcc); "
                         "use the numpy backend instead")
    name = generated.name
    sources = {f"{name}.c": generated.text(f"{name}.c"), f"{name}.h": generated.text(f"{name}.h")}
    sources.update(extra_sources or {})
    libname = output_name or f"lib{name}.so"
    cflags = (*cflags, *extra_cflags())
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


def extension_source(generated, meta: dict) -> tuple[str, str]:
    """(module name, C text) of the CPython extension that wraps the ABI of NAME.h."""
    import jinja2

    from .. import __version__
    from ..codegen.templates import template_dir
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(template_dir())),
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                             trim_blocks=True, lstrip_blocks=True, autoescape=False)
    name = generated.name
    sizes = array_sizes(meta)
    functions = []
    for fn in wrapped_functions(meta):
        ins, outs = SIGNATURES[fn]
        functions.append({"name": fn, "inputs": [(label, sizes[s]) for label, s in ins],
                          "outputs": [[sizes[s] for s in shape] for shape in outs],
                          "doc": DOCS[fn]})
    module = f"_socs_{name}"
    text = env.get_template(EXTENSION_TEMPLATE).render(
        name=name, module=module, version=__version__, sizes=meta["sizes"],
        nnz=sizes["nnz"] if "jac_sparse" in wrapped_functions(meta) else None, functions=functions,
        init_work=init_work_sizes(meta),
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
