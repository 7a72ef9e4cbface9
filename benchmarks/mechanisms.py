"""Compile times of the multibody benchmarks of specs/multibody/ (issue 16).

    python benchmarks/mechanisms.py [--markdown]

For each spec: the per-stage times of the driver (one run in this process,
sympy's caches cleared first), and the wall time of ``socs compile --no-cache
SPEC -o DIR`` in a fresh process (what a user waits for, Python's start and
imports included).  Run it on an idle machine: the figures are seconds.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import sympy

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from socs_compiler import __version__  # noqa: E402
from socs_compiler.driver import run  # noqa: E402

SPECS = ("double_pendulum", "four_bar", "slider_crank", "car_axis", "andrews_squeezer")
STAGES = ("model", "legendre", "variational", "structure", "reduction", "thermodynamics", "emit")


def stage_times(path: Path) -> dict[str, float]:
    sympy.core.cache.clear_cache()
    comp = run(str(path), until="emit")
    if not comp.ok:
        raise SystemExit(f"{path}: does not compile")
    return dict(comp.timings)


def end_to_end(path: Path) -> float:
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "socs_compiler.cli", "compile", "--no-cache", "-q",
                        str(path), "-o", out], check=True, cwd=ROOT)
        return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.parse_args()
    print(f"socs-compiler {__version__}, sympy {sympy.__version__}, Python "
          f"{platform.python_version()}, {platform.machine()}; seconds")
    print()
    print("| spec | " + " | ".join(STAGES) + " | stages | `socs compile` |")
    print("|---|" + "---:|" * (len(STAGES) + 2))
    for name in SPECS:
        path = ROOT / "specs" / "multibody" / f"{name}.socs"
        t = stage_times(path)
        total = sum(t.values())
        wall = end_to_end(path)
        print(f"| {name} | " + " | ".join(f"{t.get(s, 0.0):.2f}" for s in STAGES)
              + f" | {total:.2f} | {wall:.2f} |")


if __name__ == "__main__":
    main()
