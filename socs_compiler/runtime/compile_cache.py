"""A cache of compilations: an unchanged spec is compiled once.

The pipeline is deterministic (its files are byte-identical across runs and
``PYTHONHASHSEED`` values), so its output is a function of

* the spec's text and path (the path is in the messages and in NAME.json),
* the sizes given for its indexed families,
* the compiler itself: every ``.py`` file of the package and every template,
* the versions of sympy (which builds and prints the expressions), scipy and
  numpy (whose orderings and matchings place the nonzeros: reverse
  Cuthill-McKee, block-triangular forms), jinja2 (which lays out the files)
  and Python.

The SHA-256 of all of them is the key of an entry: a folder
``compilations/<key>/`` in the cache folder of the shared libraries
(``$SOCS_CACHE_DIR``, else ``$XDG_CACHE_HOME/socs-compiler``, else
``~/.cache/socs-compiler``), holding the generated files and a manifest with
their SHA-256 and the compilation's diagnostics (warnings and notes are
printed again on a hit).  Only compilations without errors are kept.  An
entry is written to a temporary folder and renamed into place, so a reader
never sees half of one; an entry whose files do not match its manifest is
ignored (and replaced by the next compilation).

A hit gives the generated files and the diagnostics, not the intermediate IRs:
:class:`socs_compiler.runtime.api.Spec` runs the pipeline again when they are asked
for.  ``$SOCS_COMPILE_CACHE=0`` (or ``load(..., cache=False)``, ``socs compile
--no-cache``, ``socs simulate --no-cache``) turns the cache off.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from ..diagnostics import CompileError, Diagnostic, Location, Source

FORMAT = 1                      # of the manifest; a change invalidates every entry
MANIFEST = "manifest.json"


@dataclass(frozen=True)
class Compiled:
    """What one compilation gave: the files (None after errors), the diagnostics, and the
    driver's Compilation with every IR (None on a cache hit)."""

    generated: object
    diagnostics: tuple[Diagnostic, ...]
    compilation: object = None
    source: Source | None = None
    from_cache: bool = False


def enabled(cache: bool | None) -> bool:
    """``cache`` if given, else what ``$SOCS_COMPILE_CACHE`` says (on unless 0/no/false/off)."""
    if cache is not None:
        return bool(cache)
    return os.environ.get("SOCS_COMPILE_CACHE", "1").strip().lower() not in ("0", "no", "false", "off")


@functools.lru_cache(maxsize=None)
def fingerprint() -> str:
    """SHA-256 of the compiler: its version, every .py file of the package, every
    template, and the versions of Python, sympy, scipy, numpy and jinja2."""
    from .. import __version__
    from ..codegen.templates import template_dir

    h = hashlib.sha256()
    # the versions from the installed distributions: importing sympy and scipy to read
    # them would cost a cache hit most of its time
    versions = "".join(f"{name} {_version(name)}\n" for name in ("sympy", "scipy", "numpy", "jinja2"))
    h.update(f"format {FORMAT}\nsocs-compiler {__version__}\n{versions}python {sys.version}\n".encode())
    package = Path(__file__).resolve().parents[1]
    templates = template_dir()
    files = [("socs_compiler", p.relative_to(package)) for p in package.rglob("*.py")]
    files += [("templates", p.relative_to(templates)) for p in templates.rglob("*") if p.is_file()]
    for root, rel in sorted(files, key=lambda f: (f[0], f[1].as_posix())):
        data = ((package if root == "socs_compiler" else templates) / rel).read_bytes()
        h.update(f"{root}/{rel.as_posix()} {len(data)}\n".encode())
        h.update(data)
    return h.hexdigest()


def _version(distribution: str) -> str:
    """The installed version of a distribution (its module's, if it has no metadata)."""
    import importlib.metadata
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:      # pragma: no cover - a source tree
        return getattr(importlib.import_module(distribution), "__version__", "unknown")


def key(source: Source, sizes: dict[str, int] | None) -> str:
    """The key of a compilation of ``source`` with ``sizes`` by this compiler."""
    h = hashlib.sha256()
    h.update(fingerprint().encode())
    # repr: any value can be in the key (a size that is not an int is the families
    # stage's error, and errors are never stored)
    given = repr(sorted((str(name), repr(value)) for name, value in (sizes or {}).items()))
    for part in (source.path, source.text, given):
        data = part.encode("utf-8", "surrogatepass")
        h.update(f"\n{len(data)}\n".encode())
        h.update(data)
    return h.hexdigest()


def folder(cache_dir: str | os.PathLike | None = None) -> Path:
    from .build import cache_root
    return cache_root(cache_dir) / "compilations"


def compile_spec(spec: str | os.PathLike | Source, sizes: dict[str, int] | None = None, *,
                 cache: bool | None = None, cache_dir: str | os.PathLike | None = None,
                 progress=None) -> Compiled:
    """Compile a spec (a path or a Source) up to code generation, through the cache.

    ``progress`` is the driver's (called as each stage starts; not on a hit).  Bad
    input never raises: the diagnostics are in the result, as from the driver."""
    from ..frontend.syntax import read_source

    source = spec if isinstance(spec, Source) else None
    use = enabled(cache)
    if source is None and use:
        try:
            source = read_source(os.fspath(spec))
        except CompileError:
            source = None                   # the driver reports it, as without the cache
    where = folder(cache_dir)
    k = key(source, sizes) if use and source is not None else None
    if k is not None:
        hit = _lookup(where / k, k, source)
        if hit is not None:
            return hit
    from ..driver import run                # the compiler: only on a miss
    comp = run(source if source is not None else os.fspath(spec), until="emit", sizes=sizes,
               progress=progress)
    result = Compiled(comp.generated, tuple(comp.diagnostics), comp, comp.source)
    if k is not None and comp.generated is not None \
            and not any(d.severity == "error" for d in comp.diagnostics):
        _store(where, k, result)
    return result


# --------------------------------------------------------------------------
# entries
# --------------------------------------------------------------------------
def _lookup(entry: Path, k: str, source: Source) -> Compiled | None:
    from ..codegen.generated import GeneratedModel
    try:
        manifest = json.loads((entry / MANIFEST).read_text(encoding="utf-8"))
        if manifest.get("format") != FORMAT or manifest.get("key") != k:
            return None
        files = []
        for name, digest in manifest["files"]:
            data = (entry / name).read_bytes()
            if hashlib.sha256(data).hexdigest() != digest:
                return None
            files.append((name, data.decode("utf-8")))
        diagnostics = tuple(_diagnostic(d, source) for d in manifest["diagnostics"])
        generated = GeneratedModel(manifest["name"], tuple(files))
    except (OSError, ValueError, KeyError, TypeError):
        return None                         # missing, partial or foreign: compile again
    return Compiled(generated, diagnostics, None, source, from_cache=True)


def _store(where: Path, k: str, result: Compiled) -> None:
    """Write the entry to a temporary folder, then rename it into place; a cache that
    cannot be written is skipped silently (the compilation itself succeeded)."""
    diagnostics = []
    for d in result.diagnostics:
        encoded = _encoded(d, result.source)
        if encoded is None:
            return                          # a message about another source: not kept
        diagnostics.append(encoded)
    gen = result.generated
    manifest = {"format": FORMAT, "key": k, "name": gen.name,
                "files": [[name, hashlib.sha256(text.encode("utf-8")).hexdigest()]
                          for name, text in gen.files],
                "diagnostics": diagnostics}
    tmp = None
    try:
        where.mkdir(parents=True, exist_ok=True)
        _remove_abandoned(where)
        tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=where))
        tmp.chmod(0o755)                    # readable like the files in it (mkdtemp: 0700)
        for name, text in gen.files:
            (tmp / name).write_bytes(text.encode("utf-8"))
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n",
                                    encoding="utf-8")
        final = where / k
        if final.exists():
            if _lookup(final, k, result.source) is not None:
                return                      # another process wrote it meanwhile: keep theirs
            shutil.rmtree(final, ignore_errors=True)       # a damaged entry
        os.rename(tmp, final)
        tmp = None
    except OSError:
        pass                                # read-only cache, or another process won the race
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def _remove_abandoned(where: Path, age: float = 3600.0) -> None:
    """Temporary folders of writers that were killed (older than ``age`` seconds: a live
    writer renames its folder within the time of one compilation's writing)."""
    now = time.time()
    for tmp in where.glob(".tmp-*"):
        try:
            if now - tmp.stat().st_mtime > age:
                shutil.rmtree(tmp, ignore_errors=True)
        except OSError:
            pass


def _encoded_location(loc: Location | None, source: Source | None):
    if loc is None:
        return None
    if loc.source is None:
        return {"line": loc.line, "col": loc.col, "length": loc.length, "source": False}
    if source is None or loc.source != source:
        raise LookupError
    return {"line": loc.line, "col": loc.col, "length": loc.length, "source": True}


def _encoded(d: Diagnostic, source: Source | None) -> dict | None:
    try:
        return {"severity": d.severity, "message": d.message,
                "location": _encoded_location(d.location, source),
                "notes": [[m, _encoded_location(loc, source)] for m, loc in d.notes]}
    except LookupError:
        return None


def _location(data, source: Source) -> Location | None:
    if data is None:
        return None
    return Location(source if data["source"] else None, int(data["line"]), int(data["col"]),
                    int(data["length"]))


def _diagnostic(data: dict, source: Source) -> Diagnostic:
    return Diagnostic(data["severity"], data["message"], _location(data["location"], source),
                      tuple((m, _location(loc, source)) for m, loc in data["notes"]))
