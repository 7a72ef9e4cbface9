"""Per-stage compile times of every spec in specs/ (issue: analysing all of specs/ takes seconds).

    python benchmarks/stage_times.py [--repeat 3] [--markdown]

Each figure is the median over --repeat runs of the driver in this process;
sympy's caches are cleared before every run so that the runs are comparable.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
from pathlib import Path

import sympy

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from socs_compiler import __version__  # noqa: E402
from socs_compiler.driver import run  # noqa: E402

STAGES = ("read", "parse", "model", "legendre", "variational", "structure", "reduction")


def measure(path: Path, repeat: int) -> dict[str, float]:
    samples: dict[str, list[float]] = {s: [] for s in STAGES}
    for _ in range(repeat):
        sympy.core.cache.clear_cache()
        comp = run(str(path))
        for name, seconds in comp.timings:
            samples.setdefault(name, []).append(seconds)
    return {s: statistics.median(v) if v else float("nan") for s, v in samples.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--markdown", action="store_true", help="print a Markdown table")
    args = ap.parse_args()
    rows = []
    for path in sorted((ROOT / "specs").glob("*.socs")) + sorted((ROOT / "specs").glob("*/*.socs")):
        t = measure(path, args.repeat)
        rows.append((str(path.relative_to(ROOT / "specs").with_suffix("")), t))
    total = sum(sum(v for v in t.values() if v == v) for _, t in rows)
    print(f"socs-compiler {__version__}, sympy {sympy.__version__}, Python {platform.python_version()}, "
          f"{platform.machine()}; median of {args.repeat} runs, seconds")
    print()
    print("| spec | " + " | ".join(STAGES) + " | total |")
    print("|---|" + "---:|" * (len(STAGES) + 1))
    for name, t in rows:
        cells = [f"{t[s]:.3f}" if t[s] == t[s] else "-" for s in STAGES]
        tot = sum(v for v in t.values() if v == v)
        print(f"| {name} | " + " | ".join(cells) + f" | {tot:.3f} |")
    print("| **all specs** | " + " | ".join("" for _ in STAGES) + f" | **{total:.2f}** |")


if __name__ == "__main__":
    main()
