"""What tests/test_hash_seed.py compares, computed in the fresh interpreter it starts
with another PYTHONHASHSEED: ``python tests/another_seed.py OUT`` writes, under the
folder OUT,

- ``paper-reproduction.md`` and ``surprises.txt``: the page tools/paper_reproduction.py
  writes, and its warnings (a transcription of the paper that no longer gives its
  recorded result);
- ``generated/NAME/...``: the files tools/golden.py writes, for every determined spec
  of specs/ (each spec's analysis is the page's: one pipeline per spec, not two);
- ``chain_5/``: what ``socs compile --no-cache`` writes for the chain of five cells of
  benchmarks/chain.py (C with cell loops).

One interpreter for the three: the imports and the analyses of the paper's specs are
paid once (issue 22).
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tools"), str(ROOT / "benchmarks")]

import chain  # noqa: E402
import paper_reproduction as pr  # noqa: E402
from socs_compiler import cli  # noqa: E402
from socs_compiler.codegen.emit import emit  # noqa: E402
from socs_compiler.runtime.output import write_model  # noqa: E402


def main(out: Path) -> int:
    rep = pr.build()
    out.mkdir(parents=True, exist_ok=True)
    (out / "paper-reproduction.md").write_text(rep.text, encoding="utf-8")
    (out / "surprises.txt").write_text("".join(s + "\n" for s in rep.surprises), encoding="utf-8")
    models = []
    for path in sorted((ROOT / "specs").glob("*.socs")):     # tools/golden.py's specs
        comp = pr._compile(path.stem)          # the page's (kept by the tool)
        if comp.reduction is not None:
            models.append(emit(comp.reduction, comp.source.text))
    write_model(models, out / "generated", manifest=False)
    spec = out / "chain_5.socs"
    spec.write_text(chain.chain_spec(5), encoding="utf-8")
    return cli.main(["compile", "-q", "--no-cache", str(spec), "-o", str(out)])


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1])))
