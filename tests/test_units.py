"""Physical units in specs (issue 21): syntax, dimensional checks, values, files, FMU."""

from __future__ import annotations

import csv
import io
import json
import re

import pytest

from socs_compiler.cli import main

from conftest import SPECS_DIR

UNITS_SPEC = SPECS_DIR / "units" / "piston_dissipative_units.socs"

# a mass on a spring with a heat bath: every class of unit error is one edit of it
SPRING = """\
system spring "two linked masses on a spring, in SI units"

coordinates M:
    x [m]                       "position of the first mass"
    y [m]                       "position of the second mass"

parameters:
    m > 0 = 2 [kg]              "mass"
    k > 0 = 3 [N/m]             "stiffness"
    c > 0 = 0.5 [N*s/m]         "friction coefficient"
    x0 > 0 = 1 [m]              "length scale"

definitions:
    F = -k*x [N]                "spring force"

lagrangian:
    L = m*x'^2/2 + m*y'^2/2 - k*x^2/2

kinematic:
    link: x = y

variational:
    link_var: δx = δy

initial:
    x = 1
    x' = 0

outputs:
    energy = m*x'^2/2 + m*y'^2/2 + k*x^2/2 [J]     "mechanical energy"
    power = -c*x'^2 [W]                             "power of a friction"
    ratio = log(x/x0)                               "logarithm of x/x0"
"""



def socs(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return code, out, err


def check(capsys, tmp_path, text, name="spec.socs"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return socs(capsys, "check", path)


def edited(old: str, new: str) -> str:
    assert old in SPRING, old
    return SPRING.replace(old, new, 1)


def test_consistent_units_check_clean(capsys, tmp_path):
    code, out, err = check(capsys, tmp_path, SPRING)
    assert code == 0, err
    assert "warning" not in err and "error" not in err
    assert "x [m]" in out and "k = 3 [N/m]" in out


def test_the_shipped_spec_with_units_checks_clean(capsys):
    code, out, err = socs(capsys, "check", UNITS_SPEC)
    assert code == 0, err
    assert "warning" not in err
    assert "T > 0 [K]" in out and "kappa = 1/5 [W/(m^2*K)]" in out


# (edit of SPRING, words the message must hold); the error is at the edited statement
ERRORS = {
    "lagrangian_not_energy": (("L = m*x'^2/2 + m*y'^2/2 - k*x^2/2",
                               "L = m*x'^2/2 + m*y'^2/2 - k*x^2/2 + m*x"),
                              ["Lagrangian is an energy", "J (kg*m^2/s^2)", "'m*x'", "kg*m"]),
    "kinematic_term": (("link: x = y", "link: x = y + c"),
                       ["C_K row 'link'", "'c'", "kg/s", "m"]),
    "variational_term": (("link_var: δx = δy", "link_var: δx = x*δy"),
                         ["C_V row 'link_var'", "'x*δy' is m^2", "'δx' is m"]),
    "definition_unit": (("F = -k*x [N]", "F = -k*x [J]"),
                        ["definition 'F' is declared [J]", "J (kg*m^2/s^2)", "N (kg*m/s^2)"]),
    "output_unit": (("power = -c*x'^2 [W]", "power = -c*x'^2 [J]"),
                    ["output 'power' is declared [J]", "W (kg*m^2/s^3)"]),
    "log_argument": (("ratio = log(x/x0)", "ratio = log(x)"),
                     ["argument 'x' of log()", "m", "dimensionless"]),
    "exp_argument": (("ratio = log(x/x0)", "ratio = exp(x'/x0)"),
                     ["of exp()", "1/s", "dimensionless"]),
    "sin_argument": (("ratio = log(x/x0)", "ratio = sin(m)"),
                     ["of sin()", "kg", "dimensionless"]),
    "exponent": (("ratio = log(x/x0)", "ratio = 2^x"),
                 ["exponent 'x'", "m", "dimensionless"]),
}


@pytest.mark.parametrize("case", sorted(ERRORS))
def test_each_unit_error_is_located(capsys, tmp_path, case):
    (old, new), words = ERRORS[case]
    text = edited(old, new)
    line = next(i for i, t in enumerate(text.splitlines(), 1) if new.split()[0] in t
                and t.strip().startswith(new.split()[0]))
    col = 5
    code, out, err = check(capsys, tmp_path, text)
    assert code == 1, err
    lines = err.splitlines()
    k = next(i for i, t in enumerate(lines) if ": error: " in t)
    first = lines[k]
    assert re.match(rf".*spec\.socs:{line}:{col}: error: dimensions do not match: ", first), err
    for w in words:
        assert w in first, (w, first)
    assert lines[k + 2].strip().startswith("^"), err          # the caret


def test_unknown_unit_name_is_located_with_did_you_mean(capsys, tmp_path):
    code, out, err = check(capsys, tmp_path, edited("k > 0 = 3 [N/m]", "k > 0 = 3 [N/mm2]"))
    assert code == 1
    assert "spec.socs:9:18: error: unknown unit 'mm2'; did you mean 'mm'?" in err
    code, out, err = check(capsys, tmp_path, edited("m > 0 = 2 [kg]", "m > 0 = 2 [kilogramm]"))
    assert "spec.socs:8:16: error: unknown unit 'kilogramm'; did you mean 'kilogram'?" in err


def test_partial_units_give_one_warning_and_no_error(capsys, tmp_path):
    text = edited("c > 0 = 0.5 [N*s/m]", "c > 0 = 0.5").replace("x0 > 0 = 1 [m]", "x0 > 0 = 1")
    code, out, err = check(capsys, tmp_path, text)
    assert code == 0, err
    warnings = [line for line in err.splitlines() if ": warning: " in line]
    assert len(warnings) == 1, err
    assert "'c', 'x0'" in warnings[0] and "not checked" in warnings[0]


def test_a_spec_without_units_is_not_checked(capsys, tmp_path):
    text = re.sub(r" \[[^\]]*\]", "", SPRING).replace("L = m*x'^2/2 - k*x^2/2",
                                                      "L = m*x'^2/2 - k*x^2/2 + m*x")
    assert "[" not in text
    code, out, err = check(capsys, tmp_path, text)
    assert code == 0, err
    assert "dimension" not in err and "unit" not in err


def test_unit_syntax(capsys, tmp_path):
    # after the description: a clear error
    code, _, err = check(capsys, tmp_path, edited('x [m]                       "position of',
                                                  'x "position" [m] "of'))
    assert code == 1 and "the unit goes before the description" in err, err
    # a unit on an equation, or in a subsystem's state equation: an error
    code, _, err = check(capsys, tmp_path, edited("link: x = y", "link: x - y = 0 [m]"))
    assert code == 1 and "a unit [...] is given only in a declaration" in err, err
    text = UNITS_SPEC.read_text(encoding="utf-8").replace("gas_law:         P*V = N0*R*T",
                                                          "gas_law:         P*V = N0*R*T [J]")
    code, _, err = check(capsys, tmp_path, text)
    assert code == 1 and "a state equation takes no unit" in err, err
    # the time line, and a family's elements with units
    family = """\
system chain "two masses"
time [h]
sizes:
    N = 2
coordinates M:
    for i in 1..N:
        x[i] > 0 [m]        "position {i}"
parameters:
    m > 0 = 1 [kg]
lagrangian:
    L = sum(m*x[i]'^2/2 for i in 1..N)
outputs:
    p = m*x[1]' [kg*m/h]
"""
    code, out, err = check(capsys, tmp_path, family)
    assert code == 0, err
    assert "x_1 > 0 [m]" in out and "time [h]" in out


def test_thermodynamic_form_checks_temperature_and_entropy(capsys, tmp_path):
    text = UNITS_SPEC.read_text(encoding="utf-8").replace(
        'temperature: T > 0 [K]', 'temperature: T > 0 [Pa]')
    code, out, err = check(capsys, tmp_path, text)
    assert code == 1
    assert "the temperature 'T' of subsystem gas has the unit [Pa]" in err


def read_csv(text):
    rows = list(csv.reader(io.StringIO(text)))
    return rows[0], {h: [float(v) for v in col] for h, *col in zip(rows[0], *rows[1:])}


def test_set_and_init_with_units_convert(capsys, tmp_path):
    path = tmp_path / "spring.socs"
    path.write_text(SPRING, encoding="utf-8")
    base = ["simulate", path, "--t-end", 1, "--points", 5, "--csv", "-", "-q",
            "--backend", "numpy"]
    code, plain, err = socs(capsys, *base, "--set", "k=4", "--init", "x=0.5")
    assert code == 0, err
    code, converted, err = socs(capsys, *base, "--set", "k=0.04[N/cm]", "--init", "x=500[mm]")
    assert code == 0, err
    header, a = read_csv(plain)
    _, b = read_csv(converted)
    assert header[:3] == ["t [s]", "x [m]", "y [m]"] and "x' [m/s]" in header
    for h in header:
        assert a[h] == pytest.approx(b[h], rel=1e-9, abs=1e-12), h
    # incompatible, unknown, or a name without unit: refused
    code, _, err = socs(capsys, *base, "--set", "k=0.3[W]")
    assert code == 1 and "cannot convert W" in err and "[N/m]" in err
    code, _, err = socs(capsys, *base, "--init", "x=3[metre2]")
    assert code == 1 and "unknown unit 'metre2'" in err


@pytest.fixture(scope="module")
def units_spec():
    from socs_compiler import load
    return load(str(UNITS_SPEC), cache=False)


def test_metadata_and_header_carry_the_units(units_spec):
    meta = json.loads(units_spec.generated.text("piston_dissipative_units.json"))
    assert meta["time_unit"] == "s"
    coords = {c["name"]: c["unit"] for c in meta["coordinates"]}
    assert coords["T"] == "K" and coords["S"] == "J/K" and coords["x"] == "m"
    assert {p["name"]: p["unit"] for p in meta["parameters"]}["kappa"] == "W/(m^2*K)"
    assert {s["name"]: s["unit"] for s in meta["states"]}["x'"] == "m/s"
    assert {o["name"]: o["unit"] for o in meta["outputs"]}["energy"] == "J"
    header = units_spec.generated.text("piston_dissipative_units.h")
    assert " *   y[1] = x' [m/s]" in header and "p[2] = kappa [W/(m^2*K)]" in header


def test_fmu_has_units(tmp_path, units_spec):
    fmpy = pytest.importorskip("fmpy")
    from fmpy.validation import validate_fmu
    from socs_compiler.runtime.build import c_compiler
    if c_compiler() is None:
        pytest.skip("no C compiler")
    from socs_compiler.runtime.fmu import build_fmu
    fmu = str(build_fmu(units_spec.generated, tmp_path))
    assert validate_fmu(fmu) == []
    md = fmpy.read_model_description(fmu)
    units = {v.name: v.unit for v in md.modelVariables}
    assert units["x"] == "m" and units["der(x')"] == "m/s^2" and units["kappa"] == "W/(m^2*K)"
    assert units["energy"] == "J"
    base = {u.name: u.baseUnit for u in md.unitDefinitions}
    assert (base["J"].kg, base["J"].m, base["J"].s) == (1, 2, -2)
    assert (base["W/(m^2*K)"].kg, base["W/(m^2*K)"].s, base["W/(m^2*K)"].K) == (1, -3, -1)


def test_plot_labels_and_axes_show_units(units_spec):
    from socs_compiler.runtime.plot import _named, _y_label, panels
    model = units_spec.compile("numpy")
    result = model.simulate(1.0, points=3)
    groups = {key: curves for key, _, curves in panels(result)}
    labels = [label for _, label, _, _ in groups["temperatures"]]
    assert labels[0].startswith("x [m]") and labels[1].startswith("T [K]")
    assert _y_label(result, groups["entropies"]) == "[J/K]"
    assert _y_label(result, groups["temperatures"]) is None        # m and K: no common unit
    assert _named("t", model) == "t [s]"


def test_units_of_one_dimension_but_different_scales_warn(capsys, tmp_path):
    text = """\
system scaled "km and m"
coordinates M:
    x [km]         "position"
parameters:
    m > 0 = 2 [kg]
    k > 0 = 3 [N/m]
    d > 0 = 1 [m]
lagrangian:
    L = m*x'^2/2 - k*x^2/2
outputs:
    shifted = x + d [m]
    e = m*x'^2/2 [kJ]
"""
    code, _, err = check(capsys, tmp_path, text)
    assert code == 0, err
    warnings = [line for line in err.splitlines() if ": warning: " in line]
    assert len(warnings) == 2, err
    assert "spec.socs:11:5: warning: in a sum: the terms 'd' and 'x' have one dimension but " \
           "units of different scales (factor 0.001)" in warnings[0]
    assert "spec.socs:12:5: warning: output 'e' is declared [kJ]" in warnings[1]
