"""Drift-free constraints (issue 18, item 2): NAME_invariants_jac (dr/dy) and NAME_project
(the nearest state on r = 0) in C, numpy and the extension, and ``simulate(project=True)``
/ ``socs simulate --project``, which project the state at every output point."""

from __future__ import annotations

import os

import numpy as np
import pytest

import socs_compiler
from socs_compiler.cli import main
from socs_compiler.runtime.build import c_compiler

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PENDULUM = os.path.join(ROOT, "specs", "pendulum_cartesian.socs")
WAGON = os.path.join(ROOT, "specs", "wagon_isolated.socs")
# shipped specs with invariants: holonomic, nonholonomic, a loop in multiplier form
SPECS = ["pendulum_cartesian", "knife_edge", "multibody/four_bar"]

needs_cc = pytest.mark.skipif(c_compiler() is None, reason="no C compiler")
# the specs are compiled once per session (conftest.shared_compile_cache)
pytestmark = [pytest.mark.usefixtures("shared_compile_cache"),
              pytest.mark.xdist_group("projection")]        # the module fixtures set up once


@pytest.fixture(scope="module")
def models():
    """name -> (C, C through ctypes, numpy) of each spec; the first is the Python
    extension for the pendulum only (building it costs seconds), ctypes for the others."""
    out = {}
    for name in SPECS:
        spec = socs_compiler.load(os.path.join(ROOT, "specs", name + ".socs"))
        cty = spec.compile("c", extension=False)
        ext = spec.compile("c") if name == "pendulum_cartesian" else cty
        out[name] = (ext, cty, spec.compile("numpy"))
    return out


def perturbed(m, scale=1e-3, seed=0):
    """A state off the manifold near the model's initial state."""
    rng = np.random.default_rng(seed)
    return m.initial_state + scale * rng.standard_normal(m.ny)


@needs_cc
@pytest.mark.parametrize("name", SPECS)
def test_invariants_jac_matches_finite_differences(models, name):
    ext, cty, npy = models[name]
    assert ext.ninv > 0
    y, t = perturbed(ext), 0.3
    p = ext.parameter_defaults * 1.01
    h = 1e-6
    fd = np.column_stack([(ext.invariants(t, y + h * e, p) - ext.invariants(t, y - h * e, p))
                          / (2 * h) for e in np.eye(ext.ny)])
    scale = max(1.0, np.abs(fd).max())
    for m in (ext, cty, npy):
        J = m.invariants_jac(t, y, p)
        assert J.shape == (m.ninv, m.ny)
        np.testing.assert_allclose(J, fd, rtol=0, atol=1e-7 * scale)
    np.testing.assert_allclose(ext.invariants_jac(t, y, p), npy.invariants_jac(t, y, p),
                               rtol=1e-13, atol=1e-13 * scale)
    assert ext.invariants_jac(t, y, p).tobytes() == cty.invariants_jac(t, y, p).tobytes()
    # a batch: states as columns, the last axis
    ys = np.column_stack([y, perturbed(ext, seed=1)])
    for m in (ext, npy):
        Jb = m.invariants_jac(t, ys, p)
        assert Jb.shape == (m.ninv, m.ny, 2)
        np.testing.assert_allclose(Jb[:, :, 1], m.invariants_jac(t, ys[:, 1], p), rtol=1e-15)


@needs_cc
@pytest.mark.parametrize("name", SPECS)
def test_project_lands_on_the_manifold_at_the_nearest_state(models, name):
    ext, cty, npy = models[name]
    y, t = perturbed(ext, 1e-2), 0.3
    assert np.abs(ext.invariants(t, y)).max() > 1e-5
    yc = ext.project(t, y)
    assert np.abs(ext.invariants(t, yc)).max() < 1e-12
    # nearest: y_out - y is normal to the manifold, in the row space of dr/dy at y_out
    J = ext.invariants_jac(t, yc)
    d = yc - y
    lam = np.linalg.lstsq(J.T, d, rcond=None)[0]
    assert np.linalg.norm(d - J.T @ lam) <= 1e-10 * np.linalg.norm(d)
    yn = npy.project(t, y)
    assert np.abs(npy.invariants(t, yn)).max() < 1e-12
    np.testing.assert_allclose(yc, yn, rtol=0, atol=1e-12 * max(1.0, np.abs(y).max()))
    assert cty.project(t, y).tobytes() == yc.tobytes()
    # a state already on the manifold stays where it is
    for m in (ext, npy):
        assert np.abs(m.project(t, yc) - yc).max() < 1e-15 * max(1.0, np.abs(yc).max())
        y0 = m.initial_state
        assert np.abs(m.project(0.0, y0) - y0).max() < 1e-14
    # batches: column by column
    ys = np.column_stack([y, yc])
    for m in (ext, npy):
        out = m.project(t, ys)
        assert out.shape == (m.ny, 2)
        np.testing.assert_allclose(out[:, 0], m.project(t, y), rtol=0, atol=1e-15)


@needs_cc
def test_project_statuses(models):
    """dr/dy of rank 0 (the pendulum at rest at the pivot): ERR_SINGULAR, NaN output;
    a NaN state: the status of invariants; without invariants project copies y."""
    for m in models["pendulum_cartesian"]:
        codes = m.meta["status_codes"]
        out, s = m.project(0.0, np.zeros(m.ny), with_status=True)
        assert s == codes["ERR_SINGULAR"] and np.all(np.isnan(out)), m
        with pytest.raises(socs_compiler.ModelError, match="ERR_SINGULAR"):
            m.project(0.0, np.zeros(m.ny))
        bad = m.initial_state.copy()
        bad[0] = np.nan
        assert m.project(0.0, bad, with_status=True)[1] == m.invariants(0.0, bad,
                                                                        with_status=True)[1] != 0
    # far from the manifold (a four-bar's links moved by ~3 lengths) the undamped
    # iteration need not converge: ERR_PROJECT, from C and numpy alike
    _, cty, npy = models["multibody/four_bar"]
    far = cty.initial_state + 3.0 * np.random.default_rng(0).standard_normal(cty.ny)
    for m in (cty, npy):
        out, s = m.project(0.0, far, with_status=True)
        assert s == m.meta["status_codes"]["ERR_PROJECT"] and np.all(np.isnan(out)), m
    spec = socs_compiler.load(WAGON)
    for m in (spec.compile("c", extension=False), spec.compile("numpy")):
        assert m.ninv == 0
        y = m.initial_state * 1.1
        assert m.project(0.0, y).tobytes() == y.tobytes()
        assert m.invariants_jac(0.0, y).shape == (0, m.ny)
    # simulate(project=True): nothing to project, the usual run
    r = m.simulate(1.0, project=True, points=3)
    assert r.stats["projection"] is None
    assert r.y.tobytes() == m.simulate(1.0, points=3).y.tobytes()


@needs_cc
def test_simulate_with_projection_keeps_the_residual_at_rounding(models):
    m = models["pendulum_cartesian"][0]
    opts = {"method": "LSODA", "points": 41}
    free = m.simulate(20.0, **opts)
    proj = m.simulate(20.0, project=True, **opts)
    drift = free.summary().max_invariant_drift[1]
    kept = proj.summary().max_invariant_drift[1]
    assert drift > 1e-8 and kept < 1e-10, (drift, kept)
    st = proj.stats["projection"]
    assert st["points"] == 40 and st["max_residual"] > 1e-10 and st["max_correction"] > 0
    assert free.stats["projection"] is None
    # the motion is the same to the integration error
    np.testing.assert_allclose(proj["x"], free["x"], atol=1e-4)
    assert "projected onto the invariants at 40 output points" in proj.summary_text()
    # Radau too, and the numpy backend
    npy = models["pendulum_cartesian"][2]
    r = npy.simulate(2.0, project=True, method="Radau", points=5)
    assert r.summary().max_invariant_drift[1] < 1e-12 and r.stats["projection"]["points"] == 4
    with pytest.raises(socs_compiler.SimulationError, match="sensitivities"):
        m.simulate(1.0, project=True, sensitivities=["g"])


def test_cli_project(capsys):
    assert main(["simulate", PENDULUM, "--t-end", "5", "--points", "11", "--method", "LSODA",
                 "--project"]) == 0
    out = capsys.readouterr().out
    assert "projected onto the invariants at 10 output points" in out
    drift = float(out.split("invariant drift: largest max|")[1].split("= ")[1].split()[0])
    assert drift < 1e-12
    # no invariants: nothing to project, a note, the same run
    assert main(["simulate", WAGON, "--t-end", "1", "--points", "3", "--project",
                 "--backend", "numpy"]) == 0
    cap = capsys.readouterr()
    assert "note: wagon_isolated has no invariants" in cap.err and "Traceback" not in cap.err
    assert "invariant drift: no invariants" in cap.out
    assert main(["simulate", PENDULUM, "--t-end", "1", "--project", "--sensitivities", "g"]) == 2
    err = capsys.readouterr().err
    assert "--project cannot be combined with --sensitivities" in err and "Traceback" not in err
