"""Per-stage compile times of every spec in specs/ (issue: analysing all of specs/ takes seconds).

    python benchmarks/stage_times.py [--repeat 3] [--markdown]
    python benchmarks/stage_times.py --compare REV [--repeat 5]

Each figure is the median over --repeat runs of the driver in this process;
sympy's caches are cleared before every run so that the runs are comparable.

``--compare REV`` measures the working tree against the commit REV (checked out
in a temporary git worktree) side by side: for every spec of specs/ present in
both, every stage up to emit, one fresh process per tree and repetition, the two
trees alternating (old, new, old, new, ...) so that a change of the machine's
load falls on both, each stage timed by its process's CPU time (``--wall``: wall
time); it prints the medians, their ratio new/old, and flags a stage slower by
more than 10 % (issue 16) when it takes at least 10 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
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


# one repetition in a fresh process, for the tree on PYTHONPATH: {spec: {stage: seconds}}
_WORKER = """
import json, sys, time, sympy
import socs_compiler.driver as driver
from socs_compiler.driver import run
if sys.argv.pop(1) == "cpu":    # the stages' own timer reads this process's CPU time
    driver.time = type(sys)("cpu_clock")
    driver.time.perf_counter = time.process_time
out = {}
run(sys.argv[1], until="emit")      # warm-up: lazy imports, templates (not timed)
for spec in sys.argv[1:]:
    sympy.core.cache.clear_cache()
    out[spec] = dict(run(spec, until="emit").timings)
print(json.dumps(out))
"""
SLOWER = 1.10            # a stage this much slower is flagged
FLAG_MIN = 0.010         # ... when it takes at least this long (s)


def _specs(root: Path) -> list[str]:
    paths = sorted(root.glob("specs/*.socs")) + sorted(root.glob("specs/*/*.socs"))
    return [str(p.relative_to(root)) for p in paths]


def _repetition(tree: Path, specs: list[str], clock: str) -> dict[str, dict[str, float]]:
    env = dict(os.environ, PYTHONPATH=str(tree), SOCS_CACHE_DIR=tempfile.mkdtemp())
    done = subprocess.run([sys.executable, "-c", _WORKER, clock, *specs], cwd=tree, env=env,
                          capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def compare(rev: str, repeat: int, clock: str = "cpu") -> None:
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "old"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(old), rev], cwd=ROOT,
                       check=True)
        try:
            specs = [s for s in _specs(ROOT) if s in set(_specs(old))]
            samples = {"old": [], "new": []}
            for _ in range(repeat):
                samples["old"].append(_repetition(old, specs, clock))
                samples["new"].append(_repetition(ROOT, specs, clock))
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(old)], cwd=ROOT, check=True)
    stages = [s for s in ("read", "parse", "families", "model", "legendre", "variational",
                          "structure", "reduction", "thermodynamics", "emit")
              if any(s in t for t in samples["new"][0].values())]
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                          text=True).stdout.strip()
    print(f"socs-compiler {__version__}, sympy {sympy.__version__}, Python "
          f"{platform.python_version()}, {platform.machine()}; {rev} (old) against the working "
          f"tree at {head} (new); median of {repeat} alternating fresh processes each; "
          f"{'CPU' if clock == 'cpu' else 'wall'} seconds, new/old")
    print()
    print("| spec | " + " | ".join(stages) + " | total |")
    print("|---|" + "---:|" * (len(stages) + 1))
    flagged = []
    for spec in specs:
        cells, tot = [], {"old": 0.0, "new": 0.0}
        for st in stages:
            med = {}
            for tree in ("old", "new"):
                v = [r[spec].get(st) for r in samples[tree] if r[spec].get(st) is not None]
                med[tree] = statistics.median(v) if v else None
                tot[tree] += med[tree] or 0.0
            if med["old"] is None or med["new"] is None:
                cells.append("-")
                continue
            ratio = med["new"] / med["old"] if med["old"] > 0 else float("inf")
            flag = ratio > SLOWER and med["new"] >= FLAG_MIN
            if flag:
                flagged.append(f"{spec} {st}")
            cells.append(f"{med['old']:.3f} → {med['new']:.3f} ({ratio:.2f}){' **!**' if flag else ''}")
        name = spec.removeprefix("specs/").removesuffix(".socs")
        print(f"| {name} | " + " | ".join(cells)
              + f" | {tot['old']:.2f} → {tot['new']:.2f} ({tot['new'] / tot['old']:.2f}) |")
    print()
    print("slower by more than 10 % (stages of at least 10 ms): "
          + (", ".join(flagged) if flagged else "none"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--markdown", action="store_true", help="print a Markdown table")
    ap.add_argument("--compare", metavar="REV", help="against commit REV, side by side")
    ap.add_argument("--wall", action="store_true",
                    help="with --compare: wall time (default: each process's CPU time, which "
                         "another load on the machine disturbs less)")
    args = ap.parse_args()
    if args.compare:
        compare(args.compare, args.repeat, "wall" if args.wall else "cpu")
        return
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
