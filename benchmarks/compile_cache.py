"""A compilation of the N-piston chain against a hit of the compile cache.

    python benchmarks/compile_cache.py [N ...] [--repeat 5]

For each N, in fresh processes with an empty cache folder of their own:
``socs compile`` of benchmarks/chain.py's spec once (a miss: the whole
pipeline, the entry written), then --repeat times again (hits); prints the
wall times (the miss, the median of the hits, their ratio) and checks that
every hit wrote the same files as the miss.
"""

from __future__ import annotations

import argparse
import filecmp
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from chain import chain_spec  # noqa: E402


def socs_compile(spec: Path, out: Path, env: dict) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "socs_compiler.cli", "compile", "-q", str(spec),
                    "-o", str(out)], check=True, env=env, cwd=ROOT)
    return time.perf_counter() - start


def same_files(a: Path, b: Path) -> bool:
    cmp = filecmp.dircmp(a, b)
    if cmp.left_only or cmp.right_only or cmp.diff_files or cmp.funny_files:
        return False
    return all(same_files(a / d, b / d) for d in cmp.common_dirs) and all(
        filecmp.cmp(a / f, b / f, shallow=False) for f in cmp.common_files)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sizes", nargs="*", type=int, default=[1, 100, 1000])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print("| N | compile (miss), s | from the cache (hit), s | miss / hit | same files |")
    print("|---:|---:|---:|---:|---|")
    for n in args.sizes:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            spec = tmp / f"chain_{n}.socs"
            spec.write_text(chain_spec(n), encoding="utf-8")
            env = dict(os.environ, SOCS_CACHE_DIR=str(tmp / "cache"), SOCS_COMPILE_CACHE="1")
            miss = socs_compile(spec, tmp / "miss", env)
            hits, same = [], True
            for k in range(args.repeat):
                hits.append(socs_compile(spec, tmp / f"hit{k}", env))
                same &= same_files(tmp / "miss", tmp / f"hit{k}")
            hit = statistics.median(hits)
            print(f"| {n} | {miss:.2f} | {hit:.2f} | {miss / hit:.0f} | {'yes' if same else 'NO'} |",
                  flush=True)


if __name__ == "__main__":
    main()
