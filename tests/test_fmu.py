"""FMI 2.0 Model Exchange export: socs compile --target fmu, checked with FMPy.

A spec of each kind of generated code (conftest.RUNTIME) is exported; each FMU passes
fmpy.validate_fmu, exports the 35 Model Exchange functions (nm -D: FMPy's
validator reads only the XML), records every coordinate and output, and
simulated by FMPy (fmi_type='ModelExchange', its CVode) matches
socs_compiler.simulate.
"""

from __future__ import annotations

import ctypes
import json
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from socs_compiler.runtime.build import c_compiler
from socs_compiler.cli import main
from socs_compiler.codegen.fmu import ME_FUNCTIONS, platform_folder

from conftest import RUNTIME, SPECS_DIR, LazySpecs

fmpy = pytest.importorskip("fmpy", reason="FMPy not installed")
from fmpy.validation import validate_fmu  # noqa: E402

pytestmark = [pytest.mark.skipif(c_compiler() is None, reason="no C compiler"),
              pytest.mark.usefixtures("shared_compile_cache"),
              # one worker builds the module's FMUs (the fixture fmus), not each worker
              pytest.mark.xdist_group("fmu")]


# a spec of each kind of generated code (conftest.RUNTIME; the FMI wrapper is one template):
# building every variant of the piston into an FMU took a minute of the suite (issue 22)
SPECS = LazySpecs(RUNTIME)
NAMES = RUNTIME


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    """Every FMU, built by the command line in one call."""
    out = tmp_path_factory.mktemp("fmus")
    code = main(["compile", "--target", "fmu", "-q", "-o", str(out),
                 *[str(SPECS_DIR / f"{n}.socs") for n in NAMES]])
    assert code == 0
    return {n: out / f"{n}.fmu" for n in NAMES}


def test_the_paper_systems_are_exported():
    assert {"piston_dissipative", "pendulum_cartesian", "wagon_bath"} <= set(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_fmu_is_valid(fmus, name):
    fmu = fmus[name]
    assert validate_fmu(str(fmu)) == []
    with zipfile.ZipFile(fmu) as zf:
        files = set(zf.namelist())
    assert {"modelDescription.xml", f"binaries/{platform_folder()}/{name}.so",
            f"sources/{name}.c", f"sources/{name}.h", "sources/socs_fmi2.c",
            "sources/socs_fmi2_model.h"} <= files
    # the FMI headers are the importer's (and FMPy's), never shipped
    assert not any(f.endswith(("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"))
                   for f in files)


@pytest.mark.parametrize("name", NAMES)
def test_every_coordinate_and_output_is_an_output_variable(fmus, name):
    md = fmpy.read_model_description(str(fmus[name]))
    meta = SPECS[name].meta
    by_name = {v.name: v for v in md.modelVariables}
    outputs = {v.name for v in md.modelVariables if v.causality == "output"}
    assert set(meta["names"]["coordinates"]) | set(meta["names"]["outputs"]) == outputs
    states = [d.variable.derivative.name for d in md.derivatives]
    assert states == meta["names"]["states"]
    assert [d.variable.name for d in md.derivatives] == [f"der({s})" for s in states]
    start = meta["initial_state"]
    for s, v in zip(states, start):
        assert float(by_name[s].start) == pytest.approx(v)
    for p in meta["parameters"]:
        v = by_name[p["name"]]
        assert v.causality == "parameter" and float(v.start) == pytest.approx(p["default"])
    assert md.modelExchange.modelIdentifier == name and md.coSimulation is None
    assert md.numberOfEventIndicators == 0


@pytest.mark.skipif(shutil.which("nm") is None, reason="no nm")
@pytest.mark.parametrize("name", NAMES)
def test_binary_exports_the_35_model_exchange_functions(fmus, name, tmp_path):
    with zipfile.ZipFile(fmus[name]) as zf:
        zf.extract(f"binaries/{platform_folder()}/{name}.so", tmp_path)
    lib = tmp_path / "binaries" / platform_folder() / f"{name}.so"
    out = subprocess.run(["nm", "-D", "--defined-only", str(lib)], capture_output=True,
                         text=True, check=True).stdout
    exported = {line.split()[-1] for line in out.splitlines() if " T " in line}
    assert set(ME_FUNCTIONS) <= exported, set(ME_FUNCTIONS) - exported
    # only the FMI functions: the model's own symbols stay hidden
    assert exported == set(ME_FUNCTIONS)


def _compare(name, fmu, t_end, params=None, rtol=1e-5):
    model = SPECS[name].compile()
    # LSODA: Radau's Python steps took 100 times as long for the same reference
    ref = model.simulate(t_end, points=21, params=params, rtol=1e-10, atol=1e-12, method="LSODA")
    res = fmpy.simulate_fmu(str(fmu), fmi_type="ModelExchange", stop_time=t_end,
                            output_interval=t_end / 20, relative_tolerance=1e-10,
                            start_values=params or {})
    md = fmpy.read_model_description(str(fmu))
    recorded = [v.name for v in md.modelVariables if v.causality == "output"]
    assert set(res.dtype.names) == {"time", *recorded}
    t = res["time"]
    np.testing.assert_allclose(t, ref.t, rtol=1e-12, atol=1e-12)
    worst = 0.0
    for col in recorded:
        want = ref[col]
        scale = max(1.0, float(np.max(np.abs(want))))
        worst = max(worst, float(np.max(np.abs(res[col] - want))) / scale)
    assert worst < rtol, f"{name}: FMPy and socs simulate differ by {worst:.2e} (relative)"
    return res, ref


@pytest.mark.parametrize("name", NAMES)
def test_fmpy_simulation_matches_socs_simulate(fmus, name):
    t_end = {"piston_dissipative": 20.0, "pendulum_cartesian": 5.0}.get(name, 5.0)
    _compare(name, fmus[name], t_end)


def test_parameters_are_start_values(fmus):
    res, ref = _compare("piston_dissipative", fmus["piston_dissipative"], 10.0,
                        params={"mu": 0.3, "kappa": 0.5})
    assert abs(res["x"][-1] - ref["x"][-1]) < 1e-4


# --------------------------------------------------------------------------
# the FMI functions one by one (FMPy's low-level API)
# --------------------------------------------------------------------------
@pytest.fixture
def instance(fmus, tmp_path):
    from fmpy.fmi2 import FMU2Model
    fmu = fmus["piston_dissipative"]
    md = fmpy.read_model_description(str(fmu))
    unzipped = fmpy.extract(str(fmu), unzipdir=str(tmp_path / "unzipped"))
    m = FMU2Model(guid=md.guid, unzipDirectory=unzipped,
                  modelIdentifier=md.modelExchange.modelIdentifier, instanceName="p")
    m.instantiate(loggingOn=True, callbacks=None)     # FMPy's logger prints the messages
    m.md = md
    m.vr = {v.name: v.valueReference for v in md.modelVariables}
    yield m
    m.freeInstance()


def _setup(m):
    m.setupExperiment(startTime=0.0)
    m.enterInitializationMode()
    m.exitInitializationMode()
    m.enterContinuousTimeMode()


def test_derivatives_and_directional_derivatives(instance):
    m = instance
    _setup(m)
    model = SPECS["piston_dissipative"].compile()
    y = np.array(m.getReal([m.vr[s] for s in model.state_names]))
    np.testing.assert_allclose(y, model.initial_state)
    dx = (ctypes.c_double * model.ny)()
    m.getDerivatives(dx, model.ny)
    np.testing.assert_allclose(list(dx), model.rhs(0.0, y), rtol=1e-14)
    x = (ctypes.c_double * model.ny)()
    m.getContinuousStates(x, model.ny)
    np.testing.assert_allclose(list(x), y)
    m.getNominalsOfContinuousStates(x, model.ny)
    assert list(x) == [1.0] * model.ny
    J = model.jac(0.0, y)
    ders = [m.vr[f"der({s})"] for s in model.state_names]
    states = [m.vr[s] for s in model.state_names]
    for j in range(model.ny):
        e = [0.0] * model.ny
        e[j] = 1.0
        col = m.getDirectionalDerivative(ders, states, e)
        np.testing.assert_allclose(col, J[:, j], rtol=1e-14)
    q, qd = model.coordinates(0.0, y)
    np.testing.assert_allclose(m.getReal([m.vr[c] for c in model.coordinate_names]), q)


def test_fmu_state_round_trip(instance):
    m = instance
    _setup(m)
    n = 4
    state = m.getFMUstate()
    blob = m.serializeFMUstate(state)
    x0 = m.getReal([m.vr["x"]])[0]
    m.setTime(1.0)
    m.setContinuousStates((ctypes.c_double * n)(1.0, 2.0, 3.0, 4.0), n)
    assert m.getReal([m.vr["x"]])[0] == 1.0
    m.setFMUstate(state)
    assert m.getReal([m.vr["x"]])[0] == x0
    m.freeFMUstate(state)
    other = m.deSerializeFMUstate(blob)
    m.setFMUstate(other)
    assert m.getReal([m.vr["x"]])[0] == x0
    m.freeFMUstate(other)


def test_errors_are_reported_not_crashes(instance, capfd):
    from fmpy.fmi1 import FMICallException
    m = instance
    m.setupExperiment(startTime=0.0)
    m.enterInitializationMode()
    m.setReal([m.vr["x"]], [-1.0])            # outside x > 0
    with pytest.raises(FMICallException):
        m.exitInitializationMode()
    out = capfd.readouterr().out
    assert "[ERROR] fmi2ExitInitializationMode: piston_dissipative_rhs returned " \
        "ERR_STATE_DOMAIN at t = 0" in out
    with pytest.raises(FMICallException):
        m.setReal([m.vr["P"]], [1.0])         # a calculated variable
    with pytest.raises(FMICallException):
        m.getInteger([0])
    out = capfd.readouterr().out
    assert "a calculated variable cannot be set" in out and "no such variables" in out


# --------------------------------------------------------------------------
# the command line
# --------------------------------------------------------------------------
def test_undetermined_spec_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["compile", "--target", "fmu", "-o", str(out),
                 str(SPECS_DIR / "wagon_isolated.socs"),
                 str(SPECS_DIR / "wagon_bath_no_fourier.socs")])
    err = capsys.readouterr().err
    assert code == 1 and "under-determined" in err and "nothing written" in err
    assert not out.exists()


def test_without_fmpy_a_clear_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "fmpy", None)
    code = main(["compile", "--target", "fmu", "-o", str(tmp_path / "o"),
                 str(SPECS_DIR / "wagon_isolated.socs")])
    err = capsys.readouterr().err
    assert code == 1 and "pip install 'socs-compiler[fmu]'" in err and "Traceback" not in err
    assert not (tmp_path / "o" / "wagon_isolated.fmu").exists()


def test_bad_socs_cflags_is_a_clear_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("SOCS_CFLAGS", '-O0 "-DX=1')
    code = main(["compile", "--target", "fmu", "-o", str(tmp_path / "o"),
                 str(SPECS_DIR / "wagon_isolated.socs")])
    err = capsys.readouterr().err
    assert code == 1 and "is not a list of compiler flags" in err and "Traceback" not in err
    assert not (tmp_path / "o" / "wagon_isolated.fmu").exists()


def test_the_fmu_is_reproducible(tmp_path):
    """The same generated code gives the same modelDescription.xml, GUID and sources."""
    from socs_compiler.runtime.fmu import build_fmu
    from socs_compiler.codegen.fmu import guid
    gen = SPECS["wagon_bath"].generated
    one, two = build_fmu(gen, tmp_path / "1"), build_fmu(gen, tmp_path / "2")
    with zipfile.ZipFile(one) as a, zipfile.ZipFile(two) as b:
        assert a.namelist() == b.namelist()
        for f in a.namelist():
            if not f.startswith("binaries/"):
                assert a.read(f) == b.read(f), f
        assert guid(gen).encode() in a.read("modelDescription.xml")
        meta = json.loads(a.read("documentation/wagon_bath.json"))
    assert meta["name"] == "wagon_bath"
