"""Runs per second of a parameter sweep (issue 19): `CompiledModel.sweep` on a local Dask
cluster of W = 1 and 2 worker processes against a plain Python loop over `m.simulate` in one
process and a `multiprocessing.Pool` of 2 processes.

    .venv/bin/python benchmarks/sweep.py [--runs 10000] [--t-end 1] [--batch 64]
                                         [--workers 1,2] [--json FILE]

The runs are specs/piston_dissipative.socs with kappa ~ uniform(0.05, 0.5) and
mu ~ uniform(0.1, 0.8) (seed 0), each integrated to --t-end with the defaults of
simulate (Radau, 501 output points).  The sweep's time includes starting the cluster and
writing the Zarr store (one chunk per batch); "start" is the cluster's start alone.
The overhead per run is W * sweep time / runs - loop time / runs: what a run costs more
on the cluster than in the loop, per worker.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
SPEC = str(REPO / "specs" / "piston_dissipative.socs")

_MODEL = None


def _model():
    global _MODEL
    if _MODEL is None:
        import socs_compiler
        _MODEL = socs_compiler.load(SPEC).compile("c")
    return _MODEL


def _one(args):
    t_end, kappa, mu = args
    r = _model().simulate(t_end, params={"kappa": kappa, "mu": mu})
    return r.q[:, -1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=10_000)
    ap.add_argument("--t-end", type=float, default=1.0)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--json", default=None, help="write the figures to this file")
    a = ap.parse_args(argv)
    from distributed import Client, LocalCluster

    from socs_compiler.runtime.sweep_points import sweep_points
    model = _model()
    dist = {"kappa": "uniform(0.05,0.5)", "mu": "uniform(0.1,0.8)"}
    pts = sweep_points(samples=a.runs, dist=dist, seed=0)
    model.simulate(a.t_end)                                  # warm up (imports)
    results = {"runs": a.runs, "t_end": a.t_end, "batch": a.batch, "cores": os.cpu_count()}

    t = time.perf_counter()
    for k in range(pts.runs):
        model.simulate(a.t_end, params=pts.params(k))
    loop = time.perf_counter() - t
    results["loop"] = {"seconds": loop, "runs_per_s": a.runs / loop}
    print(f"loop over m.simulate: {loop:.1f} s, {a.runs / loop:.1f} runs/s", flush=True)

    ctx = multiprocessing.get_context("spawn")
    t = time.perf_counter()
    with ctx.Pool(2) as pool:
        pool.map(_one, [(a.t_end, *pts.values[k]) for k in range(pts.runs)],
                 chunksize=a.batch)
    pool_s = time.perf_counter() - t
    results["pool2"] = {"seconds": pool_s, "runs_per_s": a.runs / pool_s,
                        "vs_loop": loop / pool_s}
    print(f"multiprocessing.Pool(2): {pool_s:.1f} s, {a.runs / pool_s:.1f} runs/s, "
          f"{loop / pool_s:.2f}x the loop", flush=True)

    for w in [int(x) for x in a.workers.split(",")]:
        tmp = tempfile.mkdtemp(prefix="socs-sweep-bench-")
        try:
            t = time.perf_counter()
            with LocalCluster(n_workers=w, threads_per_worker=1, processes=True,
                              dashboard_address=None, silence_logs=logging.ERROR) as cl, \
                    Client(cl) as c:
                start = time.perf_counter() - t
                ds = model.sweep(a.t_end, samples=a.runs, dist=dist, seed=0, client=c,
                                 batch=a.batch, out=os.path.join(tmp, "s.zarr"))
                ok = int((ds["status"].values == "ok").sum())
            total = time.perf_counter() - t
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        over = (w * total - loop) / a.runs
        results[f"dask{w}"] = {"seconds": total, "start": start, "runs_per_s": a.runs / total,
                               "vs_loop": loop / total, "overhead_per_run_ms": 1e3 * over,
                               "ok": ok}
        print(f"sweep, LocalCluster({w}): {total:.1f} s (start {start:.1f} s), "
              f"{a.runs / total:.1f} runs/s, {loop / total:.2f}x the loop, overhead "
              f"{1e3 * over:.1f} ms per run, {ok} ok", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
