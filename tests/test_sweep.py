"""socs sweep / CompiledModel.sweep (issue 19): Dask clusters, the Zarr store, resume, failures.

Every sweep here is of specs/piston_dissipative.socs over a few runs with a short end
time, and each row is compared with ``m.simulate`` for the same parameters (the same
generated C, so the final state is equal exactly).  The clusters are real: a
LocalCluster of 2 worker processes (one started by the engine, one shared by the
module's tests), and a ``dask scheduler`` + ``dask worker`` pair started as
subprocesses on 127.0.0.1.  Everything is written under tmp_path.
"""

from __future__ import annotations

import importlib.util
import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest
from conftest import REPO

# found, not imported: every xdist worker imports this module to collect it, and
# importing distributed and xarray took 1.3 s there (the tests import them)
if any(importlib.util.find_spec(m) is None for m in ("distributed", "xarray", "zarr")):
    pytest.skip("the sweep needs distributed, xarray and zarr", allow_module_level=True)

import socs_compiler  # noqa: E402
from socs_compiler.cli import main  # noqa: E402
from socs_compiler.runtime.sweep import partial_path  # noqa: E402
from socs_compiler.runtime.sweep_points import SweepError, parse_grid, sweep_points  # noqa: E402

SPEC = str(REPO / "specs" / "piston_dissipative.socs")
T_END = 2.0
GRID = {"kappa": [0.1, 0.4], "mu": [0.2, 0.5, 0.8]}          # 2 x 3 runs

pytestmark = pytest.mark.xdist_group("sweep")


@pytest.fixture(scope="module", autouse=True)
def _dask_scratch(tmp_path_factory):
    """The workers' scratch folders (dask-scratch-space) and the temporary stores of
    sweeps without ``out`` go under pytest's temporary folder."""
    import tempfile

    import dask
    tmp = tmp_path_factory.mktemp("dask")
    old = tempfile.tempdir, os.environ.get("DASK_TEMPORARY_DIRECTORY")
    tempfile.tempdir = str(tmp)
    os.environ["DASK_TEMPORARY_DIRECTORY"] = str(tmp)      # subprocesses, spawned workers
    with dask.config.set({"temporary-directory": str(tmp)}):
        yield
    tempfile.tempdir = old[0]
    if old[1] is None:
        os.environ.pop("DASK_TEMPORARY_DIRECTORY", None)
    else:
        os.environ["DASK_TEMPORARY_DIRECTORY"] = old[1]


@pytest.fixture(scope="module", autouse=True)
def _compile_cache():
    """The compile cache on (in the session's temporary cache folder): the CLI tests load the
    same spec many times; the sweep, not the compiler, is under test here."""
    old = os.environ.get("SOCS_COMPILE_CACHE")
    os.environ["SOCS_COMPILE_CACHE"] = "1"
    yield
    os.environ["SOCS_COMPILE_CACHE"] = old if old is not None else "0"


@pytest.fixture(scope="module")
def model():
    return socs_compiler.load(SPEC).compile("c")


@pytest.fixture(scope="module")
def client():
    """A LocalCluster of 2 worker processes shared by the module's tests."""
    import logging

    from distributed import Client, LocalCluster
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


# Dask's workers run with OMP_NUM_THREADS=OPENBLAS_NUM_THREADS=1 (its nanny's
# pre-spawn-environ), this process with a thread per core: OpenBLAS's LU of the Newton
# matrix then rounds differently in the last bits, so the rows agree to 1e-12, not exactly
RTOL = 1e-12


def close(a, b, rtol=RTOL):
    np.testing.assert_allclose(a, b, rtol=rtol, atol=0)


def assert_rows_match(ds, model, swept=("kappa", "mu"), **options):
    """Every row of ``ds`` is m.simulate of its parameters (final state to 1e-12)."""
    assert ds.sizes["run"] > 0
    for k in range(ds.sizes["run"]):
        params = {p: float(ds[p].values[k]) for p in swept}
        r = model.simulate(T_END, params=params, **options)
        assert ds["status"].values[k] == "ok", ds["status"].values[k]
        assert ds["done"].values[k] == 1
        close(ds["final_state"].values[k], np.concatenate([r.q[:, -1], r.qd[:, -1]]))
        close(ds["final_output"].values[k], r.out[:, -1])
        assert abs(ds["energy_error"].values[k] - r.summary().energy_error) < 1e-10


def _same(a, b):
    """Two sweep Datasets equal but for the run times."""
    a, b = a.drop_vars("seconds").load(), b.drop_vars("seconds").load()
    assert a.equals(b)


# --------------------------------------------------------------------------
# points
# --------------------------------------------------------------------------
def test_grid_and_sample_texts():
    assert parse_grid("kappa=0.05:0.5:10")[1].tolist() == np.linspace(0.05, 0.5, 10).tolist()
    assert parse_grid("mu = 0.1, 3/2")[1].tolist() == [0.1, 1.5]
    pts = sweep_points({"a": [1, 2], "b": [3, 4, 5]})
    assert pts.runs == 6 and pts.values[:3].tolist() == [[1, 3], [1, 4], [1, 5]]
    s1 = sweep_points(samples=5, dist={"k": "uniform(0.05,0.5)", "m": "loguniform(1,10)"}, seed=3)
    s2 = sweep_points(samples=5, dist={"k": "uniform(0.05,0.5)", "m": "loguniform(1,10)"}, seed=3)
    assert np.array_equal(s1.values, s2.values) and s1.values.shape == (5, 2)
    assert np.all((s1.values[:, 0] >= 0.05) & (s1.values[:, 0] < 0.5))
    both = sweep_points({"a": [1, 2]}, samples=3, dist={"k": "normal(0,1)"}, seed=1)
    assert both.runs == 6
    for bad in ("kappa=1:2", "kappa=1:2:x", "kappa=", "kappa=1,,2", "kappa=__import__('os')",
                "kappa=1:2:0", "kappa=inf,1"):
        with pytest.raises(SweepError):
            parse_grid(bad)
    for bad in ({"k": "uniform(1)"}, {"k": "gamma(1,2)"}, {"k": "normal(0,-1)"},
                {"k": "loguniform(0,1)"}, {"k": "uniform(2,1)"}, {"k": "exec('x')"}):
        with pytest.raises(SweepError):
            sweep_points(samples=2, dist=bad)
    with pytest.raises(SweepError, match="--sample"):
        sweep_points(dist={"k": "uniform(0,1)"})


# --------------------------------------------------------------------------
# clusters
# --------------------------------------------------------------------------
def test_local_cluster_rows_equal_simulate(model, tmp_path):
    """The default engine: a LocalCluster of 2 processes started by the sweep itself."""
    out = tmp_path / "local.zarr"
    ds = model.sweep(T_END, grid=GRID, outputs=["energy", "T"], out=out, batch=2, workers=2)
    assert out.is_dir() and not partial_path(out).exists()
    assert ds.sizes == {"run": 6, "state": 18, "output": 7, "time": 501}
    assert_rows_match(ds, model)
    r = model.simulate(T_END, params={"kappa": 0.4, "mu": 0.8})
    close(ds["T"].values[5], r["T"])
    np.testing.assert_array_equal(ds["time"].values, r.t)
    definition = json.loads(ds.attrs["socs_sweep"])
    assert definition["grid"] == GRID and definition["batch"] == 2
    assert ds["final_state"].encoding["chunks"] == (2, 18)      # one chunk per batch


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_scheduler_and_worker_subprocesses(model, tmp_path):
    """`dask scheduler` + `dask worker` on 127.0.0.1, the sweep through --scheduler (CLI),
    with a heat map of the final temperature over kappa and mu."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    procs = []
    try:
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
             "--port", str(port), "--no-dashboard"], env=env, cwd=tmp_path,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
             "--nworkers", "1", "--no-dashboard", "--local-directory", str(tmp_path / "w")],
            env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client
        with Client(address, timeout="30s") as c:       # wait for the workers
            c.wait_for_workers(1, timeout=60)
        out, fig = tmp_path / "remote.zarr", tmp_path / "T.png"
        argv = ["sweep", SPEC, "--t-end", str(T_END), "--grid", "kappa=0.1,0.4",
                "--grid", "mu=0.2:0.8:3", "--out", str(out), "--batch", "4",
                "--scheduler", address, "--plot", str(fig), "--x", "kappa", "--y", "mu",
                "--z", "T", "-q"]
        assert main(argv) == 0
        assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        from socs_compiler.runtime.sweep import open_sweep
        ds = open_sweep(out).load()
        assert_rows_match(ds, model)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


# --------------------------------------------------------------------------
# resume, lost workers, failed runs
# --------------------------------------------------------------------------
def test_resume_computes_only_the_missing_chunks(model, client, tmp_path):
    out = tmp_path / "resume.zarr"
    first, second = [], []
    with pytest.raises(KeyboardInterrupt):
        model.sweep(T_END, grid=GRID, out=out, batch=1, client=client,
                    _hooks={"stop_after": 2, "on_batch": first.append})
    assert len(first) == 2 and not out.exists() and partial_path(out).is_dir()
    from socs_compiler.runtime.sweep import open_sweep
    before = open_sweep(partial_path(out)).load()
    ds = model.sweep(T_END, grid=GRID, out=out, batch=1, client=client,
                     _hooks={"on_batch": second.append})
    assert sorted(first + second) == list(range(6)) and not set(first) & set(second)
    assert not partial_path(out).exists()
    # the batches on disk were kept as written (their run times too)
    for i in first:
        assert ds["seconds"].values[i] == before["seconds"].values[i]
    assert_rows_match(ds.load(), model)
    third = []
    again = model.sweep(T_END, grid=GRID, out=out, batch=1, client=client,
                        _hooks={"on_batch": third.append})
    assert third == []                                   # complete: nothing recomputed
    _same(again, ds)
    with pytest.raises(SweepError, match="another sweep.*grid"):
        model.sweep(T_END, grid={"kappa": [0.1]}, out=out, client=client)
    assert main(["sweep", SPEC, "--t-end", str(T_END), "--grid", "kappa=0.3", "--out",
                 str(out)]) == 1
    replaced = model.sweep(T_END, grid={"kappa": [0.1]}, out=out, client=client, overwrite=True)
    assert replaced.sizes["run"] == 1


def test_failed_run_is_a_row(model, client):
    """A mass outside its declared domain (m > 0): that row has its error, the others run."""
    ds = model.sweep(T_END, grid={"m": [-1.0, 1.0]}, client=client)      # no out: in memory
    status = ds["status"].values
    assert "outside its declared domain" in status[0] and status[1] == "ok"
    assert np.all(np.isnan(ds["final_state"].values[0]))
    r = model.simulate(T_END, params={"m": 1.0})
    close(ds["final_state"].values[1], np.concatenate([r.q[:, -1], r.qd[:, -1]]))


def test_killed_worker_loses_no_rows(model, client, tmp_path):
    """The first batch to start kills its own worker process (once, through a marker file);
    the nanny starts a new worker, Dask runs the batch again: every row is there."""
    marker = tmp_path / "killed"
    ds = model.sweep(T_END, grid=GRID, out=tmp_path / "k.zarr", batch=2, client=client,
                     _hooks={"kill_once": str(marker)})
    assert marker.exists()
    assert_rows_match(ds.load(), model)
    client.wait_for_workers(2, timeout=60)


# --------------------------------------------------------------------------
# the command line
# --------------------------------------------------------------------------
def _cli_error(argv, capsys, tmp_path, *needles):
    out = tmp_path / "bad.zarr"
    assert main(["sweep", SPEC, "--t-end", "1", "--out", str(out), *argv]) == 1
    err = capsys.readouterr().err
    assert "error:" in err and "Traceback" not in err
    for n in needles:
        assert n in err, err
    assert not out.exists() and not partial_path(out).exists()


def test_cli_errors(capsys, tmp_path, monkeypatch):
    _cli_error(["--grid", "kappa=0.05:0.5"], capsys, tmp_path, "START:STOP:COUNT")
    _cli_error(["--grid", "kappa=a,b"], capsys, tmp_path, "not a number")
    _cli_error(["--grid", "kapa=0.1,0.2"], capsys, tmp_path, "did you mean 'kappa'")
    _cli_error(["--dist", "kappa=uniform(0,1)"], capsys, tmp_path, "--sample")
    _cli_error(["--sample", "3", "--dist", "kappa=beta(0,1)"], capsys, tmp_path, "uniform(a,b)")
    _cli_error(["--grid", "kappa=0.1", "--outputs", "enrgy"], capsys, tmp_path,
               "did you mean 'energy'")
    _cli_error(["--grid", "kappa=0.1", "--set", "kappa=1"], capsys, tmp_path, "swept and set")
    _cli_error(["--grid", "kappa=0.1", "--plot", str(tmp_path / "f.png"), "--x", "mu",
                "--z", "T"], capsys, tmp_path, "not a swept parameter")
    _cli_error(["--grid", "kappa=0.1", "--batch", "0"], capsys, tmp_path, "--batch")
    monkeypatch.setitem(sys.modules, "zarr", None)          # import zarr fails
    _cli_error(["--grid", "kappa=0.1"], capsys, tmp_path,
               "socs sweep needs dask, distributed, xarray and zarr: "
               "pip install 'socs-compiler[sweep]'")


def test_cli_line_plot_through_a_scheduler(client, tmp_path, capsys):
    out, fig = tmp_path / "line.zarr", tmp_path / "line.png"
    argv = ["sweep", SPEC, "--t-end", str(T_END), "--grid", "kappa=0.05:0.5:4", "--grid",
            "mu=0.2,0.8", "--out", str(out), "--scheduler", client.scheduler.address,
            "--plot", str(fig), "--x", "kappa", "--z", "entropy", "--outputs", "entropy"]
    assert main(argv) == 0, capsys.readouterr().err
    text = capsys.readouterr().out
    assert "8 runs (8 ok, 0 failed)" in text and f"wrote {fig}" in text
    assert fig.read_bytes()[:4] == b"\x89PNG"


def test_cli_samples(client, tmp_path, capsys):
    """--sample/--dist/--seed: the runs are the seeded draws; a rerun resumes (computes
    nothing), another seed is another sweep."""
    out = tmp_path / "samples.zarr"
    argv = ["sweep", SPEC, "--t-end", "0.5", "--sample", "3", "--dist", "kappa=uniform(0.05,0.5)",
            "--dist", "mu=loguniform(0.1,1)", "--seed", "7", "--out", str(out), "--scheduler",
            client.scheduler.address, "--batch", "2"]
    assert main(argv) == 0
    assert "3 runs (3 ok, 0 failed), 2 batches computed now" in capsys.readouterr().out
    from socs_compiler.runtime.sweep import open_sweep
    ds = open_sweep(out).load()
    pts = sweep_points(samples=3, dist={"kappa": "uniform(0.05,0.5)", "mu": "loguniform(0.1,1)"},
                       seed=7)
    assert ds["kappa"].values.tolist() == pts.values[:, 0].tolist()
    assert ds["mu"].values.tolist() == pts.values[:, 1].tolist()
    assert main(argv) == 0
    assert "0 batches computed now" in capsys.readouterr().out
    assert main([*argv[:-4], "--seed", "8", *argv[-4:]]) == 1
    assert "differs in: points_sha256, seed" in capsys.readouterr().err
