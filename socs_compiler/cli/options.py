"""What the commands parse and print alike: --set/--init assignments, --size, errors."""

from __future__ import annotations


def assignments(items, option, units=None) -> dict[str, float]:
    """NAME=VALUE items; VALUE[UNIT] puts UNIT in ``units`` (converted after loading)."""
    from fractions import Fraction

    from ..frontend.unit_text import split_value
    out = {}
    for item in items:
        name, eq, value = item.partition("=")
        name, value = name.strip(), value.strip()
        if not eq or not name or not value:
            raise ValueError(f"{option} {item!r}: expected NAME=VALUE")
        value, unit = split_value(value)
        if unit is not None:
            if units is None or not unit:
                raise ValueError(f"{option} {item!r}: expected NAME=VALUE or NAME=VALUE[UNIT]")
            units[name] = unit
        try:
            out[name] = float(value)
        except ValueError:
            try:
                out[name] = float(Fraction(value))
            except (ValueError, ZeroDivisionError):
                raise ValueError(f"{option} {name}={value}: {value!r} is not a number") from None
    return out


def error_printer(stream):
    """``error(msg, code=1)``: print ``socs: error: msg`` on ``stream``, return ``code``
    (the exit status: 1 for errors, 2 for malformed options)."""
    def error(msg, code=1):
        print(f"socs: error: {msg}", file=stream)
        return code
    return error


def size_overrides(items, option: str = "--size") -> dict[str, int]:
    """'N=100' strings (a command line's --size options) as {name: value}; ValueError if
    one is malformed."""
    out: dict[str, int] = {}
    for item in items:
        name, eq, value = item.partition("=")
        name, value = name.strip(), value.strip()
        if not eq or not name or not value:
            raise ValueError(f"{option} {item!r}: expected NAME=INTEGER, e.g. {option} N=100")
        # ASCII digits only, as in specs ('٤'.isdigit() is true), and a bounded length
        if not (value.isascii() and value.isdigit()) or len(value) > 12:
            raise ValueError(f"{option} {name}={value}: a size is a non-negative integer "
                             "of ASCII digits (at most 12)")
        out[name] = int(value)
    return out
