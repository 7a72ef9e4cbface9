"""Values with units on the command line: ``--set kappa=0.3[W/(m^2*K)]``,
``--init T=300[K]`` converted to the unit the spec declares (issue 21)."""

from __future__ import annotations


def convert(meta: dict, name: str, value: float, unit: str, option: str) -> float:
    """value [unit] in the spec's unit of ``name``; ValueError with the reason (a
    name without a unit in the spec, a unit that does not parse, another dimension)."""
    import pint

    from ..frontend.unit_text import UnitError, parse_unit
    from ..frontend.units import _from_pint, show
    spec_unit = (meta.get("units") or {}).get(name)
    if spec_unit is None:
        raise ValueError(f"{option} {name}={value:g}[{unit}]: '{name}' has no unit in the spec "
                         f"{meta.get('name')}; give a plain number")
    try:
        given = parse_unit(unit)
    except UnitError as exc:
        raise ValueError(f"{option} {name}: {exc.message}") from None
    want = parse_unit(spec_unit)
    try:
        q = given.__class__(value * given.magnitude, given.units).to(want.units)
    except pint.errors.DimensionalityError:
        raise ValueError(
            f"{option} {name}={value:g}[{unit}]: cannot convert {show(_from_pint(given.dimensionality))}"
            f" to the unit of '{name}', [{spec_unit}], {show(_from_pint(want.dimensionality))}"
        ) from None
    return float(q.magnitude / want.magnitude)


def convert_all(meta: dict, values: dict[str, float], units: dict[str, str], option: str) -> None:
    """Convert in place every value that was given with a unit."""
    for name, unit in units.items():
        values[name] = convert(meta, name, values[name], unit, option)
