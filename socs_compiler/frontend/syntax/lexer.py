"""Lexer for the .socs language (docs/spec-language.md, "Lexical grammar").

Hand-written so that every character of every input is accounted for: an
unexpected character becomes a located error and lexing goes on, so that all
the mistakes of a file are reported in one run.
"""

from __future__ import annotations

import re
import unicodedata
from dataclasses import dataclass

from ...diagnostics import Diagnostics, Location, Source
from .confusables import char_name, digit_hint, looks_like

# Bounds that keep hostile literals from hanging the compiler (issue: a
# 5000-digit literal must not hang).  Physical constants never need more.
MAX_LITERAL_DIGITS = 100
MAX_LITERAL_EXPONENT = 308
# Bounds on the size of a spec (docs/spec-language.md, "Limits"): the largest
# shipped spec is a few kB, an unrolled family is written in a few lines.
MAX_FILE_BYTES = 4 * 1024 * 1024        # a spec file; read_source reads at most this + 1
MAX_LINE_LENGTH = 10_000                # characters of one line
MAX_TOKENS = 1_000_000                  # tokens of one spec

SECTION_WORDS = ("coordinates", "parameters", "definitions", "lagrangian",
                 "kinematic", "variational", "initial", "outputs",
                 # thermodynamic form (docs/thermodynamic-form.md, paper Sec. 3.4)
                 "subsystem", "forces", "heat",
                 # indexed families (docs/spec-language.md, sec. 9)
                 "sizes")

_SECTION_LINE = re.compile(
    r"^[ \t]*(?:%s)\b[^#\n]*:[ \t]*(?:#.*)?$" % "|".join(SECTION_WORDS))

# Multi-character operators first.
_OPERATORS = ("**", "->", ">=", "<=", "==", "!=", "..", "+", "-", "*", "/", "^", "(", ")",
              "[", "]", ",", "=", ">", "<", ":")

DELTA_CHARS = ("δ",)


@dataclass(frozen=True)
class Token:
    kind: str        # IDENT NUMBER STRING OP PRIME DELTA NEWLINE EOF; ERROR (a line not read)
    text: str
    location: Location

    def is_op(self, *ops: str) -> bool:
        return self.kind == "OP" and self.text in ops


def _is_ident_start(ch: str) -> bool:
    return ch == "_" or (ch.isalpha() and ch not in DELTA_CHARS)


def _is_ident_char(ch: str) -> bool:
    return ch == "_" or _is_digit(ch) or (ch.isalpha() and ch not in DELTA_CHARS)


def _is_digit(ch: str) -> bool:
    """The digits of the language are ASCII (str.isdigit also takes '²', '٤', '３')."""
    return "0" <= ch <= "9"


def _non_ascii_digit(ch: str) -> bool:
    return not ch.isascii() and ch.isdigit()


def tokenize(source: Source, diags: Diagnostics) -> list[Token]:
    """Split a source into tokens; errors go to ``diags``, lexing goes on."""
    tokens: list[Token] = []
    text = source.text
    depth: list[Token] = []          # open brackets: newlines inside are ignored
    lines = text.split("\n")
    line_start: dict[int, int] = {}  # line number -> index of its first token
    # Lines at whose end open brackets are closed, as unclosed.  When a section
    # header or the end of the file is reached inside brackets, a bracket was
    # never closed: rather than swallow the rest of the section into one
    # statement, lex again from the line that opened it, closing it there.
    forced: set[int] = set()

    def backtrack() -> int:
        first = depth[0].location.line
        forced.update(tok.location.line for tok in depth)
        del tokens[line_start[first]:]
        depth.clear()
        return first - 1

    if len(text) > MAX_FILE_BYTES:
        # a Source built in memory (the API); read_source stops at the same size
        diags.error(f"spec too large ({len(text)} characters; at most {MAX_FILE_BYTES})",
                    Location(source, 1, 1))
        return [Token("EOF", "", Location(source, 1, 1))]

    lineno = 0
    while lineno < len(lines):
        lineno += 1
        line = lines[lineno - 1]
        if len(line) > MAX_LINE_LENGTH:
            too_long = Location(source, lineno, MAX_LINE_LENGTH + 1)
            diags.error(f"line too long ({len(line)} characters; at most {MAX_LINE_LENGTH})",
                        too_long)
            # not read: its tokens would only give more errors; the parser skips an
            # ERROR token's line (its statement is broken, its section not empty)
            if not depth:
                line_start[lineno] = len(tokens)
                tokens.append(Token("ERROR", "", too_long))
                tokens.append(Token("NEWLINE", "", too_long))
            continue
        if len(tokens) > MAX_TOKENS:
            diags.error(f"spec too large (more than {MAX_TOKENS} tokens)",
                        tokens[-1].location)
            del tokens[MAX_TOKENS:]
            depth.clear()
            break
        if diags.saturated:
            break                       # too many errors: the rest are not shown anyway
        if depth and _SECTION_LINE.match(line):
            lineno = backtrack()
            continue
        line_start[lineno] = len(tokens)
        col = 0
        n = len(line)
        prev = -1
        while col < n:
            if col <= prev:
                # a rule matched without consuming input: a bug of this lexer, reported
                # as an error at the character rather than a loop that never ends
                diags.error(f"cannot read the character '{_shown(line[prev])}' "
                            f"({char_name(line[prev])})", Location(source, lineno, prev + 1))
                col = prev + 1
                if col >= n:
                    break
            prev = col
            ch = line[col]
            start = col + 1
            if ch in " \t\r\f\v\ufeff":
                col += 1
                continue
            if ch == "#":
                break
            loc = Location(source, lineno, start)
            if _is_digit(ch) or (ch == "." and col + 1 < n and _is_digit(line[col + 1])):
                end = _scan_number(line, col)
                lexeme = line[col:end]
                bad_exp = _non_ascii_exponent(line, end)
                if bad_exp > end:
                    # 1e²: one error for the literal, read as the number it was meant to be
                    run = line[end:bad_exp].lstrip("eE+-")
                    meant = line[end:bad_exp - len(run)] + digit_hint(run).lstrip("^")
                    span = Location(source, lineno, start, bad_exp - col)
                    diags.error(f"non-ASCII digit '{run}' ({char_name(run[0])}) in the exponent "
                                f"of a number; write {lexeme}{meant}", span)
                    tokens.append(Token("NUMBER", lexeme + meant, span))
                    col = bad_exp
                    continue
                tokens.append(Token("NUMBER", lexeme, Location(source, lineno, start, end - col)))
                _check_number(lexeme, tokens[-1].location, diags)
                if end < n and _is_ident_start(line[end]):
                    j = end
                    while j < n and _is_ident_char(line[j]):
                        j += 1
                    diags.error(f"missing operator between '{lexeme}' and '{line[end:j]}'",
                                Location(source, lineno, end + 1, j - end),
                                notes=[(f"write '{lexeme}*{line[end:j]}' for a product", None)])
                col = end
                continue
            if _non_ascii_digit(ch):
                end = col + 1
                while end < n and _non_ascii_digit(line[end]):
                    end += 1
                run = line[col:end]
                fix = digit_hint(run)
                span = Location(source, lineno, start, end - col)
                subscript = "SUBSCRIPT" in unicodedata.name(ch, "")
                if subscript and fix:
                    fix = "_" + fix + " in a name"
                diags.error(f"non-ASCII digit '{run}' ({char_name(ch)})"
                            + (f"; write {fix}" if fix else "; digits are 0-9"), span)
                # read as what it stands for, so that no error follows from this one
                if fix.startswith("^"):
                    tokens.append(Token("OP", "^", span))
                    tokens.append(Token("NUMBER", fix[1:], span))
                elif fix and not subscript:
                    tokens.append(Token("NUMBER", fix, span))
                col = end
                continue
            if _is_ident_start(ch):
                end = col + 1
                while end < n and _is_ident_char(line[end]):
                    end += 1
                tokens.append(Token("IDENT", line[col:end], Location(source, lineno, start, end - col)))
                col = end
                continue
            if ch in DELTA_CHARS:
                tokens.append(Token("DELTA", ch, loc))
                col += 1
                continue
            if ch == "'":
                end = col
                while end < n and line[end] == "'":
                    end += 1
                tokens.append(Token("PRIME", line[col:end], Location(source, lineno, start, end - col)))
                col = end
                continue
            if ch == '"':
                end, value, ok = _scan_string(line, col)
                if not ok:
                    diags.error("unterminated string", Location(source, lineno, start, end - col))
                tokens.append(Token("STRING", value, Location(source, lineno, start, end - col)))
                col = end
                continue
            for op in _OPERATORS:
                if line.startswith(op, col):
                    tok = Token("OP", op, Location(source, lineno, start, len(op)))
                    if op in ("(", "["):
                        depth.append(tok)
                    elif op in (")", "]"):
                        if depth and depth[-1].text == {")": "(", "]": "["}[op]:
                            depth.pop()
                        elif depth:
                            diags.error(f"'{op}' does not match '{depth[-1].text}'", tok.location,
                                        notes=[("opened here", depth[-1].location)])
                            depth.pop()
                        else:
                            diags.error(f"unmatched '{op}'", tok.location)
                    tokens.append(tok)
                    col += len(op)
                    break
            else:
                like = looks_like(ch)
                hint = f"; did you mean '{like}'?" if like is not None else ""
                name = f" ({char_name(ch)})" if not ch.isascii() else ""
                diags.error(f"unexpected character '{_shown(ch)}'{name}{hint}", loc)
                col += 1
        if depth and lineno in forced:
            for tok in depth:
                diags.error(f"unclosed '{tok.text}'", tok.location)
            depth.clear()
        if depth and lineno == len(lines):
            lineno = backtrack()
            continue
        if not depth:
            tokens.append(Token("NEWLINE", "", Location(source, lineno, len(line) + 1)))
    last = len(lines)
    if tokens and tokens[-1].kind != "NEWLINE":
        tokens.append(Token("NEWLINE", "", Location(source, last, len(lines[-1]) + 1)))
    tokens.append(Token("EOF", "", Location(source, last, len(lines[-1]) + 1 if lines else 1)))
    return tokens


def _non_ascii_exponent(line: str, end: int) -> int:
    """After a number ending at end: the end of 'e', a sign and non-ASCII digits
    ('1e²'), or end if there are none."""
    n = len(line)
    if end < n and line[end] in "eE":
        j = end + 1
        if j < n and line[j] in "+-":
            j += 1
        if j < n and _non_ascii_digit(line[j]) and unicodedata.digit(line[j], None) is not None:
            while j < n and _non_ascii_digit(line[j]) and unicodedata.digit(line[j], None) is not None:
                j += 1
            return j
    return end


def _shown(ch: str) -> str:
    return ch if ch.isprintable() else f"\\u{ord(ch):04x}"


def _scan_number(line: str, col: int) -> int:
    """The end of the number at col (which starts with a digit, or '.' and a digit);
    always past col."""
    n = len(line)
    end = col
    while end < n and _is_digit(line[end]):
        end += 1
    # a '.' followed by '.' is the range operator, not a decimal point
    if end < n and line[end] == "." and not line.startswith("..", end):
        end += 1
        while end < n and _is_digit(line[end]):
            end += 1
    if end < n and line[end] in "eE":
        j = end + 1
        if j < n and line[j] in "+-":
            j += 1
        if j < n and _is_digit(line[j]):
            while j < n and _is_digit(line[j]):
                j += 1
            end = j
    return end


def _check_number(lexeme: str, loc: Location, diags: Diagnostics) -> None:
    mantissa, _, exponent = lexeme.lower().partition("e")
    digits = sum(_is_digit(c) for c in mantissa)
    if digits > MAX_LITERAL_DIGITS:
        diags.error(f"numeric literal too long ({digits} digits; at most {MAX_LITERAL_DIGITS})", loc)
    if exponent:
        exp_digits = exponent.lstrip("+-")
        if len(exp_digits) > 4 or int(exp_digits) > MAX_LITERAL_EXPONENT:
            diags.error(f"exponent of numeric literal out of range (at most e{MAX_LITERAL_EXPONENT})", loc)


def _scan_string(line: str, col: int) -> tuple[int, str, bool]:
    out = []
    j = col + 1
    n = len(line)
    while j < n:
        ch = line[j]
        if ch == "\\" and j + 1 < n and line[j + 1] in '"\\':
            out.append(line[j + 1])
            j += 2
            continue
        if ch == '"':
            return j + 1, "".join(out), True
        out.append(ch)
        j += 1
    return n, "".join(out), False
