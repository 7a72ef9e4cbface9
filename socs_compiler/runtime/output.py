"""Generated files written to folders: DIR/NAME/ for each model, all or none."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Sequence

from ..codegen.emit import emit
from ..codegen.generated import GeneratedModel


# --------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------
def write_model(generated: GeneratedModel | Sequence[GeneratedModel], outdir: str | Path) -> list[Path]:
    """Write DIR/NAME/ for each model, atomically: all folders or none change.

    Each folder is written to a temporary directory inside DIR and renamed over
    DIR/NAME; on any error the temporaries are removed and DIR is left as it was
    (folders already replaced in this call are restored from their backups).
    """
    models = [generated] if isinstance(generated, GeneratedModel) else list(generated)
    outdir = Path(outdir)
    created_outdir = not outdir.exists()
    outdir.mkdir(parents=True, exist_ok=True)
    staged: list[tuple[Path, Path]] = []
    done: list[tuple[Path, Path | None]] = []
    try:
        for m in models:
            tmp = Path(tempfile.mkdtemp(prefix=f".{m.name}.tmp", dir=outdir))
            staged.append((tmp, outdir / m.name))
            for fname, text in m.files:
                with open(tmp / fname, "w", encoding="utf-8", newline="\n") as fh:
                    fh.write(text)
        for tmp, final in staged:
            backup = None
            if final.exists():
                backup = Path(tempfile.mkdtemp(prefix=f".{final.name}.old", dir=outdir))
                backup.rmdir()
                os.replace(final, backup)
            try:
                os.replace(tmp, final)
            except BaseException:
                if backup is not None:
                    os.replace(backup, final)
                raise
            done.append((final, backup))
    except BaseException:
        for final, backup in reversed(done):
            shutil.rmtree(final, ignore_errors=True)
            if backup is not None:
                os.replace(backup, final)
        for tmp, _ in staged:
            shutil.rmtree(tmp, ignore_errors=True)
        if created_outdir:
            shutil.rmtree(outdir, ignore_errors=True)
        raise
    for _, backup in done:
        if backup is not None:
            shutil.rmtree(backup, ignore_errors=True)
    return [final for _, final in staged]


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
