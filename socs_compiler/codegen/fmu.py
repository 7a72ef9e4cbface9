"""FMI 2.0 export: ``socs compile --target fmu SPEC... -o DIR`` -> DIR/NAME.fmu (Model
Exchange), ``--target fmu-cs`` -> a Co-Simulation FMU with its own solver.

An FMU is a zip archive holding

* ``modelDescription.xml``: the states (the state y of the generated ODE,
  named like the spec: ``x``, ``x'``, ``U``), their derivatives ``der(x)``,
  every coordinate by its spec name and every output (the Lagrangian's energy
  first, then the spec's outputs) as output variables, the velocities of the
  coordinates that are not states as local variables, the parameters (fixed,
  started at the spec's defaults), and the ModelStructure (outputs and
  derivatives with their state dependencies from the sparsity of NAME_jac,
  NAME_outputs_jac and NAME_coordinates_jac; initial unknowns with their state
  and parameter dependencies, adding NAME_jac_p's).  providesDirectionalDerivative
  is true (socs_fmi2.c: the knowns are the states, and in Initialization Mode
  the parameters too, as FMI 2.0 defines the knowns of each mode).  A state that is a coordinate is an output too.  The
  states start at the spec's initial state (``NAME_INITIAL_STATE``).
* ``sources/``: the generated ``NAME.c`` and ``NAME.h``, the
  model-independent FMI layer ``socs_fmi2.c`` (``templates/fmi2/``) and the
  generated glue header ``socs_fmi2_model.h`` (sizes, function names, the
  value-reference table, start values).  The three FMI 2.0 headers are left
  to the importer, as the standard says.
* ``binaries/linux64/NAME.so``: the sources compiled with
  ``-std=c99 -O2 -fPIC -shared -fvisibility=hidden`` against the FMI 2.0
  headers of the installed FMPy package (``fmpy/c-code``), so that only the
  35 Model Exchange functions are exported.

The Co-Simulation FMU (``kind="cs"``) is the same but for ``<CoSimulation>`` in the
model description and the layer ``socs_fmi2_cs.c``, which includes ``socs_fmi2.c``
(the common functions) and adds ``fmi2DoStep`` with a Rosenbrock solver using
``NAME_jac``; its binary exports the 25 common and the 9 Co-Simulation functions.

The GUID is derived from the content of the generated code, so that an FMU
is reproducible.
"""

from __future__ import annotations

import hashlib
import sys
import uuid
from pathlib import Path

from .. import __version__
from .escape import xml_attribute

FMI2_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
FMI2_LAYER = "socs_fmi2.c"
FMI2_GLUE = "socs_fmi2_model.h"
FMI2_CS_LAYER = "socs_fmi2_cs.c"
#: the default relative tolerance of the Co-Simulation solver (DefaultExperiment), as
#: in socs_fmi2_cs.c; the absolute tolerance is 1e-2 times the relative one
CS_DEFAULT_TOLERANCE = 1e-8

#: the 35 functions of FMI 2.0 Model Exchange (common functions, then ME-specific)
ME_FUNCTIONS = (
    "fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2SetDebugLogging", "fmi2Instantiate",
    "fmi2FreeInstance", "fmi2SetupExperiment", "fmi2EnterInitializationMode",
    "fmi2ExitInitializationMode", "fmi2Terminate", "fmi2Reset", "fmi2GetReal", "fmi2GetInteger",
    "fmi2GetBoolean", "fmi2GetString", "fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean",
    "fmi2SetString", "fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate",
    "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate",
    "fmi2GetDirectionalDerivative",
    "fmi2EnterEventMode", "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode",
    "fmi2CompletedIntegratorStep", "fmi2SetTime", "fmi2SetContinuousStates",
    "fmi2GetDerivatives", "fmi2GetEventIndicators", "fmi2GetContinuousStates",
    "fmi2GetNominalsOfContinuousStates",
)
assert len(ME_FUNCTIONS) == 35
#: the 34 functions of FMI 2.0 Co-Simulation (the 25 common ones, then CS-specific)
CS_FUNCTIONS = ME_FUNCTIONS[:25] + (
    "fmi2SetRealInputDerivatives", "fmi2GetRealOutputDerivatives", "fmi2DoStep",
    "fmi2CancelStep", "fmi2GetStatus", "fmi2GetRealStatus", "fmi2GetIntegerStatus",
    "fmi2GetBooleanStatus", "fmi2GetStringStatus",
)
assert len(CS_FUNCTIONS) == 34
FMU_KINDS = ("me", "cs")


def layer(kind: str) -> str:
    """The FMI layer compiled with NAME.c: socs_fmi2.c (ME) or socs_fmi2_cs.c (CS)."""
    if kind not in FMU_KINDS:
        raise ValueError(f"unknown FMU kind {kind!r}")
    return FMI2_LAYER if kind == "me" else FMI2_CS_LAYER

# kinds of value references, as in socs_fmi2.c
VR_STATE, VR_DERIVATIVE, VR_COORDINATE, VR_VELOCITY, VR_OUTPUT, VR_PARAMETER = range(6)


class FmuError(Exception):
    """The FMU cannot be built (no FMPy headers, no C compiler, the compiler failed...)."""


def platform_folder() -> str:
    """The FMI 2.0 platform folder of this machine (binaries/<platform>/)."""
    bits = "64" if sys.maxsize > 2 ** 32 else "32"
    if sys.platform.startswith("linux"):
        return f"linux{bits}"
    if sys.platform == "darwin":
        return f"darwin{bits}"
    if sys.platform.startswith("win"):
        return f"win{bits}"
    return f"{sys.platform}{bits}"


def _template_dir() -> Path:
    from .templates import template_dir
    return template_dir() / "fmi2"


def _environment():
    import jinja2
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(_template_dir())),
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                             trim_blocks=True, lstrip_blocks=True, autoescape=False)
    env.filters["xml"] = xml_attribute           # every text of modelDescription.xml
    return env


def _real(v: float) -> str:
    return repr(float(v))


def guid(generated, kind: str = "me") -> str:
    """A GUID from the content of the generated code (same code, same GUID); the
    Co-Simulation FMU of a model has another one than its Model Exchange FMU."""
    h = hashlib.sha256()
    for fname, text in generated.files:
        h.update(fname.encode() + b"\0" + text.encode() + b"\0")
    h.update(f"socs-compiler {__version__} fmi2".encode())
    if layer(kind) != FMI2_LAYER:
        h.update(b" cs")
    return "{" + str(uuid.UUID(h.hexdigest()[:32])) + "}"


def variables(meta: dict) -> list[dict]:
    """The FMI variables in ModelVariables order; ``index`` is 1-based, ``vr`` = index - 1."""
    names = meta["names"]
    states = meta["states"]
    coords = {c["name"]: c for c in meta["coordinates"]}
    start = meta.get("initial_state") or [0.0] * len(states)
    out: list[dict] = []

    def add(name, kind, i, causality, variability, initial, start=None, description="",
            derivative=None):
        out.append({"name": name, "kind": kind, "i": i, "causality": causality,
                    "variability": variability, "initial": initial, "start": start,
                    "description": description, "derivative": derivative, "unit": None,
                    "index": len(out) + 1, "vr": len(out)})

    for i, s in enumerate(states):
        coordinate = coords[s["coordinate"]]
        if s["order"] == 0:
            add(s["name"], VR_STATE, i, "output", "continuous", "exact", _real(start[i]),
                coordinate.get("description") or "")
        else:
            add(s["name"], VR_STATE, i, "local", "continuous", "exact", _real(start[i]),
                f"derivative of order {s['order']} of {s['coordinate']}")
    for i, s in enumerate(states):
        add(f"der({s['name']})", VR_DERIVATIVE, i, "local", "continuous", "calculated",
            description=f"time derivative of {s['name']}", derivative=i + 1)
    state_names = set(names["states"])
    for i, c in enumerate(meta["coordinates"]):
        if c["name"] not in state_names:
            add(c["name"], VR_COORDINATE, i, "output", "continuous", "calculated",
                description=c.get("description") or "")
    for i, v in enumerate(names["velocities"]):
        if v not in state_names:
            add(v, VR_VELOCITY, i, "local", "continuous", "calculated",
                description=f"velocity of {names['coordinates'][i]}")
    for i, o in enumerate(meta["outputs"]):
        add(o["name"], VR_OUTPUT, i, "output", "continuous", "calculated",
            description=o.get("description") or "")
    for i, p in enumerate(meta["parameters"]):
        add(p["name"], VR_PARAMETER, i, "parameter", "fixed", "exact", _real(p["default"]),
            p.get("description") or "")
    units = meta.get("units")
    if units is not None:               # a model with units (issue 21)
        from ..frontend.units import per_time
        time = units.get("t") or "s"
        for v in out:
            base = v["name"][4:-1] if v["kind"] == VR_DERIVATIVE else v["name"]
            unit = units.get(base)
            v["unit"] = (per_time(unit, time) if unit and v["kind"] == VR_DERIVATIVE else unit)
    seen: dict[str, dict] = {}
    for v in out:
        if v["name"] in seen:
            raise FmuError(f"two FMU variables would be named {v['name']!r} "
                           "(an output with the name of a coordinate?)")
        seen[v["name"]] = v
    return out


def model_description(generated, meta: dict, the_guid: str | None = None,
                      kind: str = "me") -> str:
    """The text of modelDescription.xml (kind "me": Model Exchange, "cs": Co-Simulation)."""
    vs = variables(meta)
    nonzeros = meta.get("jacobian_sparsity", {}).get("nonzeros")
    ny = meta["sizes"]["ny"]
    deps = [[] for _ in range(ny)]
    if nonzeros is None:
        deps = [list(range(ny)) for _ in range(ny)]
    else:
        for i, j in nonzeros:
            deps[i].append(j)
    state_index = [v["index"] for v in vs if v["kind"] == VR_STATE]
    derivatives = [(v["index"], " ".join(str(state_index[j]) for j in sorted(deps[v["i"]])))
                   for v in vs if v["kind"] == VR_DERIVATIVE]
    rows = _dependency_rows(meta, deps)
    param_index = [v["index"] for v in vs if v["kind"] == VR_PARAMETER]

    def dependencies(v, initial: bool) -> str | None:
        """The knowns of v: states (Continuous-Time and Event Mode), and with ``initial``
        the parameters too (Initialization Mode: the variables with initial="exact")."""
        if v["kind"] == VR_STATE:
            return str(v["index"])
        got = rows.get((v["kind"], v["i"]))
        if got is None:
            return None             # an older NAME.json: "depends on every known"
        dy, dp = got
        known = [state_index[j] for j in dy] + ([param_index[k] for k in dp] if initial else [])
        return " ".join(str(i) for i in sorted(known))

    outputs = [(v["index"], dependencies(v, False)) for v in vs if v["causality"] == "output"]
    initial_unknowns = [(v["index"], dependencies(v, True)) for v in vs
                        if (v["causality"] == "output" and v["initial"] == "calculated")
                        or v["kind"] == VR_DERIVATIVE]
    name = generated.name
    unit_definitions = _unit_definitions(vs)
    return _environment().get_template("modelDescription.xml.j2").render(
        unit_definitions=unit_definitions,
        name=name, guid=the_guid or guid(generated), description=meta.get("description") or "",
        version=__version__, c_sources=[layer(kind), f"{name}.c"], variables=vs,
        outputs=outputs, derivatives=derivatives, initial_unknowns=initial_unknowns,
        kind=kind, tolerance=_real(CS_DEFAULT_TOLERANCE))


def _csr_rows(csr: dict, nrows: int) -> list[list[int]]:
    ptr, ind = csr["csr_indptr"], csr["csr_indices"]
    return [ind[ptr[r]:ptr[r + 1]] for r in range(nrows)]


def _dependency_rows(meta: dict, deps) -> dict:
    """(kind, i) -> (the states, the parameters) each unknown depends on, from the patterns
    of NAME_jac, NAME_jac_p, NAME_outputs_jac and NAME_coordinates_jac in NAME.json."""
    s = meta["sizes"]
    ny, nq, npar = s["ny"], s["nq"], s["np"]
    jp, oj = meta.get("jac_p_sparsity"), meta.get("outputs_jacobian_sparsity")
    cj = meta.get("coordinates_jacobian_sparsity")
    if jp is None or oj is None or cj is None:
        return {}
    fp: list[list[int]] = [[] for _ in range(ny)]
    for k in range(npar):
        for r in jp["csc_indices"][jp["csc_indptr"][k]:jp["csc_indptr"][k + 1]]:
            fp[r].append(k)
    out = {(VR_DERIVATIVE, i): (sorted(deps[i]), fp[i]) for i in range(ny)}
    for i, (dy, dp) in enumerate(zip(_csr_rows(oj["dy"], s["nout"]), _csr_rows(oj["dp"], s["nout"]))):
        out[(VR_OUTPUT, i)] = (dy, dp)
    for i, (dy, dp) in enumerate(zip(_csr_rows(cj["dy"], 2 * nq), _csr_rows(cj["dp"], 2 * nq))):
        out[(VR_COORDINATE if i < nq else VR_VELOCITY, i % nq)] = (dy, dp)
    return out


_BASE_UNITS = (("kilogram", "kg"), ("meter", "m"), ("second", "s"), ("ampere", "A"),
               ("kelvin", "K"), ("mole", "mol"), ("candela", "cd"))


def _unit_definitions(vs: list[dict]) -> list[dict]:
    """<UnitDefinitions>: each unit of a variable with its SI base-unit exponents, factor
    and offset (value in SI = factor * value + offset), from pint."""
    from ..frontend.unit_text import parse_unit
    out = []
    for unit in sorted({v["unit"] for v in vs if v.get("unit")}):
        q = parse_unit(unit)
        zero = q.__class__(0.0 * q.magnitude, q.units).to_base_units()
        one = q.__class__(1.0 * q.magnitude, q.units).to_base_units()
        exps = {str(u): e for u, e in one.unit_items()}
        base = [(attr, exps.pop(pname)) for pname, attr in _BASE_UNITS if pname in exps]
        base = [(a, int(e) if float(e).is_integer() else e) for a, e in base]
        if exps or any(not isinstance(e, int) for _, e in base):
            base = []               # a base unit FMI 2.0 has no attribute for: the name alone
        factor, offset = one.magnitude - zero.magnitude, zero.magnitude
        out.append({"name": unit, "base": base,
                    "factor": _real(factor) if factor != 1 else None,
                    "offset": _real(offset) if offset != 0 else None})
    return out


def glue_header(generated, meta: dict, the_guid: str | None = None) -> str:
    """The text of socs_fmi2_model.h."""
    vs = variables(meta)
    codes = meta["status_codes"]
    by_value = [None] * (max(codes.values()) + 1)
    for k, v in codes.items():
        by_value[v] = k
    status = ", ".join(f'"{n or "unknown"}"' for n in by_value) + ", 0"
    kinds = meta["status_kinds"]
    recoverable = ", ".join(str(int(kinds.get(n) == "recoverable")) for n in by_value) + ", 0"
    start = meta.get("initial_state") or [0.0] * meta["sizes"]["ny"]
    return _environment().get_template("socs_fmi2_model.h.j2").render(
        name=generated.name, guid=the_guid or guid(generated), version=__version__,
        parameter_start=", ".join([_real(p["default"]) for p in meta["parameters"]] + ["0.0"]),
        state_start=", ".join(_real(v) for v in start), status_names=status,
        status_recoverable=recoverable, nvr=len(vs),
        vr_kinds=", ".join(str(v["kind"]) for v in vs),
        vr_indices=", ".join(str(v["i"]) for v in vs))


def fmu_sources(generated, kind: str = "me") -> dict[str, str]:
    """sources/: file name -> text (kind "cs" adds socs_fmi2_cs.c)."""
    import json
    name = generated.name
    meta = json.loads(generated.text(f"{name}.json"))
    g = guid(generated, kind)
    out = {f"{name}.c": generated.text(f"{name}.c"), f"{name}.h": generated.text(f"{name}.h"),
           FMI2_LAYER: (_template_dir() / FMI2_LAYER).read_text(encoding="utf-8"),
           FMI2_GLUE: glue_header(generated, meta, g)}
    if layer(kind) != FMI2_LAYER:
        out[FMI2_CS_LAYER] = (_template_dir() / FMI2_CS_LAYER).read_text(encoding="utf-8")
    return out
