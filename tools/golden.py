"""Regenerate the golden files: ``python tools/golden.py [DIR]``.

Writes ``generated/NAME/`` (NAME.h, NAME.c, NAME.py, NAME.json) for every
spec in ``specs/`` whose equations of motion are determined; the test suite
(tests/test_codegen.py) regenerates them into a temporary folder and fails on
any difference.  The goldens depend on the sympy version (pinned in
pyproject.toml), which every generated header records.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from socs_compiler.driver import run
from socs_compiler.codegen.generated import GeneratedModel
from socs_compiler.codegen.emit import emit
from socs_compiler.runtime.output import write_model

ROOT = Path(__file__).resolve().parent.parent
SPECS = ROOT / "specs"
GENERATED = ROOT / "generated"
COMMAND = "python tools/golden.py"


def golden_models(specs: Path = SPECS) -> list[GeneratedModel]:
    """The generated code of every determined spec, sorted by spec file name."""
    models = []
    for path in sorted(specs.glob("*.socs")):
        comp = run(str(path))
        if comp.reduction is None:
            continue
        models.append(emit(comp.reduction, comp.source.text if comp.source else None))
    return models


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    outdir = Path(argv[0]) if argv else GENERATED
    models = golden_models()
    # generated/ holds nothing but the goldens: no manifest (the goldens are the four files)
    for folder in write_model(models, outdir, manifest=False):
        print(f"wrote {folder}")
    # folders of specs that are gone (or no longer determined): NAME/NAME.json marks ours
    names = {m.name for m in models}
    for old in sorted(outdir.iterdir()):
        if old.is_dir() and old.name not in names and (old / f"{old.name}.json").is_file():
            shutil.rmtree(old)
            print(f"removed {old}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
