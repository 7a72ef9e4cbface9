"""Loops over cells against unrolled code, in one run: emit, C size, gcc, rhs and Jacobian.

    python benchmarks/cell_loops.py [N ...] [--repeat K] [--json FILE]

For each chain size N (benchmarks/chain.py) the symbolic stages run once; then
the emit stage runs twice (sympy's cache cleared before each), with `roll_cells=True` (the default: runs of repeated
cells become loops, socs_compiler/codegen/cell_loops.py) and `roll_cells=False`
(one straight-line body per cell); both C files are compiled with gcc -O2 and a
small C driver times NAME_rhs and NAME_jac_sparse on perturbed states (median of
K rounds, the two variants interleaved round by round so that the machine's load
hits both alike).  Prints one table; the ratios are unrolled / rolled.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import chain  # noqa: E402

DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
#include "@N@.h"
static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}
int main(int argc, char **argv)
{
    static const double y0[] = @N@_INITIAL_STATE, p[] = @N@_PARAMETER_DEFAULTS;
    static double y[@N@_NY], f[@N@_NY], v[@N@_JAC_NNZ > 0 ? @N@_JAC_NNZ : 1];
    int i, k, K = argc > 1 ? atoi(argv[1]) : 1000;
    double s = 0.0, t0;
    for (i = 0; i < @N@_NY; ++i)
        y[i] = y0[i];
    t0 = now();
    for (k = 0; k < K; ++k) {
        y[1] = 1e-9 * k;                     /* a new state each call */
        if (@N@_rhs(0.0, y, p, f) != 0)
            return 2;
        s += f[k % @N@_NY];
    }
    printf("rhs %.6g\n", (now() - t0) / K * 1e9);
    t0 = now();
    for (k = 0; k < K; ++k) {
        y[1] = 1e-9 * k;
        if (@N@_jac_sparse(0.0, y, p, v) != 0)
            return 2;
        s += v[k % (@N@_JAC_NNZ > 0 ? @N@_JAC_NNZ : 1)];
    }
    printf("jac_sparse %.6g\n", (now() - t0) / K * 1e9);
    return s == 12345.678;
}
"""


def measure(n: int, repeat: int) -> dict:
    from socs_compiler.diagnostics import Source
    from socs_compiler.driver import run
    from socs_compiler.codegen.emit import emit
    from socs_compiler.runtime.output import write_model
    from sympy.core.cache import clear_cache

    name = f"chain_{n}"
    comp = run(Source(f"{name}.socs", chain.chain_spec(n)))
    assert comp.reduction is not None
    out: dict = {"n": n}
    exes = {}
    with tempfile.TemporaryDirectory() as tmp:
        for roll in (True, False):
            key = "rolled" if roll else "unrolled"
            clear_cache()            # neither emit profits from the other's derivatives
            t0 = time.perf_counter()
            gen = emit(comp.reduction, comp.source.text, roll_cells=roll)
            out[f"emit_{key}"] = time.perf_counter() - t0
            (folder,) = write_model(gen, Path(tmp) / key)
            c = folder / f"{name}.c"
            out[f"kb_{key}"] = c.stat().st_size / 1024
            obj = folder / f"{name}.o"
            t0 = time.perf_counter()
            subprocess.run(["gcc", "-std=c99", "-O2", "-c", "-o", str(obj), str(c)], check=True)
            out[f"gcc_{key}"] = time.perf_counter() - t0
            drv = folder / "driver.c"
            drv.write_text(DRIVER.replace("@N@", name).replace("#include <time.h>",
                                                               "#include <time.h>\n#include <stdlib.h>"))
            exe = folder / "driver"
            subprocess.run(["gcc", "-std=c99", "-O2", f"-I{folder}", "-o", str(exe), str(drv),
                            str(obj), "-lm"], check=True)
            exes[key] = exe
        calls = max(20, int(2e5 / n))
        times: dict = {k: {"rhs": [], "jac_sparse": []} for k in exes}
        for _ in range(repeat):
            for key, exe in exes.items():
                res = subprocess.run([str(exe), str(calls)], capture_output=True, text=True,
                                     check=True).stdout.split()
                for label, value in zip(res[::2], res[1::2]):
                    times[key][label].append(float(value))
        for key in exes:
            for fn in ("rhs", "jac_sparse"):
                out[f"{fn}_ns_{key}"] = statistics.median(times[key][fn])
    return out


def table(rows: list[dict]) -> str:
    head = ("| N | emit rolled (s) | emit unrolled (s) | C rolled (KB) | C unrolled (KB) | "
            "gcc rolled (s) | gcc unrolled (s) | gcc ratio | rhs rolled (ns) | "
            "rhs unrolled (ns) | jac_sparse rolled (ns) | jac_sparse unrolled (ns) |")
    lines = [head, "|" + "---:|" * 12]
    for r in rows:
        lines.append(
            f"| {r['n']} | {r['emit_rolled']:.2f} | {r['emit_unrolled']:.2f} | "
            f"{r['kb_rolled']:.0f} | {r['kb_unrolled']:.0f} | {r['gcc_rolled']:.2f} | "
            f"{r['gcc_unrolled']:.2f} | {r['gcc_unrolled'] / r['gcc_rolled']:.1f} | "
            f"{r['rhs_ns_rolled']:.0f} | {r['rhs_ns_unrolled']:.0f} | "
            f"{r['jac_sparse_ns_rolled']:.0f} | {r['jac_sparse_ns_unrolled']:.0f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n", nargs="*", type=int, default=[20, 100])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args(argv)
    rows = []
    for n in args.n:
        print(f"N={n} ...", file=sys.stderr, flush=True)
        rows.append(measure(n, args.repeat))
    print(table(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    sys.exit(main())
