"""Characters that look like the ones the language means: hints for diagnostics.

A name typed with a Cyrillic х for the Latin x, a Greek capital Δ or the Latin
small delta ẟ for the variation sign δ, a superscript ² for ^2: the compiler
cannot accept them (names are ASCII, δ is U+03B4, digits are 0-9), but it can
say what they look like.  The table is small and explicit (the letters of the
Greek and Cyrillic alphabets that look like Latin ones); anything whose
Unicode name has DELTA in it is taken for δ, and compatibility forms (the
full-width ｘ, the mathematical 𝑥) are read through NFKC.
"""

from __future__ import annotations

import unicodedata

VARIATION_SIGN = "δ"       # U+03B4 GREEK SMALL LETTER DELTA

# look-alike -> what it looks like (Latin letters)
_LOOKS_LIKE = {
    # Cyrillic
    "а": "a", "в": "b", "е": "e", "к": "k", "м": "m", "н": "h", "о": "o", "р": "p", "с": "c",
    "т": "t", "у": "y", "х": "x", "і": "i", "ј": "j", "ѕ": "s", "ԁ": "d", "ԛ": "q", "ԝ": "w",
    "А": "A", "В": "B", "Е": "E", "К": "K", "М": "M", "Н": "H", "О": "O", "Р": "P", "С": "C",
    "Т": "T", "У": "Y", "Х": "X", "І": "I", "Ј": "J", "Ѕ": "S",
    # Greek
    "ο": "o", "ν": "v", "ρ": "p", "ι": "i", "κ": "k", "υ": "u", "χ": "x", "τ": "t",
    "Α": "A", "Β": "B", "Ε": "E", "Ζ": "Z", "Η": "H", "Ι": "I", "Κ": "K", "Μ": "M", "Ν": "N",
    "Ο": "O", "Ρ": "P", "Τ": "T", "Υ": "Y", "Χ": "X",
    # Latin look-alikes
    "ı": "i", "ȷ": "j", "ℓ": "l",
    # the variation sign (other deltas are found by their Unicode names)
    "∆": VARIATION_SIGN,          # U+2206 INCREMENT
}


def char_name(ch: str) -> str:
    """'U+0445 CYRILLIC SMALL LETTER HA'."""
    return f"U+{ord(ch):04X} {unicodedata.name(ch, 'unnamed character')}"


def looks_like(ch: str) -> str | None:
    """The character of the language that ch looks like, or None."""
    if ch == VARIATION_SIGN or ch.isascii():
        return None
    if ch in _LOOKS_LIKE:
        return _LOOKS_LIKE[ch]
    if "DELTA" in unicodedata.name(ch, ""):
        return VARIATION_SIGN
    folded = unicodedata.normalize("NFKC", ch)
    if folded.isascii() and folded.isprintable() and folded.strip():
        return folded
    return None


def unconfused(text: str) -> tuple[str, list[str]] | None:
    """text with every look-alike replaced, and one 'U+... NAME looks like c' per kind of
    replaced character; None if text holds no look-alike."""
    out, why = [], []
    for ch in text:
        like = looks_like(ch)
        if like is None:
            out.append(ch)
            continue
        out.append(like)
        what = "the variation sign δ" if like == VARIATION_SIGN else like
        note = f"{char_name(ch)} looks like {what}"
        if note not in why:
            why.append(note)
    return ("".join(out), why) if why else None


def name_hint(name: str, known) -> str:
    """A hint for an unknown name with look-alike characters: '; did you mean 'x'?
    (U+0445 CYRILLIC SMALL LETTER HA looks like x)', or '' when there is none."""
    got = unconfused(name)
    if got is None:
        return ""
    fixed, why = got
    because = "; ".join(why)
    if fixed.startswith(VARIATION_SIGN):
        return f"; did you mean '{fixed}', a variation? ({because})"
    if fixed in set(known):
        return f"; did you mean '{fixed}'? ({because})"
    return f" ({because}; names are ASCII)"


def digit_hint(run: str) -> str:
    """The ASCII spelling of a run of non-ASCII digits: '^2' for '²', '42' for '٤٢'."""
    values = [unicodedata.digit(ch, None) for ch in run]
    if any(v is None for v in values):
        return ""
    digits = "".join(map(str, values))
    if all("SUPERSCRIPT" in unicodedata.name(ch, "") for ch in run):
        return f"^{digits}"
    return digits


__all__ = ["VARIATION_SIGN", "char_name", "digit_hint", "looks_like", "name_hint", "unconfused"]
