"""Unit text -> a pint quantity, never evaluated (docs/spec-language.md, sec. 4.10).

The text of ``[W/(m^2*K)]`` (and of ``--set kappa=0.3[W/(m^2*K)]``) is
tokenized here into names, numbers, ``* / ^ ** ( )`` and parsed by recursive
descent; each name is looked up on its own with ``ureg.Unit(name)`` and the
quantity is built by pint arithmetic on those units.  The text as a whole never
reaches pint's string parser, eval, exec or sympify.

pint (https://pint.readthedocs.io) is the registry: well kept, the SI units
with their prefixes and the common non-SI ones (h, bar, atm, degC, ...), and
dimensionality objects (``[mass] * [length] ** 2 / [time] ** 2``) to compare.
"""

from __future__ import annotations

import difflib
import functools
import re
from dataclasses import dataclass
from fractions import Fraction

MAX_UNIT_LENGTH = 200
MAX_EXPONENT = 64

_TOKEN = re.compile(r"\s*(?:(?P<num>\d+(?:\.\d+)?(?:[eE][+-]?\d+)?)|(?P<name>[^\W\d]\w*)"
                    r"|(?P<op>\*\*|[*/^()+\-]))")

# names suggested for a misspelt unit (a did-you-mean over pint's thousands of
# names would be slow and odd); the lookup itself accepts every pint unit
COMMON = ("m", "kg", "g", "s", "K", "mol", "A", "cd", "N", "J", "W", "Pa", "Hz", "V", "C",
          "L", "h", "min", "day", "bar", "atm", "degC", "rad", "cm", "mm", "km", "kJ", "kW",
          "kPa", "MPa", "kmol", "meter", "second", "kilogram", "kelvin", "mole", "joule",
          "watt", "newton", "pascal", "hour", "liter", "kWh", "eV", "cal", "kcal")


class UnitError(ValueError):
    """A unit text that does not parse or names an unknown unit: message and the
    span (offset, length) in the text."""

    def __init__(self, message: str, offset: int = 0, length: int = 1):
        super().__init__(message)
        self.message, self.offset, self.length = message, offset, max(1, length)


@dataclass(frozen=True)
class _Tok:
    kind: str           # num name op end
    text: str
    offset: int


@functools.lru_cache(maxsize=1)
def registry():
    """The one pint registry of the compiler (built on first use: a spec without
    units never imports pint)."""
    import pint
    return pint.UnitRegistry(autoconvert_offset_to_baseunit=False)


def _tokens(text: str) -> list[_Tok]:
    out, pos = [], 0
    while pos < len(text):
        if text[pos:].strip() == "":
            break
        m = _TOKEN.match(text, pos)
        if m is None:
            k = pos + len(text[pos:]) - len(text[pos:].lstrip())
            raise UnitError(f"unexpected character {text[k]!r} in a unit (a unit is built of "
                            "names, numbers, *, /, ^ and parentheses)", k)
        kind = m.lastgroup
        out.append(_Tok(kind, m.group(kind), m.start(kind)))
        pos = m.end()
    out.append(_Tok("end", "", len(text)))
    return out


class _Parser:
    def __init__(self, text: str):
        self.text = text
        self.toks = _tokens(text)
        self.k = 0
        self.ureg = registry()

    @property
    def tok(self) -> _Tok:
        return self.toks[self.k]

    def fail(self, message: str, tok: _Tok | None = None):
        tok = tok or self.tok
        raise UnitError(message, tok.offset, len(tok.text))

    def parse(self):
        q = self.product()
        if self.tok.kind != "end":
            if self.tok.kind in ("name", "num") or self.tok.text == "(":
                self.fail(f"missing '*' or '/' before '{self.tok.text}' in a unit")
            self.fail(f"unexpected '{self.tok.text}' in a unit")
        return q

    def product(self):
        q = self.power()
        while self.tok.text in ("*", "/") and self.tok.kind == "op":
            op = self.tok.text
            self.k += 1
            r = self.power()
            q = q * r if op == "*" else q / r
        return q

    def power(self):
        base = self.atom()
        if self.tok.text in ("^", "**"):
            self.k += 1
            base = base ** self.exponent()
        return base

    def exponent(self):
        sign = 1
        paren = self.tok.text == "("
        if paren:
            self.k += 1
        if self.tok.text in ("-", "+"):
            sign = -1 if self.tok.text == "-" else 1
            self.k += 1
        if self.tok.kind != "num":
            self.fail("an exponent in a unit is a number, as in m^2, s^-1 or m^(1/2)")
        num = self.tok
        value = Fraction(num.text)
        if abs(value) > MAX_EXPONENT:
            self.fail(f"exponent of a unit too large (at most {MAX_EXPONENT})", num)
        self.k += 1
        if paren and self.tok.text == "/":
            self.k += 1
            if self.tok.kind != "num" or Fraction(self.tok.text) == 0:
                self.fail("expected a non-zero number after '/' in the exponent")
            value /= Fraction(self.tok.text)
            self.k += 1
        if paren:
            if self.tok.text != ")":
                self.fail("expected ')' to close the exponent")
            self.k += 1
        value *= sign
        return int(value) if value.denominator == 1 else float(value)

    def atom(self):
        tok = self.tok
        if tok.kind == "num":
            self.k += 1
            return self.ureg.Quantity(float(tok.text), self.ureg.dimensionless)
        if tok.kind == "name":
            self.k += 1
            return self.ureg.Quantity(1, lookup(tok.text, tok.offset))
        if tok.text == "(":
            self.k += 1
            q = self.product()
            if self.tok.text != ")":
                self.fail("expected ')' in a unit", tok if self.tok.kind == "end" else None)
            self.k += 1
            return q
        if tok.kind == "end":
            self.fail("a unit ends too early")
        self.fail(f"unexpected '{tok.text}' in a unit")


def lookup(name: str, offset: int = 0):
    """``ureg.Unit(name)`` for one identifier, or a UnitError with did-you-mean."""
    import pint
    ureg = registry()
    try:
        return ureg.Unit(name)
    except (pint.errors.UndefinedUnitError, AttributeError, ValueError, TypeError):
        close = difflib.get_close_matches(name, COMMON, n=1, cutoff=0.6)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise UnitError(f"unknown unit '{name}'{hint}", offset, len(name)) from None


def parse_unit(text: str):
    """The pint quantity of a unit text (a magnitude, usually 1, times pint units)."""
    import pint
    if len(text) > MAX_UNIT_LENGTH:
        raise UnitError(f"unit text longer than {MAX_UNIT_LENGTH} characters", 0, len(text))
    if text.strip() == "1":
        return registry().Quantity(1.0, registry().dimensionless)
    try:
        return _Parser(text).parse()
    except UnitError:
        raise
    except (pint.errors.PintError, ArithmeticError, TypeError, ValueError) as exc:
        raise UnitError(f"cannot build the unit '{text}' ({exc})", 0, len(text)) from None


def canonical(text: str) -> str:
    """The unit text without its spaces (as the metadata and the files show it)."""
    return re.sub(r"\s+", "", text)


def split_value(text: str) -> tuple[str, str | None]:
    """'0.3[W/(m^2*K)]' -> ('0.3', 'W/(m^2*K)'); '0.3' -> ('0.3', None)."""
    text = text.strip()
    if text.endswith("]") and "[" in text:
        k = text.index("[")
        return text[:k].strip(), text[k + 1:-1].strip()
    return text, None
