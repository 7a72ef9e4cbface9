"""Generated files written to folders: DIR/NAME/ for each model, all or none."""

from __future__ import annotations

import os
import secrets
import shutil
from pathlib import Path
from typing import Sequence

from ..codegen.emit import emit
from ..codegen.generated import GeneratedModel


# --------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------
MANIFEST = ".socs-manifest"
_MANIFEST_HEAD = ("# socs compile wrote the files listed below; the next 'socs compile -o' replaces\n"
                  "# (or removes) them and leaves every other file of this folder alone\n")


class OutputFolderError(Exception):
    """DIR/NAME (or a file in it) is not the compiler's: nothing was written or removed."""


def write_model(generated: GeneratedModel | Sequence[GeneratedModel], outdir: str | Path,
                *, manifest: bool = True) -> list[Path]:
    """Write DIR/NAME/ for each model: all of them or none change.

    DIR/NAME/.socs-manifest lists the files the compiler wrote.  Only those are
    replaced (or removed, if a model no longer has them); any other file of
    DIR/NAME is left alone.  A DIR/NAME that is not empty and has no manifest, or
    a file of ours in it that the manifest does not list, is not the compiler's:
    :class:`OutputFolderError`, before anything is written.  Every file is written
    under a temporary name and renamed into place; on any error the files already
    replaced are restored and the temporaries removed.  New files and folders
    honour the umask (0666 and 0777 & ~umask, as ``cc -o`` does).

    ``manifest=False`` is for a caller that owns DIR (tools/golden.py writes
    generated/): no manifest is written or needed, files of the models' names
    are replaced, others left alone.
    """
    models = [generated] if isinstance(generated, GeneratedModel) else list(generated)
    outdir = Path(outdir)
    plans = [(m, outdir / m.name, _ours(outdir / m.name, m, manifest)) for m in models]
    created_outdir = not outdir.exists()
    outdir.mkdir(parents=True, exist_ok=True)
    created: list[Path] = []                        # folders this call made
    staged: list[tuple[Path, Path]] = []            # (temporary, final)
    done: list[tuple[Path, Path | None]] = []       # (final, backup of what it replaced)
    try:
        for m, folder, old in plans:
            if not folder.is_dir():
                folder.mkdir()
                created.append(folder)
            files = list(m.files)
            if manifest:
                files.append((MANIFEST, _MANIFEST_HEAD + "".join(f"{n}\n" for n, _ in m.files)))
            for fname, text in files:
                staged.append((_write_new(folder, fname, text), folder / fname))
            new = {n for n, _ in files}
            staged.extend((None, folder / n) for n in sorted(old - new)
                          if (folder / n).is_file())          # ours before, gone now: removed
        for tmp, final in staged:
            backup = None
            if final.exists() or final.is_symlink():
                backup = _unused(final.parent, f".{final.name}.socs-old")
                os.replace(final, backup)
            done.append((final, backup))
            if tmp is not None:
                os.replace(tmp, final)
    except BaseException:
        for final, backup in reversed(done):
            if backup is not None:
                os.replace(backup, final)
            elif final.exists():
                final.unlink()
        for tmp, _ in staged:
            if tmp is not None:
                tmp.unlink(missing_ok=True)
        for folder in reversed(created):
            shutil.rmtree(folder, ignore_errors=True)      # made by this call: only ours in it
        if created_outdir:
            shutil.rmtree(outdir, ignore_errors=True)
        raise
    for _, backup in done:
        if backup is not None:
            backup.unlink(missing_ok=True)
    return [folder for _, folder, _ in plans]


def _ours(folder: Path, model: GeneratedModel, manifest: bool) -> set[str]:
    """The files of ``folder`` that the compiler wrote (its manifest), after checking
    that writing ``model`` there replaces nothing else; OutputFolderError if not."""
    if not (folder.exists() or folder.is_symlink()):
        return set()
    if not folder.is_dir():
        raise OutputFolderError(f"{folder} exists and is not a folder; remove it or choose "
                                "another output folder (-o DIR)")
    if not manifest:
        return set()
    listed = _manifest_names(folder / MANIFEST)
    if listed is None:
        if any(folder.iterdir()):
            raise OutputFolderError(
                f"{folder} exists and was not written by socs compile (it has no {MANIFEST}); "
                "it is left as it is: remove it, or choose another output folder (-o DIR)")
        return set()
    for fname, _ in model.files:
        path = folder / fname
        if fname not in listed and (path.exists() or path.is_symlink()):
            raise OutputFolderError(
                f"{path} was not written by socs compile (its {MANIFEST} does not list it); "
                "it is left as it is: move it away, or choose another output folder (-o DIR)")
    return listed


def _manifest_names(path: Path) -> set[str] | None:
    """The file names a manifest lists (plain names only: never a path), None without one."""
    if not path.is_file():
        return None
    names = set()
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        name = line.strip()
        if name and not name.startswith("#") and name not in (".", "..", MANIFEST) \
                and "/" not in name and "\\" not in name:
            names.add(name)
    return names


def _unused(folder: Path, prefix: str) -> Path:
    while True:
        path = folder / f"{prefix}.{secrets.token_hex(4)}"
        if not (path.exists() or path.is_symlink()):
            return path


def _write_new(folder: Path, fname: str, text: str | bytes) -> Path:
    """``text`` in a new file of ``folder`` under a temporary name, with the mode a new
    file gets from ``cc -o`` (0666 & ~umask; tempfile.mkstemp would make it 0600)."""
    while True:
        tmp = _unused(folder, f".{fname}.socs-new")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        break
    try:
        if isinstance(text, bytes):
            with os.fdopen(fd, "wb") as fh:
                fh.write(text)
        else:
            with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
                fh.write(text)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def staged_copy(src: Path, folder: Path) -> Path:
    """A copy of ``src`` in ``folder`` under a temporary name (0666 & ~umask), to be
    renamed over ``folder / src.name``: DIR/NAME.fmu is replaced at once, never half written."""
    return _write_new(folder, src.name, Path(src).read_bytes())


def compile_specs(paths: Sequence[str], outdir: str | Path):
    """``socs compile SPEC... -o DIR``: run the pipeline on each spec, emit, write.

    Returns (written folders, compilations).  Nothing is written unless every
    spec compiles (a spec with errors, or not determined, writes nothing).
    """
    from ..driver import run
    comps = [run(p) for p in paths]
    bad = [c for c in comps if not c.ok or c.reduction is None]
    if bad:
        return [], comps
    models = [emit(c.reduction, c.source.text if c.source is not None else None) for c in comps]
    return write_model(models, outdir), comps
