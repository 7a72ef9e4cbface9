"""Lexer for the .socs language (docs/spec-language.md, "Lexical grammar").

Hand-written so that every character of every input is accounted for: an
unexpected character becomes a located error and lexing goes on, so that all
the mistakes of a file are reported in one run.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from ...diagnostics import Diagnostics, Location, Source

# Bounds that keep hostile literals from hanging the compiler (issue: a
# 5000-digit literal must not hang).  Physical constants never need more.
MAX_LITERAL_DIGITS = 100
MAX_LITERAL_EXPONENT = 308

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
    kind: str        # IDENT NUMBER STRING OP PRIME DELTA NEWLINE EOF
    text: str
    location: Location

    def is_op(self, *ops: str) -> bool:
        return self.kind == "OP" and self.text in ops


def _is_ident_start(ch: str) -> bool:
    return ch == "_" or (ch.isalpha() and ch not in DELTA_CHARS)


def _is_ident_char(ch: str) -> bool:
    return ch == "_" or ch.isdigit() and ch.isascii() or (ch.isalpha() and ch not in DELTA_CHARS)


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

    lineno = 0
    while lineno < len(lines):
        lineno += 1
        line = lines[lineno - 1]
        if depth and _SECTION_LINE.match(line):
            lineno = backtrack()
            continue
        line_start[lineno] = len(tokens)
        col = 0
        n = len(line)
        while col < n:
            ch = line[col]
            start = col + 1
            if ch in " \t\r\f\v\ufeff":
                col += 1
                continue
            if ch == "#":
                break
            loc = Location(source, lineno, start)
            if ch.isdigit() or (ch == "." and col + 1 < n and line[col + 1].isdigit()):
                end = _scan_number(line, col)
                lexeme = line[col:end]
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
                shown = ch if ch.isprintable() else f"\\u{ord(ch):04x}"
                diags.error(f"unexpected character '{shown}'", loc)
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


def _scan_number(line: str, col: int) -> int:
    n = len(line)
    end = col
    while end < n and line[end].isdigit() and line[end].isascii():
        end += 1
    # a '.' followed by '.' is the range operator, not a decimal point
    if end < n and line[end] == "." and not line.startswith("..", end):
        end += 1
        while end < n and line[end].isdigit() and line[end].isascii():
            end += 1
    if end < n and line[end] in "eE":
        j = end + 1
        if j < n and line[j] in "+-":
            j += 1
        if j < n and line[j].isdigit():
            while j < n and line[j].isdigit() and line[j].isascii():
                j += 1
            end = j
    return end


def _check_number(lexeme: str, loc: Location, diags: Diagnostics) -> None:
    mantissa, _, exponent = lexeme.lower().partition("e")
    digits = sum(c.isdigit() for c in mantissa)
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
